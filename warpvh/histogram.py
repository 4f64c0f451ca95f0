"""View-dependent visibility histograms (paper sections 3, 3.1, 3.2)."""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
import warp as wp

from warpvh._checks import is_int
from warpvh._resources import add_rows, cached, dummy, resolve_device, volume_resources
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
    cpu_workers,
    march,
    resolve_settings,
    run_threads,
)
from warpvh.kernels import voxels as vk
from warpvh.tf import TransferFunction
from warpvh.volume import Volume

#: Data histograms kept per volume and device (value range x binning x gradient maximum): the last few.
DATA_HISTOGRAMS_CACHED = 8


def check_bins(bins: int, gradient_bins: int | None, mode: str, gradient_range) -> tuple[int, int | None]:
    """Validate histogram options (shared with the view-independent histograms and the CLI); returns the bin
    counts as Python ints (numpy integers are accepted, booleans are not)."""
    if not (is_int(bins) and 1 <= bins <= MAX_BINS):
        raise ValueError(f"bins must be an integer in [1, {MAX_BINS}], got {bins!r}")
    if gradient_bins is not None and not (
        isinstance(gradient_bins, int | np.integer)
        and not isinstance(gradient_bins, bool)
        and 1 <= gradient_bins
        and bins * gradient_bins <= MAX_BINS_2D
    ):
        raise ValueError(
            f"gradient_bins must be a positive integer with bins * gradient_bins <= {MAX_BINS_2D}, "
            f"got {gradient_bins!r}"
        )
    if mode not in MODES:
        raise ValueError(f"mode must be one of {tuple(MODES)}, got {mode!r}")
    if gradient_range is not None:
        try:
            g = np.asarray(gradient_range, dtype=np.float64).ravel()
        except (TypeError, ValueError):
            g = np.array([np.nan])
        if not (g.size == 2 and np.isfinite(g).all() and g[0] == 0 and g[1] > 0):
            raise ValueError(f"gradient_range must be (0, g_max) with g_max > 0, got {gradient_range!r}")
    return int(bins), None if gradient_bins is None else int(gradient_bins)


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
    settings = resolve_settings(settings, setting_overrides)
    camera = camera if camera is not None else Camera()
    _check_inputs(volume, tf, [camera])
    width, height = _check_size(rays, "rays")
    bins, gradient_bins = check_bins(bins, gradient_bins, mode, gradient_range)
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
    extra = {"histogram": "view", "camera": _describe(camera, view)}  # the kind, as omni / radial / hybrid say theirs
    return assemble(volume, tf, out, bins, gradient_bins, mode, device, extra=extra)


def assemble(volume, tf, out: MarchResult, bins, gradient_bins, mode, device, extra: dict) -> VisibilityHistogram:
    """Wrap raw march outputs (with the device tally: ``result(per_ray=False)``) with the data histograms, edges
    and the per-ray bookkeeping."""
    vol = classified(volume, tf)
    lo, hi = vol.value_range
    edges = np.linspace(lo, hi if hi > lo else lo + 1.0, bins + 1)
    gmax = out.settings["gradient_max"]
    res = volume_resources(volume, resolve_device(device))
    gmag, gtop = (res.gradient_magnitude, gmax * res.gradient_scale) if gradient_bins else (None, gmax)
    counts = cached(  # a pass over every voxel on the device: once per value range and binning of the last few
        res._get("data_histograms", OrderedDict),  # (a sweep over bins or gradient ranges would have kept them all)
        (vol.value_range, bins, gradient_bins, gmax),
        lambda: data_histograms(vol, res.array, gmag, bins, gradient_bins, gtop),
        DATA_HISTOGRAMS_CACHED,
    )
    data_hist, data_hist2d = (None if h is None else h.copy() for h in counts)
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


#: Device memory for the replicated bins of `voxel_pass` on CUDA (up to 32 rows: a warp's voxels never share one).
VOXEL_BIN_BYTES = 64 << 20


