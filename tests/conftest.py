"""Shared fixtures: the device fixture runs every test body on the CPU and, when present, on CUDA."""

from __future__ import annotations

import os

import pytest
import warp as wp

wp.config.quiet = True
wp.config.log_level = wp.LOG_WARNING
wp.init()

DEVICES = ["cpu"] + [pytest.param(d.alias, marks=pytest.mark.cuda) for d in wp.get_cuda_devices()[:1]]


@pytest.fixture(params=DEVICES)
def device(request):
    return request.param


def pytest_collection_modifyitems(config, items):
    """``slow`` tests (long seeded sweeps) run only with WARPVH_SLOW=1: the default suite stays a few minutes."""
    if os.environ.get("WARPVH_SLOW"):
        return
    skip = pytest.mark.skip(reason="a long sweep: set WARPVH_SLOW=1 to run it")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(params=["fallback", "vtk"])
def vtk_reader(request, monkeypatch):
    """Both VTK readers: the built-in one, and VTK itself where installed."""
    import warpvh.io as wio

    if request.param == "vtk":
        pytest.importorskip("vtk")
    else:
        monkeypatch.setattr(wio._vtk, "_import_vtk", lambda: None)
    return request.param
