"""Fuzzing the synthetic scenes and `warpvh gen`: tiny and non-cubic sizes, every dtype, seeds, the head phantom's
documented maximum, grids too coarse for a scene, sizes beyond this machine's memory, and gen's files read back."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import warpvh.data_gen._common as common
from click.testing import CliRunner
from warpvh.cli.main import cli
from warpvh.data_gen import SCENES, STRUCTURE, make

DTYPES = {"float32": (0.0, 1.0), "uint16": (0, 4095), "uint8": (0, 255), "int16": (-1024, 3071)}
SIZES = [2, 3, 4, 5, 7, 16, (2, 3, 5), (7, 2, 4), (16, 3, 2)]


def _make(name, size, **kw):
    """``make`` and the warnings it gave."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        a = make(name, size, **kw)
    return a, [str(w.message) for w in caught]


def _gen(*args):
    r = CliRunner().invoke(cli, ["gen", *map(str, args)], catch_exceptions=False)
    lines = [line for line in r.stderr.splitlines() if line.strip() and not line.startswith("Warp CUDA")]
    return r, lines


@pytest.mark.parametrize("size", SIZES)
def test_every_scene_dtype_at_tiny_and_odd_sizes(size):
    """Finite, in the dtype's range, shaped (nz, ny, nx), reproducible; one value everywhere only with a warning
    (and never for the constant scene, which is one value by design)."""
    nx, ny, nz = (size,) * 3 if isinstance(size, int) else size
    for name in SCENES:
        for dtype, (lo, hi) in DTYPES.items():
            a, warned = _make(name, size, seed=7, dtype=dtype)
            assert a.shape == (nz, ny, nx) and a.dtype == np.dtype(dtype) and a.flags.c_contiguous
            assert np.isfinite(a.astype(np.float64)).all() and a.min() >= lo and a.max() <= hi
            np.testing.assert_array_equal(a, _make(name, size, seed=7, dtype=dtype)[0])
            flat = a.min() == a.max()
            assert bool(warned) == (flat and name != "constant"), (name, size, dtype, warned)
            if warned:
                assert len(warned) == 1 and "too coarse" in warned[0] and name in warned[0]


def test_a_blob_missed_by_the_grid_warns():
    """At 3^3 the voxels sit at -1, 0, 1: the blob at 0.5 falls between them and every voxel is 0."""
    a, warned = _make("eccentric_blob", 3)
    assert not a.any() and warned and "3x3x3" in warned[0]
    for size in (4, 16, (20, 17, 12)):
        for name in SCENES:
            assert _make(name, size)[1] == [], (name, size)


def test_warning_names_the_caller():
    with pytest.warns(UserWarning, match="too coarse") as rec:
        make("thin_shell", 2)
    assert rec[0].filename == __file__


@pytest.mark.parametrize("size", [2, 3, 4, 5, 7, 8, 10, 16, 24, (12, 10, 8)])
def test_head_phantom_maximum_is_4095_at_every_size_and_seed(size):
    """The documented outlier of exactly 4095 survives outliers that land on its voxel (at 16^3 seed 19 and 24^3
    seed 114 a zero outlier had hidden it; at 3^3 every outlier shares the centre voxel)."""
    seeds = range(120) if size in (16, 24) else range(12)
    for seed in seeds:
        if size == 24 and seed not in (0, 114):
            continue
        assert make("head_phantom", size, seed=seed, dtype="uint16").max() == 4095, (size, seed)
        assert make("head_phantom", size, seed=seed).max() == 1.0


def test_head_phantom_at_common_sizes_keeps_its_zero_outliers():
    for size in (16, 24, 32):
        for seed in range(3):
            a = make("head_phantom", size, seed=seed, dtype="uint16")
            assert (a == 0).sum() >= 1 and a.max() == 4095


@pytest.mark.parametrize("size", [4, 7, (9, 4, 5)])
def test_seeds(size):
    for name in SCENES:
        a, b = _make(name, size, seed=0)[0], _make(name, size, seed=1)[0]
        assert np.array_equal(a, b) != STRUCTURE[name]["seeded"], name
        assert _make(name, size, seed=2**70)[0].shape == a.shape  # any non-negative int seeds numpy's generator


def test_sizes_beyond_this_machines_memory_are_refused_before_allocating(monkeypatch):
    monkeypatch.setattr(common, "_memory_bytes", lambda: 1 << 20)  # 1 MiB
    with pytest.raises(ValueError, match=r"size 64x64x64: vortex needs about 0\.00635 GiB .* 0\.000977 GiB"):
        make("vortex", 64)
    assert make("slab", 32).shape == (32, 32, 32)  # 2 x 128 KiB
    with pytest.raises(ValueError, match="size 100000000000x2x2: slab needs"):
        make("slab", (10**11, 2, 2))


def test_gen_refuses_a_size_beyond_memory_in_one_line(tmp_path):
    for size in ("100000", "2x2x100000000000"):
        r, lines = _gen("vortex", "--size", size, "-o", tmp_path / "v.nrrd")
        assert r.exit_code == 2, r.output
        assert lines[-1].startswith("Error: Invalid value for '--size': size ") and "GiB of memory" in lines[-1]
    assert list(tmp_path.iterdir()) == []


def test_gen_refuses_a_spacing_that_npy_cannot_hold(tmp_path):
    r, lines = _gen("slab", "--size", "4", "--spacing", "1,2,3", "-o", tmp_path / "a.npy")
    assert r.exit_code == 2 and "'--spacing'" in lines[-1] and ".npy" in lines[-1] and ".npz" in lines[-1]
    assert list(tmp_path.iterdir()) == []
    r, _ = _gen("slab", "--size", "4", "--spacing", "1", "-o", tmp_path / "a.npy")
    assert r.exit_code == 0, r.output


def test_gen_warns_on_stderr_when_the_scene_vanishes(tmp_path):
    r, lines = _gen("eccentric_blob", "--size", "3", "-o", tmp_path / "b.nrrd")
    assert r.exit_code == 0 and any("too coarse" in line for line in lines), r.output


@pytest.mark.parametrize("ext", [".nrrd", ".npz", ".npy", ".raw"])
def test_gen_files_read_back_exactly(tmp_path, ext):
    """Every dtype through every format and `warpvh info`: the bytes of `make`, dims, dtype and spacing."""
    from warpvh.io import read_volume

    spacing = [0.5, 2.0, 0.003] if ext != ".npy" else [1.0, 1.0, 1.0]
    for dtype in DTYPES:
        for name in ("head_phantom", "slab"):
            out = tmp_path / (f"{name}_7x3x5_{dtype}.raw" if ext == ".raw" else f"{name}-{dtype}{ext}")
            args = ["--spacing", ",".join(map(str, spacing))] if ext != ".npy" else []
            r, _ = _gen(name, "--size", "7x3x5", "--dtype", dtype, "--seed", "3", *args, "-o", out, "--json")
            assert r.exit_code == 0, r.output
            assert json.loads(r.stdout)["volume"]["spacing"] == spacing
            info = CliRunner().invoke(cli, ["info", str(out), "--json"], catch_exceptions=False)
            v = json.loads(info.stdout)["volume"]
            assert v["dims"] == [7, 3, 5] and v["dtype"] == dtype and v["spacing"] == spacing
            vol = read_volume(out)
            ref = make(name, (7, 3, 5), seed=3, dtype=dtype)
            assert vol.data.dtype == ref.dtype and vol.data.tobytes() == ref.tobytes()
            if ext == ".raw":
                assert json.loads(out.with_suffix(".json").read_text())["spacing_xyz"] == spacing
