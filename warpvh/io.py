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

import json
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
    if dims is None:
        return None
    try:
        out = tuple(int(d) for d in dims)
    except (TypeError, ValueError):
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


def _scalar_grid(path: Path, data: np.ndarray) -> np.ndarray:
    """Check that ``data`` is a 3D numeric array; squeeze trailing singleton axes (4D NIfTI with t=1)."""
    while data.ndim > 3 and data.shape[-1] == 1:
        data = data[..., 0]
    if data.ndim == 4:
        raise _fail(path, f"only scalar volumes are supported, got {data.shape[-1]} components per voxel")
    if data.ndim != 3:
        raise _fail(path, f"expected a 3D volume, got an array of shape {data.shape}")
    if data.dtype.kind not in "biuf":
        raise _fail(path, f"unsupported voxel type {data.dtype}")
    return data


def _make_volume(path: Path, fmt: str, data: np.ndarray, geometry: dict, args: dict, name: str, **meta) -> Volume:
    """Build the Volume: user arguments override the file's geometry; Volume errors name the file."""
    data = _scalar_grid(path, data)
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
    try:
        info = json.loads(side.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise VolumeFormatError(f"{side.name}: unreadable JSON sidecar: {_one_line(exc)}") from None
    if not isinstance(info, dict):
        raise VolumeFormatError(f"{side.name}: JSON sidecar is not an object")
    out = {"sidecar": str(side)}
    try:
        if "dims_xyz" in info:
            out["dims"] = _dims_arg(info["dims_xyz"])
        if "spacing_xyz" in info:
            out["spacing"] = _user_triple(info["spacing_xyz"], "spacing_xyz")
        if "origin_xyz" in info:
            out["origin"] = _user_triple(info["origin_xyz"], "origin_xyz")
    except (TypeError, ValueError) as exc:
        raise VolumeFormatError(f"{side.name}: {_one_line(exc)}") from None
    if isinstance(info.get("dtype"), str):
        out["dtype"] = info["dtype"]
    words = str(info.get("endianness", "")).lower().split()
    if words and words[0] in ("big", "little"):
        out["endian"] = _ENDIAN[words[0]]
    return out


def _read_raw(path: Path, fmt: str, dims, dtype, endian, args: dict) -> Volume:
    parsed = parse_scivis_name(path)
    side = _read_sidecar(path)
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
    else:
        order = side.get("endian", "<")
    dt = dt.newbyteorder(order)
    nx, ny, nz = dims
    need = nx * ny * nz * dt.itemsize
    what = f"{nx}x{ny}x{nz} {dt.newbyteorder('=').name}"

    if fmt == "raw.gz":
        import gzip
        import zlib

        try:
            with gzip.open(path, "rb") as fh:
                buf = fh.read(need + 1)
        except (OSError, EOFError, zlib.error) as exc:
            raise _fail(path, f"truncated or corrupt gzip data ({_one_line(exc)})") from None
        if len(buf) != need:
            raise _fail(path, f"decompressed data has {len(buf)} bytes but {what} needs {need}")
        data = np.frombuffer(buf, dtype=dt)
    else:
        size = path.stat().st_size
        if size != need:
            raise _fail(path, f"file has {size} bytes but {what} needs {need}")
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


# ------------------------------------------------------------------------------------------------ NRRD


def _read_nrrd(path: Path, args: dict) -> Volume:
    import warnings
    import zlib

    import nrrd

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # pynrrd warns about odd but readable headers
            data, header = nrrd.read(str(path), index_order="C")
    except FileNotFoundError as exc:
        raise FileNotFoundError(f"{path.name}: data file not found: {exc.filename}") from None
    except (nrrd.NRRDError, OSError, EOFError, zlib.error, ValueError, TypeError, KeyError) as exc:
        raise _fail(path, f"malformed NRRD: {_one_line(exc)}") from None
    data = np.asarray(data)
    geometry: dict = {}
    directions = header.get("space directions")
    if directions is not None:
        m = np.asarray(directions, dtype=np.float64)
        m = m[np.all(np.isfinite(m), axis=1)]  # drop 'none' rows of non-spatial axes
        if m.shape == (3, 3):
            geometry["spacing"] = tuple(float(v) for v in np.linalg.norm(m, axis=1))
            geometry["orientation"] = _orientation(m)
    elif header.get("spacings") is not None:
        sp = np.asarray(header["spacings"], dtype=np.float64)
        sp = sp[np.isfinite(sp)]
        if sp.size == 3:
            geometry["spacing"] = tuple(float(v) for v in sp)
    if header.get("space origin") is not None:
        geometry["origin"] = tuple(float(v) for v in np.asarray(header["space origin"], dtype=np.float64))
    return _make_volume(path, "nrrd", data, geometry, args, _bare_stem(path), space=header.get("space"))


# ---------------------------------------------------------------------------------------------- NIfTI, MetaImage, TIFF


def _read_nifti(path: Path, args: dict) -> Volume:
    import zlib

    nib = _need("nibabel", "io", path)
    try:
        img = nib.load(str(path))
        data = np.asanyarray(img.dataobj)  # keeps the stored dtype unless a scale slope is set
        zooms = img.header.get_zooms()
        affine = np.asarray(img.affine, dtype=np.float64)
    except (OSError, EOFError, zlib.error, ValueError, nib.filebasedimages.ImageFileError) as exc:
        raise _fail(path, f"unreadable NIfTI: {_one_line(exc)}") from None
    while data.ndim > 3 and data.shape[-1] == 1:
        data = data[..., 0]
    if data.ndim == 3:
        data = np.ascontiguousarray(data.transpose(2, 1, 0))  # (x, y, z) -> [z, y, x]
    elif data.ndim == 4:
        data = data.transpose(2, 1, 0, 3)
    geometry = {
        "spacing": tuple(float(v) for v in zooms[:3]),
        "origin": tuple(float(v) for v in affine[:3, 3]),
        "orientation": _orientation(affine[:3, :3].T),
    }
    return _make_volume(path, "nifti", data, geometry, args, _bare_stem(path))


def _read_metaimage(path: Path, args: dict) -> Volume:
    import zlib

    mio = _need("metaimageio", "io", path)
    try:
        data, meta = mio.read(str(path))
    except FileNotFoundError as exc:
        raise FileNotFoundError(f"{path.name}: data file not found: {exc.filename}") from None
    except (OSError, EOFError, zlib.error, ValueError, TypeError, KeyError, IndexError, AttributeError) as exc:
        raise _fail(path, f"malformed MetaImage: {_one_line(exc)}") from None
    if data is None or meta.get("NDims", 3) != 3:
        raise _fail(path, f"expected a 3D MetaImage, got NDims = {meta.get('NDims')}")
    geometry: dict = {}
    if meta.get("ElementSpacing") is not None:
        geometry["spacing"] = tuple(float(v) for v in meta["ElementSpacing"])
    for key in ("Offset", "Position", "Origin"):
        if meta.get(key) is not None:
            geometry["origin"] = tuple(float(v) for v in meta[key])
            break
    for key in ("TransformMatrix", "Rotation", "Orientation"):
        if meta.get(key) is not None:  # metaimageio gives axis directions as columns
            geometry["orientation"] = _orientation(np.asarray(meta[key]).T)
            break
    return _make_volume(path, "metaimage", np.asarray(data), geometry, args, _bare_stem(path))


def _read_tiff(path: Path, args: dict) -> Volume:
    tifffile = _need("tifffile", "io", path)
    try:
        with tifffile.TiffFile(str(path)) as tif:
            series = tif.series[0]
            data = np.asarray(series.asarray())
            axes = series.axes
    except (OSError, EOFError, ValueError, TypeError, KeyError, IndexError, tifffile.TiffFileError) as exc:
        raise _fail(path, f"unreadable TIFF: {_one_line(exc)}") from None
    for axis in "SC":  # samples (RGB, planar or not) or channels
        if axis in axes and data.shape[axes.index(axis)] > 1:
            raise _fail(path, f"only scalar volumes are supported, got {data.shape[axes.index(axis)]} components")
    if data.ndim == 2:
        raise _fail(path, f"a single 2D image {data.shape}, not a stack of z slices")
    return _make_volume(path, "tiff", data, {}, args, _bare_stem(path))


# ------------------------------------------------------------------------------------------------ NumPy


def _read_npy(path: Path, args: dict) -> Volume:
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, EOFError, ValueError) as exc:
        raise _fail(path, f"unreadable .npy: {_one_line(exc)}") from None
    return _make_volume(path, "npy", data, {}, args, _bare_stem(path))


