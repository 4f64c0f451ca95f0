"""Fuzz findings in the volume readers (third round): compressed streams checked alike in every format, the NIfTI
geometry without a transform, compressed MetaImage sizes, legacy VTK files without SPACING or ORIGIN lines, and
paths that are no readable file. Each test names what the old code did."""

from __future__ import annotations

import gzip
import os
import struct
import zlib

import numpy as np
import pytest
from support import refused

import warpvh.io as wio
from warpvh.io import VolumeFormatError, read_volume

pytestmark = pytest.mark.filterwarnings("error")  # readers must be warning-free

RAMP = np.arange(24, dtype=np.uint8)  # a 4x3x2 volume, value = index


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


# ------------------------------------------------------------------------------------------------ fuzz, round 3

NRRD_HEAD = "NRRD0004\ntype: uint16\nencoding: raw\ndimension: 3\nsizes: 4 3 2\n"


@pytest.mark.parametrize(
    "fields, message",
    [
        # pynrrd took these for custom fields, their values dropped: spacing 1, origin 0, little-endian
        ("Spacings: 2 2 2\nendian: little\n", r"field 'Spacings' must be spelled 'spacings' \(lower case\)"),
        ("Endian: big\n", r"field 'Endian' must be spelled 'endian'"),
        ("space: RAS\nSpace Origin: (1,2,3)\nendian: little\n", r"field 'Space Origin' must be spelled 'space origin'"),
    ],
    ids=["Spacings", "Endian", "Space_Origin"],
)
def test_nrrd_field_names_lower_case(tmp_path, fields, message):
    path = tmp_path / "c.nrrd"
    path.write_bytes((NRRD_HEAD + fields + "\n").encode() + np.arange(24, dtype=">u2").tobytes())
    refused(path, message)


def test_nrrd_key_values_bom_and_folder_data_file(tmp_path):
    """Key/value pairs (':=') are free text; a byte order mark before the magic had skipped the header checks and
    read attached data 3 bytes early ("the data hold 27 values"); a data file that is a folder had been "malformed
    NRRD: [Errno 21] Is a directory"."""
    head = NRRD_HEAD + "endian: big\nSpacings:=note\n"
    (tmp_path / "kv.nrrd").write_bytes((head + "\n").encode() + np.arange(24, dtype=">u2").tobytes())
    np.testing.assert_array_equal(read_volume(tmp_path / "kv.nrrd").data.ravel(), np.arange(24))
    (tmp_path / "bom.nrrd").write_bytes(b"\xef\xbb\xbf" + (tmp_path / "kv.nrrd").read_bytes())
    refused(tmp_path / "bom.nrrd", r"a byte order mark \(BOM\) precedes the NRRD magic")
    (tmp_path / "d.raw").mkdir()
    (tmp_path / "d.nhdr").write_text(NRRD_HEAD + "endian: big\ndata file: d.raw\n")
    refused(tmp_path / "d.nhdr", r"data file 'd\.raw' is a folder")


@pytest.mark.parametrize(
    "old, new, message",
    [
        ('Spacing="1 1 1"', 'spacing="2 2 2"', r"ImageData attribute 'spacing' must be spelled 'Spacing'"),
        ('byte_order="LittleEndian"', 'Byte_Order="BigEndian"', r"VTKFile attribute 'Byte_Order' must be spelled"),
    ],
    ids=["spacing", "byte_order"],
)
def test_vti_attribute_names_case_sensitive(tmp_path, vtk_reader, old, new, message):
    """Both readers, VTK too, had ignored the attribute: spacing 1, little-endian values."""
    text = (
        '<VTKFile type="ImageData" version="0.1" byte_order="LittleEndian"><ImageData WholeExtent="0 3 0 2 0 1" '
        'Origin="0 0 0" Spacing="1 1 1"><Piece Extent="0 3 0 2 0 1"><PointData Scalars="v"><DataArray type="UInt8" '
        'Name="v" format="ascii">' + " ".join(map(str, range(24))) + "</DataArray></PointData></Piece></ImageData>"
        "</VTKFile>"
    )
    (tmp_path / "a.vti").write_text(text.replace(old, new))
    refused(tmp_path / "a.vti", message)


