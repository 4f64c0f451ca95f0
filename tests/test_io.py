"""Tests for `warpvh.io`: round trips, every reader on tiny generated files, the shared data, bad inputs."""

from __future__ import annotations

import gzip
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

import warpvh.io as wio
from warpvh.io import (
    SUPPORTED_EXTENSIONS,
    MissingExtraError,
    VolumeFormatError,
    parse_scivis_name,
    raw_name,
    read_volume,
    write_volume,
)
from warpvh.volume import Volume

pytestmark = pytest.mark.filterwarnings("error")  # readers must be warning-free

HERE = Path(__file__).resolve().parent
SHARED = Path(os.environ.get("WARPVH_SHARED_DATA", HERE.parent.parent / "shared" / "data"))
SIDECARS = sorted(SHARED.glob("*.json")) if SHARED.is_dir() else []
needs_shared = pytest.mark.skipif(not SIDECARS, reason=f"shared data not found at {SHARED}")

sys.path.insert(0, str(HERE))
import io_make_vtk_fixtures as vtk_fixtures  # noqa: E402


@pytest.fixture
def no_vtk(monkeypatch):
    """Force the pure-Python VTK readers even where vtk is installed."""
    monkeypatch.setattr(wio._vtk, "_import_vtk", lambda: None)


def ramp(dtype=np.uint16, shape=(3, 4, 5)) -> np.ndarray:
    """A [z, y, x] array whose value tells its index: 100 z + 10 y + x."""
    z, y, x = np.indices(shape)
    return (100 * z + 10 * y + x).astype(dtype)


def one_line(excinfo) -> str:
    text = str(excinfo.value)
    assert "\n" not in text
    return text


# ------------------------------------------------------------------------------------------------ names


@pytest.mark.parametrize(
    "name, expected",
    [
        ("cthead_256x256x113_uint16_be.raw", ("cthead", (256, 256, 113), "uint16", ">")),
        ("headsq_64x64x93_uint16_le.raw", ("headsq", (64, 64, 93), "uint16", "<")),
        ("engine_256x256x128_uint8.raw.gz", ("engine", (256, 256, 128), "uint8", None)),
        ("my_long_name_5x4x3_float32.raw", ("my_long_name", (5, 4, 3), "float32", None)),
        ("/some/dir/a_2x3x4_int16.raw", ("a", (2, 3, 4), "int16", None)),
        ("plain.raw", None),
        ("a_2x3_uint8.raw", None),
    ],
)
def test_parse_scivis_name(name, expected):
    parsed = parse_scivis_name(name)
    if expected is None:
        assert parsed is None
    else:
        assert (parsed["name"], parsed["dims"], parsed["dtype"], parsed["endian"]) == expected


def test_raw_name():
    vol = Volume(ramp(np.float32))
    assert raw_name("ramp", vol) == "ramp_5x4x3_float32.raw"


def test_supported_extensions():
    assert {".raw", ".raw.gz", ".nrrd", ".nii.gz", ".mha", ".npz", ".tif", ".vti", ".vtk"} <= set(SUPPORTED_EXTENSIONS)


# ------------------------------------------------------------------------------------------------ round trips


@pytest.mark.parametrize("ext", [".npy", ".npz", ".nrrd", ".raw"])
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.int16, np.float32])
def test_roundtrip(tmp_path, ext, dtype):
    data = ramp(dtype) - (50 if np.dtype(dtype).kind in "if" else 0)
    vol = Volume(data, spacing=(0.5, 1.0, 2.5), origin=(-1.0, 2.0, 3.5), name="ramp")
    path = tmp_path / (raw_name("ramp", vol) if ext == ".raw" else "ramp" + ext)
    assert write_volume(vol, path) == path
    back = read_volume(path)
    assert back.data.dtype == vol.data.dtype
    np.testing.assert_array_equal(back.data, vol.data)
    assert back.name == "ramp"
    if ext != ".npy":  # .npy holds the array only
        assert back.spacing == vol.spacing
        assert back.origin == vol.origin
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temporary files left


def test_raw_write_big_endian(tmp_path):
    vol = Volume(ramp(np.uint16))
    path = tmp_path / "r_5x4x3_uint16_be.raw"
    write_volume(vol, path)
    np.testing.assert_array_equal(np.fromfile(path, ">u2").reshape(3, 4, 5), vol.data)
    assert json.loads(path.with_suffix(".json").read_text())["endianness"] == "big"
    np.testing.assert_array_equal(read_volume(path).data, vol.data)


def test_write_refuses_overwrite(tmp_path):
    vol = Volume(ramp())
    path = tmp_path / "v.npy"
    write_volume(vol, path)
    with pytest.raises(FileExistsError) as excinfo:
        write_volume(vol, path)
    assert "v.npy" in one_line(excinfo)
    write_volume(Volume(ramp() + 1), path, overwrite=True)
    np.testing.assert_array_equal(read_volume(path).data, ramp() + 1)


def test_write_raw_needs_a_describing_name(tmp_path):
    vol = Volume(ramp(np.uint8))
    for bad in ("v.raw", "v_5x4x3_uint16.raw", "v_4x4x3_uint8.raw"):
        with pytest.raises(ValueError, match=r"v_5x4x3_uint8\.raw"):
            write_volume(vol, tmp_path / bad)
    assert list(tmp_path.iterdir()) == []


def test_write_unknown_extension(tmp_path):
    with pytest.raises(ValueError, match=r"cannot write"):
        write_volume(Volume(ramp()), tmp_path / "v.tif")


# ------------------------------------------------------------------------------------------------ readers


def test_raw_explicit_args_override_name(tmp_path):
    data = ramp(np.int16)
    path = tmp_path / "thing.bin.raw"
    data.astype(">i2").tofile(path)
    vol = read_volume(path, dims=(5, 4, 3), dtype="int16", endian="big", spacing=2.0)
    np.testing.assert_array_equal(vol.data, data)
    assert vol.spacing == (2.0, 2.0, 2.0)
    assert vol.name == "thing.bin"
    # a name that lies is overridden by the arguments
    liar = tmp_path / "liar_60x1x1_uint8.raw"
    data.astype("<i2").tofile(liar)
    np.testing.assert_array_equal(read_volume(liar, dims=(5, 4, 3), dtype=np.int16).data, data)


