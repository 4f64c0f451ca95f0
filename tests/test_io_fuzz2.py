"""Fuzz findings in the volume readers (second round): tiny malformed files that had been read as a wrong volume
without a word, or had raised a traceback. Each test names what the old code did."""

from __future__ import annotations

import bz2
import gzip
import os
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
from support import refused

import warpvh.io as wio
from warpvh.io import VolumeFormatError, read_volume

pytestmark = pytest.mark.filterwarnings("error")  # readers must be warning-free

HERE = Path(__file__).resolve().parent
SHARED = Path(os.environ.get("WARPVH_SHARED_DATA", HERE.parent.parent / "shared" / "data"))
RAMP = np.arange(24, dtype=np.uint8)  # a 4x3x2 volume, value = index


@pytest.fixture
def no_vtk(monkeypatch):
    monkeypatch.setattr(wio._vtk, "_import_vtk", lambda: None)


# ------------------------------------------------------------------------------------------------ NRRD


def nrrd(path, fields: str, data: bytes = RAMP.tobytes(), encoding: str = "raw", type_: str = "uint8"):
    head = f"NRRD0004\ntype: {type_}\nencoding: {encoding}\ndimension: 3\nsizes: 4 3 2\n"
    path.write_bytes((head + (fields + "\n" if fields else "") + "\n").encode() + data)
    return path


NRRD_CASES = ("partial", "ascii300", "ascii_neg", "gz_cut", "gz_junk", "bz2_cut", "gz_long", "short", "colon", "block")


@pytest.mark.parametrize(
    "case, fields, data, encoding, message",
    [
        # a partial value after the last one was ignored (whole extra values were an error)
        ("partial", "endian: little", bytes(49), "raw", r"followed by 49 bytes after byte skip 0 but sizes 4 3 2"),
        # ASCII integers out of range wrapped: 300 -> 44, -1 -> 255
        ("ascii300", "", b"300 " * 24, "ascii", r"ASCII value 300 does not fit type uint8"),
        ("ascii_neg", "", b"-1 " * 24, "ascii", r"ASCII value -1 does not fit type uint8"),
        # a gzip stream cut short (here: in its 8-byte trailer, every voxel present) was read without a word
        ("gz_cut", "", gzip.compress(RAMP.tobytes())[:-1], "gzip", r"truncated gzip data"),
        ("gz_junk", "", gzip.compress(RAMP.tobytes()) + b"junk", "gzip", r"corrupt gzip data after 1 whole stream"),
        ("bz2_cut", "", bz2.compress(RAMP.tobytes())[:-2], "bzip2", r"truncated bzip2 data"),
        ("gz_long", "", gzip.compress(bytes(25)), "gzip", r"decompressed data have 25 bytes .* needs 24"),
        # riddles reworded: "Size of the data does not equal the product of all the dimensions: 24-23=1"
        ("short", "", bytes(23), "raw", r"malformed NRRD: the data hold 23 values, the sizes need 24"),
        ("colon", "type uint8", b"", "raw", r"malformed NRRD: header line 6 is not 'field: value'"),
        # "negative dimensions are not allowed"
        ("block", "block size: 2", bytes(48), "raw", r"type block .* is not supported"),
    ],
    ids=NRRD_CASES,
)
def test_nrrd_data_checked(tmp_path, case, fields, data, encoding, message):
    type_ = "block" if case == "block" else "uint16" if case == "partial" else "uint8"
    refused(nrrd(tmp_path / f"{case}.nrrd", fields, data, encoding, type_), message)


def test_nrrd_whole_gzip_streams_read(tmp_path):
    """Concatenated gzip members are one stream (as gzip reads them), zero bytes after it are padding."""
    two = gzip.compress(RAMP[:10].tobytes()) + gzip.compress(RAMP[10:].tobytes()) + bytes(4)
    np.testing.assert_array_equal(read_volume(nrrd(tmp_path / "two.nrrd", "", two, "gzip")).data.ravel(), RAMP)
    skip = gzip.compress(b"ab" + RAMP.tobytes())  # byte skip applies after decompression
    vol = read_volume(nrrd(tmp_path / "skip.nrrd", "byte skip: 2", skip, "gzip"))
    np.testing.assert_array_equal(vol.data.ravel(), RAMP)
    lines = b"a line\n" + gzip.compress(RAMP.tobytes())  # line skip applies before
    vol = read_volume(nrrd(tmp_path / "l.nrrd", "line skip: 1", lines, "gzip"))
    np.testing.assert_array_equal(vol.data.ravel(), RAMP)


