"""Shared fixtures: the device fixture runs every test body on the CPU and, when present, on CUDA."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

wp.config.quiet = True
wp.init()

DEVICES = ["cpu"] + [pytest.param(d.alias, marks=pytest.mark.cuda) for d in wp.get_cuda_devices()[:1]]


@pytest.fixture(params=DEVICES)
def device(request):
    return request.param


def scene_tf(name: str, **kwargs):
    """The data_gen scene's suggested Gaussian TF (its peaks come as (value, opacity, sigma))."""
    from warpvh.data_gen import suggested_tf

    import warpvh

    return warpvh.gaussians([(a, mu, s) for mu, a, s in suggested_tf(name)], **kwargs)


def l1(a: np.ndarray, b: np.ndarray) -> float:
    """L1 distance of two histograms normalised by the reference's mass."""
    return float(np.abs(np.asarray(a) - np.asarray(b)).sum() / max(np.asarray(b).sum(), 1e-300))