def test_raw_sidecar(tmp_path):
    data = ramp(np.uint16)
    path = tmp_path / "scan.raw"
    data.astype(">u2").tofile(path)
    sidecar = {"dims_xyz": [5, 4, 3], "dtype": "uint16", "endianness": "big (checked)", "spacing_xyz": [3.2, 3.2, 1.5]}
    (tmp_path / "scan.json").write_text(json.dumps(sidecar))
    vol = read_volume(path)
    np.testing.assert_array_equal(vol.data, data)
    assert vol.spacing == (3.2, 3.2, 1.5)
    assert vol.meta["sidecar"].endswith("scan.json")
    assert read_volume(path, spacing=(1, 1, 1)).spacing == (1.0, 1.0, 1.0)


def test_raw_gz(tmp_path):
    data = ramp(np.float32)
    path = tmp_path / "g_5x4x3_float32.raw.gz"
    path.write_bytes(gzip.compress(data.tobytes()))
    vol = read_volume(path)
    np.testing.assert_array_equal(vol.data, data)
    assert (vol.name, vol.meta["format"], vol.meta["orientation"]) == ("g", "raw.gz", None)


def test_nrrd_spacings_and_detached(tmp_path):
    import nrrd

    data = ramp(np.int16)
    nrrd.write(str(tmp_path / "a.nrrd"), data, {"spacings": [0.5, 1.0, 2.0]}, index_order="C")
    vol = read_volume(tmp_path / "a.nrrd")
    np.testing.assert_array_equal(vol.data, data)
    assert vol.spacing == (0.5, 1.0, 2.0)
    header = {"space": "left-posterior-superior", "space directions": np.diag([2.0, 3.0, 4.0]) @ np.eye(3)[[1, 0, 2]]}
    header["space origin"] = np.array([1.0, 2.0, 3.0])
    nrrd.write(str(tmp_path / "b.nhdr"), data, header, index_order="C")
    vol = read_volume(tmp_path / "b.nhdr")
    np.testing.assert_array_equal(vol.data, data)
    assert vol.spacing == (2.0, 3.0, 4.0)
    assert vol.origin == (1.0, 2.0, 3.0)
    assert vol.meta["orientation"] == [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    assert vol.meta["space"] == "left-posterior-superior"


@pytest.mark.parametrize("ext", [".nii", ".nii.gz"])
def test_nifti(tmp_path, ext):
    nib = pytest.importorskip("nibabel")
    data = ramp(np.int16)
    affine = np.diag([0.5, 1.0, 2.0, 1.0])
    affine[:3, 3] = (10.0, -20.0, 30.0)
    nib.save(nib.Nifti1Image(data.transpose(2, 1, 0), affine), str(tmp_path / f"n{ext}"))  # nibabel is (x, y, z)
    vol = read_volume(tmp_path / f"n{ext}")
    assert vol.data.dtype == np.int16
    np.testing.assert_array_equal(vol.data, data)
    assert vol.spacing == (0.5, 1.0, 2.0)
    assert vol.origin == (10.0, -20.0, 30.0)
    assert vol.name == "n"
    assert vol.meta["orientation"] == np.eye(3).tolist()


@pytest.mark.parametrize("ext", [".mhd", ".mha"])
def test_metaimage(tmp_path, ext):
    mio = pytest.importorskip("metaimageio")
    data = ramp(np.uint16)
    mio.write(str(tmp_path / f"m{ext}"), data, ElementSpacing=[0.5, 1.0, 2.0], Offset=[1.0, 2.0, 3.0])
    vol = read_volume(tmp_path / f"m{ext}")
    np.testing.assert_array_equal(vol.data, data)
    assert vol.spacing == (0.5, 1.0, 2.0)
    assert vol.origin == (1.0, 2.0, 3.0)


def test_metaimage_missing_data_file(tmp_path):
    pytest.importorskip("metaimageio")
    (tmp_path / "m.mhd").write_text(
        "ObjectType = Image\nNDims = 3\nDimSize = 5 4 3\nElementType = MET_UCHAR\nElementDataFile = gone.raw\n"
    )
    with pytest.raises(FileNotFoundError) as excinfo:
        read_volume(tmp_path / "m.mhd")
    assert "m.mhd" in one_line(excinfo)


@pytest.mark.parametrize("ext", [".tif", ".tiff"])
def test_tiff_stack(tmp_path, ext):
    tifffile = pytest.importorskip("tifffile")
    data = ramp(np.uint16, shape=(6, 4, 5))
    tifffile.imwrite(tmp_path / f"t{ext}", data, photometric="minisblack")
    vol = read_volume(tmp_path / f"t{ext}", spacing=(1, 1, 3))
    np.testing.assert_array_equal(vol.data, data)
    assert vol.spacing == (1.0, 1.0, 3.0)


def test_tiff_single_page_and_rgb(tmp_path):
    tifffile = pytest.importorskip("tifffile")
    tifffile.imwrite(tmp_path / "flat.tif", ramp(np.uint8)[0])
    with pytest.raises(VolumeFormatError, match=r"flat\.tif: a single 2D image"):
        read_volume(tmp_path / "flat.tif")
    tifffile.imwrite(tmp_path / "rgb.tif", np.zeros((3, 4, 5, 3), np.uint8), photometric="rgb")
    tifffile.imwrite(tmp_path / "planar.tif", np.zeros((3, 4, 5), np.uint8), photometric="rgb", planarconfig="separate")
    for name in ("rgb.tif", "planar.tif"):  # a (3, y, x) planar RGB image is not a 3-slice stack
        with pytest.raises(VolumeFormatError, match=r"only scalar volumes"):
            read_volume(tmp_path / name)


def test_npz_keys(tmp_path):
    np.savez(tmp_path / "one.npz", scan=ramp(np.uint8), spacing=np.array(2.0))
    vol = read_volume(tmp_path / "one.npz")
    np.testing.assert_array_equal(vol.data, ramp(np.uint8))
    assert (vol.spacing, vol.meta["key"]) == ((2.0, 2.0, 2.0), "scan")
    np.savez(tmp_path / "two.npz", a=ramp(), b=ramp())
    with pytest.raises(VolumeFormatError, match=r"exactly one 3D array"):
        read_volume(tmp_path / "two.npz")


VTK_FIXTURES = sorted(p.name for p in HERE.glob("io_*.vt[ik]") if p.name != "io_vector.vti")


def _pick_vtk_reader(use_vtk, monkeypatch):
    """Read with VTK (skip without it) or force the built-in fallback reader."""
    if use_vtk:
        pytest.importorskip("vtk")
    else:
        monkeypatch.setattr(wio._vtk, "_import_vtk", lambda: None)


@pytest.mark.parametrize("name", VTK_FIXTURES)
@pytest.mark.parametrize("use_vtk", [False, True], ids=["fallback", "vtk"])
def test_vtk_fixtures(name, use_vtk, monkeypatch):
    _pick_vtk_reader(use_vtk, monkeypatch)
    vol = read_volume(HERE / name)
    dtype = np.float32 if name.endswith(".vtk") else np.int16
    assert vol.data.dtype == dtype
    np.testing.assert_array_equal(vol.data, vtk_fixtures.expected(dtype))
    assert vol.spacing == vtk_fixtures.SPACING
    assert vol.origin == vtk_fixtures.FIRST_POINT
    assert vol.meta["reader"] == ("vtk" if use_vtk else "warpvh")
    assert vol.meta["array_name"] == "values"


def test_vtk_vector_data(no_vtk):
    with pytest.raises(VolumeFormatError, match=r"only scalar volumes are supported"):
        read_volume(HERE / "io_vector.vti")


def test_vti_unknown_compressor_needs_vtk(tmp_path, no_vtk):
    text = (HERE / "io_b64_zlib_u32.vti").read_text().replace("vtkZLibDataCompressor", "vtkLZ4DataCompressor")
    (tmp_path / "lz4.vti").write_text(text)
    with pytest.raises(MissingExtraError, match=r"warpvh\[vtk\]"):
        read_volume(tmp_path / "lz4.vti")


def test_vti_corrupt_and_truncated(tmp_path, no_vtk):
    blob = (HERE / "io_app_raw_zlib_u64.vti").read_bytes()
    at = blob.index(b"_", blob.index(b"<AppendedData")) + 1
    (tmp_path / "cut.vti").write_bytes(blob[: at + 60])
    with pytest.raises(VolumeFormatError, match=r"cut\.vti: truncated"):
        read_volume(tmp_path / "cut.vti")
    hdr = 8 * (3 + 2)  # UInt64 header of the first blocks; flip a byte inside the zlib stream
    bad = bytearray(blob)
    bad[at + hdr + 60] ^= 0xFF
    (tmp_path / "bad.vti").write_bytes(bytes(bad))
    with pytest.raises(VolumeFormatError, match=r"bad\.vti"):
        read_volume(tmp_path / "bad.vti")


def test_legacy_vtk_truncated(tmp_path, no_vtk):
    blob = (HERE / "io_binary.vtk").read_bytes()
    (tmp_path / "cut.vtk").write_bytes(blob[:-50])
    with pytest.raises(VolumeFormatError, match=r"cut\.vtk: truncated: 47 of 60 float values"):
        read_volume(tmp_path / "cut.vtk")
    (tmp_path / "grid.vtk").write_bytes(blob.replace(b"STRUCTURED_POINTS", b"STRUCTURED_GRID"))
    with pytest.raises(VolumeFormatError, match=r"not a regular grid"):
        read_volume(tmp_path / "grid.vtk")


# ------------------------------------------------------------------------------------------------ shared data


@needs_shared
@pytest.mark.parametrize("sidecar", SIDECARS, ids=[p.stem for p in SIDECARS])
def test_shared_data_matches_sidecar(sidecar, no_vtk):
    info = json.loads(sidecar.read_text())
    vol = read_volume(SHARED / info["file"])
    assert vol.dims == tuple(info["dims_xyz"])
    assert vol.data.dtype == np.dtype(info["dtype"])
    assert vol.spacing == tuple(info["spacing_xyz"])
    assert vol.name == info["name"]
    assert vol.data_range == (info["observed"]["min"], info["observed"]["max"])
    assert vol.data.mean() == pytest.approx(info["observed"]["mean"], abs=1e-3)


@needs_shared
@pytest.mark.parametrize("name", ["bonsai.vti", "hydrogen.vti", "ironProt.vtk"])
@pytest.mark.parametrize("use_vtk", [False, True], ids=["fallback", "vtk"])
def test_shared_vtk_equals_nrrd_twin(name, use_vtk, monkeypatch):
    _pick_vtk_reader(use_vtk, monkeypatch)
    vol = read_volume(SHARED / name)
    twin = read_volume((SHARED / name).with_suffix(".nrrd"))
    assert vol.data.dtype == twin.data.dtype
    np.testing.assert_array_equal(vol.data, twin.data)
    assert (vol.spacing, vol.origin) == (twin.spacing, twin.origin)


# ------------------------------------------------------------------------------------------------ bad inputs


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError) as excinfo:
        read_volume(tmp_path / "nope_4x4x4_uint8.raw")
    assert "nope_4x4x4_uint8.raw" in one_line(excinfo)


