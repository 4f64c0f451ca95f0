"""Fuzz findings in the volume readers (third round): compressed streams checked alike in every format, the NIfTI
geometry without a transform, compressed MetaImage sizes, legacy VTK files without SPACING or ORIGIN lines, and
paths that are no readable file. Each test names what the old code did."""

from __future__ import annotations

import gzip
import struct
import zlib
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


# ------------------------------------------------------------------------------------------------ MetaImage

MHA_HEAD = "ObjectType = Image\nNDims = 3\nDimSize = {dims}\nElementType = MET_UCHAR\nCompressedData = True\n"


def zmha(path, stream: bytes, dims="4 3 2", size: int | None = -1, datafile="LOCAL"):
    """A compressed MetaImage; ``size``: CompressedDataSize (-1: the stream's length, None: no such line)."""
    head = MHA_HEAD.format(dims=dims)
    if size is not None:
        head += f"CompressedDataSize = {len(stream) if size == -1 else size}\n"
    head = (head + f"ElementDataFile = {datafile}\n").encode()
    if datafile in ("LOCAL", "LIST"):  # LIST: ``stream`` holds the file names
        path.write_bytes(head + stream)
    else:
        path.write_bytes(head)
        (path.parent / datafile).write_bytes(stream)
    return path


@pytest.mark.parametrize(
    "dims, tail, size, datafile, message",
    [
        # numpy's "cannot reshape array of size 24 into shape (3,3,4)"
        ("4 3 3", b"", -1, "LOCAL", r"decompressed data have 24 bytes but DimSize 4 3 3 MET_UCHAR needs 36"),
        ("4 3 1", b"", -1, "LOCAL", r"decompressed data have 24 bytes but DimSize 4 3 1 MET_UCHAR needs 12"),
        ("4 4 2", b"", -1, "d.zraw", r"decompressed data have 24 bytes but DimSize 4 4 2 MET_UCHAR needs 32"),
        # bytes after CompressedDataSize, or after the stream, had been ignored; a larger size too
        ("4 3 2", b"junk", 0, "LOCAL", r"followed by 36 bytes after HeaderSize 0 but CompressedDataSize is 32"),
        ("4 3 2", b"", 35, "LOCAL", r"followed by 32 bytes after HeaderSize 0 but CompressedDataSize is 35"),
        ("4 3 2", b"", 29, "d.zraw", r"d\.zraw holds 32 bytes after HeaderSize 0 but CompressedDataSize is 29"),
        ("4 3 2", b"junk", None, "LOCAL", r"corrupt zlib data after 1 whole stream"),
        ("4 3 2", -3, None, "LOCAL", r"truncated zlib data"),
    ],
    ids=["dims_more", "dims_less", "dims_detached", "junk", "size_more", "size_less", "junk_no_size", "cut"],
)
def test_compressed_metaimage_sizes_checked(tmp_path, dims, tail, size, datafile, message):
    pytest.importorskip("metaimageio")
    stream = zlib.compress(RAMP.tobytes())
    size = len(stream) if size == 0 else size
    stream = stream[:tail] if isinstance(tail, int) else stream + tail
    refused(zmha(tmp_path / "z.mhd", stream, dims, size, datafile), message)


def test_compressed_metaimage_read(tmp_path):
    """A gzip stream (MetaIO takes both headers; metaimageio had said "incorrect header check"), no
    CompressedDataSize (the rest of the file, as ITK reads it; metaimageio had refused it), and metaimageio's own
    compressed files."""
    mio = pytest.importorskip("metaimageio")
    for name, stream, size in [("gz.mha", gzip.compress(RAMP.tobytes()), -1), ("nosize.mha", None, None)]:
        path = zmha(tmp_path / name, stream or zlib.compress(RAMP.tobytes()), size=size)
        np.testing.assert_array_equal(read_volume(path).data.ravel(), RAMP)
    data = np.arange(60, dtype=np.int16).reshape(3, 4, 5) * 37 - 500
    for ext in (".mha", ".mhd"):
        mio.write(tmp_path / f"w{ext}", data, CompressedData=True, ElementSpacing=[0.5, 1, 2], Offset=[1, 2, 3])
        vol = read_volume(tmp_path / f"w{ext}")
        np.testing.assert_array_equal(vol.data, data)
        assert (vol.spacing, vol.origin) == ((0.5, 1.0, 2.0), (1.0, 2.0, 3.0))


