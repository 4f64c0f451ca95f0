"""Shared fixtures: the device fixture runs every test body on the CPU and, when present, on CUDA."""

from __future__ import annotations

import pytest
import warp as wp

wp.config.quiet = True
wp.config.log_level = wp.LOG_WARNING
wp.init()

DEVICES = ["cpu"] + [pytest.param(d.alias, marks=pytest.mark.cuda) for d in wp.get_cuda_devices()[:1]]


@pytest.fixture(params=DEVICES)
def device(request):
    return request.param
