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
ImportError) when a reader needs an optional package, FileNotFoundError for a missing file. Messages are one
line and start with the file name.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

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


class VolumeFormatError(ValueError):
    """A file cannot be read as a scalar volume (unreadable, truncated, malformed or unsupported)."""


class MissingExtraError(ImportError):
    """Reading a format needs an optional dependency; the message names the pip extra."""


# ------------------------------------------------------------------------------------------------ helpers


def _ext(path: Path) -> str:
    """The format-defining ending of ``path`` in lower case ('.raw.gz', '.nii.gz', '.nrrd', ...)."""
    name = path.name.lower()
    for double in (".raw.gz", ".nii.gz"):
        if name.endswith(double):
            return double
    return path.suffix.lower()


def _bare_stem(path: Path) -> str:
    """File name without its format ending."""
    ext = _ext(path)
    return path.name[: len(path.name) - len(ext)] if ext else path.name


def _fail(path: Path, problem: str) -> VolumeFormatError:
    return VolumeFormatError(f"{path.name}: {problem}")


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."


def _memory_bytes() -> int:
    """This machine's physical memory in bytes (tests replace it)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 1 << 40


def _check_memory(path: Path, nbytes: int, what: str) -> None:
    """Refuse, before allocating, data that cannot fit in memory (numpy and VTK would crash or abort)."""
    if nbytes > _memory_bytes():
        raise _fail(path, f"{what} needs {nbytes / 2**30:.3g} GiB, more than this machine's memory")


def _need(module: str, extra: str, path: Path):
    """Import an optional module or raise MissingExtraError naming the pip extra."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingExtraError(
            f"{path.name}: reading {_ext(path)} files needs {module}: pip install 'warpvh[{extra}]'"
        ) from None


def _import_vtk():
    """The `vtk` module, or None when it is not installed (tests replace this to force the fallbacks)."""
    try:
        import vtk
    except ImportError:
        return None
    return vtk


def _user_triple(value, name: str) -> tuple[float, float, float] | None:
    """Check a user-given spacing/origin early, so argument errors are not blamed on the file."""
    if value is None:
        return None
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be one number or three numbers (x, y, z), got {value!r}") from None
    if arr.ndim == 0:
        arr = np.repeat(arr, 3)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be one number or three finite numbers (x, y, z), got {value!r}")
    return tuple(float(v) for v in arr)


def _dims_arg(dims) -> tuple[int, int, int] | None:
    """Three positive integers; 4.5 or "4" are refused (``int()`` had truncated dims=(4.5, 3, 2) to 4)."""
    import operator

    if dims is None:
        return None
    try:
        if isinstance(dims, (str, bytes)) or any(isinstance(d, (bool, np.bool_)) for d in dims):
            raise TypeError
        out = tuple(operator.index(d) for d in dims)
    except TypeError:
        raise TypeError(f"dims must be three integers (nx, ny, nz), got {dims!r}") from None
    if len(out) != 3 or min(out) < 1:
        raise ValueError(f"dims must be three positive integers (nx, ny, nz), got {dims!r}")
    return out


def _dtype_arg(dtype, where: str) -> np.dtype:
    """A numeric numpy dtype from an Open SciVis token or anything `np.dtype` accepts."""
    if isinstance(dtype, str) and dtype.lower() in RAW_DTYPES:
        return np.dtype(RAW_DTYPES[dtype.lower()])
    try:
        dt = np.dtype(dtype)
    except TypeError:
        dt = None
    if dt is None or dt.kind not in "iuf" or dt.itemsize > 8:
        raise ValueError(f"unknown dtype {dtype!r} {where}; use one of {', '.join(RAW_DTYPES)}")
    return dt


def _endian_arg(endian, where: str) -> str:
    key = str(endian).lower()
    if key not in _ENDIAN:
        raise ValueError(f"endian must be 'little' or 'big', got {endian!r} {where}")
    return _ENDIAN[key]


_INT_RE = re.compile(r"[+-]?[0-9]+")


def _int_words(
    path: Path, field: str, text: str, count: int | None = None, minimum: int = 1, prefix: str = ""
) -> list[int]:
    """The whitespace-separated integers of a header field, each at least ``minimum`` (``count`` of them when
    given); errors start with ``prefix``. Only integer spellings pass: pynrrd had read 'sizes: 4.5 4 4' as 4, 4, 4
    (and '4e0' or '0_4' as 4)."""
    words = text.split()
    good = bool(words) and count in (None, len(words)) and all(_INT_RE.fullmatch(w) for w in words)
    if good and min(int(w) for w in words) >= minimum:
        return [int(w) for w in words]
    what = {1: "positive integer", 0: "non-negative integer"}.get(minimum, f"integer >= {minimum}")
    if count == 1:
        noun = ("an " if what[0] in "aeiou" else "a ") + what
    else:
        noun = f"{count} {what}s" if count else f"{what}s"
    raise _fail(path, f"{prefix}{field} must be {noun}, got {text!r}")


def _ascii_values(path: Path, tokens: list, dt: np.dtype, what: str) -> np.ndarray:
    """ASCII voxel values as ``dt`` (native order). numpy's string-to-integer conversion refuses '5.5' and, for
    uint8, '300' or '-1', which parsing as float and casting had truncated or wrapped without a word."""
    try:
        return np.array(tokens).astype(dt.newbyteorder("="))
    except (ValueError, OverflowError) as exc:
        text = re.sub(r"np\.(?:str|bytes)_\(b?('[^']*')\)", r"\1", _one_line(exc))  # np.bytes_(b'x') -> 'x'
        raise _fail(path, f"bad {what} value ({text})") from None


def _orientation(directions) -> list[list[float]] | None:
    """Rows = unit world directions of grid axes x, y, z; None if not a finite 3x3 matrix."""
    if directions is None:
        return None
    m = np.asarray(directions, dtype=np.float64)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        return None
    norms = np.linalg.norm(m, axis=1)
    if np.any(norms == 0):
        return None
    return (m / norms[:, None]).tolist()


def _scalar_grid(path: Path, data: np.ndarray, leading: bool = False) -> np.ndarray:
    """Check that ``data`` is a 3D numeric array [z, y, x]. Squeeze singleton axes beyond three: trailing ones
    (one component per voxel) and, when the format's axis order says the first axis is the slowest non-spatial
    one (``leading``), leading ones (one time point)."""
    while data.ndim > 3 and data.shape[-1] == 1:
        data = data[..., 0]
    while leading and data.ndim > 3 and data.shape[0] == 1:
        data = data[0]
    if data.ndim > 3:
        raise _fail(path, f"only scalar 3D volumes are supported, got an array of shape {data.shape}")
    if data.ndim != 3:
        raise _fail(path, f"expected a 3D volume, got an array of shape {data.shape}")
    if data.dtype.kind not in "biuf":
        raise _fail(path, f"unsupported voxel type {data.dtype}")
    return data


def _make_volume(
    path: Path, fmt: str, data: np.ndarray, geometry: dict, args: dict, name: str, leading: bool = False, **meta
) -> Volume:
    """Build the Volume: user arguments override the file's geometry; Volume errors name the file. ``leading``:
    see `_scalar_grid`."""
    data = _scalar_grid(path, data, leading)
    spacing = args["spacing"] if args["spacing"] is not None else geometry.get("spacing", 1.0)
    origin = args["origin"] if args["origin"] is not None else geometry.get("origin", (0.0, 0.0, 0.0))
    try:
        vol = Volume(
            data, spacing=spacing, origin=origin, value_range=args["value_range"], nan_as=args["nan_as"], name=name
        )
    except (ValueError, TypeError) as exc:
        raise _fail(path, _one_line(exc)) from None
    vol.meta = {
        "path": str(path),
        "format": fmt,
        "orientation": geometry.get("orientation"),
        "dtype_in_file": data.dtype.newbyteorder("=").name,
        **meta,
    }
    return vol


# ------------------------------------------------------------------------------------------------ raw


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