def test_truncated_raw(tmp_path):
    path = tmp_path / "cthead_256x256x113_uint16.raw"
    path.write_bytes(bytes(1000))
    with pytest.raises(VolumeFormatError) as excinfo:
        read_volume(path)
    assert one_line(excinfo) == f"{path.name}: file has 1000 bytes but 256x256x113 uint16 needs 14811136"


def test_dims_mismatch(tmp_path):
    path = tmp_path / "v.raw"
    ramp(np.uint8).tofile(path)
    with pytest.raises(VolumeFormatError, match=r"60 bytes but 4x4x4 uint8 needs 64"):
        read_volume(path, dims=(4, 4, 4), dtype="uint8")


def test_truncated_gz(tmp_path):
    path = tmp_path / "v_5x4x3_uint16.raw.gz"
    path.write_bytes(gzip.compress(ramp().tobytes())[:-12])
    with pytest.raises(VolumeFormatError) as excinfo:
        read_volume(path)
    assert "truncated or corrupt gzip" in one_line(excinfo)
    path.write_bytes(b"not gzip at all")
    with pytest.raises(VolumeFormatError):
        read_volume(path)


def test_unknown_dtype_token(tmp_path):
    path = tmp_path / "v_5x4x3_uint12.raw"
    path.write_bytes(bytes(120))
    with pytest.raises(VolumeFormatError, match=r"unknown dtype token 'uint12'"):
        read_volume(path)
    np.testing.assert_array_equal(read_volume(path, dtype="uint16").data, np.zeros((3, 4, 5)))


