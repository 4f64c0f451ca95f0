"""Write rendered `Image`s: OpenEXR (linear float, premultiplied) and PNG (8-bit sRGB, straight alpha).

The renderer's colours are linear. ``.exr`` keeps them as they are: float32 ``R, G, B, A`` premultiplied, plus
optional ``Z`` (depth: distance along the ray where the accumulated opacity reaches 0.5, 0 where it never does)
and ``transmittance`` channels, and the render settings as ``warpvh:*`` header attributes. ``.png`` divides the
colour by alpha (premultiplied -> straight), applies the sRGB transfer curve and rounds to 8 bits; it drops the
alpha channel when the image is opaque (an opaque background). Every write goes to a temporary file in the
destination folder and is renamed into place, so an interrupted run never leaves a half-written image.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from warpvh.io import _atomic_write, _output_path

#: File endings `write_image` understands.
IMAGE_EXTENSIONS = (".exr", ".png")
#: Alpha at or above this counts as opaque when deciding whether a PNG needs an alpha channel.
OPAQUE_ALPHA = 1.0 - 0.5 / 255.0
#: Alpha below this is treated as empty when un-premultiplying (colour set to 0).
ALPHA_EPS = 1e-6


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    """The sRGB transfer curve (IEC 61966-2-1) of linear values, clipped to [0, 1]; float64 in and out."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1.0 / 2.4) - 0.055)


def to_png_pixels(rgba: np.ndarray) -> np.ndarray:
    """8-bit sRGB pixels of a premultiplied linear image.

    Args:
        rgba: (H, W, 4) float premultiplied linear RGBA.

    Returns:
        (H, W, 3) uint8 when every pixel is opaque, else (H, W, 4) uint8 with straight (un-premultiplied) alpha.
    """
    rgba = np.asarray(rgba, dtype=np.float64)
    if rgba.ndim != 3 or rgba.shape[2] != 4:
        raise ValueError(f"rgba must have shape (H, W, 4), got {rgba.shape}")
    alpha = np.clip(rgba[..., 3], 0.0, 1.0)
    safe = np.where(alpha > ALPHA_EPS, alpha, 1.0)
    rgb = np.where(alpha[..., None] > ALPHA_EPS, rgba[..., :3] / safe[..., None], 0.0)
    rgb8 = np.rint(linear_to_srgb(rgb) * 255.0).astype(np.uint8)
    if alpha.min() >= OPAQUE_ALPHA:
        return rgb8
    return np.concatenate([rgb8, np.rint(alpha * 255.0).astype(np.uint8)[..., None]], axis=2)


def _metadata(image, extra: dict | None) -> dict[str, str]:
    """Header attributes: the settings the image was made with, as strings (JSON for structures)."""
    from warpvh import __version__
    from warpvh.histogram_io import to_jsonable

    s = to_jsonable({**image.settings, **(extra or {})})
    out = {"Software": f"warpvh {__version__}", "warpvh:version": __version__}
    for key in ("camera", "step", "tf", "volume", "shading", "background", "device", "size"):
        if key in s:
            out[f"warpvh:{key}"] = s[key] if isinstance(s[key], str) else json.dumps(s[key])
    out["warpvh:settings"] = json.dumps(s, sort_keys=True)
    return out


def _oiio():
    try:
        import OpenImageIO as oiio
    except ImportError:  # a core dependency; only a broken install gets here
        from warpvh.io import MissingExtraError

        raise MissingExtraError("writing images needs OpenImageIO: pip install OpenImageIO") from None
    return oiio


def _write_oiio(path: str, pixels: np.ndarray, channels: list[str], fmt: str, attrs: dict[str, str], *, shown: str,
                **spec_kw):  # fmt: skip
    """Write ``pixels`` to ``path`` (a temporary file); errors name ``shown``, the destination."""
    oiio = _oiio()
    h, w, n = pixels.shape
    spec = oiio.ImageSpec(w, h, n, fmt)
    spec.channelnames = tuple(channels)
    for key, value in spec_kw.items():
        setattr(spec, key, value)
    for key, value in attrs.items():
        spec.attribute(key, value)
    out = oiio.ImageOutput.create(path)
    if out is None:
        raise OSError(f"{shown}: OpenImageIO cannot write this format ({oiio.geterror()})")
    try:
        if not out.open(path, spec):
            raise OSError(f"{shown}: cannot open for writing ({out.geterror()})")
        if not out.write_image(np.ascontiguousarray(pixels)):
            raise OSError(f"{shown}: write failed ({out.geterror()})")
    finally:
        out.close()


