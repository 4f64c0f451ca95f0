"""View-dependent visibility histograms (paper sections 3, 3.1, 3.2)."""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from warpvh._resources import resolve_device, volume_resources
from warpvh.camera import Camera, View
from warpvh.engine import (
    FIXED_SCALE,
    MAX_BINS,
    MAX_BINS_2D,
    MODES,
    MarchResult,
    MarchSettings,
    VisibilityHistogram,
    _check_inputs,
    _check_size,
    classified,
    march,
)
from warpvh.tf import TransferFunction
from warpvh.volume import Volume


def check_bins(bins: int, gradient_bins: int | None, mode: str, gradient_range) -> None:
    """Validate histogram options (shared with the view-independent histograms and the CLI)."""
    if not (isinstance(bins, int | np.integer) and 1 <= bins <= MAX_BINS):
        raise ValueError(f"bins must be an integer in [1, {MAX_BINS}], got {bins!r}")
    if gradient_bins is not None and not (
        isinstance(gradient_bins, int | np.integer) and 1 <= gradient_bins and bins * gradient_bins <= MAX_BINS_2D
    ):
        raise ValueError(
            f"gradient_bins must be a positive integer with bins * gradient_bins <= {MAX_BINS_2D}, "
            f"got {gradient_bins!r}"
        )
    if mode not in MODES:
        raise ValueError(f"mode must be one of {tuple(MODES)}, got {mode!r}")
    if gradient_range is not None:
        lo, hi = gradient_range
        if not (np.isfinite(lo) and np.isfinite(hi) and lo == 0 and hi > 0):
            raise ValueError(f"gradient_range must be (0, g_max) with g_max > 0, got {gradient_range!r}")


def visibility_histogram(
    volume: Volume,
    tf: TransferFunction,
    camera: Camera | View | None = None,
    *,
    rays: int | tuple[int, int] = 256,
    bins: int = 256,
    gradient_bins: int | None = 64,
    mode: str = "post",
    gradient_range: tuple[float, float] | None = None,
    settings: MarchSettings | None = None,
    device=None,
    **setting_overrides,
) -> VisibilityHistogram:
    """The 1D (and 2D) visibility histogram of ``volume`` under ``tf`` seen by ``camera``.

    Args:
        volume: the volume.
        tf: the transfer function.
        camera: a `Camera` (default: ``Camera()``) or an already placed `View`.
        rays: ray grid, an int (square) or (width, height).
        bins: value bins over the classification range.
        gradient_bins: gradient-magnitude bins of the 2D histogram; None for no 2D histogram.
        mode: "post" (post-interpolated, default), "fractional" (pre-interpolated, split over the 8 voxels by
            trilinear weights) or "nearest" (classify the nearest voxel).
        gradient_range: (0, g_max) of the gradient bins; default (0, robust max of the volume).
        settings: `MarchSettings`; keyword overrides (``step=...``, ...) build one.
        device: "cpu", "cuda:N" or None (CUDA when present).

    Returns:
        A `VisibilityHistogram`.
    """
    settings = settings or MarchSettings(**setting_overrides)
    camera = camera if camera is not None else Camera()
    _check_inputs(volume, tf, [camera])
    width, height = _check_size(rays, "rays")
    check_bins(bins, gradient_bins, mode, gradient_range)
    view = camera if isinstance(camera, View) else camera.place(volume, width, height)
    out = march(
        volume,
        tf,
        [view],
        width,
        height,
        settings=settings,
        bins=bins,
        gradient_bins=gradient_bins or 0,
        mode=mode,
        gradient_range=gradient_range,
        device=device,
        per_ray=False,
    )
    return assemble(volume, tf, out, bins, gradient_bins, mode, device, extra={"camera": _describe(camera, view)})