def test_raw_without_dims(tmp_path):
    (tmp_path / "v.raw").write_bytes(bytes(8))
    with pytest.raises(VolumeFormatError, match=r"cannot tell dims and dtype"):
        read_volume(tmp_path / "v.raw")


@pytest.mark.parametrize("ext", SUPPORTED_EXTENSIONS)
def test_empty_file(tmp_path, ext):
    # pynrrd raises StopIteration on an empty header and metaimageio an AttributeError: say what is wrong first
    path = tmp_path / f"v_4x4x4_uint8{ext}"
    path.write_bytes(b"")
    with pytest.raises(VolumeFormatError) as excinfo:
        read_volume(path)
    assert one_line(excinfo) == f"{path.name}: the file is empty"


def test_unknown_extension(tmp_path):
    (tmp_path / "v.dcm").write_bytes(bytes(8))
    with pytest.raises(VolumeFormatError) as excinfo:
        read_volume(tmp_path / "v.dcm")
    assert one_line(excinfo).startswith("v.dcm: unknown volume format '.dcm'")


def test_raw_args_on_other_formats(tmp_path):
    np.save(tmp_path / "v.npy", ramp())
    with pytest.raises(ValueError, match=r"raw files only"):
        read_volume(tmp_path / "v.npy", dims=(5, 4, 3))


def test_nan_voxels(tmp_path):
    data = ramp(np.float32)
    data[1, 2, 3] = np.nan
    data[0, 0, 0] = np.inf
    np.save(tmp_path / "nan.npy", data)
    with pytest.raises(VolumeFormatError) as excinfo:
        read_volume(tmp_path / "nan.npy")
    assert one_line(excinfo).startswith("nan.npy: data holds 2 NaN/Inf voxels")
    vol = read_volume(tmp_path / "nan.npy", nan_as=-1.0)
    assert vol.data[1, 2, 3] == -1.0 and vol.data[0, 0, 0] == -1.0
    assert np.isfinite(vol.data).all()


def test_malformed_nrrd_header(tmp_path):
    (tmp_path / "bad.nrrd").write_bytes(
        b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 5 4\nencoding: raw\n\n" + bytes(60)
    )
    with pytest.raises(VolumeFormatError) as excinfo:
        read_volume(tmp_path / "bad.nrrd")
    assert one_line(excinfo).startswith("bad.nrrd: malformed NRRD")
    (tmp_path / "junk.nrrd").write_bytes(b"hello world\n")
    with pytest.raises(VolumeFormatError, match=r"junk\.nrrd"):
        read_volume(tmp_path / "junk.nrrd")


def test_nrrd_multicomponent(tmp_path):
    import nrrd

    nrrd.write(str(tmp_path / "rgb.nrrd"), np.zeros((3, 4, 5, 3), np.uint8), index_order="C")
    with pytest.raises(VolumeFormatError, match=r"only scalar 3D volumes are supported, got .* shape \(3, 4, 5, 3\)"):
        read_volume(tmp_path / "rgb.nrrd")  # no kinds: the extra axis could be components or time


def test_2d_npy(tmp_path):
    np.save(tmp_path / "flat.npy", np.zeros((4, 5)))
    with pytest.raises(VolumeFormatError, match=r"flat.npy: expected a 3D volume, got an array of shape \(4, 5\)"):
        read_volume(tmp_path / "flat.npy")


def test_corrupt_npy(tmp_path):
    np.save(tmp_path / "cut.npy", ramp())
    (tmp_path / "cut.npy").write_bytes((tmp_path / "cut.npy").read_bytes()[:-10])
    with pytest.raises(VolumeFormatError, match=r"cut\.npy"):
        read_volume(tmp_path / "cut.npy")


def test_missing_extra(tmp_path, monkeypatch):
    (tmp_path / "n.nii").write_bytes(bytes(400))
    monkeypatch.setitem(sys.modules, "nibabel", None)  # makes `import nibabel` fail
    with pytest.raises(MissingExtraError) as excinfo:
        read_volume(tmp_path / "n.nii")
    assert "pip install 'warpvh[io]'" in one_line(excinfo)


# ------------------------------------------------------------------------------------------------ fuzz findings

ASCII24 = '<DataArray type="Float32" Name="v" format="ascii">' + " ".join(map(str, range(24))) + "</DataArray>"


def write_vti(path, whole="0 3 0 2 0 1", piece="0 3 0 2 0 1", array=ASCII24, appended=None, spacing="1 2 3", root=""):
    """A small VTK XML ImageData file with one point array (and optional AppendedData bytes)."""
    text = (
        f'<VTKFile type="ImageData" version="0.1" byte_order="LittleEndian" header_type="UInt32"{root}>'
        f'<ImageData WholeExtent="{whole}" Origin="0 0 0" Spacing="{spacing}"><Piece Extent="{piece}">'
        f'<PointData Scalars="v">{array}</PointData></Piece></ImageData>'
    ).encode()
    tail = b'<AppendedData encoding="raw">_' + appended if appended is not None else b""
    path.write_bytes(text + tail + b"</VTKFile>" * (appended is None))
    return path