@pytest.mark.parametrize("value", ["LIST", "slice%03d.raw 0 1 1"])
def test_nrrd_data_file_lists_and_patterns_refused(tmp_path, value):
    """pynrrd took the pattern as one file name ("data file not found: slice%03d.raw 0 1 1") or failed on the
    listed names ("not enough values to unpack")."""
    path = tmp_path / "d.nhdr"
    path.write_text(f"NRRD0004\ntype: uint8\nencoding: raw\ndimension: 3\nsizes: 4 3 2\ndata file: {value}\na.raw\n")
    refused(path, r"lists and patterns of data files are not supported")


# ------------------------------------------------------------------------------------------------ MetaImage

MHA_HEAD = "ObjectType = Image\nNDims = 3\nDimSize = 4 3 2\nElementType = MET_UCHAR\n"


def mha(path, head: str = MHA_HEAD, data: bytes = RAMP.tobytes(), datafile: str = "LOCAL"):
    path.write_bytes(head.encode() + f"ElementDataFile = {datafile}\n".encode() + data)
    return path


@pytest.mark.parametrize(
    "head, data, message",
    [
        # metaimageio read a header without ElementType as float64: 8 doubles here, no word
        (MHA_HEAD.replace("DimSize = 4 3 2", "DimSize = 2 2 2").replace("ElementType = MET_UCHAR\n", ""), bytes(64),
         r"the header has no ElementType"),
        (MHA_HEAD.replace("NDims = 3\n", ""), RAMP.tobytes(), r"the header has no NDims"),
        # ASCII voxels of the right length were read as bytes ('1', ' ', '2', ...)
        (MHA_HEAD.replace("4 3 2", "2 2 2") + "BinaryData = False\n", b"1 2 3 4 ", r"BinaryData = False \(ASCII"),
        # anything but True was False: little-endian
        (MHA_HEAD + "BinaryDataByteOrderMSB = Yes\n", RAMP.tobytes(), r"BinaryDataByteOrderMSB must be True or False"),
        (MHA_HEAD + "BinaryDataByteOrderMSB = True\nElementByteOrderMSB = False\n", RAMP.tobytes(), r"disagree"),
        # the last of two was used
        (MHA_HEAD + "DimSize = 2 2 2\n", bytes(8), r"DimSize appears more than once"),
        (MHA_HEAD + "ElementSpacing = 1 2\n", RAMP.tobytes(), r"ElementSpacing must be 3 numbers, got '1 2'"),
        (MHA_HEAD + "TransformMatrix = 1 0 0 0 1 0\n", RAMP.tobytes(), r"TransformMatrix must be 9 numbers"),
    ],
    ids=["no_type", "no_ndims", "ascii", "msb_yes", "msb_disagree", "dimsize_twice", "spacing_2", "matrix_6"],
)  # fmt: skip
def test_metaimage_header_checked(tmp_path, head, data, message):
    pytest.importorskip("metaimageio")
    refused(mha(tmp_path / "h.mha", head, data), message)


def test_metaimage_not_a_header(tmp_path):
    pytest.importorskip("metaimageio")
    (tmp_path / "g.mha").write_bytes(b"\x00\xff garbage\n" * 4)  # was "'utf-8' codec can't decode byte 0xff"
    refused(tmp_path / "g.mha", r"not a MetaImage header")


def test_metaimage_non_ascii_header_keeps_its_voxels(tmp_path):
    """metaimageio counted a LOCAL header in characters, not bytes: one 'é' shifted every voxel by a byte."""
    pytest.importorskip("metaimageio")
    vol = read_volume(mha(tmp_path / "c.mha", MHA_HEAD + "Comment = café\n"))
    np.testing.assert_array_equal(vol.data.ravel(), RAMP)


