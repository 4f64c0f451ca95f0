"""Fuzz findings in the volume readers (third round): compressed streams checked alike in every format, the NIfTI
geometry without a transform, compressed MetaImage sizes, legacy VTK files without SPACING or ORIGIN lines, and
paths that are no readable file. Each test names what the old code did."""

from __future__ import annotations

import gzip
import struct
from pathlib import Path

import numpy as np
import pytest

import warpvh.io as wio
from warpvh.io import VolumeFormatError, read_volume

pytestmark = pytest.mark.filterwarnings("error")  # readers must be warning-free

RAMP = np.arange(24, dtype=np.uint8)  # a 4x3x2 volume, value = index


def refused(path, message, **kwargs) -> str:
    """Read ``path``, expect a one-line VolumeFormatError that names the file and matches ``message``."""
    with pytest.raises(VolumeFormatError, match=message) as excinfo:
        read_volume(path, **kwargs)
    text = str(excinfo.value)
    assert "\n" not in text and text.startswith(f"{Path(path).name}: "), text
    return text


@pytest.fixture(params=["fallback", "vtk"])
def vtk_reader(request, monkeypatch):
    """Both VTK readers: the built-in one, and VTK itself where installed."""
    if request.param == "vtk":
        pytest.importorskip("vtk")
    else:
        monkeypatch.setattr(wio._vtk, "_import_vtk", lambda: None)
    return request.param


# ------------------------------------------------------------------------------------------------ NIfTI


def nii_bytes(qform: int = 0, sform: int = 2, pixdim=(1.0, 2.0, 3.0), qfac: float = 1.0) -> bytes:
    """A .nii (uint8 4x3x2 ramp, sform diag(1, 2, 3) shifted by (5, 6, 7)) with its codes and pixdim patched."""
    nib = pytest.importorskip("nibabel")
    affine = np.diag([1.0, 2, 3, 1])
    affine[:3, 3] = (5, 6, 7)
    img = nib.Nifti1Image(RAMP.reshape(2, 3, 4).T, affine)
    blob = bytearray(img.to_bytes())
    blob[76:92] = struct.pack("<4f", qfac, *pixdim)
    blob[252:256] = struct.pack("<hh", qform, sform)
    return bytes(blob)


@pytest.mark.parametrize(
    "name, damage, message",
    [
        # bytes after the gzip stream had been read without a word (a second stream too); NRRD refused them already
        ("junk", lambda s: s + b"junk", r"corrupt gzip data after 1 whole stream\(s\)"),
        ("two", lambda s: s + gzip.compress(bytes(26)), r"have 402 bytes but vox_offset 352 \+ 4x3x2 uint8 needs 376"),
        # a stream cut in its trailer (every voxel there) had been "Cannot work out file type"
        ("cut", lambda s: s[:-1], r"truncated gzip data: the stream ends before its end marker"),
    ],
    ids=["junk", "two", "cut"],
)
def test_nii_gz_whole_stream_only(tmp_path, name, damage, message):
    (tmp_path / f"{name}.nii.gz").write_bytes(damage(gzip.compress(nii_bytes())))
    refused(tmp_path / f"{name}.nii.gz", message)


def test_nii_gz_padded_image_and_zero_padding(tmp_path):
    """Image data longer than the header says (inside the stream) had been read without a word, as for a .nii;
    zero bytes after the stream are padding, as gzip takes them (and NRRD)."""
    (tmp_path / "long.nii.gz").write_bytes(gzip.compress(nii_bytes() + b"\0\0"))
    refused(tmp_path / "long.nii.gz", r"decompressed data have 378 bytes but vox_offset 352 \+ 4x3x2 uint8 needs 376")
    (tmp_path / "pad.nii.gz").write_bytes(gzip.compress(nii_bytes()) + bytes(8))
    vol = read_volume(tmp_path / "pad.nii.gz")
    np.testing.assert_array_equal(vol.data.ravel(), RAMP)
    assert (vol.spacing, vol.origin, vol.meta["transform"]) == ((1.0, 2.0, 3.0), (5.0, 6.0, 7.0), "sform")


@pytest.mark.parametrize("ext", [".nii", ".nii.gz"])
def test_nifti_without_transform_is_method_1(tmp_path, ext):
    """qform_code and sform_code 0: the NIfTI-1 standard's method 1 (x = pixdim[1] i, ..., no origin, no rotation).
    nibabel's ANALYZE affine had been used: x flipped and the origin at the grid's centre, (2.25, -2, -1.5) here."""
    blob = nii_bytes(qform=0, sform=0, pixdim=(1.5, 2.0, 3.0), qfac=-1.0)
    path = tmp_path / f"zero{ext}"
    path.write_bytes(gzip.compress(blob) if ext == ".nii.gz" else blob)
    vol = read_volume(path)
    np.testing.assert_array_equal(vol.data.ravel(), RAMP)
    assert (vol.spacing, vol.origin) == ((1.5, 2.0, 3.0), (0.0, 0.0, 0.0))
    assert (vol.meta["orientation"], vol.meta["transform"]) == (np.eye(3).tolist(), "pixdim")


def test_nifti_transform_in_meta(tmp_path):
    """sform first, then qform: the one used is named."""
    (tmp_path / "s.nii").write_bytes(nii_bytes(qform=1, sform=2))
    (tmp_path / "q.nii").write_bytes(nii_bytes(qform=1, sform=0))
    assert read_volume(tmp_path / "s.nii").meta["transform"] == "sform"
    vol = read_volume(tmp_path / "q.nii")  # the qform nibabel wrote: the same affine
    assert (vol.spacing, vol.origin, vol.meta["transform"]) == ((1.0, 2.0, 3.0), (5.0, 6.0, 7.0), "qform")