@pytest.mark.parametrize(
    "lines, message",
    [
        ("DIMENSIONS 4 3 2.5\n", r"DIMENSIONS must be 3 positive integers, got '4 3 2\.5'"),  # "invalid literal"
        ("DIMENSIONS 4 3 2 1\n", r"DIMENSIONS must be 3 positive integers, got '4 3 2 1'"),  # "too many values"
    ],
    ids=["float", "four"],
)
def test_legacy_vtk_dimensions_are_integers(tmp_path, vtk_reader, lines, message):
    path = legacy(tmp_path / "d.vtk", "SPACING 1 1 1\nORIGIN 0 0 0\n")
    path.write_text(path.read_text().replace("DIMENSIONS 4 3 2\n", lines))
    refused(path, message)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t: t.replace("DATASET STRUCTURED_POINTS\n", ""), r"not a legacy VTK STRUCTURED_POINTS file \(no"),
        (lambda t: t.replace("POINT_DATA 24\n", "").replace("DIMENSIONS", "POINT_DATA 24\nDIMENSIONS"),
         r"malformed legacy VTK header: DIMENSIONS after POINT_DATA"),
    ],
    ids=["no_dataset", "point_data_first"],
)  # fmt: skip
def test_legacy_vtk_line_order(tmp_path, vtk_reader, edit, message):
    """The built-in reader had read files VTK refuses: no DATASET line first ("not a legacy VTK STRUCTURED_POINTS
    file"), POINT_DATA before DIMENSIONS ("Number of points don't match data values!")."""
    path = legacy(tmp_path / "o.vtk", "SPACING 1 1 1\nORIGIN 0 0 0\n")
    path.write_text(edit(path.read_text()))
    refused(path, message)


def test_raw_sidecar_not_a_file_or_misspelled(tmp_path):
    """A sidecar that is a folder or a broken link, or a key in other letter case, had been ignored: the volume
    read with spacing 1. A byte order mark had been "Unexpected UTF-8 BOM"."""
    for stem in ("dir", "link", "case", "bom"):
        (tmp_path / f"{stem}_4x3x2_uint8.raw").write_bytes(RAMP.tobytes())
    (tmp_path / "dir_4x3x2_uint8.json").mkdir()
    (tmp_path / "link_4x3x2_uint8.json").symlink_to(tmp_path / "gone.json")
    (tmp_path / "case_4x3x2_uint8.json").write_text('{"Spacing_XYZ": [2, 2, 2]}')
    (tmp_path / "bom_4x3x2_uint8.json").write_bytes(b'\xef\xbb\xbf{"spacing_xyz": [2, 3, 4]}')
    for stem, what in [("dir", "a folder"), ("link", "a broken link")]:
        with pytest.raises(VolumeFormatError, match=rf"^{stem}_4x3x2_uint8\.json: the JSON sidecar of .* is {what}$"):
            read_volume(tmp_path / f"{stem}_4x3x2_uint8.raw")
    with pytest.raises(VolumeFormatError, match=r"key 'Spacing_XYZ' must be spelled 'spacing_xyz'"):
        read_volume(tmp_path / "case_4x3x2_uint8.raw")
    assert read_volume(tmp_path / "bom_4x3x2_uint8.raw").spacing == (2.0, 3.0, 4.0)
    (tmp_path / "zero_4x0x2_uint8.raw").write_bytes(RAMP.tobytes())  # had been "file has 24 bytes but ... needs 0"
    refused(tmp_path / "zero_4x0x2_uint8.raw", r"dims 4x0x2 must be positive")


def test_metaimage_byte_order_mark_skipped(tmp_path):
    """A byte order mark before the first key had made it unknown: "the header has no NDims"."""
    pytest.importorskip("metaimageio")
    head = b"NDims = 3\nDimSize = 4 3 2\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n"
    (tmp_path / "b.mha").write_bytes(b"\xef\xbb\xbf" + head + RAMP.tobytes())
    np.testing.assert_array_equal(read_volume(tmp_path / "b.mha").data.ravel(), RAMP)


def test_nifti_dim0_and_big_endian(tmp_path):
    """dim[0] outside 1 to 7 had been "sizeof_hdr is 1543569408" (nibabel tells the byte order by dim[0]); a
    big-endian file reads as it should."""
    nib = pytest.importorskip("nibabel")
    blob = bytearray(nii_bytes())
    blob[40:42] = struct.pack("<h", 9)
    (tmp_path / "d.nii").write_bytes(bytes(blob))
    refused(tmp_path / "d.nii", r"dim\[0\] is 9, not a number of dimensions \(1 to 7\)")
    header = nib.Nifti1Header(endianness=">")
    img = nib.Nifti1Image(np.arange(24, dtype=">i2").reshape(2, 3, 4).T, np.diag([1.0, 2, 3, 1]), header)
    (tmp_path / "be.nii.gz").write_bytes(gzip.compress(img.to_bytes()))
    vol = read_volume(tmp_path / "be.nii.gz")
    np.testing.assert_array_equal(vol.data.ravel(), np.arange(24))
    assert vol.spacing == (1.0, 2.0, 3.0)


@pytest.mark.parametrize("code, message", [(999, r"datatype 999 is not a NIfTI data type"),
                                           (32, r"datatype 32 \(complex64\) is not supported")])  # fmt: skip
def test_nifti_datatype_checked(tmp_path, code, message):
    """An unknown datatype had been a KeyError traceback (after the header checks moved before nibabel's load), a
    complex one "file has 376 bytes but ... complex64 needs 544"."""
    blob = bytearray(nii_bytes())
    blob[70:72] = struct.pack("<h", code)
    (tmp_path / "t.nii").write_bytes(bytes(blob))
    refused(tmp_path / "t.nii", message)