def test_metaimage_slice_files(tmp_path):
    """LIST and pattern data files: one z slice each; too many files (the last ones dropped) or a slice file of
    the wrong size (the extra bytes dropped) had been read without a word; 'LIST 2D' was a missing file."""
    pytest.importorskip("metaimageio")
    for z in range(3):
        (tmp_path / f"s{z}.raw").write_bytes(RAMP[12 * z : 12 * z + 12].tobytes() if z < 2 else bytes(12))
    (tmp_path / "long.raw").write_bytes(bytes(13))
    for datafile, tail in [("LIST", "s0.raw\ns1.raw\n"), ("LIST 2D", "s0.raw\ns1.raw\n"), ("s%d.raw 0 1 1", "")]:
        vol = read_volume(mha(tmp_path / "ok.mhd", MHA_HEAD, tail.encode(), datafile))
        np.testing.assert_array_equal(vol.data.ravel(), RAMP)
    three, long = b"s0.raw\ns1.raw\ns2.raw\n", b"s0.raw\nlong.raw\n"
    refused(mha(tmp_path / "three.mhd", MHA_HEAD, three, "LIST"), r"3 data files for the 2 slices")
    refused(mha(tmp_path / "long.mhd", MHA_HEAD, long, "LIST"), r"long\.raw holds 13 bytes .* needs 12")
    refused(mha(tmp_path / "step.mhd", MHA_HEAD, b"", "s%d.raw 0 1 0"), r"ElementDataFile step must be a positive")


# ------------------------------------------------------------------------------------------------ NIfTI


@pytest.fixture
def nifti(tmp_path):
    """Bytes of a small valid .nii (int16 4x3x2 ramp, sform spacing 1, 2, 3) and a patcher of its header."""
    nib = pytest.importorskip("nibabel")
    img = nib.Nifti1Image(np.arange(24, dtype=np.int16).reshape(2, 3, 4).T, np.diag([1.0, 2, 3, 1]))
    nib.save(img, tmp_path / "ok.nii")
    blob = (tmp_path / "ok.nii").read_bytes()

    def patched(name, offset, fmt, *values, tail=b""):
        out = bytearray(blob)
        out[offset : offset + struct.calcsize(fmt)] = struct.pack(fmt, *values)
        (tmp_path / name).write_bytes(bytes(out) + tail)
        return tmp_path / name

    return blob, patched


@pytest.mark.parametrize(
    "name, offset, fmt, values, tail, message",
    [
        # a .hdr of a pair renamed .nii (magic ni1): its voxels had been read from the header bytes
        ("pair.nii", 344, "<4s", (b"ni1\0",), b"", r"magic b'ni1' is not a single-file NIfTI's"),
        ("padded.nii", 0, "<i", (348,), b"\0\0", r"file has 402 bytes but vox_offset 352 \+ 4x3x2 int16 needs 400"),
        # dim says one slice of a two-slice file: the second was dropped
        ("short_dim.nii", 40, "<4h", (3, 4, 3, 1), b"", r"file has 400 bytes .* 4x3x1 int16 needs 376"),
        # nibabel set an unknown code to 0 (logging it), which changed the geometry
        ("code.nii", 252, "<hh", (99, 99), b"", r"qform_code 99 is not a NIfTI transform code"),
        # with no sform, a zero pixdim became 1 (logged on stderr)
        ("pixdim.nii", 252, "<hh", (0, 0), b"", None),
        ("sizeof.nii", 0, "<i", (999,), b"", r"sizeof_hdr is 999, not 348"),
    ],
    ids=["pair", "padded", "short_dim", "code", "pixdim", "sizeof"],
)
def test_nifti_header_checked(nifti, name, offset, fmt, values, tail, message):
    _, patched = nifti
    path = patched(name, offset, fmt, *values, tail=tail)
    if message is None:  # codes 0: the pixdim voxel sizes count; make one zero
        blob = bytearray(path.read_bytes())
        blob[80:84] = struct.pack("<f", 0.0)
        path.write_bytes(bytes(blob))
        message = r"pixdim voxel sizes must be positive, got \[0\.0"
    refused(path, message)