def _vti_bad_cases():
    import base64
    import struct

    raw = struct.pack("<I", 48) + np.arange(24, dtype="<u2").tobytes()
    appended = '<DataArray type="UInt16" Name="v" format="appended" offset="0"/>'
    b64 = base64.b64encode(struct.pack("<I", 48)) + base64.b64encode(np.arange(20, dtype="<u2").tobytes())
    zlib_header = base64.b64encode(struct.pack("<4I", 4000000000, 48, 48, 10)).decode()
    zlib_array = f'<DataArray type="UInt16" Name="v" format="binary">{zlib_header}</DataArray>'
    return {
        "inverted": ({"whole": "3 0 0 2 0 1"}, r"inverted WholeExtent"),
        "huge": ({"whole": "0 99999 0 99999 0 99999", "piece": "0 99999 0 99999 0 99999"}, r"memory"),
        "piece_small": ({"piece": "0 1 0 2 0 1", "array": ASCII24.replace(" 12 13", "")}, r"does not cover"),
        "piece_outside": ({"piece": "2 5 0 2 0 1"}, r"outside WholeExtent"),
        "app_trunc": ({"array": appended, "appended": raw[:20]}, r"truncated appended data"),
        "b64_short": ({"array": f'<DataArray type="UInt16" Name="v" format="binary">{b64.decode()}</DataArray>'}, "48"),
        "zlib_blocks": ({"array": zlib_array, "root": ' compressor="vtkZLibDataCompressor"'}, r"header says"),
        "spacing_nan": ({"spacing": "nan 2 3"}, r"Spacing must be 3 finite numbers"),
        "spacing_two": ({"spacing": "1 2"}, r"Spacing must be 3 finite numbers"),
        "few_ascii": ({"array": ASCII24.replace(" 22 23", "")}, r"has 22 values, the extent needs 24"),
        "offset_abc": ({"array": appended.replace('"0"', '"abc"'), "appended": raw}, r"bad appended data offset"),
        "ncomp_x": ({"array": ASCII24.replace('format="ascii"', 'NumberOfComponents="x" format="ascii"')}, "x comp"),
    }


@pytest.mark.parametrize("case", sorted(_vti_bad_cases()))
@pytest.mark.parametrize("use_vtk", [False, True], ids=["fallback", "vtk"])
def test_vti_bad_files_refused(tmp_path, case, use_vtk, monkeypatch):
    # with VTK these crashed (segfault, bad_alloc) or returned uninitialised memory as voxels
    _pick_vtk_reader(use_vtk, monkeypatch)
    monkeypatch.setattr(wio._common, "_memory_bytes", lambda: 1 << 30, raising=False)
    kwargs, message = _vti_bad_cases()[case]
    path = write_vti(tmp_path / f"{case}.vti", **kwargs)
    with pytest.raises(VolumeFormatError, match=message) as excinfo:
        read_volume(path)
    assert one_line(excinfo).startswith(f"{case}.vti: ")


def test_vti_check_accepts_fixtures():
    for name in VTK_FIXTURES:
        if name.endswith(".vti"):
            wio._vti_check(HERE / name)  # the pre-VTK check passes on good files (no vtk needed)


def test_vti_pieces_must_cover_whole_extent(tmp_path, no_vtk):
    half = " ".join(map(str, range(12)))
    pieces = (
        f'<Piece Extent="0 3 0 2 0 0"><PointData Scalars="v"><DataArray type="Float32" Name="v" format="ascii">'
        f"{half}</DataArray></PointData></Piece>"
    )
    whole = '<ImageData WholeExtent="0 3 0 2 0 1" Origin="0 0 0" Spacing="1 1 1">'
    text = f'<VTKFile type="ImageData" version="0.1">{whole}{pieces}{pieces}</ImageData></VTKFile>'
    (tmp_path / "two.vti").write_text(text)
    with pytest.raises(VolumeFormatError, match=r"two\.vti: the Pieces do not cover"):
        read_volume(tmp_path / "two.vti")
    second = pieces.replace("0 3 0 2 0 0", "0 3 0 2 1 1").replace(half, " ".join(map(str, range(12, 24))))
    (tmp_path / "two.vti").write_text(text.replace(pieces + pieces, pieces + second))
    np.testing.assert_array_equal(read_volume(tmp_path / "two.vti").data.ravel(), np.arange(24))


def test_tiff_pages_of_different_shape_refused(tmp_path):
    tifffile = pytest.importorskip("tifffile")
    path = tmp_path / "mixed.tif"
    with tifffile.TiffWriter(path) as tif:  # tifffile's first series joined pages 0 and 2 and dropped page 1
        for page in (ramp()[0], np.zeros((7, 8), np.uint16), ramp()[1]):
            tif.write(page, photometric="minisblack", metadata=None)
    with pytest.raises(VolumeFormatError, match=r"mixed\.tif: the pages differ in shape or type: .*2 of 3 pages"):
        read_volume(path)


