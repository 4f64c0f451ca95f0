"""Helpers shared by the engine tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest


def scene_tf(name: str, **kwargs):
    """The data_gen scene's suggested Gaussian TF (its peaks come as (value, opacity, sigma))."""
    from warpvh.data_gen import suggested_tf

    import warpvh

    return warpvh.gaussians([(a, mu, s) for mu, a, s in suggested_tf(name)], **kwargs)


def l1(a: np.ndarray, b: np.ndarray) -> float:
    """L1 distance of two histograms normalised by the reference's mass."""
    return float(np.abs(np.asarray(a) - np.asarray(b)).sum() / max(np.asarray(b).sum(), 1e-300))


def refused(path, message, **kwargs) -> str:
    """Read ``path``, expect a one-line VolumeFormatError that names the file and matches ``message``."""
    from warpvh.io import VolumeFormatError, read_volume

    with pytest.raises(VolumeFormatError, match=message) as excinfo:
        read_volume(path, **kwargs)
    text = str(excinfo.value)
    assert "\n" not in text and text.startswith(f"{Path(path).name}: "), text
    return text