def test_nifti_reads_without_printing(nifti, tmp_path, caplog):
    """nibabel logged the header problems it fixes to stderr (a second line beside the CLI's one-line error, or
    noise on a good read): here a vox_offset that is not a multiple of 16 (valid, not SPM compatible)."""
    blob, _ = nifti
    out = bytearray(blob[:352]) + bytes(8) + blob[352:]
    out[108:112] = struct.pack("<f", 360.0)
    (tmp_path / "odd.nii").write_bytes(bytes(out))
    vol = read_volume(tmp_path / "odd.nii")
    np.testing.assert_array_equal(vol.data.ravel(), np.arange(24))
    assert [r.getMessage() for r in caplog.records if r.name.startswith("nibabel")] == []


# ------------------------------------------------------------------------------------------------ npy, npz


def test_npy_npz_misnamed_and_padded(tmp_path):
    """A .npz named .npy had raised AttributeError ('NpzFile' object has no attribute 'ndim'), a .npy named .npz
    TypeError (no context manager): tracebacks in the CLI. A header shape smaller than the data read the first
    values and dropped the rest."""
    data = RAMP.reshape(2, 3, 4)
    np.savez(tmp_path / "a.npz", volume=data)
    shutil.copy(tmp_path / "a.npz", tmp_path / "zip.npy")
    refused(tmp_path / "zip.npy", r"this is a \.npz \(zip\) archive, not a \.npy array")
    np.save(tmp_path / "a.npy", data)
    shutil.copy(tmp_path / "a.npy", tmp_path / "npy.npz")
    refused(tmp_path / "npy.npz", r"this is a \.npy array, not a \.npz \(zip\) archive")
    blob = (tmp_path / "a.npy").read_bytes()
    (tmp_path / "small.npy").write_bytes(blob.replace(b"(2, 3, 4)", b"(2, 3, 2)"))
    refused(tmp_path / "small.npy", r"holds 24 bytes after its \.npy header but shape \(2, 3, 2\) uint8 needs 12")
    (tmp_path / "pad.npy").write_bytes(blob + b"\0")
    refused(tmp_path / "pad.npy", r"holds 25 bytes after its \.npy header")


def test_npz_members_checked(tmp_path):
    """A duplicated member name (np.load picked one), a member longer than its header says (its tail dropped), and a
    bool or complex spacing (read as 1.0, or without its imaginary part) had been read without a word."""
    import warnings
    import zipfile

    np.save(tmp_path / "v.npy", RAMP.reshape(2, 3, 4))
    blob = (tmp_path / "v.npy").read_bytes()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zipfile warns about the duplicate name
        with zipfile.ZipFile(tmp_path / "dup.npz", "w") as archive:
            archive.writestr("volume.npy", blob)
            archive.writestr("volume.npy", blob.replace(b"(2, 3, 4)", b"(4, 3, 2)"))
    refused(tmp_path / "dup.npz", r"member 'volume\.npy' appears more than once")
    with zipfile.ZipFile(tmp_path / "long.npz", "w") as archive:
        archive.writestr("volume.npy", blob.replace(b"(2, 3, 4)", b"(2, 3, 2)"))
    refused(tmp_path / "long.npz", r"member 'volume\.npy' holds 24 bytes after its \.npy header")
    for value in ([True, True, True], [1j, 1, 1]):
        np.savez(tmp_path / "s.npz", volume=RAMP.reshape(2, 3, 4), spacing=np.array(value))
        refused(tmp_path / "s.npz", r"'spacing' must hold numbers, got (bool|complex128) values")


# ------------------------------------------------------------------------------------------------ raw


def test_sidecar_duplicate_keys_refused(tmp_path):
    """json keeps the last of two equal keys: spacing 1 then 2 was read as 2 without a word."""
    (tmp_path / "r.raw").write_bytes(RAMP.tobytes())
    (tmp_path / "r.json").write_text('{"dims_xyz": [4, 3, 2], "dtype": "uint8", "spacing_xyz": 1, "spacing_xyz": 2}')
    with pytest.raises(VolumeFormatError, match=r"^r\.json: key 'spacing_xyz' appears more than once"):
        read_volume(tmp_path / "r.raw")


