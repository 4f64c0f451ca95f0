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
    monkeypatch.setattr(wio, "_import_vtk", lambda: None)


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
        monkeypatch.setattr(wio, "_import_vtk", lambda: None)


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
    with pytest.raises(VolumeFormatError, match=r"only scalar volumes are supported, got 3 components"):
        read_volume(tmp_path / "rgb.nrrd")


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
