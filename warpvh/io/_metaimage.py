"""MetaImage reader (``.mha``, ``.mhd``) through metaimageio (the ``io`` extra): the header is checked here,
and the voxels are read here too: uncompressed (LOCAL, one data file, LIST or a pattern of slice files) or
compressed (zlib streams: LOCAL, in one data file, or one per slice file)."""

from __future__ import annotations

import math
import os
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
    _need,
    _one_line,
    _orientation,
)
from warpvh.volume import Volume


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
    except PermissionError as exc:  # had been "malformed ...: [Errno 13] Permission denied"
        raise PermissionError(f"{path.name}: data file not readable (permission denied): {exc.filename}") from None
    except VolumeFormatError:
        raise
    except (OSError, EOFError, zlib.error, ValueError, TypeError, KeyError, IndexError, AttributeError) as exc:
        raise _fail(path, f"malformed MetaImage: {_one_line(exc)}") from None
    if data is None or meta.get("NDims", 3) != 3:
        raise _fail(path, f"expected a 3D MetaImage, got NDims = {meta.get('NDims')}")
    return _make_volume(path, "metaimage", np.asarray(data), _mha_geometry(meta), args, _bare_stem(path))


def _mha_header(path: Path) -> tuple[dict, int]:
    """The ``key = value`` fields of a MetaImage header (keys in lower case) and the header's length in bytes
    (where LOCAL data start). A key given twice is an error (metaimageio kept the last one). A byte order mark
    before the first key is skipped (it had made the key unknown: "the header has no NDims")."""
    fields, size = {}, 0
    with open(path, "rb") as fh:
        for line in fh:
            text = line.decode("latin-1").removeprefix("\xef\xbb\xbf" if not size else "")  # a byte order mark
            size += len(line)
            key, sep, value = text.partition("=")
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
    """Where the voxels lie: (file, offset) of each data file (the header itself for LOCAL; one file per z slice
    for LIST and patterns), each checked to hold exactly its share of DimSize voxels after HeaderSize; compressed
    data: of each data file's stream, which ends the file (CompressedDataSize bytes for one data file). None for
    slice headers, left to metaimageio. Fields are checked first (`_mha_check_fields`)."""
    dims = [int(v) for v in fields["dimsize"].split()]
    need = _mha_nbytes(path, fields, types)
    _check_memory(path, need, f"DimSize {fields['dimsize']}")
    skip = int(fields.get("headersize", "0"))
    compressed = _mha_compressed(fields)
    if skip == -1 and (compressed or "headersizeperslice" in fields or "headersizesperdatafile" in fields):
        raise _fail(path, "HeaderSize = -1 is supported only for uncompressed data files")
    if "headersizeperslice" in fields or "headersizesperdatafile" in fields:
        return None
    files = _mha_data_files(path, fields)
    if len(files) not in (1, dims[2]):
        raise _fail(path, f"{len(files)} data files for the {dims[2]} slices of DimSize {fields['dimsize']}")
    start = header_bytes if fields["elementdatafile"].upper() == "LOCAL" else 0
    if compressed:  # CompressedDataSize is the one stream's size; slice files are read whole, a stream each
        csize = fields.get("compresseddatasize") if len(files) == 1 else None
        return [_mha_compressed_part(path, datafile, start, skip, csize) for datafile in files]
    share = need // len(files)
    what = f"DimSize {fields['dimsize']} {fields['elementtype']} needs {share}"
    return [_mha_part(path, datafile, start, skip, share, what) for datafile in files]


def _mha_compressed(fields: dict) -> bool:
    return fields.get("compresseddata", "false").lower() == "true"


def _mha_nbytes(path: Path, fields: dict, types: dict) -> int:
    """Bytes of the voxels DimSize, ElementType and ElementNumberOfChannels describe."""
    dtype = types.get(fields["elementtype"].upper())
    if dtype is None:
        raise _fail(path, f"unsupported ElementType {fields['elementtype']!r}; use one of {', '.join(types)}")
    channels = int(fields.get("elementnumberofchannels", "1"))
    return math.prod(int(v) for v in fields["dimsize"].split()) * channels * np.dtype(dtype).itemsize


def _mha_compressed_part(path: Path, datafile: Path, start: int, skip: int, csize: str | None) -> tuple[Path, int]:
    """(file, offset) of a compressed stream: the CompressedDataSize bytes after ``start + HeaderSize`` must end the
    file (metaimageio ignored what follows, and took a shorter file); without CompressedDataSize, the rest of the
    file, as ITK reads it."""
    size = datafile.stat().st_size - start - skip
    where = "the header is followed by" if start else f"data file {datafile.name} holds"
    if csize is not None and size != int(csize):
        raise _fail(path, f"{where} {size} bytes after HeaderSize {skip} but CompressedDataSize is {csize}")
    return datafile, start + skip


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
    """Read the voxels here (metaimageio counted a LOCAL header in characters, not bytes, so one non-ASCII
    character shifted every voxel by a byte; read a HeaderSize = -1 file from its start; and took any number of
    LIST files of any size); the geometry comes from the checked fields."""
    msb = any(fields.get(key, "").lower() == "true" for key in ("binarydatabyteordermsb", "elementbyteordermsb"))
    dims = [int(v) for v in fields["dimsize"].split()]
    channels = int(fields.get("elementnumberofchannels", "1"))
    dtype = np.dtype(types[fields["elementtype"].upper()]).newbyteorder(">" if msb else "<")
    if _mha_compressed(fields):
        share = _mha_nbytes(path, fields, types) // len(parts)
        data = np.frombuffer(b"".join(_mha_inflate(path, fields, part, share, len(parts)) for part in parts), dtype)
    else:
        count = math.prod(dims) * channels // len(parts)
        data = np.concatenate([np.fromfile(f, dtype=dtype, count=count, offset=offset) for f, offset in parts])
    shape = dims[::-1] + ([channels] if channels > 1 else [])
    return data.reshape(shape), _mha_meta(fields)


def _mha_inflate(path: Path, fields: dict, part: tuple[Path, int], need: int, nparts: int) -> bytes:
    """The ``need`` voxel bytes of one compressed data file of ``nparts``: one whole zlib (or gzip) stream from the
    part's offset to the end of the file (a wrong DimSize had been numpy's "cannot reshape array of size ...")."""
    datafile, offset = part
    with open(datafile, "rb") as fh:
        fh.seek(offset)
        blob = _decompress_whole(path, fh.read(), "zlib")
    if len(blob) != need:
        of, share = (f" of {datafile.name}", "its slice of ") if nparts > 1 else ("", "")
        what = f"{share}DimSize {fields['dimsize']} {fields['elementtype']} needs {need}"
        raise _fail(path, f"decompressed data{of} have {len(blob)} bytes but {what}")
    return blob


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