# ------------------------------------------------------------------------------------------------ VTK legacy, VTI

LEGACY = (
    "# vtk DataFile Version 3.0\nt\n{mode}\nDATASET STRUCTURED_POINTS\nDIMENSIONS 4 3 2\nSPACING 1 1 1\n"
    "ORIGIN 0 0 0\n{extra}POINT_DATA 24\nSCALARS v {vtype} 1\nLOOKUP_TABLE default\n"
)


def legacy(path, values: bytes, mode="ASCII", vtype="float", extra=""):
    path.write_bytes(LEGACY.format(mode=mode, vtype=vtype, extra=extra).encode() + values)
    return path


def test_legacy_vtk_last_value_missing(tmp_path, vtk_reader):
    """VTK read an ASCII file missing its last value (no newline at the end) without a message, the voxel taken
    from uninitialised memory (9.8e-45 here); the file is checked with the built-in reader first."""
    text = " ".join(str(i) for i in range(23))  # 23 of 24, no trailing newline
    refused(legacy(tmp_path / "cut.vtk", text.encode()), r"truncated: 23 of 24 float values present")


@pytest.mark.parametrize("value, message", [("300", r"300 out of bounds for uint8"), ("5.5", r"'5\.5'")])
def test_legacy_vtk_ascii_values_fit_their_type(tmp_path, vtk_reader, value, message):
    """unsigned_char 300 had been read as 44 by both readers, 5.5 as 5 by the built-in one."""
    text = " ".join([value] + [str(i) for i in range(1, 24)]) + "\n"
    path = legacy(tmp_path / "u.vtk", text.encode(), vtype="unsigned_char")
    refused(path, rf"bad ASCII unsigned_char value.*{message}")


def test_legacy_vtk_header_checked(tmp_path, no_vtk):
    """SPACING twice (or SPACING and ASPECT_RATIO) took the last one (VTK refuses it); a lower-case lookup_table
    line had been read as a value ("bad ASCII value")."""
    values = (" ".join(str(i) for i in range(24)) + "\n").encode()
    refused(legacy(tmp_path / "two.vtk", values, extra="SPACING 2 2 2\n"), r"SPACING \(or ASPECT_RATIO\) given twice")
    refused(legacy(tmp_path / "ar.vtk", values, extra="ASPECT_RATIO 2 2 2\n"), r"SPACING \(or ASPECT_RATIO\) given")
    path = tmp_path / "low.vtk"
    path.write_bytes(legacy(tmp_path / "low.vtk", values).read_bytes().replace(b"LOOKUP_TABLE", b"lookup_table"))
    np.testing.assert_array_equal(read_volume(path).data.ravel(), np.arange(24))


def test_legacy_vtk_check_leaves_vtk_its_files(tmp_path):
    """The built-in check before VTK must not refuse what VTK reads: SCALARS after VECTORS, type bit."""
    pytest.importorskip("vtk")
    vectors = b"VECTORS w float\n" + b"1 0 0 " * 24 + b"\n"
    path = legacy(tmp_path / "vec.vtk", (" ".join(str(i) for i in range(24)) + "\n").encode(), extra="")
    path.write_bytes(path.read_bytes().replace(b"SCALARS", vectors + b"SCALARS"))
    np.testing.assert_array_equal(read_volume(path).data.ravel(), np.arange(24))
    vol = read_volume(legacy(tmp_path / "bit.vtk", b"1 0 " * 12 + b"\n", vtype="bit"))
    np.testing.assert_array_equal(vol.data.ravel(), [1, 0] * 12)


def test_vtk_message_quoting_binary_bytes(tmp_path):
    """A VTK message that quotes binary data is bytes, not str: it had raised TypeError ("sequence item 0: expected
    str instance, bytes found"). CELL_DATA first: the built-in reader leaves the file to VTK."""
    pytest.importorskip("vtk")
    head = (
        "# vtk DataFile Version 3.0\nt\nBINARY\nDATASET STRUCTURED_POINTS\nDIMENSIONS 4 3 2\nSPACING 1 1 1\n"
        "ORIGIN 0 0 0\nCELL_DATA 6\nPOINT_DATA 24\nSCALARS v float 1\nLOOKUP_TABLE default\n"
    )
    (tmp_path / "b.vtk").write_bytes(head.encode() + np.arange(24, dtype=">f4").tobytes() + b"\xff\xfe\xfd\xfc")
    refused(tmp_path / "b.vtk", r"VTK could not read it")