def _read_sidecar(path: Path) -> dict:
    side = path.with_name(_bare_stem(path) + ".json")
    if not side.is_file():
        return {}

    def unique(pairs):  # json keeps the last of duplicated keys without a word
        keys = [key for key, _ in pairs]
        for key in keys:
            if keys.count(key) > 1:
                raise VolumeFormatError(f"{side.name}: key {key!r} appears more than once in the JSON sidecar")
        return dict(pairs)

    try:
        info = json.loads(side.read_text(), object_pairs_hook=unique)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise VolumeFormatError(f"{side.name}: unreadable JSON sidecar: {_one_line(exc)}") from None
    if not isinstance(info, dict):
        raise VolumeFormatError(f"{side.name}: JSON sidecar is not an object")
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


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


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


# ------------------------------------------------------------------------------------------------ NRRD


def _read_nrrd(path: Path, args: dict) -> Volume:
    import warnings
    import zlib

    import nrrd

    _nrrd_check_fields(path, _nrrd_fields(path))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # pynrrd warns about odd but readable headers
            with open(path, "rb") as fh:
                header = nrrd.read_header(fh)
                sizes = [int(n) for n in header.get("sizes", [])]
                _check_memory(path, math.prod(sizes), f"sizes {' '.join(map(str, sizes))}")  # 1 byte a voxel at least
                data = _nrrd_data(path, header, fh)
    except FileNotFoundError as exc:
        raise FileNotFoundError(f"{path.name}: data file not found: {exc.filename}") from None
    except VolumeFormatError:
        raise
    except (nrrd.NRRDError, OSError, EOFError, zlib.error, ValueError, TypeError, KeyError) as exc:
        raise _fail(path, f"malformed NRRD: {_nrrd_message(exc)}") from None
    data = np.asarray(data)
    ndim = data.ndim
    spatial = _nrrd_spatial_axes(header, ndim)
    data = _nrrd_squeeze(path, data, spatial)
    geometry = _nrrd_geometry(path, header, spatial, ndim) if data.ndim == 3 else {}
    return _make_volume(path, "nrrd", data, geometry, args, _bare_stem(path), space=header.get("space"))


_NRRD_INT_FIELDS = {  # field: (count, minimum); the count of sizes is the dimension
    "dimension": (1, 1),
    "sizes": (None, 1),
    "space dimension": (1, 1),
    "byte skip": (1, -1),
    "byteskip": (1, -1),
    "line skip": (1, 0),
    "lineskip": (1, 0),
}
_NRRD_COMPRESSED = ("gzip", "gz", "bzip2", "bz2")
_NRRD_ASCII = ("ASCII", "ascii", "text", "txt")


def _nrrd_fields(path: Path) -> dict[str, str]:
    """The header's fields as written (pynrrd parses some loosely), or {} when the magic line is not NRRD's
    (pynrrd says so). A line that is not ``field: value`` is an error here, named."""
    fields: dict[str, str] = {}
    with open(path, "rb") as fh:
        if not fh.readline().startswith(b"NRRD"):
            return fields
        for number, line in enumerate(fh, start=2):
            text = line.decode("ascii", errors="ignore").rstrip()
            if not text:
                break
            if text.startswith("#"):
                continue
            parts = re.split(r":=?", text, maxsplit=1)
            if len(parts) != 2:
                raise _fail(path, f"malformed NRRD: header line {number} is not 'field: value': {text[:40]!r}")
            fields[parts[0].strip()] = parts[1].strip()
            if parts[0].strip() in ("data file", "datafile"):
                _nrrd_check_data_file(path, fields[parts[0].strip()])
    return fields


def _nrrd_message(exc: BaseException) -> str:
    """pynrrd's message, reworded where it is a riddle ("...product of all the dimensions: 24-25=-1")."""
    text = _one_line(exc)
    m = re.match(r"Size of the data does not equal the product of all the dimensions: (\d+)-(\d+)=", text)
    return f"the data hold {m[2]} values, the sizes need {m[1]}" if m else text


def _nrrd_check_data_file(path: Path, value: str) -> None:
    if value.upper().startswith("LIST") or "%" in value:
        raise _fail(path, f"data file {value[:40]!r}: lists and patterns of data files are not supported")


def _nrrd_check_fields(path: Path, fields: dict[str, str]) -> None:
    """Integer fields must be integers in range (pynrrd read 'sizes: 4.5 4 4' as 4, 4, 4), as many sizes as the
    dimension says; type block (opaque records) is refused."""
    if fields.get("type") == "block":
        raise _fail(path, "type block (opaque records, not numbers) is not supported")
    bad = "malformed NRRD: "
    dimension = _int_words(path, "dimension", fields["dimension"], 1, prefix=bad)[0] if "dimension" in fields else None
    for field, (count, minimum) in _NRRD_INT_FIELDS.items():
        if field in fields:
            _int_words(path, field, fields[field], dimension if field == "sizes" else count, minimum, prefix=bad)


def _nrrd_data(path: Path, header: dict, fh) -> np.ndarray:
    """pynrrd's data, checked for what pynrrd lets pass: compressed streams that end early or go on, raw data
    with a partial value after the last, ASCII integers out of the type's range (wrapped)."""
    import nrrd

    if header.get("encoding") in _NRRD_COMPRESSED:
        return _nrrd_compressed(path, header, fh)
    start = fh.tell()
    data = nrrd.read_data(header, fh, str(path), index_order="C")
    if header.get("encoding") in _NRRD_ASCII and data.dtype.kind in "iu":
        fh.seek(start)
        exact = nrrd.read_data({**header, "type": "double"}, fh, str(path), index_order="C")
        bad = np.flatnonzero(exact.ravel() != data.ravel())
        if bad.size:
            raise _fail(path, f"ASCII value {exact.flat[bad[0]]:g} does not fit type {header['type']}")
    elif header.get("encoding") == "raw":
        _nrrd_check_raw_size(path, header, start, data.nbytes)
    return data


def _nrrd_skips(header: dict) -> tuple[int, int]:
    """(line skip, byte skip), either spelling."""
    return header.get("lineskip", header.get("line skip", 0)), header.get("byteskip", header.get("byte skip", 0))


def _nrrd_data_path(path: Path, header: dict) -> Path | None:
    """The detached data file, None for attached data."""
    name = header.get("datafile", header.get("data file"))
    return None if name is None else Path(name) if os.path.isabs(name) else path.parent / name


def _nrrd_check_raw_size(path: Path, header: dict, start: int, nbytes: int) -> None:
    """Raw data must fill their file exactly (pynrrd ignored a partial value at the end)."""
    lines, skip = _nrrd_skips(header)
    if lines or skip == -1:
        return  # where the data start is not known here
    datafile = _nrrd_data_path(path, header)
    size = (datafile or path).stat().st_size - (0 if datafile else start) - skip
    if size != nbytes:
        where = f"data file {datafile.name} holds" if datafile else "the header is followed by"
        what = f"sizes {' '.join(str(n) for n in header['sizes'])} {header['type']} needs {nbytes}"
        raise _fail(path, f"{where} {size} bytes after byte skip {skip} but {what}")


def _nrrd_compressed(path: Path, header: dict, fh) -> np.ndarray:
    """Inflate gzip or bzip2 data here, whole streams only (pynrrd took a stream cut short, or followed by more
    bytes, without a word), then let pynrrd decode the raw bytes (byte skip applies after decompression)."""
    import io

    import nrrd

    lines, skip = _nrrd_skips(header)
    datafile = _nrrd_data_path(path, header)
    with open(datafile, "rb") if datafile else contextlib.nullcontext(fh) as src:
        for _ in range(lines):
            src.readline()
        blob = _nrrd_inflate(path, src.read(), header["encoding"])
    plain = {k: v for k, v in header.items() if k not in ("datafile", "data file", "lineskip", "line skip")}
    data = nrrd.read_data({**plain, "encoding": "raw"}, io.BytesIO(blob), None, index_order="C")
    if skip != -1 and len(blob) - skip != data.nbytes:
        what = f"sizes {' '.join(str(n) for n in header['sizes'])} {header['type']} needs {data.nbytes}"
        raise _fail(path, f"decompressed data have {len(blob) - skip} bytes after byte skip {skip} but {what}")
    return data


