"""NumPy readers (``.npy``, ``.npz``), checking that each .npy header accounts for every byte after it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from warpvh.io._common import (
    VolumeFormatError,
    _bare_stem,
    _fail,
    _make_volume,
    _one_line,
)
from warpvh.volume import Volume


def _read_npy(path: Path, args: dict) -> Volume:
    import tokenize

    with open(path, "rb") as fh:
        if fh.read(4) == b"PK\x03\x04":  # np.load would return an NpzFile
            raise _fail(path, "this is a .npz (zip) archive, not a .npy array: rename it .npz")
        fh.seek(0)
        _npy_check_size(path, fh, path.stat().st_size, "the file")
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, EOFError, ValueError, SyntaxError, tokenize.TokenError) as exc:  # the header is Python text
        raise _fail(path, f"unreadable .npy: {_one_line(exc)}") from None
    return _make_volume(path, "npy", data, {}, args, _bare_stem(path))


def _npy_check_size(path: Path, fh, size: int, what: str) -> None:
    """A .npy header's shape and dtype must account for every byte after it (np.load read the first values of a
    longer file, dropping the rest without a word). Headers numpy cannot parse are left to np.load's message."""
    import tokenize

    from numpy.lib import format as npy_format

    try:
        version = npy_format.read_magic(fh)
        header = npy_format.read_array_header_1_0 if version == (1, 0) else npy_format.read_array_header_2_0
        shape, _, dtype = header(fh)
    except (OSError, EOFError, ValueError, SyntaxError, TypeError, tokenize.TokenError):
        return
    if dtype.hasobject or min(shape, default=1) < 0:
        return
    need, have = math.prod(shape) * dtype.itemsize, size - fh.tell()
    if have != need:
        raise _fail(path, f"{what} holds {have} bytes after its .npy header but shape {shape} {dtype} needs {need}")


def _read_npz(path: Path, args: dict) -> Volume:
    import tokenize
    import zipfile
    import zlib

    errors = (OSError, EOFError, ValueError, SyntaxError, tokenize.TokenError, zipfile.BadZipFile, zlib.error)
    try:
        loaded = np.load(path, allow_pickle=False)
    except errors as exc:
        raise _fail(path, f"unreadable .npz: {_one_line(exc)}") from None
    if isinstance(loaded, np.ndarray):
        raise _fail(path, "this is a .npy array, not a .npz (zip) archive: rename it .npy")
    try:
        with loaded as npz:
            _npz_check_members(path, npz.zip)
            arrays = {key: npz[key] for key in npz.files}
    except VolumeFormatError:
        raise
    except errors as exc:
        raise _fail(path, f"unreadable .npz: {_one_line(exc)}") from None
    for key, value in arrays.items():
        if not isinstance(value, np.ndarray):  # NpzFile gives the raw bytes of a member that is not .npy
            raise _fail(path, f"member {key!r} is not a .npy array")
    if "volume" in arrays:
        key = "volume"
    else:
        found = [k for k, v in arrays.items() if v.ndim == 3]
        if len(found) != 1:
            raise _fail(path, f"expected a 'volume' array or exactly one 3D array, found keys {sorted(arrays)}")
        key = found[0]
    geometry: dict = {}
    for field in ("spacing", "origin"):
        if field in arrays:
            if arrays[field].dtype.kind not in "iuf":  # complex had lost its imaginary part, bool became 0 or 1
                raise _fail(path, f"'{field}' must hold numbers, got {arrays[field].dtype} values")
            try:
                value = np.asarray(arrays[field], dtype=np.float64).ravel()
            except (TypeError, ValueError):
                raise _fail(path, f"'{field}' must hold numbers, got {arrays[field].dtype} values") from None
            if value.size == 1:
                value = np.repeat(value, 3)
            if value.size != 3:
                raise _fail(path, f"'{field}' must hold 1 or 3 numbers (x, y, z), got {value.size}")
            geometry[field] = tuple(float(v) for v in value)
    return _make_volume(path, "npz", arrays[key], geometry, args, _bare_stem(path), key=key)


def _npz_check_members(path: Path, archive) -> None:
    """No member name twice (np.load picked one), and every .npy member's header accounts for all its bytes."""
    names = archive.namelist()
    for name in names:
        if names.count(name) > 1:
            raise _fail(path, f"member {name!r} appears more than once in the archive")
    for info in archive.infolist():
        with archive.open(info) as fh:
            _npy_check_size(path, fh, info.file_size, f"member {info.filename!r}")