def test_tiff_damaged_and_singleton_axis(tmp_path):
    tifffile = pytest.importorskip("tifffile")
    tifffile.imwrite(tmp_path / "z.tif", ramp(shape=(2, 50, 60)), compression="zlib", photometric="minisblack")
    blob = (tmp_path / "z.tif").read_bytes()
    (tmp_path / "cut.tif").write_bytes(blob[: len(blob) // 2])
    with pytest.raises(VolumeFormatError) as excinfo:  # was zlib.error
        read_volume(tmp_path / "cut.tif")
    assert one_line(excinfo).startswith("cut.tif: ")
    tifffile.imwrite(tmp_path / "t1.tif", ramp()[None], photometric="minisblack")  # (1, Z, Y, X)
    np.testing.assert_array_equal(read_volume(tmp_path / "t1.tif").data, ramp())


def test_memory_checked_before_allocating(tmp_path, monkeypatch):
    monkeypatch.setattr(wio._common, "_memory_bytes", lambda: 1000)
    (tmp_path / "huge_100000x100000x100000_uint8.raw.gz").write_bytes(gzip.compress(b"x"))
    (tmp_path / "big_40x10x10_uint8.raw").write_bytes(bytes(4000))
    (tmp_path / "big.mha").write_bytes(
        b"NDims = 3\nDimSize = 40 10 10\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n"
    )
    (tmp_path / "big.nhdr").write_text("NRRD0004\ntype: uint8\ndimension: 3\nsizes: 40 10 10\ndata file: x.raw\n")
    for name in ("huge_100000x100000x100000_uint8.raw.gz", "big_40x10x10_uint8.raw", "big.mha", "big.nhdr"):
        if name.endswith(".mha"):
            pytest.importorskip("metaimageio")
        with pytest.raises(VolumeFormatError, match=r"more than this machine's memory") as excinfo:
            read_volume(tmp_path / name)
        assert one_line(excinfo).startswith(f"{name}: ")


def test_memory_error_is_one_line(tmp_path, monkeypatch):
    np.save(tmp_path / "v.npy", ramp())

    def no_memory(*args, **kwargs):
        raise MemoryError

    monkeypatch.setattr(np, "load", no_memory)
    with pytest.raises(VolumeFormatError, match=r"^v\.npy: not enough memory"):
        read_volume(tmp_path / "v.npy")


def test_nifti_bad_header_and_mixed_transforms(tmp_path):
    import struct

    nib = pytest.importorskip("nibabel")
    img = nib.Nifti1Image(ramp(np.int16).transpose(2, 1, 0), np.eye(4))
    img.set_qform(np.diag([5.0, 5, 5, 1]), code=1)
    img.set_sform(np.diag([1.0, 2, 3, 1]), code=2)
    nib.save(img, tmp_path / "qs.nii")
    vol = read_volume(tmp_path / "qs.nii")  # spacing used to come from pixdim (the qform), origin from the sform
    assert vol.spacing == (1.0, 2.0, 3.0)
    blob = bytearray((tmp_path / "qs.nii").read_bytes())
    blob[112:120] = struct.pack("<2f", 2.0, float("nan"))  # scl_slope 2, scl_inter NaN: HeaderDataError
    (tmp_path / "inter.nii").write_bytes(bytes(blob))
    with pytest.raises(VolumeFormatError, match=r"^inter\.nii: unreadable NIfTI"):
        read_volume(tmp_path / "inter.nii")


def test_npy_npz_damaged(tmp_path):
    import zipfile

    np.save(tmp_path / "h.npy", ramp())
    blob = (tmp_path / "h.npy").read_bytes()
    (tmp_path / "h.npy").write_bytes(blob.replace(b"(3, 4, 5)", b"(99999999"))  # tokenize.TokenError
    with pytest.raises(VolumeFormatError, match=r"^h\.npy: unreadable"):
        read_volume(tmp_path / "h.npy")
    with zipfile.ZipFile(tmp_path / "member.npz", "w") as npz:
        npz.writestr("volume.npy", b"garbage")
    with pytest.raises(VolumeFormatError, match=r"^member\.npz: member 'volume' is not a \.npy array"):
        read_volume(tmp_path / "member.npz")
    np.savez_compressed(tmp_path / "z.npz", volume=np.arange(1000.0).reshape(10, 10, 10))
    blob = bytearray((tmp_path / "z.npz").read_bytes())
    blob[60:62] = bytes(b ^ 0xFF for b in blob[60:62])  # zlib.error
    (tmp_path / "z.npz").write_bytes(bytes(blob))
    with pytest.raises(VolumeFormatError, match=r"^z\.npz: "):
        read_volume(tmp_path / "z.npz")
    np.savez(tmp_path / "s.npz", volume=ramp(), spacing=np.array(["a", "b", "c"]))
    with pytest.raises(VolumeFormatError, match=r"^s\.npz: 'spacing' must hold numbers"):  # was a plain ValueError
        read_volume(tmp_path / "s.npz")


def test_4d_npy_message_states_shape(tmp_path):
    np.save(tmp_path / "t.npy", np.zeros((2, 3, 4, 5)))
    with pytest.raises(VolumeFormatError, match=r"shape \(2, 3, 4, 5\)"):
        read_volume(tmp_path / "t.npy")


@pytest.mark.parametrize(
    "endianness, ok",
    [
        ("big", True),
        ("BigEndian", True),
        ("big-endian", True),
        ("be", True),
        ("big (checked)", True),
        ("middle", False),
        (["big"], False),
        ("big endian maybe", False),
    ],
)
def test_sidecar_endianness_strict(tmp_path, endianness, ok):
    ramp().astype(">u2").tofile(tmp_path / "s.raw")
    (tmp_path / "s.json").write_text(json.dumps({"dims_xyz": [5, 4, 3], "dtype": "uint16", "endianness": endianness}))
    if ok:
        np.testing.assert_array_equal(read_volume(tmp_path / "s.raw").data, ramp())
    else:  # used to be read as little-endian without a word
        with pytest.raises(VolumeFormatError, match=r"^s\.json: endianness must be one of"):
            read_volume(tmp_path / "s.raw")


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("dims_xyz", [5.7, 4, 3], "dims_xyz must be"),
        ("dims_xyz", "543", "dims_xyz must be"),
        ("dtype", 16, "dtype must be one of"),
        ("spacing_xyz", "1", "spacing_xyz must be"),
        ("endianness", "n/a", "endianness 'n/a'"),
    ],
)
def test_sidecar_fields_strict(tmp_path, field, value, message):
    ramp().tofile(tmp_path / "s.raw")
    sidecar = {"dims_xyz": [5, 4, 3], "dtype": "uint16", "endianness": "little", field: value}
    (tmp_path / "s.json").write_text(json.dumps(sidecar))
    with pytest.raises(VolumeFormatError, match=message):
        read_volume(tmp_path / "s.raw")


def test_metaimage_data_size_and_header_size(tmp_path):
    pytest.importorskip("metaimageio")
    head = b"ObjectType = Image\nNDims = 3\nDimSize = 5 4 3\nElementType = MET_USHORT\n"
    small = head.replace(b"5 4 3", b"4 3 2")
    (tmp_path / "self.mha").write_bytes(small + b"ElementDataFile = self.mha\n")  # was: the header read as voxels
    (tmp_path / "long.mha").write_bytes(head + b"ElementDataFile = LOCAL\n" + ramp().tobytes() + b"xx")
    (tmp_path / "neg.mha").write_bytes(head.replace(b"5 4 3", b"-5 4 3") + b"ElementDataFile = LOCAL\n" + bytes(120))
    for name, message in [
        ("self", "data file self.mha holds 97 bytes .* needs 48"),
        ("long", "the header is followed by 122 bytes"),
        ("neg", "DimSize must"),
    ]:
        with pytest.raises(VolumeFormatError, match=message) as excinfo:
            read_volume(tmp_path / f"{name}.mha")
        assert one_line(excinfo).startswith(f"{name}.mha: ")
    (tmp_path / "j.raw").write_bytes(b"JUNK" + ramp().tobytes())
    (tmp_path / "hs.mhd").write_bytes(head + b"HeaderSize = -1\nElementSize = 2 3 4\nElementDataFile = j.raw\n")
    vol = read_volume(tmp_path / "hs.mhd")  # -1: the data are the last bytes of the file
    np.testing.assert_array_equal(vol.data, ramp())
    assert vol.spacing == (2.0, 3.0, 4.0)  # ElementSize stands in for a missing ElementSpacing


