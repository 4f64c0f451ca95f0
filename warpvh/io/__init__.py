"""Volume file I/O: read many scalar-volume formats into a `Volume`, write a few back.

Arrays are indexed ``[z, y, x]`` (x fastest, C order); dims, spacing and origin are given as ``(x, y, z)``.

Every reader returns a `Volume` with an extra attribute ``meta``, a dict with at least:

- ``path``: the file read, as a string;
- ``format``: one of ``raw``, ``raw.gz``, ``nrrd``, ``nifti``, ``metaimage``, ``npy``, ``npz``, ``tiff``,
  ``vti``, ``vtk``;
- ``orientation``: 3x3 nested list whose row ``i`` is the unit world direction of grid axis ``i``
  (x, y, z), or None when the format stores none. The renderer ignores it (grids are axis aligned);
  it is kept for reports.

Errors: `VolumeFormatError` (a ValueError) for anything wrong with the file, `MissingExtraError` (an
ImportError) when a reader needs an optional package, FileNotFoundError for a missing file, PermissionError for
an unreadable one. Messages are one line and start with the file name.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

# The readers live in one private module per format family; `name as name` marks a name imported here only
# to re-export it, for the modules and tests that import it from `warpvh.io`.
from warpvh.io._common import MissingExtraError as MissingExtraError
from warpvh.io._common import VolumeFormatError as VolumeFormatError
from warpvh.io._common import (
    _atomic_write,
    _bare_stem,
    _dims_arg,
    _ext,
    _fail,
    _user_triple,
)
from warpvh.io._common import _is_int as _is_int
from warpvh.io._common import _output_path as _output_path
from warpvh.io._metaimage import _read_metaimage
from warpvh.io._nifti import _read_nifti
from warpvh.io._nrrd import _read_nrrd
from warpvh.io._numpy import _read_npy, _read_npz
from warpvh.io._raw import RAW_DTYPES as RAW_DTYPES
from warpvh.io._raw import SIDECAR_ENDIANNESS as SIDECAR_ENDIANNESS
from warpvh.io._raw import (
    _read_raw,
    parse_scivis_name,
    raw_name,
)
from warpvh.io._tiff import _read_tiff
from warpvh.io._vtk import _read_vtk_any
from warpvh.io._vtk import _vti_check as _vti_check
from warpvh.volume import Volume

#: File name endings `read_volume` understands (matched case-insensitively).
SUPPORTED_EXTENSIONS = (
    ".raw",
    ".raw.gz",
    ".nrrd",
    ".nhdr",
    ".nii",
    ".nii.gz",
    ".mhd",
    ".mha",
    ".npy",
    ".npz",
    ".tif",
    ".tiff",
    ".vti",
    ".vtk",
)

#: File name endings `write_volume` understands.
WRITABLE_EXTENSIONS = (".npy", ".npz", ".nrrd", ".raw")


_READERS = {
    ".nrrd": _read_nrrd,
    ".nhdr": _read_nrrd,
    ".nii": _read_nifti,
    ".nii.gz": _read_nifti,
    ".mhd": _read_metaimage,
    ".mha": _read_metaimage,
    ".npy": _read_npy,
    ".npz": _read_npz,
    ".tif": _read_tiff,
    ".tiff": _read_tiff,
}


def read_volume(
    path: str | os.PathLike,
    *,
    dims: Sequence[int] | None = None,
    dtype=None,
    endian: str | None = None,
    spacing: float | Sequence[float] | None = None,
    origin: Sequence[float] | None = None,
    nan_as: float | None = None,
    value_range: tuple[float, float] | None = None,
) -> Volume:
    """Read a scalar volume file; the format comes from the file name ending (see `SUPPORTED_EXTENSIONS`).

    Raw files (``.raw``, ``.raw.gz``) take dims, dtype and byte order from, in this order: the arguments, an
    Open SciVis name ``name_XxYxZ_dtype[_be|_le].raw`` (little-endian by default), a JSON sidecar
    ``<stem>.json`` (keys ``dims_xyz``, ``dtype``, ``endianness``, ``spacing_xyz``, ``origin_xyz``; see
    `SIDECAR_ENDIANNESS` for the accepted byte-order spellings; a bad value is an error). Other formats take
    geometry from their headers (NIfTI: the sform, else the qform, else the pixdim voxel sizes with the origin at
    0, as the NIfTI-1 standard says; a legacy ``.vtk`` without a SPACING or ORIGIN line is refused unless
    ``spacing`` or ``origin`` gives it); ``.vti``/``.vtk`` use VTK when it is installed, else a built-in reader for
    STRUCTURED_POINTS and ImageData (raw or zlib, inline or appended).

    Args:
        path: the file.
        dims: grid size ``(nx, ny, nz)``; raw files only.
        dtype: voxel type (an Open SciVis token such as ``"uint16"`` or a numpy dtype); raw files only.
        endian: ``"little"`` or ``"big"``; raw files only.
        spacing: voxel size ``(sx, sy, sz)`` or one number; overrides the file's.
        origin: world position ``(x, y, z)`` of voxel ``[0, 0, 0]``; overrides the file's.
        nan_as: value written over NaN/Inf voxels (without it they raise VolumeFormatError).
        value_range: ``(lo, hi)`` passed to `Volume`.

    Returns:
        The `Volume`, named after the file stem (without Open SciVis tokens), with a ``meta`` dict (see the
        module docstring).

    Raises:
        FileNotFoundError: the file (or a detached data file) does not exist.
        PermissionError: the file (or a detached data file) is not readable.
        VolumeFormatError: the file cannot be read as a scalar volume.
        MissingExtraError: the format needs an optional package that is not installed.
    """
    path = Path(path)
    if not path.exists():
        broken = f" (a broken link to {os.readlink(path)})" if path.is_symlink() else ""
        raise FileNotFoundError(f"{path}: no such file{broken}")
    if not path.is_file():
        raise _fail(path, "not a regular file")
    if not os.access(path, os.R_OK):
        raise PermissionError(f"{path}: not readable (permission denied)")
    ext = _ext(path)
    if ext not in SUPPORTED_EXTENSIONS:
        raise _fail(
            path, f"unknown volume format {ext or '(no extension)'!r}; use one of {', '.join(SUPPORTED_EXTENSIONS)}"
        )
    if path.stat().st_size == 0:
        raise _fail(path, "the file is empty")
    dims = _dims_arg(dims)
    if ext not in (".raw", ".raw.gz") and (dims is not None or dtype is not None or endian is not None):
        given = [n for n, v in (("dims", dims), ("dtype", dtype), ("endian", endian)) if v is not None]
        raise ValueError(f"{' and '.join(given)}: for raw files only (dims, dtype, endian), not for {path.name}")
    args = {
        "spacing": _user_triple(spacing, "spacing"),
        "origin": _user_triple(origin, "origin"),
        "nan_as": nan_as,
        "value_range": None if value_range is None else Volume._check_range(value_range),  # errors name the option
    }
    try:
        if ext in (".raw", ".raw.gz"):
            return _read_raw(path, ext[1:], dims, dtype, endian, args)
        if ext in (".vti", ".vtk"):
            return _read_vtk_any(path, ext[1:], args)
        return _READERS[ext](path, args)
    except MemoryError:  # what the readers' own size checks cannot foresee
        raise _fail(path, "not enough memory to read it") from None


def write_volume(volume: Volume, path: str | os.PathLike, *, overwrite: bool = False) -> Path:
    """Write ``volume`` atomically (temporary file in the same folder, then rename).

    Formats by ending: ``.npy`` (the array only), ``.npz`` (``volume``, ``spacing``, ``origin``), ``.nrrd``
    (gzip, ``space directions`` and ``space origin``), ``.raw`` (the name must follow the Open SciVis pattern
    for this volume, see `raw_name`; little-endian unless the name ends in ``_be``; spacing and origin go to a
    JSON sidecar ``<stem>.json``). dtype and values survive a round trip through `read_volume`, and so do
    spacing and origin for every format but ``.npy``.

    Args:
        volume: the volume to write.
        path: destination file.
        overwrite: replace an existing file (and raw sidecar).

    Returns:
        The path written.

    Raises:
        FileExistsError: ``path`` (or the raw sidecar) exists and ``overwrite`` is False.
        FileNotFoundError: the destination folder does not exist.
        ValueError: unknown ending, or a ``.raw`` name that does not describe the volume.
    """
    path = Path(path)
    ext = _ext(path)
    if ext not in WRITABLE_EXTENSIONS:
        raise ValueError(f"{path.name}: cannot write {ext or '(no extension)'!r}; use {', '.join(WRITABLE_EXTENSIONS)}")
    data = np.ascontiguousarray(volume.data)
    targets = [path]
    if ext == ".raw":
        parsed = parse_scivis_name(path)
        expected = raw_name(parsed["name"] if parsed else _bare_stem(path), volume)
        if parsed is None or parsed["dims"] != volume.dims or parsed["dtype"] != data.dtype.name:
            raise ValueError(f"{path.name}: a raw file name must describe the volume, e.g. {expected}")
        order = parsed["endian"] or "<"
        targets.append(path.with_name(_bare_stem(path) + ".json"))
    for target in targets:
        if target.exists() and not overwrite:
            raise FileExistsError(f"{target}: already exists; pass overwrite=True to replace it")
    if not path.parent.is_dir():
        raise FileNotFoundError(f"{path.parent}: no such directory")

    if ext == ".raw":
        sidecar = {
            "name": parsed["name"],
            "file": path.name,
            "format": "raw (headerless), single file",
            "dims_xyz": list(volume.dims),
            "dtype": data.dtype.name,
            "endianness": "big" if order == ">" else "little",
            "spacing_xyz": list(volume.spacing),
            "origin_xyz": list(volume.origin),
            "array_order": "x fastest (C order [z][y][x])",
        }
        _atomic_write(path, lambda fh: fh.write(data.astype(data.dtype.newbyteorder(order), copy=False).tobytes()))
        _atomic_write(targets[1], lambda fh: fh.write(json.dumps(sidecar, indent=2).encode() + b"\n"))
    elif ext == ".npy":
        _atomic_write(path, lambda fh: np.save(fh, data, allow_pickle=False))
    elif ext == ".npz":
        spacing = np.asarray(volume.spacing, dtype=np.float64)
        origin = np.asarray(volume.origin, dtype=np.float64)
        _atomic_write(path, lambda fh: np.savez(fh, volume=data, spacing=spacing, origin=origin))
    else:
        import nrrd

        header = {
            "space dimension": 3,
            "space directions": np.diag(np.asarray(volume.spacing, dtype=np.float64)),
            "space origin": np.asarray(volume.origin, dtype=np.float64),
            "kinds": ["domain", "domain", "domain"],
            "encoding": "gzip",
        }
        _atomic_write(path, lambda tmp: nrrd.write(tmp, data, header, index_order="C"), by_name=True)
    return path
