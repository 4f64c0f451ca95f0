"""VTK readers: legacy ``.vtk`` STRUCTURED_POINTS and XML ImageData ``.vti``, read by VTK when it is installed
(after the checks VTK does not make) and by the built-in pure-Python readers otherwise. A legacy file without a
SPACING (or ASPECT_RATIO) or ORIGIN line is refused by both, unless the caller gives the missing value."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from warpvh.io._common import (
    MissingExtraError,
    _ascii_values,
    _bare_stem,
    _check_memory,
    _fail,
    _int_words,
    _make_volume,
    _one_line,
    _orientation,
)
from warpvh.volume import Volume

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


def _import_vtk():
    """The `vtk` module, or None when it is not installed (tests replace this to force the fallbacks)."""
    try:
        import vtk
    except ImportError:
        return None
    return vtk


def _read_vtk_any(path: Path, fmt: str, args: dict) -> Volume:
    vtk = _import_vtk()
    if vtk is not None:
        return _read_with_vtk(vtk, path, fmt, args)
    try:
        data, geometry, meta = _vti_fallback(path) if fmt == "vti" else _legacy_vtk_fallback(path)
    except _NeedsVTK as exc:
        raise _needs_vtk(path, str(exc)) from None
    _legacy_vtk_geometry_given(path, [key for key in ("spacing", "origin") if key not in geometry], args)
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
    missing = [key for key in ("spacing", "origin") if f"No {key} read." in messages]
    messages = [m for m in messages if m not in _VTK_NO_GEOMETRY]
    if messages:
        raise _fail(path, f"VTK could not read it: {'; '.join(messages)[:160]}")
    _legacy_vtk_geometry_given(path, missing, args)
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


#: VTK's messages for a legacy file without a SPACING (or ASPECT_RATIO) or ORIGIN line (it then uses 1 and 0).
_VTK_NO_GEOMETRY = ("Not all meta data was read from the file.", "No spacing read.", "No origin read.")


def _legacy_vtk_geometry_given(path: Path, missing: list[str], args: dict) -> None:
    """A legacy STRUCTURED_POINTS file must give its spacing and origin (VTK complains of a missing SPACING or
    ORIGIN line, and the built-in reader had taken 1 and 0 without a word), unless the caller gives them."""
    lacking = [key for key in missing if args[key] is None]
    if lacking:
        lines = " and no ".join("SPACING (or ASPECT_RATIO)" if key == "spacing" else "ORIGIN" for key in lacking)
        given = " and ".join(f"{key}=" for key in lacking)
        options = ", ".join(f"--{key}" for key in lacking)
        raise _fail(path, f"no {lines} line: the grid's geometry is unknown; pass {given} ({options}) to read it")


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
    """Read a legacy VTK STRUCTURED_POINTS file with one SCALARS point array (ASCII or big-endian BINARY); the
    geometry has no spacing (origin) when the file has no SPACING (ORIGIN) line. ``for_vtk``: a check before VTK
    reads the file; what VTK reads and this reader does not (other point data before the scalars, other types)
    raises `_NeedsVTK`."""
    with open(path, "rb") as fh:
        mode, fields, scalars = _legacy_vtk_header(path, fh, for_vtk)
        pos = fh.tell()
        if fh.readline(4096).upper().split()[:1] == [b"LOOKUP_TABLE"]:
            pos = fh.tell()
        fh.seek(pos)
        for key in ("DIMENSIONS", "POINT_DATA"):
            if key not in fields:
                raise _fail(path, f"malformed legacy VTK header: no {key} line")
        if len(scalars) < 2:
            raise _fail(path, f"malformed legacy VTK header: 'SCALARS {' '.join(scalars)}' needs a name and a type")
        # integers only ('2.5' and a fourth size had been Python's "invalid literal" or "too many values to unpack")
        nx, ny, nz = _int_words(path, "DIMENSIONS", " ".join(fields["DIMENSIONS"]), 3)
        npoints = _int_words(path, "POINT_DATA", " ".join(fields["POINT_DATA"]), 1)[0]
        name, vtype = scalars[0], scalars[1].lower()
        ncomp = _int_words(path, "SCALARS numComp", scalars[2], 1)[0] if len(scalars) > 2 else 1
        geometry = _legacy_vtk_geometry(path, fields)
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
    return data.reshape(nz, ny, nx), {**geometry, "orientation": None}, {"array_name": name}


def _legacy_vtk_geometry(path: Path, fields: dict[str, list[str]]) -> dict:
    """Spacing and origin from the SPACING (or ASPECT_RATIO) and ORIGIN lines, 3 finite numbers each (VTK said
    "Error reading spacing!" of 2, "Unrecognized keyword: 1" of 4). No default: a missing line is for the caller to
    fill (`_legacy_vtk_geometry_given`)."""
    geometry = {}
    for key in ("SPACING", "ORIGIN"):
        if key in fields:
            try:
                values = np.asarray(fields[key], dtype=np.float64)
            except ValueError:
                values = None
            if values is None or values.shape != (3,) or not np.all(np.isfinite(values)):
                raise _fail(path, f"{key} must be 3 finite numbers, got {' '.join(fields[key])!r}")
            geometry[key.lower()] = tuple(float(v) for v in values)
    return geometry


def _legacy_vtk_check(path: Path) -> None:
    """Read a legacy .vtk with the built-in reader before VTK does, where it can: VTK fills ASCII values missing at
    the end of a file with uninitialised memory and wraps out-of-range integers, without a message."""
    try:
        _legacy_vtk_fallback(path, for_vtk=True)
    except _NeedsVTK:
        pass


def _legacy_vtk_header(path: Path, fh, for_vtk: bool = False) -> tuple[bytes, dict[str, list[str]], list[str]]:
    """(ASCII or BINARY, the fields before SCALARS, the SCALARS words); ``fh`` is left after the SCALARS line.
    A field given twice (SPACING and ASPECT_RATIO are one) is an error: VTK refuses it, the last one had won. So is
    a first field other than DATASET, or a grid line after POINT_DATA, as VTK has it."""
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
        if not fields and key != "DATASET":  # VTK's IsFileStructuredPoints() says no: the built-in reader had read it
            raise _fail(path, "not a legacy VTK STRUCTURED_POINTS file (no DATASET line after ASCII or BINARY)")
        if "POINT_DATA" in fields and key in ("DIMENSIONS", "SPACING", "ORIGIN"):  # VTK had "Number of points don't
            raise _fail(path, f"malformed legacy VTK header: {key} after POINT_DATA")  # match data values!"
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
    _vti_check_spelling(path, root)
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


#: The XML attributes the readers use; VTK spells them so (XML is case-sensitive).
_VTI_ATTRIBUTES = {
    *("type", "version", "byte_order", "header_type", "compressor", "WholeExtent", "Origin", "Spacing"),
    *("Direction", "Extent", "Scalars", "Name", "NumberOfComponents", "format", "offset"),
}
_VTI_LOWER = {name.lower(): name for name in _VTI_ATTRIBUTES}


def _vti_check_spelling(path: Path, root) -> None:
    """An attribute we read spelled in other letter case is an error: both readers (and VTK) had ignored
    'spacing' or 'Byte_Order', reading spacing 1 or little-endian values without a word."""
    for element in root.iter():
        for attr in element.attrib:
            if attr not in _VTI_ATTRIBUTES and attr.lower() in _VTI_LOWER:
                raise _fail(path, f"{element.tag} attribute {attr!r} must be spelled {_VTI_LOWER[attr.lower()]!r}")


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
