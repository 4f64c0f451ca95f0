"""NIfTI reader (``.nii``, ``.nii.gz``) through nibabel (the ``io`` extra), refusing the headers nibabel
would fix or misread without a word."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from warpvh.io._common import (
    VolumeFormatError,
    _bare_stem,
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
            img = nib.load(str(path))
            _nifti_check_header(path, nib, img)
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