def _nrrd_inflate(path: Path, blob: bytes, encoding: str) -> bytes:
    """Decompress whole streams, one after another as gzip and bzip2 tools do (trailing zero bytes are padding);
    one cut short, or bytes after one that start no other, are errors."""
    import bz2
    import zlib

    parts = []
    while blob.strip(b"\0") or not parts:
        stream = zlib.decompressobj(zlib.MAX_WBITS | 16) if encoding in ("gzip", "gz") else bz2.BZ2Decompressor()
        try:
            parts.append(stream.decompress(blob))
        except (zlib.error, OSError, ValueError, EOFError) as exc:
            after = f" after {len(parts)} whole stream(s)" if parts else ""
            raise _fail(path, f"corrupt {encoding} data{after} ({_one_line(exc)})") from None
        if not stream.eof:
            raise _fail(path, f"truncated {encoding} data: the stream ends before its end marker")
        blob = stream.unused_data
    return b"".join(parts)


def _nrrd_spatial_axes(header: dict, ndim: int) -> list[int] | None:
    """The spatial NRRD axes (fastest first), told by ``kinds``, by 'none' space directions or by NaN
    spacings; None when a 4D+ header does not say."""
    if ndim == 3:
        return [0, 1, 2]
    kinds = header.get("kinds")
    if kinds is not None and len(kinds) == ndim:
        return [i for i, kind in enumerate(kinds) if str(kind).lower() in ("domain", "space")]
    for key in ("space directions", "spacings"):
        values = np.asarray(header.get(key, []), dtype=np.float64)
        if len(values) == ndim:
            return [i for i in range(ndim) if not np.all(np.isnan(values[i]))]
    return None


def _nrrd_squeeze(path: Path, data: np.ndarray, spatial: list[int] | None) -> np.ndarray:
    """Drop the non-spatial axes of a 4D+ NRRD when they are singletons; refuse them otherwise."""
    if data.ndim == 3 or spatial is None or len(spatial) != 3:
        return data  # `_scalar_grid` names the shape it cannot use
    extra = tuple(data.ndim - 1 - i for i in range(data.ndim) if i not in spatial)  # C order: axes reversed
    count = math.prod(data.shape[axis] for axis in extra)
    if count > 1:
        raise _fail(path, f"only scalar volumes are supported, got {count} components (or time points) per voxel")
    return data.squeeze(axis=extra)


def _nrrd_geometry(path: Path, header: dict, spatial: list[int] | None, ndim: int) -> dict:
    """Spacing, origin and orientation of the spatial axes (of ``ndim`` axes in the file); non-finite or missing
    values are file errors."""
    geometry: dict = {}
    if header.get("space directions") is not None:
        m = np.asarray(header["space directions"], dtype=np.float64)
        m = m[spatial] if ndim > 3 and len(m) == ndim else m
        if m.shape != (3, 3) or not np.all(np.isfinite(m)):
            raise _fail(path, f"space directions must be 3 finite 3D vectors, got {' '.join(str(m.tolist()).split())}")
        geometry["spacing"] = tuple(float(v) for v in np.linalg.norm(m, axis=1))
        geometry["orientation"] = _orientation(m)
    elif header.get("spacings") is not None:
        sp = np.asarray(header["spacings"], dtype=np.float64)
        sp = sp[spatial] if ndim > 3 and len(sp) == ndim else sp
        if sp.shape != (3,) or not np.all(np.isfinite(sp)) or np.any(sp <= 0):
            raise _fail(path, f"spacings must be 3 positive finite numbers, got {sp.tolist()}")
        geometry["spacing"] = tuple(float(v) for v in sp)
    if header.get("space origin") is not None:
        geometry["origin"] = tuple(float(v) for v in np.asarray(header["space origin"], dtype=np.float64))
    return geometry


# ---------------------------------------------------------------------------------------------- NIfTI, MetaImage, TIFF


def _read_nifti(path: Path, args: dict) -> Volume:
    import logging
    import zlib

    nib = _need("nibabel", "io", path)
    from nibabel.spatialimages import HeaderDataError

    log = logging.getLogger("nibabel.global")  # it prints the header problems it fixes on stderr
    level = log.level
    log.setLevel(logging.CRITICAL)
    try:
        img = nib.load(str(path))
        _nifti_check_header(path, nib, img)
        data = np.asanyarray(img.dataobj)  # keeps the stored dtype unless a scale slope is set
        affine = np.asarray(img.affine, dtype=np.float64)
    except VolumeFormatError:
        raise
    except (OSError, EOFError, zlib.error, ValueError, nib.filebasedimages.ImageFileError, HeaderDataError) as exc:
        raise _fail(path, f"unreadable NIfTI: {_one_line(exc)}") from None
    finally:
        log.setLevel(level)
    while data.ndim > 3 and data.shape[-1] == 1:
        data = data[..., 0]
    if data.ndim == 3:
        data = np.ascontiguousarray(data.transpose(2, 1, 0))  # (x, y, z) -> [z, y, x]
    elif data.ndim == 4:
        raise _fail(path, f"a 4D NIfTI with {data.shape[3]} time points (or components); only 3D volumes are supported")
    # spacing, origin and orientation all come from the affine nibabel picks (sform, else qform, else pixdim)
    geometry = {
        "spacing": tuple(float(v) for v in np.linalg.norm(affine[:3, :3], axis=0)),
        "origin": tuple(float(v) for v in affine[:3, 3]),
        "orientation": _orientation(affine[:3, :3].T),
    }
    return _make_volume(path, "nifti", data, geometry, args, _bare_stem(path))


def _nifti_check_header(path: Path, nib, img) -> None:
    """Refuse what nibabel would fix or misread without a word: a pair header (.hdr) or a vox_offset inside the
    header (its bytes read as voxels), a wrong sizeof_hdr, unknown transform codes (dropped, changing the
    geometry), zero or non-finite pixdim voxel sizes where the affine uses them (0 becomes 1), and a .nii whose
    size is not vox_offset plus the data (cut or padded)."""
    from nibabel.openers import ImageOpener

    with ImageOpener(str(path)) as fh:
        raw = type(img.header).from_fileobj(fh, check=False)  # as stored: img.header is fixed
    magic, offset = raw["magic"].item(), float(raw["vox_offset"])
    if magic != raw.single_magic:
        raise _fail(path, f"magic {magic!r} is not a single-file NIfTI's {raw.single_magic!r} (a .hdr of a pair?)")
    if int(raw["sizeof_hdr"]) != raw.sizeof_hdr:
        raise _fail(path, f"sizeof_hdr is {int(raw['sizeof_hdr'])}, not {raw.sizeof_hdr}")
    if not offset >= raw.single_vox_offset:
        raise _fail(path, f"vox_offset {offset:g} lies inside the header (below {raw.single_vox_offset})")
    for key in ("qform_code", "sform_code"):
        if int(raw[key]) not in nib.nifti1.xform_codes.value_set():
            raise _fail(path, f"{key} {int(raw[key])} is not a NIfTI transform code (0 to 5)")
    pixdim = np.asarray(raw["pixdim"][1:4], dtype=np.float64)
    if int(raw["sform_code"]) == 0 and not (np.all(np.isfinite(pixdim)) and np.all(pixdim > 0)):
        raise _fail(path, f"pixdim voxel sizes must be positive, got {pixdim.tolist()}")
    shape, dtype = raw.get_data_shape(), raw.get_data_dtype()
    if min(shape, default=0) < 1:
        raise _fail(path, f"dim must be positive sizes, got {list(shape)}")
    if _ext(path) == ".nii":
        need = raw.get_data_offset() + math.prod(shape) * dtype.itemsize
        size = path.stat().st_size
        if size != need:
            what = f"vox_offset {offset:g} + {'x'.join(map(str, shape))} {dtype.name}"
            raise _fail(path, f"file has {size} bytes but {what} needs {need}")