def nrrd_file(path, fields: str, data: bytes = bytes(range(24))):
    path.write_bytes(b"NRRD0004\ntype: uint8\nencoding: raw\n" + fields.encode() + b"\n" + data)
    return path


@pytest.mark.parametrize(
    "fields, message",
    [
        ("dimension: 3\nsizes: 4 3 2\nspacings: nan nan 2\n", "spacings must be 3 positive finite"),
        ("dimension: 3\nsizes: 4 3 2\nspacings: inf 1 1\n", "spacings must be 3 positive finite"),
        ("dimension: 3\nsizes: 4 3 2\nspace dimension: 3\nspace directions: (nan,0,0) (0,1,0) (0,0,1)\n", "finite"),
        ("dimension: 3\nsizes: 4 3 2\nspace dimension: 2\nspace directions: (1,0) (0,1) (1,1)\n", "3D vectors"),
        ("dimension: 4\nsizes: 2 2 3 2\nkinds: vector domain domain domain\n", "got 2 components"),
        (
            "dimension: 3\nsizes: 4 3 2\nspace dimension: 3\nspace directions: (1,0,0) (0,1,0) (0,0,1) (0,0,1)\n",
            "vectors",
        ),
    ],
)
def test_nrrd_bad_geometry_refused(tmp_path, fields, message):
    with pytest.raises(VolumeFormatError, match=message) as excinfo:
        read_volume(nrrd_file(tmp_path / "g.nrrd", fields))
    assert one_line(excinfo).startswith("g.nrrd: ")


def test_nrrd_singleton_extra_axis(tmp_path):
    fields = "dimension: 4\nsizes: 4 3 2 1\nkinds: domain domain domain time\nspacings: 1 2 3 nan\n"
    vol = read_volume(nrrd_file(tmp_path / "t.nrrd", fields))  # used to say "4 components per voxel"
    assert vol.dims == (4, 3, 2) and vol.spacing == (1.0, 2.0, 3.0)
    np.testing.assert_array_equal(vol.data.ravel(), np.arange(24))
    fields = "dimension: 4\nsizes: 1 4 3 2\nspace dimension: 3\nspace directions: none (1,0,0) (0,2,0) (0,0,3)\n"
    assert read_volume(nrrd_file(tmp_path / "c.nrrd", fields)).spacing == (1.0, 2.0, 3.0)  # 'none': not spatial
    with pytest.raises(VolumeFormatError, match=r"shape \(1, 2, 3, 4\)"):  # no kinds: say what the shape is
        read_volume(nrrd_file(tmp_path / "u.nrrd", "dimension: 4\nsizes: 4 3 2 1\n"))


def test_legacy_vtk_fallback_bad_dimensions(tmp_path, no_vtk):
    text = "# vtk DataFile Version 3.0\nt\nASCII\nDATASET STRUCTURED_POINTS\nDIMENSIONS -4 -3 2\nPOINT_DATA 24\n"
    (tmp_path / "neg.vtk").write_text(text + "SCALARS v float 1\nLOOKUP_TABLE default\n" + " 1" * 24 + "\n")
    with pytest.raises(VolumeFormatError, match=r"^neg\.vtk: DIMENSIONS must be 3 positive integers, got '-4 -3 2'"):
        read_volume(tmp_path / "neg.vtk")


def test_imagej_stacks_keep_their_voxel_size(tmp_path):
    """An ImageJ stack's spacing (z) and X/YResolution (pixels per unit) had been read as 1, 1, 1; a plain TIFF's
    resolution is a print density and stays ignored."""
    tifffile = pytest.importorskip("tifffile")
    data = np.arange(7 * 5 * 6, dtype=np.uint16).reshape(7, 5, 6)
    tifffile.imwrite(tmp_path / "ij.tif", data, imagej=True, resolution=(1 / 0.5, 1 / 0.25),
                     metadata={"spacing": 2.0, "unit": "um", "axes": "ZYX"})  # fmt: skip
    vol = read_volume(tmp_path / "ij.tif")
    assert vol.spacing == (0.5, 0.25, 2.0) and vol.dims == (6, 5, 7)
    tifffile.imwrite(tmp_path / "plain.tif", data, resolution=(72, 72))
    assert read_volume(tmp_path / "plain.tif").spacing == (1.0, 1.0, 1.0)


@pytest.mark.parametrize(
    "stem, side", [("v_4x3x2_uint16", {"dims_xyz": [4, 3, 3]}), ("v_4x3x2_uint16", {"dtype": "int16"}),
                   ("v_4x3x2_uint16_le", {"endianness": "big"})],
)  # fmt: skip
def test_a_raw_name_and_its_sidecar_must_agree(tmp_path, stem, side):
    """The file name had won over a disagreeing sidecar without a word."""
    path = tmp_path / f"{stem}.raw"
    np.arange(24, dtype="<u2").tofile(path)
    (tmp_path / f"{stem}.json").write_text(json.dumps({"dims_xyz": [4, 3, 2], "dtype": "uint16", **side}))
    with pytest.raises(VolumeFormatError, match=r"its name says .* its sidecar"):
        read_volume(path)
    (tmp_path / f"{stem}.json").write_text(json.dumps({"dims_xyz": [4, 3, 2], "dtype": "uint16"}))
    assert read_volume(path).dims == (4, 3, 2)


# ------------------------------------------------------------------------------------------------ integer fields, gz