def test_tiff_size_checked_before_allocating(tmp_path, monkeypatch):
    """A TIFF header claiming a huge image had been allocated by tifffile first (then "failed to read ...")."""
    tifffile = pytest.importorskip("tifffile")
    tifffile.imwrite(tmp_path / "t.tif", RAMP.reshape(2, 3, 4))
    blob = bytearray((tmp_path / "t.tif").read_bytes())
    with tifffile.TiffFile(tmp_path / "t.tif") as tif:
        tags = tif.pages[0].tags
        for name in ("ImageWidth", "ImageLength"):
            fmt = "<H" if tags[name].dtype == 3 else "<I"
            blob[tags[name].valueoffset : tags[name].valueoffset + struct.calcsize(fmt)] = struct.pack(fmt, 1000)
    (tmp_path / "big.tif").write_bytes(bytes(blob))
    monkeypatch.setattr(wio._common, "_memory_bytes", lambda: 100_000)
    refused(tmp_path / "big.tif", r"an image of shape 1000 x 1000 x 4 needs .* more than this machine's memory")


def test_broken_link_and_unreadable_file(tmp_path, monkeypatch):
    """A broken symbolic link says so. A file we may not read is a PermissionError naming it (checked with
    os.access, replaced here: the tests may run as root, who may read anything)."""
    (tmp_path / "l.nrrd").symlink_to(tmp_path / "gone.nrrd")
    with pytest.raises(FileNotFoundError, match=r"l\.nrrd: no such file \(a broken link to .*gone\.nrrd\)"):
        read_volume(tmp_path / "l.nrrd")
    (tmp_path / "v.npy").write_bytes(b"x")
    monkeypatch.setattr(wio.os, "access", lambda path, mode: False)
    with pytest.raises(PermissionError, match=r"v\.npy: not readable \(permission denied\)"):
        read_volume(tmp_path / "v.npy")


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root may read files of mode 000")
def test_unreadable_data_files(tmp_path):
    """A detached data file we may not read had been 'malformed NRRD: [Errno 13] Permission denied'."""
    (tmp_path / "d.raw").write_bytes(RAMP.tobytes())
    (tmp_path / "d.nhdr").write_text(
        "NRRD0004\ntype: uint8\nencoding: raw\ndimension: 3\nsizes: 4 3 2\ndata file: d.raw\n"
    )
    (tmp_path / "v.npy").write_bytes(b"x")
    os.chmod(tmp_path / "d.raw", 0)
    os.chmod(tmp_path / "v.npy", 0)
    with pytest.raises(PermissionError, match=r"d\.nhdr: data file not readable \(permission denied\)"):
        read_volume(tmp_path / "d.nhdr")
    with pytest.raises(PermissionError, match=r"v\.npy: not readable"):
        read_volume(tmp_path / "v.npy")


@pytest.mark.parametrize("command", ["info", "histogram"])
def test_cli_one_line_errors(tmp_path, command):
    """The CLI prints one 'Error:' line naming the file and exits 1 for this round's files (the first two had been
    read, with spacing 1)."""
    from click.testing import CliRunner
    from warpvh.cli.main import cli

    (tmp_path / "c.nrrd").write_bytes((NRRD_HEAD + "Spacings: 2 2 2\nendian: little\n\n").encode() + bytes(48))
    (tmp_path / "v_4x3x2_uint8.raw").write_bytes(RAMP.tobytes())
    (tmp_path / "v_4x3x2_uint8.json").mkdir()
    legacy(tmp_path / "s.vtk", "ORIGIN 0 0 0\n")
    zmha(tmp_path / "z.mha", zlib.compress(RAMP.tobytes()), dims="4 3 3")
    (tmp_path / "l.nrrd").symlink_to(tmp_path / "gone.nrrd")
    output = ["-t", "ct-bone", "-o", str(tmp_path / "out.npz")] if command == "histogram" else []
    for name, words in [
        ("c.nrrd", "field 'Spacings'"),
        ("v_4x3x2_uint8.raw", "v_4x3x2_uint8.json: the JSON sidecar"),
        ("s.vtk", "s.vtk: no SPACING (or ASPECT_RATIO) line"),
        ("z.mha", "z.mha: decompressed data have 24 bytes"),
        ("l.nrrd", "l.nrrd: no such file (a broken link"),
    ]:
        result = CliRunner().invoke(cli, [command, str(tmp_path / name), *output], catch_exceptions=False)
        lines = [line for line in result.stderr.splitlines() if line.strip() and not line.startswith("Warp")]
        assert result.exit_code == 1 and len(lines) == 1 and words in lines[0], (name, lines)
    assert not (tmp_path / "out.npz").exists()
