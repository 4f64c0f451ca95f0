"""Headerless raw volumes (``.raw``, ``.raw.gz``): Open SciVis file names (`parse_scivis_name`, `raw_name`),
JSON sidecars, and the raw reader that takes dims, dtype and byte order from arguments, name or sidecar."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np

from warpvh.io._common import (
    VolumeFormatError,
    _bare_stem,
    _check_memory,
    _fail,
    _is_int,
    _make_volume,
    _one_line,
    _user_triple,
)
from warpvh.volume import Volume

#: Open SciVis dtype tokens (``name_XxYxZ_<dtype>.raw``) and a few common aliases.
RAW_DTYPES = {
    "uint8": np.uint8,
    "int8": np.int8,
    "uint16": np.uint16,
    "int16": np.int16,
    "uint32": np.uint32,
    "int32": np.int32,
    "uint64": np.uint64,
    "int64": np.int64,
    "float32": np.float32,
    "float64": np.float64,
    "float": np.float32,
    "double": np.float64,
}

_ENDIAN = {"little": "<", "le": "<", "<": "<", "big": ">", "be": ">", ">": ">"}

#: Spellings of a raw JSON sidecar's ``endianness`` (matched case-insensitively, optionally followed by a note
#: in parentheses, e.g. "big (checked)"); "n/a" is accepted for 1-byte data only; anything else is refused.
SIDECAR_ENDIANNESS = {
    "little": "<",
    "le": "<",
    "little-endian": "<",
    "littleendian": "<",
    "big": ">",
    "be": ">",
    "big-endian": ">",
    "bigendian": ">",
}

# name_XxYxZ[_dtype][_be|_le]; the dtype token is checked against RAW_DTYPES afterwards.
_SCIVIS_RE = re.compile(
    r"^(?P<stem>.+?)_(?P<nx>\d+)x(?P<ny>\d+)x(?P<nz>\d+)(?:_(?P<dtype>[a-z]+\d*))?(?:_(?P<endian>be|le))?$",
    re.IGNORECASE,
)


def _dtype_arg(dtype, where: str) -> np.dtype:
    """A numeric numpy dtype from an Open SciVis token or anything `np.dtype` accepts."""
    if isinstance(dtype, str) and dtype.lower() in RAW_DTYPES:
        return np.dtype(RAW_DTYPES[dtype.lower()])
    try:
        dt = np.dtype(dtype)
    except (TypeError, ValueError):  # ValueError: numpy's "format number 1 of '1/0' is not recognized"
        dt = None
    if dt is None or dt.kind not in "iuf" or dt.itemsize > 8:
        raise ValueError(f"unknown dtype {dtype!r} {where}; use one of {', '.join(RAW_DTYPES)}")
    return dt


def _endian_arg(endian, where: str) -> str:
    key = str(endian).lower()
    if key not in _ENDIAN:
        raise ValueError(f"endian must be 'little' or 'big', got {endian!r} {where}")
    return _ENDIAN[key]


def parse_scivis_name(filename: str | os.PathLike) -> dict | None:
    """Parse an Open SciVis raw file name ``name_XxYxZ_dtype[_be|_le].raw[.gz]``.

    Args:
        filename: file name or path.

    Returns:
        dict with ``name`` (str), ``dims`` ((nx, ny, nz) ints), ``dtype`` (token or None) and ``endian``
        ('<', '>' or None), or None when the name does not follow the pattern. The dtype token is not checked.
    """
    match = _SCIVIS_RE.match(_bare_stem(Path(filename)))
    if match is None:
        return None
    endian = match["endian"]
    return {
        "name": match["stem"],
        "dims": (int(match["nx"]), int(match["ny"]), int(match["nz"])),
        "dtype": match["dtype"].lower() if match["dtype"] else None,
        "endian": _ENDIAN[endian.lower()] if endian else None,
    }


def raw_name(stem: str, volume: Volume) -> str:
    """Open SciVis file name for ``volume``: ``f"{stem}_{nx}x{ny}x{nz}_{dtype}.raw"`` (little-endian data)."""
    nx, ny, nz = volume.dims
    return f"{stem}_{nx}x{ny}x{nz}_{volume.data.dtype.name}.raw"


#: The keys of a raw JSON sidecar that `read_volume` reads.
_SIDECAR_KEYS = ("dims_xyz", "dtype", "endianness", "spacing_xyz", "origin_xyz")


def _read_sidecar(path: Path) -> dict:
    side = path.with_name(_bare_stem(path) + ".json")
    if not os.path.lexists(side):
        return {}
    if not side.is_file():  # had been ignored: the volume read with spacing 1 and origin 0
        what = "a folder" if side.is_dir() else "a broken link" if side.is_symlink() else "not a regular file"
        raise VolumeFormatError(f"{side.name}: the JSON sidecar of {path.name} is {what}")

    def unique(pairs):  # json keeps the last of duplicated keys without a word
        keys = [key for key, _ in pairs]
        for key in keys:
            if keys.count(key) > 1:
                raise VolumeFormatError(f"{side.name}: key {key!r} appears more than once in the JSON sidecar")
        return dict(pairs)

    try:  # utf-8-sig: a byte order mark (as some editors write) had been "Unexpected UTF-8 BOM"
        info = json.loads(side.read_text(encoding="utf-8-sig"), object_pairs_hook=unique)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise VolumeFormatError(f"{side.name}: unreadable JSON sidecar: {_one_line(exc)}") from None
    if not isinstance(info, dict):
        raise VolumeFormatError(f"{side.name}: JSON sidecar is not an object")
    for key in info:  # other keys are notes; 'Spacing_XYZ' had been one, the volume read with spacing 1
        if key not in _SIDECAR_KEYS and key.lower() in _SIDECAR_KEYS:
            raise VolumeFormatError(
                f"{side.name}: key {key!r} must be spelled {key.lower()!r} (keys are case-sensitive)"
            )
    out = {"sidecar": str(side)}
    try:
        if "dims_xyz" in info:
            out["dims"] = _sidecar_dims(info["dims_xyz"])
        for key in ("spacing", "origin"):
            if f"{key}_xyz" in info:
                out[key] = _user_triple(_sidecar_numbers(info[f"{key}_xyz"], f"{key}_xyz"), f"{key}_xyz")
        if "dtype" in info:
            out["dtype"] = _sidecar_choice(info["dtype"], "dtype", RAW_DTYPES)
        if "endianness" in info:
            out["endian"] = _sidecar_endian(info["endianness"])
    except (TypeError, ValueError) as exc:
        raise VolumeFormatError(f"{side.name}: {_one_line(exc)}") from None
    return out


def _sidecar_endian(value) -> str | None:
    """'<' or '>' from a sidecar ``endianness`` (see `SIDECAR_ENDIANNESS`), None for "n/a"."""
    match = re.fullmatch(r"\s*(\S+)\s*(\(.*\))?\s*", value) if isinstance(value, str) else None
    word = match.group(1).lower() if match else None
    if word == "n/a":
        return None
    if word not in SIDECAR_ENDIANNESS:
        spellings = ", ".join(repr(c) for c in SIDECAR_ENDIANNESS)
        raise ValueError(f"endianness must be one of {spellings} (or 'n/a' for 1-byte data), got {value!r}")
    return SIDECAR_ENDIANNESS[word]


def _sidecar_dims(value) -> tuple[int, int, int]:
    """``dims_xyz`` must be a list of three positive JSON integers (no floats, strings or booleans)."""
    if not isinstance(value, list) or len(value) != 3 or not all(_is_int(v) and v >= 1 for v in value):
        raise ValueError(f"dims_xyz must be a list of three positive integers, got {value!r}")
    return tuple(value)


def _sidecar_numbers(value, name: str):
    """A JSON number or a list of numbers, unchanged; strings and booleans are refused."""
    items = value if isinstance(value, list) else [value]
    if not items or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in items):
        raise ValueError(f"{name} must be a number or a list of numbers, got {value!r}")
    return value


def _sidecar_choice(value, name: str, choices) -> str:
    """A string naming one of ``choices`` (case-insensitively), returned in lower case."""
    if not isinstance(value, str) or value.lower() not in choices:
        raise ValueError(f"{name} must be one of {', '.join(repr(c) for c in choices)}, got {value!r}")
    return value.lower()


def _check_name_and_sidecar(path: Path, parsed: dict | None, side: dict) -> None:
    """A raw file's name and its sidecar must not disagree on the layout (the name had won without a word)."""
    if not parsed:
        return
    for key in ("dims", "dtype", "endian"):
        named, given = parsed.get(key), side.get(key)
        if key == "dims" and given is not None:
            named, given = tuple(named), tuple(given)
        elif key == "dtype":
            named, given = (v.lower() if v else None for v in (named, given))
        if named is not None and given is not None and named != given:
            raise _fail(path, f"its name says {key} {named}, its sidecar {given}: fix one (or pass --{key})")


