"""NIfTI reader (``.nii``, ``.nii.gz``) through nibabel (the ``io`` extra), refusing the headers nibabel
would fix or misread without a word.

Geometry follows the NIfTI-1 standard: the sform when sform_code > 0, else the qform when qform_code > 0, else
(both codes 0, the standard's method 1) the pixdim voxel sizes with the origin at 0 and the grid axes along the
world axes. nibabel gives the last case ANALYZE's affine instead (x flipped, origin in the middle of the grid).
``meta["transform"]`` says which one was used: ``"sform"``, ``"qform"`` or ``"pixdim"``."""

from __future__ import annotations

import io
import math
import struct
from pathlib import Path

import numpy as np

from warpvh.io._common import (
    VolumeFormatError,
    _bare_stem,
    _decompress_whole,
    _ext,
    _fail,
    _make_volume,
    _need,
    _one_line,
    _orientation,
    _quiet,
)
from warpvh.volume import Volume


def _read_nifti(path: Path, args: dict) -> Volume:
    import zlib

    nib = _need("nibabel", "io", path)
    from nibabel.spatialimages import HeaderDataError

    try:
        with _quiet("nibabel.global"):  # it prints the header problems it fixes on stderr
            # .nii.gz: whole gzip streams only, as for NRRD (nibabel took a stream cut in its trailer, or followed
            # by other bytes or streams, and called a cut one "Cannot work out file type")
            blob = _decompress_whole(path, path.read_bytes(), "gzip") if _ext(path) == ".nii.gz" else None
            klass, raw = _nifti_header(path, nib, blob)
            _nifti_check_header(path, nib, raw, path.stat().st_size if blob is None else len(blob))
            img = klass.from_filename(str(path)) if blob is None else klass.from_bytes(blob)
            data = np.asanyarray(img.dataobj)  # keeps the stored dtype unless a scale slope is set
            affine = np.asarray(img.affine, dtype=np.float64)
    except VolumeFormatError:
        raise
    except (OSError, EOFError, zlib.error, ValueError, nib.filebasedimages.ImageFileError, HeaderDataError) as exc:
        raise _fail(path, f"unreadable NIfTI: {_one_line(exc)}") from None
    while data.ndim > 3 and data.shape[-1] == 1:
        data = data[..., 0]
    if data.ndim == 3:
        data = np.ascontiguousarray(data.transpose(2, 1, 0))  # (x, y, z) -> [z, y, x]
    elif data.ndim == 4:
        raise _fail(path, f"a 4D NIfTI with {data.shape[3]} time points (or components); only 3D volumes are supported")
    geometry, transform = _nifti_geometry(raw, affine)
    return _make_volume(path, "nifti", data, geometry, args, _bare_stem(path), transform=transform)


def _nifti_header(path: Path, nib, blob: bytes | None):
    """(image class, header as stored: nibabel's ``img.header`` is fixed); NIfTI-2 when sizeof_hdr says 540."""
    with open(path, "rb") if blob is None else io.BytesIO(blob) as fh:
        head = fh.read(4)
        fh.seek(0)
        klass = nib.Nifti2Image if head in (struct.pack("<i", 540), struct.pack(">i", 540)) else nib.Nifti1Image
        raw = klass.header_class.from_fileobj(fh, check=False)
    size = klass.header_class.sizeof_hdr
    if int(raw["sizeof_hdr"]) != size and head in (struct.pack("<i", size), struct.pack(">i", size)):
        # nibabel tells the byte order by dim[0] (1 to 7): it read this header swapped ("sizeof_hdr is 1543569408")
        raise _fail(path, f"dim[0] is {int(raw['dim'][0].byteswap())}, not a number of dimensions (1 to 7)")
    return klass, raw


def _nifti_geometry(raw, affine: np.ndarray) -> tuple[dict, str]:
    """Spacing, origin and orientation, and the transform they come from: nibabel's affine (sform, else qform),
    or method 1 of the standard when both codes are 0 (nibabel's ANALYZE affine flips x and centres the grid)."""
    if int(raw["sform_code"]) == 0 and int(raw["qform_code"]) == 0:
        pixdim = np.asarray(raw["pixdim"][1:4], dtype=np.float64)
        return {
            "spacing": tuple(float(v) for v in pixdim),
            "origin": (0.0, 0.0, 0.0),
            "orientation": np.eye(3).tolist(),
        }, "pixdim"
    geometry = {
        "spacing": tuple(float(v) for v in np.linalg.norm(affine[:3, :3], axis=0)),
        "origin": tuple(float(v) for v in affine[:3, 3]),
        "orientation": _orientation(affine[:3, :3].T),
    }
    return geometry, "sform" if int(raw["sform_code"]) else "qform"


def _nifti_check_header(path: Path, nib, raw, size: int) -> None:
    """Refuse what nibabel would fix or misread without a word: a pair header (.hdr) or a vox_offset inside the
    header (its bytes read as voxels), a wrong sizeof_hdr, unknown transform codes (dropped, changing the
    geometry), zero or non-finite pixdim voxel sizes where the geometry uses them (0 becomes 1), and a file (a
    .nii.gz: its decompressed bytes) of ``size`` bytes that is not vox_offset plus the data (cut or padded)."""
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
    code = int(raw["datatype"])
    if code not in nib.nifti1.data_type_codes.value_set():  # had been a KeyError from nibabel
        raise _fail(path, f"datatype {code} is not a NIfTI data type")
    shape, dtype = raw.get_data_shape(), raw.get_data_dtype()
    if dtype.kind not in "biuf" or dtype.fields:
        label = nib.nifti1.data_type_codes.label[code]
        raise _fail(path, f"datatype {code} ({label}) is not supported: integer or float voxels only")
    if min(shape, default=0) < 1:
        raise _fail(path, f"dim must be positive sizes, got {list(shape)}")
    need = raw.get_data_offset() + math.prod(shape) * dtype.itemsize
    if size != need:
        what = f"vox_offset {offset:g} + {'x'.join(map(str, shape))} {dtype.name}"
        whose = "decompressed data have" if _ext(path) == ".nii.gz" else "file has"
        raise _fail(path, f"{whose} {size} bytes but {what} needs {need}")
