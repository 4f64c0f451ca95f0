"""NRRD reader (``.nrrd``, ``.nhdr``) on top of pynrrd, with the header, size and compressed-stream checks
pynrrd does not make, and the geometry of the spatial axes of 4D+ files."""

from __future__ import annotations

import contextlib
import math
import os
import re
from pathlib import Path

import numpy as np

from warpvh.io._common import (
    VolumeFormatError,
    _bare_stem,
    _check_memory,
    _decompress_whole,
    _fail,
    _int_words,
    _make_volume,
    _one_line,
    _orientation,
)
from warpvh.volume import Volume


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
    except PermissionError as exc:  # had been "malformed ...: [Errno 13] Permission denied"
        raise PermissionError(f"{path.name}: data file not readable (permission denied): {exc.filename}") from None
    except IsADirectoryError as exc:
        raise _fail(path, f"data file {Path(exc.filename).name!r} is a folder") from None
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


#: The NRRD standard's field names, in the lower case teem reads and writes (both spellings of those with two).
_NRRD_STANDARD_FIELDS = {
    *("content", "number", "type", "block size", "blocksize", "dimension", "space", "space dimension", "sizes"),
    *("spacings", "thicknesses", "axis mins", "axismins", "axis maxs", "axismaxs", "space directions", "centers"),
    *("centerings", "kinds", "labels", "units", "min", "max", "old min", "oldmin", "old max", "oldmax", "endian"),
    *("encoding", "line skip", "lineskip", "byte skip", "byteskip", "sample units", "space units", "space origin"),
    *("measurement frame", "data file", "datafile"),
}


def _nrrd_fields(path: Path) -> dict[str, str]:
    """The header's fields as written (pynrrd parses some loosely), or {} when the magic line is not NRRD's
    (pynrrd says so). A line that is not ``field: value`` is an error here, named, and so is a standard field
    spelled in other letter case: pynrrd took 'Spacings' or 'Endian' for a field of its own, dropping its value
    (spacing 1, little-endian) without a word. A byte order mark before the magic is refused: pynrrd counted the
    header without it, reading attached data 3 bytes early, and the checks here were skipped."""
    fields: dict[str, str] = {}
    with open(path, "rb") as fh:
        first = fh.readline()
        if first.startswith(b"\xef\xbb\xbfNRRD"):
            raise _fail(path, "a byte order mark (BOM) precedes the NRRD magic: save the header without it")
        if not first.startswith(b"NRRD"):
            return fields
        for number, line in enumerate(fh, start=2):
            text = line.decode("ascii", errors="ignore").rstrip()
            if not text:
                break
            if text.startswith("#"):
                continue
            match = re.match(r"([^:]*):(=?)(.*)", text)
            if match is None:
                raise _fail(path, f"malformed NRRD: header line {number} is not 'field: value': {text[:40]!r}")
            name, pair, value = match[1].strip(), match[2], match[3].strip()
            if not pair and name not in _NRRD_STANDARD_FIELDS and name.lower() in _NRRD_STANDARD_FIELDS:
                raise _fail(path, f"malformed NRRD: field {name!r} must be spelled {name.lower()!r} (lower case)")
            fields[name] = value
            if name in ("data file", "datafile"):
                _nrrd_check_data_file(path, value)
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
        blob = _decompress_whole(path, src.read(), header["encoding"])
    plain = {k: v for k, v in header.items() if k not in ("datafile", "data file", "lineskip", "line skip")}
    data = nrrd.read_data({**plain, "encoding": "raw"}, io.BytesIO(blob), None, index_order="C")
    if skip != -1 and len(blob) - skip != data.nbytes:
        what = f"sizes {' '.join(str(n) for n in header['sizes'])} {header['type']} needs {data.nbytes}"
        raise _fail(path, f"decompressed data have {len(blob) - skip} bytes after byte skip {skip} but {what}")
    return data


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