def _read_metaimage(path: Path, args: dict) -> Volume:
    import zlib

    mio = _need("metaimageio", "io", path)
    fields, header_bytes = _mha_header(path)
    _mha_check_fields(path, fields)
    parts = _mha_parts(path, fields, header_bytes, mio.reader.TYPES)
    try:
        if parts is None:
            data, meta = mio.read(str(path))
        else:
            data, meta = _mha_read_parts(path, fields, mio.reader.TYPES, parts)
    except FileNotFoundError as exc:
        raise FileNotFoundError(f"{path.name}: data file not found: {exc.filename}") from None
    except (OSError, EOFError, zlib.error, ValueError, TypeError, KeyError, IndexError, AttributeError) as exc:
        raise _fail(path, f"malformed MetaImage: {_one_line(exc)}") from None
    if data is None or meta.get("NDims", 3) != 3:
        raise _fail(path, f"expected a 3D MetaImage, got NDims = {meta.get('NDims')}")
    return _make_volume(path, "metaimage", np.asarray(data), _mha_geometry(meta), args, _bare_stem(path))


def _mha_header(path: Path) -> tuple[dict, int]:
    """The ``key = value`` fields of a MetaImage header (keys in lower case) and the header's length in bytes
    (where LOCAL data start). A key given twice is an error (metaimageio kept the last one)."""
    fields, size = {}, 0
    with open(path, "rb") as fh:
        for line in fh:
            size += len(line)
            key, sep, value = line.decode("latin-1").partition("=")
            if sep:
                if key.strip().lower() in fields:
                    raise _fail(path, f"{key.strip()} appears more than once in the header")
                fields[key.strip().lower()] = value.strip()
            if key.strip().lower() == "elementdatafile":
                break
    return fields, size


#: MetaImage fields of numbers and how many a 3D image has.
_MHA_NUMBERS = {
    "ElementSpacing": 3,
    "ElementSize": 3,
    "Offset": 3,
    "Position": 3,
    "Origin": 3,
    "CenterOfRotation": 3,
    "TransformMatrix": 9,
    "Rotation": 9,
    "Orientation": 9,
}
_MHA_FLAGS = ("CompressedData", "BinaryData", "BinaryDataByteOrderMSB", "ElementByteOrderMSB")


def _mha_check_fields(path: Path, fields: dict) -> None:
    """Required fields present; integers, booleans and numbers well formed (metaimageio read a missing
    ElementType as float64, 'BinaryDataByteOrderMSB = Yes' as little-endian, 'ElementNumberOfChannels = 0' as 1)."""
    if not fields:
        raise _fail(path, "not a MetaImage header (no 'Key = Value' lines)")
    for key in ("NDims", "DimSize", "ElementType", "ElementDataFile"):
        if key.lower() not in fields:
            raise _fail(path, f"the header has no {key}")
    ndims = _int_words(path, "NDims", fields["ndims"], 1)[0]
    if ndims != 3:
        raise _fail(path, f"expected a 3D MetaImage, got NDims = {ndims}")
    _int_words(path, "DimSize", fields["dimsize"], 3)
    for key, minimum in (("ElementNumberOfChannels", 1), ("HeaderSize", -1), ("CompressedDataSize", 1)):
        if key.lower() in fields:
            _int_words(path, key, fields[key.lower()], 1, minimum)
    flags = {key: _mha_flag(path, fields, key) for key in _MHA_FLAGS}
    if flags["BinaryData"] is False:
        raise _fail(path, "BinaryData = False (ASCII voxels) is not supported")
    msb = {flags["BinaryDataByteOrderMSB"], flags["ElementByteOrderMSB"]} - {None}
    if len(msb) > 1:
        raise _fail(path, "BinaryDataByteOrderMSB and ElementByteOrderMSB disagree")
    for key, count in _MHA_NUMBERS.items():
        text = fields.get(key.lower())
        if text is not None and not _is_numbers(text, count):
            raise _fail(path, f"{key} must be {count} numbers, got {text!r}")


def _mha_flag(path: Path, fields: dict, key: str) -> bool | None:
    text = fields.get(key.lower())
    if text is None:
        return None
    if text.lower() not in ("true", "false"):
        raise _fail(path, f"{key} must be True or False, got {text!r}")
    return text.lower() == "true"


def _is_numbers(text: str, count: int) -> bool:
    try:
        return len([float(v) for v in text.split()]) == count
    except ValueError:
        return False


def _mha_parts(path: Path, fields: dict, header_bytes: int, types: dict) -> list[tuple[Path, int]] | None:
    """Where the voxels of uncompressed data lie: (file, offset) of each data file (the header itself for LOCAL;
    one file per z slice for LIST and patterns), each checked to hold exactly its share of DimSize voxels after
    HeaderSize. None for compressed data and slice headers, left to metaimageio. Fields are checked first
    (`_mha_check_fields`)."""
    dims = [int(v) for v in fields["dimsize"].split()]
    dtype = types.get(fields["elementtype"].upper())
    if dtype is None:
        raise _fail(path, f"unsupported ElementType {fields['elementtype']!r}; use one of {', '.join(types)}")
    channels = int(fields.get("elementnumberofchannels", "1"))
    need = math.prod(dims) * channels * np.dtype(dtype).itemsize
    _check_memory(path, need, f"DimSize {fields['dimsize']}")
    skip = int(fields.get("headersize", "0"))
    compressed = fields.get("compresseddata", "false").lower() == "true"
    if compressed or "headersizeperslice" in fields or "headersizesperdatafile" in fields:
        if skip == -1:
            raise _fail(path, "HeaderSize = -1 is supported only for uncompressed data files")
        return None
    files = _mha_data_files(path, fields)
    if len(files) not in (1, dims[2]):
        raise _fail(path, f"{len(files)} data files for the {dims[2]} slices of DimSize {fields['dimsize']}")
    share = need // len(files)
    what = f"DimSize {fields['dimsize']} {fields['elementtype']} needs {share}"
    start = header_bytes if fields["elementdatafile"].upper() == "LOCAL" else 0
    return [_mha_part(path, datafile, start, skip, share, what) for datafile in files]


def _mha_part(path: Path, datafile: Path, start: int, skip: int, need: int, what: str) -> tuple[Path, int]:
    """(file, offset) of the ``need`` voxel bytes a data file must hold after ``start + HeaderSize`` (HeaderSize
    -1: the last bytes of the file)."""
    size = datafile.stat().st_size - start
    where = "the header is followed by" if start else f"data file {datafile.name} holds"  # start: LOCAL data
    if skip == -1:
        if size < need:
            raise _fail(path, f"{where} {size} bytes but {what}")
        return datafile, start + size - need
    if size != skip + need:
        raise _fail(path, f"{where} {size - skip} bytes after HeaderSize {skip} but {what}")
    return datafile, start + skip


def _mha_data_files(path: Path, fields: dict) -> list[Path]:
    """The data files: the header itself (LOCAL), one file, or one per slice (LIST, or a pattern 'name%03d.raw
    first last step')."""
    name = fields["elementdatafile"]
    words = name.split()
    if name.upper() == "LOCAL":
        return [path]
    if words and words[0].upper() == "LIST":
        if name.upper() not in ("LIST", "LIST 2D"):
            raise _fail(path, f"ElementDataFile = {name}: only lists of 2D slice files are supported")
        names = _mha_list(path)
    elif "%" in name:
        names = _mha_pattern(path, name)
    else:
        names = [name]
    files = [Path(n) if os.path.isabs(n) else path.parent / n for n in names]
    for datafile in files:
        if datafile.is_dir():
            raise _fail(path, f"data file {datafile.name or str(datafile)!r} is a folder")
        if not datafile.is_file():
            raise FileNotFoundError(f"{path.name}: data file not found: {datafile}")
    return files


