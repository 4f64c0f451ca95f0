"""Helpers shared by the engine tests."""

from __future__ import annotations

import numpy as np


def scene_tf(name: str, **kwargs):
    """The data_gen scene's suggested Gaussian TF (its peaks come as (value, opacity, sigma))."""
    from warpvh.data_gen import suggested_tf

    import warpvh

    return warpvh.gaussians([(a, mu, s) for mu, a, s in suggested_tf(name)], **kwargs)


def l1(a: np.ndarray, b: np.ndarray) -> float:
    """L1 distance of two histograms normalised by the reference's mass."""
    return float(np.abs(np.asarray(a) - np.asarray(b)).sum() / max(np.asarray(b).sum(), 1e-300))