VTI = (
    '<VTKFile type="ImageData" version="0.1" byte_order="LittleEndian"><ImageData WholeExtent="0 3 0 2 0 1" '
    'Origin="0 0 0" Spacing="1 1 1"><Piece Extent="0 3 0 2 0 1"><PointData Scalars="v">'
    '<DataArray type="UInt8" Name="v" format="ascii">{values}</DataArray></PointData></Piece></ImageData></VTKFile>'
)


@pytest.mark.parametrize("value, message", [("300", r"300 out of bounds for uint8"), ("-1", r"-1 out of bounds"),
                                            ("5.5", r"'5\.5'")])  # fmt: skip
def test_vti_ascii_values_fit_their_type(tmp_path, vtk_reader, value, message):
    """UInt8 300 and -1 had been read as 44 and 255 by both readers, 5.5 as 5 by the built-in one."""
    (tmp_path / "a.vti").write_text(VTI.format(values=" ".join([value] + [str(i) for i in range(1, 24)])))
    refused(tmp_path / "a.vti", rf"bad ASCII uint8 value.*{message}")


# ------------------------------------------------------------------------------------------------ shared data

SHARED_FILES = sorted(p.name for p in SHARED.glob("*") if p.suffix not in (".json", ".md") and p.is_file())


@pytest.mark.skipif(not SHARED_FILES, reason=f"shared data not found at {SHARED}")
@pytest.mark.parametrize("name", SHARED_FILES)
def test_shared_volume_cut_by_one_byte(tmp_path, name, no_vtk):
    """Every real volume cut by its last byte is refused, or (.vti, .vtk: the byte is a newline) read unchanged.
    The gzip NRRDs had been read without a word: their stream was cut in its trailer."""
    shutil.copy(SHARED / name, tmp_path / name)
    with open(tmp_path / name, "r+b") as fh:
        fh.truncate((SHARED / name).stat().st_size - 1)
    if name.endswith((".raw", ".raw.gz")):
        shutil.copy(SHARED / (name.split(".")[0] + ".json"), tmp_path)
    if name.endswith((".vti", ".vtk")):
        np.testing.assert_array_equal(read_volume(tmp_path / name).data, read_volume(SHARED / name).data)
    else:
        refused(tmp_path / name, r"truncated|bytes but|hold \d+ values")


# ------------------------------------------------------------------------------------------------ CLI


@pytest.mark.parametrize("command", ["info", "histogram"])
def test_cli_one_line_errors(tmp_path, command):
    """The CLI prints one 'Error:' line and exits 1 for files that had raised a traceback (a .npz named .npy) or
    been read wrong (sizes 4.5)."""
    from click.testing import CliRunner
    from warpvh.cli.main import cli

    np.savez(tmp_path / "a.npz", volume=RAMP.reshape(2, 3, 4))
    shutil.copy(tmp_path / "a.npz", tmp_path / "zip.npy")
    nrrd(tmp_path / "s.nrrd", "")
    (tmp_path / "s.nrrd").write_bytes((tmp_path / "s.nrrd").read_bytes().replace(b"sizes: 4 3 2", b"sizes: 4.5 3 2"))
    output = ["-t", "ct-bone", "-o", str(tmp_path / "out.npz")] if command == "histogram" else []
    for name in ("zip.npy", "s.nrrd"):
        result = CliRunner().invoke(cli, [command, str(tmp_path / name), *output], catch_exceptions=False)
        lines = [line for line in result.stderr.splitlines() if line.strip() and not line.startswith("Warp")]
        assert result.exit_code == 1 and len(lines) == 1 and lines[0].startswith(f"Error: {name}: "), lines
    assert not (tmp_path / "out.npz").exists()