def _mha_list(path: Path) -> list[str]:
    """The file names that follow 'ElementDataFile = LIST', one a line."""
    with open(path, "rb") as fh:
        lines = fh.read().decode("latin-1").splitlines()
    after = next(i for i, line in enumerate(lines) if line.partition("=")[0].strip().lower() == "elementdatafile")
    return [line.strip() for line in lines[after + 1 :] if line.strip()]


def _mha_pattern(path: Path, name: str) -> list[str]:
    """'name%03d.raw first last step' (an optional fifth word, the slice dimension, must be 2)."""
    words = name.split()
    if len(words) not in (4, 5) or (len(words) == 5 and words[4] != "2"):
        raise _fail(path, f"ElementDataFile {name!r} must be 'pattern first last step'")
    first, last = (_int_words(path, "ElementDataFile first/last", w, 1, 0)[0] for w in words[1:3])
    step = _int_words(path, "ElementDataFile step", words[3], 1)[0]
    try:
        return [words[0] % i for i in range(first, last + 1, step)]
    except (TypeError, ValueError) as exc:
        raise _fail(path, f"bad ElementDataFile pattern {words[0]!r} ({_one_line(exc)})") from None


def _mha_read_parts(path: Path, fields: dict, types: dict, parts: list[tuple[Path, int]]):
    """Read uncompressed voxels here (metaimageio counted a LOCAL header in characters, not bytes, so one non-ASCII
    character shifted every voxel by a byte; read a HeaderSize = -1 file from its start; and took any number of
    LIST files of any size); the geometry comes from the checked fields."""
    msb = any(fields.get(key, "").lower() == "true" for key in ("binarydatabyteordermsb", "elementbyteordermsb"))
    dims = [int(v) for v in fields["dimsize"].split()]
    channels = int(fields.get("elementnumberofchannels", "1"))
    dtype = np.dtype(types[fields["elementtype"].upper()]).newbyteorder(">" if msb else "<")
    count = math.prod(dims) * channels // len(parts)
    data = np.concatenate([np.fromfile(f, dtype=dtype, count=count, offset=offset) for f, offset in parts])
    shape = dims[::-1] + ([channels] if channels > 1 else [])
    return data.reshape(shape), _mha_meta(fields)


def _mha_meta(fields: dict) -> dict:
    """The geometry fields as metaimageio gives them (arrays; matrices transposed)."""
    meta = {}
    for key, count in _MHA_NUMBERS.items():
        if key.lower() in fields:
            values = np.array(fields[key.lower()].split(), dtype=np.float64)
            meta[key] = values.reshape(3, 3).T if count == 9 else values
    return meta


def _mha_geometry(meta: dict) -> dict:
    """Spacing (ElementSpacing, else ElementSize, as in ITK), origin and orientation of a MetaImage."""
    geometry: dict = {}
    for key in ("ElementSpacing", "ElementSize"):
        if meta.get(key) is not None:
            geometry["spacing"] = tuple(float(v) for v in meta[key])
            break
    for key in ("Offset", "Position", "Origin"):
        if meta.get(key) is not None:
            geometry["origin"] = tuple(float(v) for v in meta[key])
            break
    for key in ("TransformMatrix", "Rotation", "Orientation"):
        if meta.get(key) is not None:  # metaimageio gives axis directions as columns
            geometry["orientation"] = _orientation(np.asarray(meta[key]).T)
            break
    return geometry


def _read_tiff(path: Path, args: dict) -> Volume:
    import logging
    import zlib

    tifffile = _need("tifffile", "io", path)
    log = logging.getLogger("tifffile")
    level = log.level
    log.setLevel(logging.CRITICAL)  # damaged files are reported below in one line, not as logged errors too
    try:
        with tifffile.TiffFile(str(path)) as tif:
            series = tif.series[0]
            pages = (len(tif.series), len(series), len(tif.pages))
            # a series can count more pages than the file stores (ImageJ's contiguous "virtual" stacks), not fewer
            data = np.asarray(series.asarray()) if pages[0] == 1 and pages[1] >= pages[2] else None
            axes = series.axes
            geometry = _imagej_geometry(tif)
    except (OSError, EOFError, ValueError, TypeError, KeyError, IndexError, ArithmeticError, zlib.error) as exc:
        raise _fail(path, f"unreadable TIFF: {_one_line(exc)}") from None  # TiffFileError is a ValueError
    finally:
        log.setLevel(level)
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


# ------------------------------------------------------------------------------------------------ NumPy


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


# ------------------------------------------------------------------------------------------------ VTK

_VTK_LEGACY_TYPES = {
    "unsigned_char": "u1",
    "char": "i1",
    "signed_char": "i1",
    "unsigned_short": "u2",
    "short": "i2",
    "unsigned_int": "u4",
    "int": "i4",
    "unsigned_long": "u8",
    "long": "i8",
    "vtktypeuint64": "u8",
    "vtktypeint64": "i8",
    "float": "f4",
    "double": "f8",
}

_VTI_TYPES = {
    "Int8": "i1",
    "UInt8": "u1",
    "Int16": "i2",
    "UInt16": "u2",
    "Int32": "i4",
    "UInt32": "u4",
    "Int64": "i8",
    "UInt64": "u8",
    "Float32": "f4",
    "Float64": "f8",
}


# "ERROR: In file.cxx, line 332 vtkXMLImageDataReader (0x55d0): the message" -> "the message"
_VTK_MESSAGE_RE = re.compile(
    r"(?:ERROR|Warning): In \S+, line \d+\s+(?:\w+ \(0x[0-9a-fA-F]+\): )?(.*?)\s*"
    r"(?=(?:ERROR|Generic Warning|Warning): In|$)"
)


class _NeedsVTK(Exception):
    """The pure-Python VTK fallback cannot read this file; the real VTK might."""


def _needs_vtk(path: Path, reason: str) -> MissingExtraError:
    return MissingExtraError(f"{path.name}: {reason}; pip install 'warpvh[vtk]' to read it")


def _read_vtk_any(path: Path, fmt: str, args: dict) -> Volume:
    vtk = _import_vtk()
    if vtk is not None:
        return _read_with_vtk(vtk, path, fmt, args)
    try:
        data, geometry, meta = _vti_fallback(path) if fmt == "vti" else _legacy_vtk_fallback(path)
    except _NeedsVTK as exc:
        raise _needs_vtk(path, str(exc)) from None
    return _make_volume(path, fmt, data, geometry, args, _bare_stem(path), reader="warpvh", **meta)