def _read_raw(path: Path, fmt: str, dims, dtype, endian, args: dict) -> Volume:
    parsed = parse_scivis_name(path)
    side = _read_sidecar(path)
    _check_name_and_sidecar(path, parsed, side)
    # precedence: explicit arguments, then the file name, then the sidecar
    if dims is None:
        dims = parsed["dims"] if parsed else side.get("dims")
    if dtype is not None:
        dt = _dtype_arg(dtype, "(dtype=)")
    else:
        token = parsed["dtype"] if parsed and parsed["dtype"] else side.get("dtype")
        if token is None:
            dt = None
        elif token.lower() in RAW_DTYPES:
            dt = np.dtype(RAW_DTYPES[token.lower()])
        else:
            raise _fail(path, f"unknown dtype token {token!r}; use one of {', '.join(RAW_DTYPES)}")
    if dims is None or dt is None:
        raise _fail(
            path,
            "cannot tell dims and dtype of a raw file: name it like name_XxYxZ_uint8.raw, add a JSON sidecar "
            "or pass dims= and dtype=",
        )
    if endian is not None:
        order = _endian_arg(endian, "(endian=)")
    elif dtype is not None and dt.byteorder in "<>":
        order = dt.byteorder
    elif parsed and parsed["endian"]:
        order = parsed["endian"]
    elif side.get("endian", "<") is None and dt.itemsize > 1:
        raise _fail(path, f"the sidecar gives endianness 'n/a', but {dt.name} data need 'little' or 'big'")
    else:
        order = side.get("endian") or "<"
    dt = dt.newbyteorder(order)
    nx, ny, nz = dims
    if min(dims) < 1:  # a name such as v_4x0x2_uint8.raw (arguments and sidecars are checked already)
        raise _fail(path, f"dims {nx}x{ny}x{nz} must be positive")
    need = nx * ny * nz * dt.itemsize
    what = f"{nx}x{ny}x{nz} {dt.newbyteorder('=').name}"

    if fmt == "raw.gz":
        _check_memory(path, need, what)
        data = np.frombuffer(_read_gz(path, need, what), dtype=dt)
    else:
        size = path.stat().st_size
        if size != need:
            raise _fail(path, f"file has {size} bytes but {what} needs {need}")
        _check_memory(path, need, what)
        data = np.fromfile(path, dtype=dt, count=nx * ny * nz)
    name = parsed["name"] if parsed else _bare_stem(path)
    geometry = {"spacing": side.get("spacing", 1.0), "origin": side.get("origin", (0.0, 0.0, 0.0))}
    return _make_volume(
        path,
        fmt,
        data.reshape(nz, ny, nx),
        geometry,
        args,
        name,
        endianness="big" if order == ">" else "little",
        sidecar=side.get("sidecar"),
    )


def _read_gz(path: Path, need: int, what: str) -> bytes:
    """The ``need`` bytes of a gzip file; a shorter or longer stream is an error that says which, and how long
    (a longer one had been reported as ``need + 1`` bytes, however long it was)."""
    import gzip
    import zlib

    try:
        with gzip.open(path, "rb") as fh:
            buf = fh.read(need)
            extra = sum(len(chunk) for chunk in iter(lambda: fh.read(1 << 24), b""))
    except (OSError, EOFError, zlib.error) as exc:
        raise _fail(path, f"truncated or corrupt gzip data ({_one_line(exc)})") from None
    if len(buf) < need:
        raise _fail(path, f"decompressed data too short: {len(buf)} bytes, but {what} needs {need}")
    if extra:
        raise _fail(path, f"decompressed data too long: {need + extra} bytes, but {what} needs {need}")
    return buf
