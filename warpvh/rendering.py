"""Emission-absorption rendering with the colour TF and optional Blinn-Phong shading."""

from __future__ import annotations

import numpy as np

from warpvh.camera import Camera, View
from warpvh.engine import Image, MarchSettings, _check_inputs, _check_size, march, resolve_settings
from warpvh.histogram import _describe
from warpvh.tf import TransferFunction
from warpvh.volume import Volume

#: Renders jitter the first sample of each ray by default (seeded: the same image every run).
RENDER_JITTER = 1


def check_background(background) -> np.ndarray:
    """Premultiplied RGBA float32 (what the kernels composite) from 3 or 4 numbers in [0, 1], a straight colour
    and alpha (RGB gets alpha 1)."""
    try:
        bg = np.asarray(background, dtype=np.float32).ravel()
    except (TypeError, ValueError):
        bg = np.array([np.nan], np.float32)
    if bg.size == 3:
        bg = np.append(bg, 1.0).astype(np.float32)
    if bg.size != 4 or not np.isfinite(bg).all() or bg.min() < 0 or bg.max() > 1:
        raise ValueError(f"background must be 3 or 4 numbers in [0, 1], got {background!r}")
    bg[:3] *= bg[3]  # (0, 0, 1, 0.5) is half-transparent blue: premultiplied (0, 0, 0.5, 0.5)
    return bg


def render(
    volume: Volume,
    tf: TransferFunction,
    camera: Camera | View | None = None,
    *,
    size: int | tuple[int, int] = 512,
    shading: bool = True,
    background=(0.0, 0.0, 0.0, 0.0),
    settings: MarchSettings | None = None,
    device=None,
    **setting_overrides,
) -> Image:
    """Render ``volume`` under ``tf``.

    Args:
        size: image size, an int (square) or (width, height).
        shading: Blinn-Phong shading from gradient normals (headlight), faded in over gradient lengths up to
            `warpvh.engine.SHADE_GRADIENT` of the data's range per smallest voxel spacing (unshaded where the
            gradient vanishes: plateaus, constant volumes).
        background: straight (not premultiplied) RGBA behind the volume; the result is premultiplied,
            ``rgb + T * a_bg * rgb_bg``.
        settings, device, setting_overrides: as for `visibility_histogram`; unless ``settings`` is given, rays
            start at a seeded random offset (``jitter=1``) against wood-grain banding; ``jitter=0`` turns it off.

    Returns:
        An `Image` with ``rgba`` (H, W, 4) float32 premultiplied, ``depth`` and ``transmittance`` (H, W).
    """
    settings = resolve_settings(settings, setting_overrides, jitter=RENDER_JITTER)
    if not isinstance(shading, bool | np.bool_):
        raise TypeError(f"shading must be True or False, got {shading!r}")
    camera = camera if camera is not None else Camera()
    _check_inputs(volume, tf, [camera])
    width, height = _check_size(size, "size")
    bg = check_background(background)
    view = camera if isinstance(camera, View) else camera.place(volume, width, height)
    out = march(volume, tf, [view], width, height, settings=settings, render=True, shading=shading, background=bg,
                device=device)  # fmt: skip
    settings_out = {
        **out.settings,
        "size": [width, height],
        "shading": shading,
        "background": bg.tolist(),  # premultiplied
        "camera": _describe(camera, view),
        "tf": tf.digest,
        "volume": volume.digest,
    }
    return Image(rgba=out.rgba[0], depth=out.depth[0], transmittance=out.transmittance[0], settings=settings_out)