def _read_with_vtk(vtk, path: Path, fmt: str, args: dict) -> Volume:
    from vtk.util.numpy_support import vtk_to_numpy

    if fmt == "vti":
        _vti_check(path)
    else:
        _legacy_vtk_check(path)
    reader = vtk.vtkXMLImageDataReader() if fmt == "vti" else vtk.vtkStructuredPointsReader()
    reader.SetFileName(str(path))
    # VTK reports bad files as messages, not exceptions: collect them (and keep them off stderr)
    window, previous = vtk.vtkStringOutputWindow(), vtk.vtkOutputWindow.GetInstance()
    verbosity = vtk.vtkLogger.GetCurrentVerbosityCutoff()
    vtk.vtkOutputWindow.SetInstance(window)
    vtk.vtkLogger.SetStderrVerbosity(vtk.vtkLogger.VERBOSITY_OFF)
    try:
        if fmt == "vtk" and not reader.IsFileStructuredPoints():
            raise _fail(path, "not a legacy VTK STRUCTURED_POINTS file")
        reader.Update()
    finally:
        vtk.vtkOutputWindow.SetInstance(previous)
        vtk.vtkLogger.SetStderrVerbosity(verbosity)
    output = window.GetOutput()  # bytes when a message quotes binary data that is not UTF-8
    output = output.decode("utf-8", errors="replace") if isinstance(output, bytes) else output
    messages = _VTK_MESSAGE_RE.findall(" ".join(output.split()))
    image = reader.GetOutput()
    points = image.GetPointData() if image is not None else None
    array = points.GetScalars() if points is not None else None
    if array is None and points is not None and points.GetNumberOfArrays() == 1:
        array = points.GetArray(0)
    if messages:
        raise _fail(path, f"VTK could not read it: {'; '.join(messages)[:160]}")
    if array is None:
        raise _fail(path, "VTK found no point-data scalar array")
    if array.GetNumberOfComponents() != 1:
        raise _fail(path, f"only scalar volumes are supported, got {array.GetNumberOfComponents()} components")
    nx, ny, nz = image.GetDimensions()
    data = vtk_to_numpy(array)
    if data.size != nx * ny * nz:
        raise _fail(path, f"point data has {data.size} values but the grid has {nx}x{ny}x{nz}")
    direction = None
    if hasattr(image, "GetDirectionMatrix"):
        m = image.GetDirectionMatrix()
        direction = [[m.GetElement(r, c) for c in range(3)] for r in range(3)]
    geometry = {
        "spacing": tuple(image.GetSpacing()),
        "origin": tuple(image.GetPoint(0)),  # includes a non-zero extent start and the direction
        "orientation": _orientation(np.asarray(direction).T) if direction is not None else None,
    }
    data = data.reshape(nz, ny, nx).copy()
    return _make_volume(path, fmt, data, geometry, args, _bare_stem(path), reader="vtk", array_name=array.GetName())


#: Point data other than scalars, in a legacy VTK file.
_VTK_NOT_SCALARS = ("VECTORS", "NORMALS", "TENSORS", "TENSORS6", "COLOR_SCALARS", "TEXTURE_COORDINATES")

#: Keywords that may follow the SCALARS values of a legacy VTK file (another section; matched in upper case).
_VTK_SECTIONS = {
    *_VTK_NOT_SCALARS,
    "LOOKUP_TABLE",
    "SCALARS",
    "GLOBAL_IDS",
    "PEDIGREE_IDS",
    "EDGE_FLAGS",
    "FIELD",
    "CELL_DATA",
    "POINT_DATA",
    "METADATA",
}