def _read_npz(path: Path, args: dict) -> Volume:
    import zipfile

    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {key: npz[key] for key in npz.files}
    except (OSError, EOFError, ValueError, zipfile.BadZipFile) as exc:
        raise _fail(path, f"unreadable .npz: {_one_line(exc)}") from None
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
            value = np.asarray(arrays[field], dtype=np.float64).ravel()
            if value.size == 1:
                value = np.repeat(value, 3)
            if value.size != 3:
                raise _fail(path, f"'{field}' must hold 1 or 3 numbers (x, y, z), got {value.size}")
            geometry[field] = tuple(float(v) for v in value)
    return _make_volume(path, "npz", arrays[key], geometry, args, _bare_stem(path), key=key)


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
    messages = _VTK_MESSAGE_RE.findall(" ".join(window.GetOutput().split()))
    image = reader.GetOutput()
    points = image.GetPointData() if image is not None else None
    array = points.GetScalars() if points is not None else None
    if array is None and points is not None and points.GetNumberOfArrays() == 1:
        array = points.GetArray(0)
    if messages:
        raise _fail(path, f"VTK could not read it: {messages[0][:160]}")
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


def _legacy_vtk_fallback(path: Path) -> tuple[np.ndarray, dict, dict]:
    """Read a legacy VTK STRUCTURED_POINTS file with one SCALARS point array (ASCII or big-endian BINARY)."""
    with open(path, "rb") as fh:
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
        scalars = None
        while scalars is None:
            line = fh.readline()
            if not line:
                raise _fail(path, "legacy VTK header ends before any SCALARS point data")
            words = line.decode("ascii", errors="replace").split()
            if not words:
                continue
            key = words[0].upper()
            if key == "DATASET" and (len(words) < 2 or words[1].upper() != "STRUCTURED_POINTS"):
                raise _fail(path, f"dataset {' '.join(words[1:2])} is not a regular grid (STRUCTURED_POINTS)")
            if key in ("VECTORS", "NORMALS", "TENSORS", "COLOR_SCALARS", "TEXTURE_COORDINATES"):
                raise _fail(path, f"only scalar volumes are supported, the point data are {key}")
            if key in ("CELL_DATA", "FIELD") and "POINT_DATA" not in fields:
                raise _NeedsVTK(f"{key} before POINT_DATA is not handled without VTK")
            if key == "SCALARS":
                scalars = words[1:]
            else:
                fields[key] = words[1:]
        pos = fh.tell()
        if fh.readline(4096).split()[:1] == [b"LOOKUP_TABLE"]:
            pos = fh.tell()
        fh.seek(pos)
        try:
            nx, ny, nz = (int(v) for v in fields["DIMENSIONS"])
            spacing = tuple(float(v) for v in fields.get("SPACING", fields.get("ASPECT_RATIO", ["1", "1", "1"])))
            origin = tuple(float(v) for v in fields.get("ORIGIN", ["0", "0", "0"]))
            npoints = int(fields["POINT_DATA"][0])
            name, vtype = scalars[0], scalars[1].lower()
            ncomp = int(scalars[2]) if len(scalars) > 2 else 1
        except (KeyError, IndexError, ValueError) as exc:
            raise _fail(path, f"malformed legacy VTK header ({_one_line(exc)} missing or bad)") from None
        if npoints != nx * ny * nz:
            raise _fail(path, f"POINT_DATA {npoints} does not match DIMENSIONS {nx} {ny} {nz}")
        if ncomp != 1:
            raise _fail(path, f"only scalar volumes are supported, SCALARS {name} has {ncomp} components")
        if vtype not in _VTK_LEGACY_TYPES:
            raise _fail(path, f"unsupported SCALARS type {vtype!r}")
        dt = np.dtype(">" + _VTK_LEGACY_TYPES[vtype])  # legacy binary data are big-endian
        if mode == b"BINARY":
            buf = fh.read(npoints * dt.itemsize)
            data = np.frombuffer(buf, dtype=dt, count=len(buf) // dt.itemsize)
        else:
            tokens = fh.read().split()[:npoints]
            try:
                data = np.array([float(t) for t in tokens]).astype(dt.newbyteorder("="))
            except ValueError as exc:
                raise _fail(path, f"bad ASCII value ({_one_line(exc)})") from None
    if data.size != npoints:
        raise _fail(path, f"truncated: {data.size} of {npoints} {vtype} values present")
    geometry = {"spacing": spacing, "origin": origin, "orientation": None}
    return data.reshape(nz, ny, nx), geometry, {"array_name": name}


def _vti_fallback(path: Path) -> tuple[np.ndarray, dict, dict]:
    """Read VTK XML ImageData: one scalar point array, ascii/base64/appended (raw or base64), raw or zlib."""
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
    hdt = np.dtype(order + ("u4" if header_type == "UInt32" else "u8"))
    compressor = root.get("compressor")
    if compressor not in (None, "", "vtkZLibDataCompressor"):
        raise _NeedsVTK(f"compressor {compressor} is not handled without VTK")

    image = root.find("ImageData")
    try:
        whole = [int(v) for v in image.get("WholeExtent").split()]
        spacing = tuple(float(v) for v in image.get("Spacing", "1 1 1").split())
        origin = np.array([float(v) for v in image.get("Origin", "0 0 0").split()])
        direction = np.array([float(v) for v in image.get("Direction", "1 0 0 0 1 0 0 0 1").split()]).reshape(3, 3)
        if len(whole) != 6 or len(spacing) != 3 or origin.shape != (3,):
            raise ValueError("wrong number of values")
    except (AttributeError, ValueError) as exc:
        raise _fail(path, f"malformed ImageData attributes ({_one_line(exc)})") from None
    lo = np.array(whole[0::2])
    shape_xyz = np.array(whole[1::2]) - lo + 1
    if np.any(shape_xyz < 1):
        raise _fail(path, f"empty WholeExtent {whole}")
    nx, ny, nz = (int(v) for v in shape_xyz)

    out = None
    name = None
    for piece in image.findall("Piece"):
        try:
            ext = [int(v) for v in piece.get("Extent").split()]
            pdims = [ext[1] - ext[0] + 1, ext[3] - ext[2] + 1, ext[5] - ext[4] + 1]
        except (AttributeError, ValueError, IndexError):
            raise _fail(path, f"malformed Piece Extent {piece.get('Extent')!r}") from None
        array = _vti_pick_array(path, piece)
        name = array.get("Name")
        if array.get("type") not in _VTI_TYPES:
            raise _fail(path, f"unsupported DataArray type {array.get('type')!r}")
        dt = np.dtype(order + _VTI_TYPES[array.get("type")])
        count = int(np.prod(pdims))
        buf = _vti_array_bytes(path, array, appended, encoding, hdt, compressor, count * dt.itemsize, dt)
        values = np.frombuffer(buf, dtype=dt, count=count).reshape(pdims[::-1])
        if out is None:
            out = np.zeros((nz, ny, nx), dtype=dt.newbyteorder("="))
        x0, y0, z0 = (ext[0] - whole[0], ext[2] - whole[2], ext[4] - whole[4])
        out[z0 : z0 + pdims[2], y0 : y0 + pdims[1], x0 : x0 + pdims[0]] = values
    if out is None:
        raise _fail(path, "no Piece in ImageData")
    world_origin = origin + direction @ (lo * np.asarray(spacing))
    geometry = {
        "spacing": spacing,
        "origin": tuple(float(v) for v in world_origin),
        "orientation": _orientation(direction.T),  # columns of Direction are the axis directions
    }
    return out, geometry, {"array_name": name}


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
    ncomp = int(array.get("NumberOfComponents", "1"))
    if ncomp != 1:
        raise _fail(path, f"only scalar volumes are supported, array {array.get('Name')!r} has {ncomp} components")
    return array


def _vti_array_bytes(path, array, appended, encoding, hdt, compressor, nbytes, dt) -> bytes:
    """The decoded (and decompressed) bytes of one DataArray."""
    fmt = array.get("format", "ascii")
    if fmt == "ascii":
        try:
            values = np.array([float(t) for t in (array.text or "").split()]).astype(dt)
        except ValueError as exc:
            raise _fail(path, f"bad ASCII value ({_one_line(exc)})") from None
        return values.tobytes()
    if fmt == "binary":
        reader = _Base64Blocks(path, "".join((array.text or "").split()))
    elif fmt == "appended":
        offset = int(array.get("offset", "0"))
        if encoding == "base64":
            reader = _Base64Blocks(path, "".join(appended.decode("ascii", errors="replace").split())[offset:])
        elif encoding == "raw":
            reader = _RawBlocks(path, appended, offset)
        else:
            raise _fail(path, f"unsupported AppendedData encoding {encoding!r}")
    else:
        raise _fail(path, f"unsupported DataArray format {fmt!r}")
    return _vti_decode(path, reader, hdt, compressor, nbytes)


def _vti_decode(path, reader, hdt, compressor, nbytes) -> bytes:
    import zlib

    hs = hdt.itemsize
    if not compressor:
        (size,) = np.frombuffer(reader.header(hs), dtype=hdt)
        data = reader.data(int(size))
    else:
        nblocks, block, last = (int(v) for v in np.frombuffer(reader.header(3 * hs), dtype=hdt))
        sizes = np.frombuffer(reader.header((3 + nblocks) * hs), dtype=hdt)[3:].astype(np.int64)
        blob = reader.data(int(sizes.sum()))
        parts, at = [], 0
        try:
            for i, csize in enumerate(sizes):
                part = zlib.decompress(blob[at : at + csize])
                expect = last if (i == nblocks - 1 and last) else block
                if len(part) != expect:
                    raise zlib.error(f"block {i} has {len(part)} bytes, expected {expect}")
                parts.append(part)
                at += csize
        except zlib.error as exc:
            raise _fail(path, f"corrupt zlib block ({_one_line(exc)})") from None
        data = b"".join(parts)
    if len(data) != nbytes:
        raise _fail(path, f"truncated array: {len(data)} bytes decoded, {nbytes} expected")
    return data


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
    ``<stem>.json`` (keys ``dims_xyz``, ``dtype``, ``endianness``, ``spacing_xyz``). Other formats take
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
        raise ValueError(f"dims, dtype and endian apply to raw files only, not to {path.name}")
    args = {
        "spacing": _user_triple(spacing, "spacing"),
        "origin": _user_triple(origin, "origin"),
        "nan_as": nan_as,
        "value_range": None if value_range is None else Volume._check_range(value_range),  # errors name the option
    }
    if ext in (".raw", ".raw.gz"):
        return _read_raw(path, ext[1:], dims, dtype, endian, args)
    if ext in (".vti", ".vtk"):
        return _read_vtk_any(path, ext[1:], args)
    return _READERS[ext](path, args)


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