def write_image(
    image,
    path: str | os.PathLike,
    *,
    overwrite: bool = False,
    depth: bool = True,
    transmittance: bool = True,
    metadata: dict | None = None,
) -> Path:
    """Write a rendered `Image` atomically; the format comes from the ending (see `IMAGE_EXTENSIONS`).

    Args:
        image: a `warpvh.Image` (``rgba`` (H, W, 4) float32 premultiplied, ``depth`` and ``transmittance``
            (H, W) float32, ``settings`` dict).
        path: destination ``.exr`` or ``.png`` file.
        overwrite: replace an existing file.
        depth: add the ``Z`` channel (EXR only).
        transmittance: add the ``transmittance`` channel (EXR only).
        metadata: more JSON-serialisable settings to store with the image (EXR header / PNG text).

    Returns:
        The path written.

    Raises:
        ValueError: unknown ending.
        FileExistsError: ``path`` exists and ``overwrite`` is False.
        FileNotFoundError: the destination folder does not exist.
        OSError: the file cannot be written.
    """
    path, ext = _output_path(path, IMAGE_EXTENSIONS, overwrite, "images")
    attrs = _metadata(image, metadata)
    rgba = np.asarray(image.rgba, dtype=np.float32)
    if ext == ".exr":
        planes, names = [rgba], ["R", "G", "B", "A"]
        spec_kw = {"alpha_channel": 3}
        if depth:
            spec_kw["z_channel"] = len(names)
            planes.append(np.asarray(image.depth, dtype=np.float32)[..., None])
            names.append("Z")
        if transmittance:
            planes.append(np.asarray(image.transmittance, dtype=np.float32)[..., None])
            names.append("transmittance")
        pixels = np.concatenate(planes, axis=2)
        attrs["compression"] = "zip"
        _atomic_write(path, lambda tmp: _write_oiio(tmp, pixels, names, "float", attrs, shown=path.name, **spec_kw),
                      by_name=True)  # fmt: skip
    else:
        pixels = to_png_pixels(rgba)
        names = ["R", "G", "B", "A"][: pixels.shape[2]]
        attrs["oiio:ColorSpace"] = "sRGB"
        attrs["oiio:UnassociatedAlpha"] = 1  # the pixels are straight already (else OpenImageIO divides again)
        attrs = {k: v for k, v in attrs.items()
                 if k in ("Software", "oiio:ColorSpace", "oiio:UnassociatedAlpha", "warpvh:settings")}  # fmt: skip
        kw = {"alpha_channel": 3} if pixels.shape[2] == 4 else {}
        _atomic_write(path, lambda tmp: _write_oiio(tmp, pixels, names, "uint8", attrs, shown=path.name, **kw),
                      by_name=True)  # fmt: skip
    return path


def read_image(path: str | os.PathLike) -> tuple[np.ndarray, list[str], dict]:
    """Read an image written by `write_image` (or any OpenImageIO format).

    Returns:
        ``(pixels, channel_names, attributes)``: pixels (H, W, C) float32 (EXR) or uint8 (PNG), the channel
        names, and the header attributes as a dict (``warpvh:settings`` decoded from JSON).
    """
    oiio = _oiio()
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)  # PNG pixels as stored (straight alpha), not premultiplied
    inp = oiio.ImageInput.open(str(path), config)
    if inp is None:
        raise OSError(f"{path.name}: cannot read ({oiio.geterror()})")
    try:
        spec = inp.spec()
        pixels = inp.read_image(format=spec.format)
        attrs = {a.name: a.value for a in spec.extra_attribs}
    finally:
        inp.close()
    if "warpvh:settings" in attrs:
        attrs["warpvh:settings"] = json.loads(attrs["warpvh:settings"])
    return np.asarray(pixels), list(spec.channelnames), attrs