def test_compressed_metaimage_slice_files(tmp_path):
    """One stream per slice file, each checked like one data file."""
    pytest.importorskip("metaimageio")
    for z in range(2):
        (tmp_path / f"s{z}.zraw").write_bytes(zlib.compress(RAMP[12 * z : 12 * z + 12].tobytes()))
    (tmp_path / "long.zraw").write_bytes(zlib.compress(bytes(13)))
    vol = read_volume(zmha(tmp_path / "list.mhd", b"s0.zraw\ns1.zraw\n", size=40, datafile="LIST"))
    np.testing.assert_array_equal(vol.data.ravel(), RAMP)
    path = zmha(tmp_path / "long.mhd", b"s0.zraw\nlong.zraw\n", size=None, datafile="LIST")
    refused(path, r"decompressed data of long\.zraw have 13 bytes but its slice of DimSize 4 3 2 MET_UCHAR needs 12")


# ------------------------------------------------------------------------------------------------ VTK legacy

LEGACY = "# vtk DataFile Version 3.0\nt\nASCII\nDATASET STRUCTURED_POINTS\nDIMENSIONS 4 3 2\n{lines}POINT_DATA 24\n"


def legacy(path, lines: str):
    values = " ".join(str(i) for i in range(24))
    path.write_text(LEGACY.format(lines=lines) + f"SCALARS v float 1\nLOOKUP_TABLE default\n{values}\n")
    return path


@pytest.mark.parametrize(
    "lines, message",
    [
        ("ORIGIN 1 2 3\n", r"no SPACING \(or ASPECT_RATIO\) line: .* pass spacing= \(--spacing\) to read it"),
        ("SPACING 2 3 4\n", r"no ORIGIN line: .* pass origin= \(--origin\) to read it"),
        (
            "",
            r"no SPACING \(or ASPECT_RATIO\) and no ORIGIN line: .* pass spacing= and origin= \(--spacing, --origin\)",
        ),
        # VTK had said "Error reading spacing!", "Unrecognized keyword: 1"
        ("SPACING 1 1\nORIGIN 0 0 0\n", r"SPACING must be 3 finite numbers, got '1 1'"),
        ("SPACING 1 1 1 1\nORIGIN 0 0 0\n", r"SPACING must be 3 finite numbers, got '1 1 1 1'"),
        ("SPACING 1 1 1\nORIGIN 0 nan 0\n", r"ORIGIN must be 3 finite numbers, got '0 nan 0'"),
    ],
    ids=["no_spacing", "no_origin", "neither", "spacing_2", "spacing_4", "origin_nan"],
)
def test_legacy_vtk_geometry_lines(tmp_path, vtk_reader, lines, message):
    """Without a SPACING or ORIGIN line the built-in reader had taken 1 and 0 without a word, VTK refused the file
    ("Not all meta data was read from the file"): both refuse it now, in the same words."""
    refused(legacy(tmp_path / "g.vtk", lines), message)


def test_legacy_vtk_missing_geometry_given_by_the_caller(tmp_path, vtk_reader):
    path = legacy(tmp_path / "g.vtk", "ORIGIN 1 2 3\n")
    vol = read_volume(path, spacing=(2, 3, 4))
    np.testing.assert_array_equal(vol.data.ravel(), np.arange(24))
    assert (vol.spacing, vol.origin) == ((2.0, 3.0, 4.0), (1.0, 2.0, 3.0))
    vol = read_volume(legacy(tmp_path / "n.vtk", ""), spacing=2, origin=(0, 0, 1))
    assert (vol.spacing, vol.origin) == ((2.0, 2.0, 2.0), (0.0, 0.0, 1.0))
    refused(tmp_path / "n.vtk", r"no ORIGIN line", spacing=2)
