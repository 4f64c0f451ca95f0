"""TIFF stack reader (``.tif``, ``.tiff``) through tifffile (the ``io`` extra), with ImageJ voxel sizes."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from warpvh.io._common import (
    VolumeFormatError,
    _bare_stem,
    _check_memory,
    _fail,
    _make_volume,
    _need,
    _one_line,
    _quiet,
)
from warpvh.volume import Volume


def _read_tiff(path: Path, args: dict) -> Volume:
    import zlib

    tifffile = _need("tifffile", "io", path)
    try:  # damaged files are reported below in one line, not as logged errors too
        with _quiet("tifffile"), tifffile.TiffFile(str(path)) as tif:
            series = tif.series[0]
            pages = (len(tif.series), len(series), len(tif.pages))
            shape = " x ".join(map(str, series.shape))  # refused before tifffile allocates it (a header may claim TBs)
            _check_memory(path, math.prod(series.shape) * series.dtype.itemsize, f"an image of shape {shape}")
            # a series can count more pages than the file stores (ImageJ's contiguous "virtual" stacks), not fewer
            data = np.asarray(series.asarray()) if pages[0] == 1 and pages[1] >= pages[2] else None
            axes = series.axes
            geometry = _imagej_geometry(tif)
    except VolumeFormatError:
        raise
    except (OSError, EOFError, ValueError, TypeError, KeyError, IndexError, ArithmeticError, zlib.error) as exc:
        raise _fail(path, f"unreadable TIFF: {_one_line(exc)}") from None  # TiffFileError is a ValueError
    if data is None:  # tifffile's first series joins only the pages that match the first page
        raise _fail(path, f"the pages differ in shape or type: {pages[0]} kinds, {pages[1]} of {pages[2]} pages alike")
    for axis in "SC":  # samples (RGB, planar or not) or channels
        if axis in axes and data.shape[axes.index(axis)] > 1:
            raise _fail(path, f"only scalar volumes are supported, got {data.shape[axes.index(axis)]} components")
    if data.ndim == 2:
        raise _fail(path, f"a single 2D image {data.shape}, not a stack of z slices")
    return _make_volume(path, "tiff", data, geometry, args, _bare_stem(path), leading=True)


def _imagej_geometry(tif) -> dict:
    """The voxel size an ImageJ stack stores (``spacing``: z; X/YResolution: pixels per unit); {} for other TIFFs,
    whose resolution is a print density (72 dpi), not a voxel size."""
    meta = tif.imagej_metadata
    if not meta:
        return {}
    tags = tif.pages[0].tags

    def size(tag: str) -> float:
        num, den = tags[tag].value if tag in tags else (1, 1)
        return den / num if num > 0 else float("nan")  # Volume refuses a non-finite spacing, naming the file

    return {"spacing": (size("XResolution"), size("YResolution"), float(meta.get("spacing", 1.0)))}