def _legacy_vtk_fallback(path: Path, for_vtk: bool = False) -> tuple[np.ndarray, dict, dict]:
    """Read a legacy VTK STRUCTURED_POINTS file with one SCALARS point array (ASCII or big-endian BINARY).
    ``for_vtk``: a check before VTK reads the file; what VTK reads and this reader does not (other point data
    before the scalars, other types) raises `_NeedsVTK`."""
    with open(path, "rb") as fh:
        mode, fields, scalars = _legacy_vtk_header(path, fh, for_vtk)
        pos = fh.tell()
        if fh.readline(4096).upper().split()[:1] == [b"LOOKUP_TABLE"]:
            pos = fh.tell()
        fh.seek(pos)
        try:
            nx, ny, nz = (int(v) for v in fields["DIMENSIONS"])
            spacing = tuple(float(v) for v in fields.get("SPACING", ["1", "1", "1"]))
            origin = tuple(float(v) for v in fields.get("ORIGIN", ["0", "0", "0"]))
            npoints = int(fields["POINT_DATA"][0])
            name, vtype = scalars[0], scalars[1].lower()
            ncomp = int(scalars[2]) if len(scalars) > 2 else 1
        except (KeyError, IndexError, ValueError) as exc:
            raise _fail(path, f"malformed legacy VTK header ({_one_line(exc)} missing or bad)") from None
        if min(nx, ny, nz) < 1:
            raise _fail(path, f"DIMENSIONS must be positive, got {nx} {ny} {nz}")
        if npoints != nx * ny * nz:
            raise _fail(path, f"POINT_DATA {npoints} does not match DIMENSIONS {nx} {ny} {nz}")
        if ncomp != 1:
            raise _fail(path, f"only scalar volumes are supported, SCALARS {name} has {ncomp} components")
        if vtype not in _VTK_LEGACY_TYPES:
            if for_vtk:
                raise _NeedsVTK(f"SCALARS type {vtype!r}")
            raise _fail(path, f"unsupported SCALARS type {vtype!r}")
        dt = np.dtype(">" + _VTK_LEGACY_TYPES[vtype])  # legacy binary data are big-endian
        _check_memory(path, npoints * dt.itemsize, f"DIMENSIONS {nx} {ny} {nz}")
        if mode == b"BINARY":
            buf = fh.read(npoints * dt.itemsize)
            data = np.frombuffer(buf, dtype=dt, count=len(buf) // dt.itemsize)
            after = fh.read(4096).split()[:1]
        else:
            tokens = fh.read().split()
            data = _ascii_values(path, tokens[:npoints], dt, f"ASCII {vtype}")
            after = tokens[npoints : npoints + 1]
    if data.size != npoints:
        raise _fail(path, f"truncated: {data.size} of {npoints} {vtype} values present")
    _legacy_vtk_check_after(path, after, npoints, vtype, mode == b"BINARY")
    geometry = {"spacing": spacing, "origin": origin, "orientation": None}
    return data.reshape(nz, ny, nx), geometry, {"array_name": name}


def _legacy_vtk_check(path: Path) -> None:
    """Read a legacy .vtk with the built-in reader before VTK does, where it can: VTK fills ASCII values missing at
    the end of a file with uninitialised memory and wraps out-of-range integers, without a message."""
    try:
        _legacy_vtk_fallback(path, for_vtk=True)
    except _NeedsVTK:
        pass


def _legacy_vtk_header(path: Path, fh, for_vtk: bool = False) -> tuple[bytes, dict[str, list[str]], list[str]]:
    """(ASCII or BINARY, the fields before SCALARS, the SCALARS words); ``fh`` is left after the SCALARS line.
    A field given twice (SPACING and ASPECT_RATIO are one) is an error: VTK refuses it, the last one had won."""
    first = fh.readline()
    if not first.startswith(b"# vtk DataFile"):
        raise _fail(path, "not a legacy VTK file (no '# vtk DataFile' first line)")
    fh.readline()  # title
    mode = b""
    while not mode:  # VTK skips blank lines (ironProt.vtk has them)
        line = fh.readline()
        if not line:
            break
        mode = line.strip().upper()
    if mode not in (b"ASCII", b"BINARY"):
        raise _fail(path, f"malformed legacy VTK header: expected ASCII or BINARY, got {mode[:20]!r}")
    fields: dict[str, list[str]] = {}
    while True:
        line = fh.readline()
        if not line:
            raise _fail(path, "legacy VTK header ends before any SCALARS point data")
        words = line.decode("ascii", errors="replace").split()
        if not words:
            continue
        key = "SPACING" if words[0].upper() == "ASPECT_RATIO" else words[0].upper()
        if key == "DATASET" and (len(words) < 2 or words[1].upper() != "STRUCTURED_POINTS"):
            raise _fail(path, f"dataset {' '.join(words[1:2])} is not a regular grid (STRUCTURED_POINTS)")
        if key in _VTK_NOT_SCALARS:
            if for_vtk:  # VTK may find SCALARS after them
                raise _NeedsVTK(f"{key} before the point SCALARS")
            raise _fail(path, f"only scalar volumes are supported, the point data are {key}")
        if key in ("CELL_DATA", "FIELD"):  # the SCALARS that follow may be cell data, or there are none
            raise _NeedsVTK(f"{key} before the point SCALARS is not handled without VTK")
        if key == "SCALARS":
            return mode, fields, words[1:]
        if key in fields:
            twice = "SPACING (or ASPECT_RATIO)" if key == "SPACING" else key
            raise _fail(path, f"malformed legacy VTK header: {twice} given twice")
        fields[key] = words[1:]


def _legacy_vtk_check_after(path: Path, after: list[bytes], npoints: int, vtype: str, binary: bool) -> None:
    """What follows the values must be another section (or nothing): more values than POINT_DATA say, or bytes
    that are no section, had been dropped without a word."""
    word = after[0].decode("ascii", errors="replace") if after else None
    if word is None or word.upper() in _VTK_SECTIONS:
        return
    if binary:
        raise _fail(path, f"bytes that are no VTK section follow the {npoints} {vtype} values (more than POINT_DATA?)")
    try:
        float(word)
    except ValueError:
        raise _fail(path, f"{word[:20]!r} follows the {npoints} {vtype} values (no VTK section keyword)") from None
    raise _fail(path, f"more {vtype} values than POINT_DATA {npoints}: {word[:20]!r} follows the last")


def _vti_parse(path: Path) -> dict:
    """Parse and check the XML of a VTK ImageData file without decoding its arrays: a sane, non-empty
    WholeExtent that fits in memory, finite geometry, Pieces inside it that cover it, one scalar array each."""
    import xml.etree.ElementTree as ET

    raw = path.read_bytes()
    appended = b""
    encoding = None
    start = raw.find(b"<AppendedData")
    if start >= 0:
        close = raw.find(b">", start)
        under = raw.find(b"_", close)
        if close < 0 or under < 0:
            raise _fail(path, "malformed AppendedData section")
        tag = raw[start : close + 1].decode("ascii", errors="replace")
        m = re.search(r'encoding\s*=\s*"(\w+)"', tag)
        encoding = m.group(1) if m else "raw"
        appended = raw[under + 1 :]
        raw = raw[:start] + b"</VTKFile>"
    try:
        root = ET.fromstring(raw)
    except ET.ParseError as exc:
        raise _fail(path, f"malformed XML: {_one_line(exc)}") from None
    if root.tag != "VTKFile" or root.get("type") != "ImageData":
        raise _fail(path, f"not VTK XML ImageData (VTKFile type={root.get('type')!r})")
    order = ">" if root.get("byte_order", "LittleEndian") == "BigEndian" else "<"
    header_type = root.get("header_type", "UInt32")
    if header_type not in ("UInt32", "UInt64"):
        raise _fail(path, f"unsupported header_type {header_type!r}")
    info = {
        "order": order,
        "hdt": np.dtype(order + ("u4" if header_type == "UInt32" else "u8")),
        "compressor": root.get("compressor"),
        "appended": appended,
        "encoding": encoding,
    }
    image = root.find("ImageData")
    if image is None:
        raise _fail(path, "no ImageData element")
    info.update(_vti_geometry(path, image))
    info["pieces"] = _vti_pieces(path, image, info["whole"], order)
    return info


def _numbers(path: Path, element, attr: str, default: str, count: int, kind=float) -> list:
    """``count`` finite numbers from an XML attribute, or a one-line file error."""
    text = element.get(attr, default)
    try:
        values = [kind(v) for v in text.split()]
    except ValueError:
        values = []
    if len(values) != count or not np.all(np.isfinite(values)):
        raise _fail(path, f"{attr} must be {count} finite numbers, got {text!r}")
    return values


def _vti_geometry(path: Path, image) -> dict:
    whole = _numbers(path, image, "WholeExtent", "", 6, int)
    if any(hi < lo for lo, hi in zip(whole[0::2], whole[1::2])):
        raise _fail(path, f"empty or inverted WholeExtent {whole}")
    spacing = tuple(_numbers(path, image, "Spacing", "1 1 1", 3))
    if min(spacing) <= 0:
        raise _fail(path, f"Spacing must be positive, got {spacing}")
    lo = np.array(whole[0::2])
    return {
        "whole": whole,
        "dims": tuple(int(v) for v in np.array(whole[1::2]) - lo + 1),
        "lo": lo,
        "spacing": spacing,
        "origin": np.array(_numbers(path, image, "Origin", "0 0 0", 3)),
        "direction": np.array(_numbers(path, image, "Direction", "1 0 0 0 1 0 0 0 1", 9)).reshape(3, 3),
    }


def _vti_pieces(path: Path, image, whole: list, order: str) -> list:
    """(extent, DataArray, dtype) of each Piece; the Pieces must lie inside WholeExtent and cover it."""
    pieces = []
    for piece in image.findall("Piece"):
        ext = _numbers(path, piece, "Extent", "", 6, int)
        inside = all(whole[2 * i] <= ext[2 * i] <= ext[2 * i + 1] <= whole[2 * i + 1] for i in range(3))
        if not inside:
            raise _fail(path, f"Piece Extent {ext} is empty or outside WholeExtent {whole}")
        array = _vti_pick_array(path, piece)
        if array.get("type") not in _VTI_TYPES:
            raise _fail(path, f"unsupported DataArray type {array.get('type')!r}")
        pieces.append((ext, array, np.dtype(order + _VTI_TYPES[array.get("type")])))
    if not pieces:
        raise _fail(path, "no Piece in ImageData")
    nvox = math.prod(hi - lo + 1 for lo, hi in zip(whole[0::2], whole[1::2]))
    _check_memory(path, nvox * pieces[0][2].itemsize, f"WholeExtent {whole}")
    if len(pieces) == 1 and pieces[0][0] != whole:
        raise _fail(path, f"Piece Extent {pieces[0][0]} does not cover WholeExtent {whole}")
    if len(pieces) > 1:
        covered = np.zeros([hi - lo + 1 for lo, hi in zip(whole[0::2], whole[1::2])][::-1], dtype=bool)
        for ext, _, _ in pieces:
            covered[_piece_slices(ext, whole)] = True
        if not covered.all():
            raise _fail(path, f"the Pieces do not cover WholeExtent {whole}")
    return pieces


def _piece_slices(ext: list, whole: list) -> tuple[slice, slice, slice]:
    """The [z, y, x] slices of a Piece extent inside the WholeExtent grid."""
    return tuple(slice(ext[2 * i] - whole[2 * i], ext[2 * i + 1] - whole[2 * i] + 1) for i in (2, 1, 0))


def _vti_arrays(path: Path, info: dict, decode: bool = True):
    """Yield (extent, dtype, bytes) of each Piece; with ``decode=False`` only check that each
    array holds as many values as its extent needs (the bytes are then None)."""
    for ext, array, dt in info["pieces"]:
        count = (ext[1] - ext[0] + 1) * (ext[3] - ext[2] + 1) * (ext[5] - ext[4] + 1)
        buf = _vti_array_bytes(path, array, info, count * dt.itemsize, dt, decode)
        yield ext, dt, buf


def _vti_check(path: Path) -> None:
    """Check a .vti before VTK reads it: VTK crashes on bad extents and fills short arrays with garbage."""
    for _ in _vti_arrays(path, _vti_parse(path), decode=False):
        pass


def _vti_fallback(path: Path) -> tuple[np.ndarray, dict, dict]:
    """Read VTK XML ImageData: one scalar point array, ascii/base64/appended (raw or base64), raw or zlib."""
    info = _vti_parse(path)
    if info["compressor"] not in (None, "", "vtkZLibDataCompressor"):
        raise _NeedsVTK(f"compressor {info['compressor']} is not handled without VTK")
    nx, ny, nz = info["dims"]
    out = None
    for ext, dt, buf in _vti_arrays(path, info):
        if out is None:
            out = np.zeros((nz, ny, nx), dtype=dt.newbyteorder("="))
        pdims = [ext[2 * i + 1] - ext[2 * i] + 1 for i in (2, 1, 0)]
        out[_piece_slices(ext, info["whole"])] = np.frombuffer(buf, dtype=dt).reshape(pdims)
    direction = info["direction"]
    world_origin = info["origin"] + direction @ (info["lo"] * np.asarray(info["spacing"]))
    geometry = {
        "spacing": info["spacing"],
        "origin": tuple(float(v) for v in world_origin),
        "orientation": _orientation(direction.T),  # columns of Direction are the axis directions
    }
    return out, geometry, {"array_name": info["pieces"][0][1].get("Name")}


def _vti_pick_array(path: Path, piece):
    point_data = piece.find("PointData")
    arrays = point_data.findall("DataArray") if point_data is not None else []
    if not arrays:
        cells = piece.find("CellData")
        if cells is not None and cells.findall("DataArray"):
            raise _fail(path, "holds cell data only; point data are needed")
        raise _fail(path, "no point data array")
    active = point_data.get("Scalars")
    chosen = [a for a in arrays if a.get("Name") == active] if active else []
    if not chosen:
        if len(arrays) > 1:
            names = [a.get("Name") for a in arrays]
            raise _fail(path, f"several point arrays {names} and no active Scalars")
        chosen = arrays
    array = chosen[0]
    ncomp = array.get("NumberOfComponents", "1")
    if ncomp.strip() != "1":
        raise _fail(path, f"only scalar volumes are supported, array {array.get('Name')!r} has {ncomp} components")
    return array


def _vti_array_bytes(path, array, info: dict, nbytes: int, dt, decode: bool = True) -> bytes | None:
    """The decoded (and decompressed) bytes of one DataArray; with ``decode=False`` only check its length."""
    fmt = array.get("format", "ascii")
    if fmt == "ascii":
        return _vti_ascii(path, array.text or "", nbytes // dt.itemsize, dt, decode)
    if fmt == "binary":
        reader = _Base64Blocks(path, "".join((array.text or "").split()))
    elif fmt == "appended":
        offset = array.get("offset", "0")
        if not offset.strip().isdigit():
            raise _fail(path, f"bad appended data offset {offset!r}")
        offset = int(offset)
        if info["encoding"] == "base64":
            text = "".join(info["appended"].decode("ascii", errors="replace").split())
            reader = _Base64Blocks(path, text[offset:])
        elif info["encoding"] == "raw":
            reader = _RawBlocks(path, info["appended"], offset)
        else:
            raise _fail(path, f"unsupported AppendedData encoding {info['encoding']!r}")
    else:
        raise _fail(path, f"unsupported DataArray format {fmt!r}")
    return _vti_decode(path, reader, info["hdt"], info["compressor"], nbytes, decode)


def _vti_ascii(path: Path, text: str, count: int, dt, decode: bool) -> bytes | None:
    tokens = text.split()
    if len(tokens) != count:
        raise _fail(path, f"ASCII DataArray has {len(tokens)} values, the extent needs {count}")
    values = _ascii_values(path, tokens, dt, f"ASCII {dt.name}")  # checked for VTK too: it wraps 300 to 44 in UInt8
    return values.astype(dt).tobytes() if decode else None


def _vti_decode(path, reader, hdt, compressor, nbytes: int, decode: bool = True) -> bytes | None:
    """Read one binary array (header, then payload); check the header against ``nbytes`` before reading on."""
    hs = hdt.itemsize
    if not compressor:
        (size,) = np.frombuffer(reader.header(hs), dtype=hdt)
        if int(size) != nbytes:
            raise _fail(path, f"array header says {int(size)} bytes, the extent needs {nbytes}")
        data = reader.data(nbytes)
        return data if decode else None
    nblocks, block, last = (int(v) for v in np.frombuffer(reader.header(3 * hs), dtype=hdt))
    total = nblocks * block - (block - last if last else 0)
    if total != nbytes:
        raise _fail(path, f"compressed array header says {total} bytes, the extent needs {nbytes}")
    sizes = np.frombuffer(reader.header((3 + nblocks) * hs), dtype=hdt)[3:].astype(np.int64)
    blob = reader.data(int(sizes.sum()))
    return _inflate(path, blob, sizes, block, last) if decode else None


def _inflate(path: Path, blob: bytes, sizes: np.ndarray, block: int, last: int) -> bytes:
    """Decompress VTK zlib blocks of ``block`` bytes each (the last one ``last`` bytes when non-zero)."""
    import zlib

    parts, at = [], 0
    try:
        for i, csize in enumerate(sizes):
            part = zlib.decompress(blob[at : at + csize])
            expect = last if (i == len(sizes) - 1 and last) else block
            if len(part) != expect:
                raise zlib.error(f"block {i} has {len(part)} bytes, expected {expect}")
            parts.append(part)
            at += csize
    except zlib.error as exc:
        raise _fail(path, f"corrupt zlib block ({_one_line(exc)})") from None
    return b"".join(parts)


class _RawBlocks:
    """Header and payload of one appended raw array: bytes at ``offset``, header first."""

    def __init__(self, path, blob: bytes, offset: int):
        self.path, self.blob, self.offset, self.hlen = path, blob, offset, 0

    def header(self, nbytes: int) -> bytes:
        out = self.blob[self.offset : self.offset + nbytes]
        if len(out) != nbytes:
            raise _fail(self.path, "truncated appended data (array header)")
        self.hlen = nbytes
        return out

    def data(self, nbytes: int) -> bytes:
        start = self.offset + self.hlen
        out = self.blob[start : start + nbytes]
        if len(out) != nbytes:
            raise _fail(self.path, f"truncated appended data: {len(out)} of {nbytes} bytes")
        return out


class _Base64Blocks:
    """Header and payload of one base64 array. VTK encodes the header and the payload as separate base64
    runs; some writers use one run for both. Both layouts are read."""

    def __init__(self, path, text: str):
        self.path, self.text, self.hlen = path, text, 0

    def _b64(self, text: str) -> bytes:
        import base64
        import binascii

        try:
            return base64.b64decode(text, validate=True)
        except (binascii.Error, ValueError) as exc:
            raise _fail(self.path, f"bad base64 data ({_one_line(exc)})") from None

    def header(self, nbytes: int) -> bytes:
        out = self._b64(self.text[: 4 * ((nbytes + 2) // 3)])[:nbytes]
        if len(out) != nbytes:
            raise _fail(self.path, "truncated base64 data (array header)")
        self.hlen = nbytes
        return out

    def data(self, nbytes: int) -> bytes:
        hchars = 4 * ((self.hlen + 2) // 3)
        if self.hlen % 3 == 0 or self.text[hchars - 1 : hchars] == "=":  # separate runs
            out = self._b64(self.text[hchars : hchars + 4 * ((nbytes + 2) // 3)])[:nbytes]
        else:  # one run for header and payload
            total = self.hlen + nbytes
            out = self._b64(self.text[: 4 * ((total + 2) // 3)])[self.hlen : total]
        if len(out) != nbytes:
            raise _fail(self.path, f"truncated base64 data: {len(out)} of {nbytes} bytes")
        return out


# ------------------------------------------------------------------------------------------------ public API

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
    geometry from their headers; ``.vti``/``.vtk`` use VTK when it is installed, else a built-in reader for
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
        VolumeFormatError: the file cannot be read as a scalar volume.
        MissingExtraError: the format needs an optional package that is not installed.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    if not path.is_file():
        raise _fail(path, "not a regular file")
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


def _output_path(
    path: str | os.PathLike, extensions: Sequence[str], overwrite: bool, what: str = ""
) -> tuple[Path, str]:
    """Check an output file before writing it: a known ending (lower case, returned), ``overwrite`` for an
    existing file, an existing folder. ``what`` names the kind of file in the error ("images", "plots")."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in extensions:
        noun = f" {what}" if what else ""
        raise ValueError(f"{path.name}: cannot write {ext or '(no extension)'!r}{noun}; use {', '.join(extensions)}")
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: already exists; pass overwrite=True to replace it")
    if not path.parent.is_dir():
        raise FileNotFoundError(f"{path.parent}: no such directory")
    return path, ext


def _atomic_write(path: Path, write, by_name: bool = False) -> None:
    """Call ``write`` on a temporary file next to ``path`` (an open binary file, or its name if ``by_name``),
    then rename it over ``path``; the temporary file is removed on failure."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp" + _ext(path))
    try:
        if by_name:
            os.close(fd)
            write(tmp)
        else:
            with os.fdopen(fd, "wb") as fh:
                write(fh)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600 files
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