def assemble(volume, tf, out: MarchResult, bins, gradient_bins, mode, device, extra: dict) -> VisibilityHistogram:
    """Wrap raw march outputs (with the device tally: ``result(per_ray=False)``) with the data histograms, edges
    and the per-ray bookkeeping."""
    vol = classified(volume, tf)
    lo, hi = vol.value_range
    edges = np.linspace(lo, hi if hi > lo else lo + 1.0, bins + 1)
    gmax = out.settings["gradient_max"]
    res = volume_resources(volume, resolve_device(device))
    cached = res._get(  # a pass over every voxel on the host: once per value range and binning
        ("data_histograms", vol.value_range, bins, gradient_bins, gmax),
        lambda: data_histograms(vol, res.gradient_magnitude_host if gradient_bins else None, bins, gradient_bins, gmax),
    )
    data_hist, data_hist2d = (None if h is None else h.copy() for h in cached)
    hit, exit_t, dropped = int(out.tally[0]), out.tally[1] / float(FIXED_SCALE), out.tally[2] / float(FIXED_SCALE)
    return VisibilityHistogram(
        vh=out.vh,
        vh2d=out.vh2d,
        data_hist=data_hist,
        data_hist2d=data_hist2d,
        value_edges=edges,
        gradient_edges=np.linspace(0.0, gmax, gradient_bins + 1) if gradient_bins else None,
        rays_hit=hit,
        exit_transmittance=float(exit_t),
        dropped_visibility=float(dropped),
        settings={**out.settings, "bins": bins, "gradient_bins": gradient_bins, "mode": mode,
                  "rays": [out.width, out.height], "n_views": out.n_views, "volume": volume.digest,
                  "value_range": list(vol.value_range), "tf": tf.digest, **extra},
    )  # fmt: skip


#: Voxels per block of the host's passes over a volume (`map_voxel_blocks`): temporaries O(block), not O(volume).
VOXEL_BLOCK = 1 << 18


def map_voxel_blocks(fn, n: int) -> list:
    """``[fn(s) for s in blocks]`` over slices of ``n`` (raveled) voxels, `VOXEL_BLOCK` each, on up to 8 host
    threads. numpy's arithmetic releases the GIL, but its bincount and fancy indexing do not, so 2 threads gave
    only 1.2x (2-core CPU). The blocks' main gain is memory: temporaries of one block."""
    blocks = [slice(s, s + VOXEL_BLOCK) for s in range(0, n, VOXEL_BLOCK)]
    with ThreadPoolExecutor(max_workers=max(1, min(os.cpu_count() or 1, 8, len(blocks)))) as pool:
        return list(pool.map(fn, blocks))


def data_histograms(vol: Volume, gmag: np.ndarray | None, bins: int, gradient_bins: int | None, gmax: float):
    """Voxel counts over the value bins (and value x gradient bins), float64."""
    two_d = gmag is not None and bool(gradient_bins)
    g = gmag.ravel() if two_d else None
    n = bins * (gradient_bins if two_d else 1)

    def block(s: slice) -> np.ndarray:
        return np.bincount(voxel_bin_index(vol.normalized(s), None if g is None else g[s], bins, gradient_bins, gmax),
                           minlength=n)  # fmt: skip

    h = np.sum(map_voxel_blocks(block, vol.data.size), axis=0).astype(np.float64)
    if not two_d:
        return h, None
    h2 = h.reshape(bins, gradient_bins)
    return h2.sum(axis=1), h2


def voxel_bin_index(x: np.ndarray, gmag: np.ndarray | None, bins: int, gradient_bins: int | None, gmax: float):
    """Flat bin of every voxel: ``value_bin * gradient_bins + gradient_bin``, or the value bin without ``gmag``."""
    b = np.minimum((x * bins).astype(np.int64), bins - 1)
    if gmag is None:
        return b
    return b * gradient_bins + np.clip((gmag.ravel() / gmax * gradient_bins).astype(np.int64), 0, gradient_bins - 1)


def _describe(camera, view: View) -> dict:
    d = {
        "eye": view.eye.tolist(),
        "forward": view.forward.tolist(),
        "up": view.up.tolist(),
        "orthographic": bool(view.orthographic),
        "half_extent": [view.half_width, view.half_height],
    }
    if isinstance(camera, Camera):
        d.update({k: v for k, v in camera.__dict__.items() if v is not None})
    return d