def voxel_pass(flags: vk.VoxelFlags, vol: Volume, values: wp.array, gmag: wp.array | None, bins: int,
               gradient_bins: int, gmax: float, tf_inputs: list | None = None) -> np.ndarray:  # fmt: skip
    """Every voxel through `warpvh.kernels.voxels.voxel_bins_kernel`: the ``(bins * max(gradient_bins, 1),
    flags.columns)`` float64 sums per bin (sync point). On the CPU one launch per core, each into its own row.

    Args:
        vol: the volume (its value range classifies).
        values: its stored values on the device, (nz, ny, nx) of its dtype (`volume_resources(...).array`).
        gmag: the gradient magnitude, (nz, ny, nx) float32 on the same device, where ``flags.needs_gmag``.
        tf_inputs: the kernel's TF arguments (``lut_base`` to ``widgets``) where ``flags.a0``.
    """
    dev = values.device
    n_vox, cols = vol.data.size, bins * max(gradient_bins, 1) * flags.columns
    workers = cpu_workers(dev, n_vox)
    rows = max(1, min(32, VOXEL_BIN_BYTES // (cols * 8))) if dev.is_cuda else workers
    acc = wp.zeros((rows, cols), dtype=wp.float64, device=dev)
    if tf_inputs is None:
        d = dummy(dev, wp.float64, 2)
        tf_inputs = [0, d, d, d, 0.0, d, d, d]
    lo, hi = vol.value_range
    inputs = [lo, vol.value_scale, hi - lo if hi > lo else 0.0, float(gmax), bins, max(gradient_bins, 1), *tf_inputs]
    flat = values.flatten()
    g = gmag.flatten() if flags.needs_gmag else dummy(dev, wp.float32)
    kernel = vk.voxel_bins_kernel(flags)

    def run(w: int):
        lo, hi = n_vox * w // workers, n_vox * (w + 1) // workers
        out = acc if dev.is_cuda else acc[w : w + 1]
        wp.launch(kernel, dim=hi - lo, inputs=[flat, g, lo, *inputs], outputs=[out], device=dev)

    if workers > 1:
        wp.load_module(kernel.module, device=dev)  # once, before the threads
    run_threads(run, workers)
    total = wp.zeros(cols, dtype=wp.float64, device=dev)
    add_rows(acc, total)
    return total.numpy().reshape(-1, flags.columns)


def data_histograms(vol: Volume, values: wp.array, gmag: wp.array | None, bins: int, gradient_bins: int | None,
                    gmax: float):  # fmt: skip
    """Voxel counts over the value bins (and value x gradient bins with ``gmag``), float64; arguments as
    `voxel_pass`."""
    gb = (gradient_bins or 0) if gmag is not None else 0
    flags = vk.VoxelFlags(vol_dtype=values.dtype, gradient_bins=gb > 0)
    h = voxel_pass(flags, vol, values, gmag, bins, gb, gmax)[:, 0]
    if not gb:
        return h, None
    h2 = h.reshape(bins, gb)
    return h2.sum(axis=1), h2


def _describe(camera, view: View) -> dict:
    """The placed view (eye, forward, the image's up, ...) and a `Camera`'s settings; the camera's own ``up`` (the
    world up it orbits about) is ``world_up``: it had overwritten the view's, so a +z view, a roll or an elevation
    recorded an up that was not the image's."""
    d = {}
    if isinstance(camera, Camera):
        d = {("world_up" if k == "up" else k): v for k, v in vars(camera).items() if v is not None}
    d.update({
        "eye": np.asarray(view.eye, dtype=np.float64).tolist(),  # a hand-made View may hold lists
        "forward": np.asarray(view.forward, dtype=np.float64).tolist(),
        "up": np.asarray(view.up, dtype=np.float64).tolist(),
        "orthographic": bool(view.orthographic),
        "half_extent": [view.half_width, view.half_height],
    })  # fmt: skip
    return d