@pytest.mark.parametrize(
    "name, fields, message",
    [
        ("sizes.nrrd", "dimension: 3\nsizes: 4.5 3 2\n", r"sizes must be 3 positive integers, got '4\.5 3 2'"),
        ("exp.nrrd", "dimension: 3\nsizes: 4e0 3 2\n", r"sizes must be 3 positive integers"),
        ("dim.nrrd", "dimension: 3.0\nsizes: 4 3 2\n", r"dimension must be a positive integer, got '3\.0'"),
        ("skip.nrrd", "dimension: 3\nsizes: 4 3 2\nbyte skip: 0.5\n", r"byte skip must be an integer >= -1"),
        ("lines.nrrd", "dimension: 3\nsizes: 4 3 2\nline skip: 1e0\n", r"line skip must be a non-negative integer"),
    ],
)
def test_nrrd_integer_fields_must_be_integers(tmp_path, name, fields, message):
    """pynrrd truncated 'sizes: 4.5 3 2' to 4 3 2 (and read 4e0 as 4): a 4x3x2 volume without a word."""
    with pytest.raises(VolumeFormatError, match=message) as excinfo:
        read_volume(nrrd_file(tmp_path / name, fields))
    assert one_line(excinfo).startswith(f"{name}: malformed NRRD: ")


@pytest.mark.parametrize(
    "line, message",
    [
        ("NDims = 3.0", r"NDims must be a positive integer, got '3\.0'"),
        ("DimSize = 4.5 3 2", r"DimSize must be 3 positive integers, got '4\.5 3 2'"),
        ("ElementNumberOfChannels = 0", r"ElementNumberOfChannels must be a positive integer"),  # was read as 1
        ("HeaderSize = -2", r"HeaderSize must be an integer >= -1"),
    ],
)
def test_metaimage_integer_fields_must_be_integers(tmp_path, line, message):
    pytest.importorskip("metaimageio")
    fields = {"NDims": "3", "DimSize": "4 3 2", "ElementType": "MET_UCHAR"}
    key, _, value = line.partition(" = ")
    head = "".join(f"{k} = {v}\n" for k, v in {**fields, key: value}.items())
    (tmp_path / "i.mha").write_bytes(head.encode() + b"ElementDataFile = LOCAL\n" + bytes(24))
    with pytest.raises(VolumeFormatError, match=message) as excinfo:
        read_volume(tmp_path / "i.mha")
    assert one_line(excinfo).startswith("i.mha: ")


def test_raw_dims_argument_must_be_integers(tmp_path):
    """dims=(4.5, 3, 2) had been truncated to (4, 3, 2) by int() and the file read as such."""
    path = tmp_path / "plain.raw"
    path.write_bytes(bytes(24))
    for bad in [(4.5, 3, 2), (True, 3, 2), ("4", 3, 2)]:
        with pytest.raises(TypeError, match=r"dims must be three integers"):
            read_volume(path, dims=bad, dtype="uint8")
    assert read_volume(path, dims=np.array([4, 3, 2]), dtype="uint8").dims == (4, 3, 2)  # numpy integers pass


@pytest.mark.parametrize(
    "payload, message",
    [
        (bytes(24 + 1000), r"decompressed data too long: 1024 bytes, but 4x3x2 uint8 needs 24"),
        (bytes(23), r"decompressed data too short: 23 bytes, but 4x3x2 uint8 needs 24"),
    ],
    ids=["long", "short"],
)
def test_raw_gz_length_errors_say_too_long_or_short(tmp_path, payload, message):
    """A stream longer than the sidecar's size had been reported as 'has 25 bytes' (need + 1), however long."""
    path = tmp_path / "g.raw.gz"
    path.write_bytes(gzip.compress(payload))
    (tmp_path / "g.json").write_text(json.dumps({"dims_xyz": [4, 3, 2], "dtype": "uint8"}))
    with pytest.raises(VolumeFormatError, match=message) as excinfo:
        read_volume(path)
    assert one_line(excinfo).startswith("g.raw.gz: ")


LEGACY_HEAD = (
    "# vtk DataFile Version 3.0\nt\n{mode}\nDATASET STRUCTURED_POINTS\nDIMENSIONS 4 3 2\nSPACING 1 1 1\n"
    "ORIGIN 0 0 0\nPOINT_DATA 24\nSCALARS v float 1\nLOOKUP_TABLE default\n"
)
ASCII_VALUES = " ".join(str(i) for i in range(24)) + "\n"
BINARY_VALUES = np.arange(24, dtype=">f4").tobytes()


@pytest.mark.parametrize(
    "mode, tail, message",
    [
        ("ASCII", "24 25\n", r"more float values than POINT_DATA 24: '24' follows the last"),
        ("ASCII", "nan\n", r"more float values than POINT_DATA 24"),
        ("ASCII", "junk\n", r"'junk' follows the 24 float values"),
        ("BINARY", b"\x00", r"bytes that are no VTK section follow the 24 float values"),
        ("BINARY", np.arange(1, dtype=">f4").tobytes(), r"bytes that are no VTK section follow"),
        ("ASCII", "LOOKUP_TABLE t 1\n0 0 0 1\n", None),  # another section follows: fine
        ("BINARY", b"\nSCALARS w float 1\nLOOKUP_TABLE default\n" + BINARY_VALUES, None),
    ],
)
def test_legacy_vtk_fallback_refuses_extra_values(tmp_path, no_vtk, mode, tail, message):
    """Values beyond POINT_DATA's count had been dropped without a word (too few were an error already, and VTK
    refuses both); what follows the values must be another section."""
    values = ASCII_VALUES.encode() if mode == "ASCII" else BINARY_VALUES
    path = tmp_path / "x.vtk"
    path.write_bytes(LEGACY_HEAD.format(mode=mode).encode() + values + (tail.encode() if mode == "ASCII" else tail))
    if message is None:
        np.testing.assert_array_equal(read_volume(path).data.ravel(), np.arange(24))
        return
    with pytest.raises(VolumeFormatError, match=message) as excinfo:
        read_volume(path)
    assert one_line(excinfo).startswith("x.vtk: ")
