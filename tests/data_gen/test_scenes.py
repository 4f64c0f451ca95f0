"""Tests for the synthetic scenes: shapes, dtypes, seeding and the documented structure."""

from __future__ import annotations

import numpy as np
import pytest
from warpvh.data_gen import SCENES, STRUCTURE, grid_coordinates, make, suggested_tf

DTYPE_RANGES = {"float32": (0.0, 1.0), "uint16": (0, 4095), "uint8": (0, 255), "int16": (-1024, 3071)}
SEEDED = [name for name in SCENES if STRUCTURE[name]["seeded"]]
UNSEEDED = [name for name in SCENES if not STRUCTURE[name]["seeded"]]


def _radius(n: int) -> tuple[np.ndarray, float]:
    z, y, x = grid_coordinates(n)
    return np.sqrt(x.astype(np.float64) ** 2 + y**2 + z**2), 2.0 / (n - 1)


def test_registry_names():
    assert set(SCENES) == {
        "nested_shells",
        "nested_hemispheres",
        "head_phantom",
        "vortex",
        "eccentric_blob",
        "thin_shell",
        "slab",
        "constant",
    }
    assert set(STRUCTURE) == set(SCENES)


@pytest.mark.parametrize("name", SCENES)
@pytest.mark.parametrize("dtype", DTYPE_RANGES)
def test_shape_dtype_range(name, dtype):
    a = make(name, (20, 17, 12), dtype=dtype)
    assert a.shape == (12, 17, 20)
    assert a.dtype == np.dtype(dtype)
    assert a.flags.c_contiguous
    lo, hi = DTYPE_RANGES[dtype]
    assert a.min() >= lo and a.max() <= hi


@pytest.mark.parametrize("name", SCENES)
def test_integer_dtypes_are_rounded_float(name):
    f = make(name, 16, seed=3)
    np.testing.assert_array_equal(make(name, 16, seed=3, dtype="uint16"), np.rint(f * 4095).astype(np.uint16))
    np.testing.assert_array_equal(make(name, 16, seed=3, dtype="uint8"), np.rint(f * 255).astype(np.uint8))
    np.testing.assert_array_equal(make(name, 16, seed=3, dtype="int16"), (np.rint(f * 4095) - 1024).astype(np.int16))


@pytest.mark.parametrize("name", SCENES)
def test_generator_matches_make_and_is_deterministic(name):
    a = make(name, 16, seed=5)
    np.testing.assert_array_equal(a, SCENES[name](16, seed=5))
    np.testing.assert_array_equal(a, make(name, 16, seed=5))


@pytest.mark.parametrize("name", SEEDED)
def test_seed_changes_seeded_scenes(name):
    assert not np.array_equal(make(name, 24, seed=0), make(name, 24, seed=1))


@pytest.mark.parametrize("name", UNSEEDED)
def test_seed_ignored_by_unseeded_scenes(name):
    np.testing.assert_array_equal(make(name, 16, seed=0), make(name, 16, seed=7))


@pytest.mark.parametrize("name", SCENES)
def test_suggested_tf(name):
    peaks = suggested_tf(name)
    assert len(peaks) >= 1
    for value, opacity, sigma in peaks:
        assert 0.0 <= value <= 1.0 and 0.0 < opacity <= 1.0 and 0.0 < sigma < 0.5


def test_nested_shells_layers():
    n = 48
    a = make("nested_shells", n).astype(np.float64)
    r, h = _radius(n)
    layers = STRUCTURE["nested_shells"]["layers"]
    values = [v for _, _, v in layers]
    assert values == sorted(values)  # brighter outwards
    for r_in, r_out, value in layers:
        inside = (r > r_in + h) & (r < r_out - h)
        assert inside.any()
        np.testing.assert_allclose(a[inside], value, atol=1e-6)
    np.testing.assert_array_equal(a[r < layers[0][0] - h], 0.0)
    np.testing.assert_array_equal(a[r > layers[-1][1] + h], 0.0)


def test_nested_hemispheres_cut():
    n = 40
    a = make("nested_hemispheres", n).astype(np.float64)
    s = STRUCTURE["nested_hemispheres"]
    assert s["cut_axis"] == "z" and s["kept_side"] == "+"
    z, _, _ = grid_coordinates(n)
    h = 2.0 / (n - 1)
    np.testing.assert_array_equal(a[z[:, 0, 0] < -h], 0.0)  # open side is empty
    assert a[z[:, 0, 0] > h].sum() > 0.0
    assert not np.allclose(a, a[::-1])
    r, _ = _radius(n)
    for r_in, r_out, value in s["layers"]:
        inside = (r > r_in + h) & (r < r_out - h) & (z > h)
        assert inside.any()
        np.testing.assert_allclose(a[inside], value, atol=1e-6)
    # seen from +z the outer shell comes first: its value is the lowest
    assert s["layers"][-1][2] < s["layers"][0][2]


def test_thin_shell():
    n = 48
    a = make("thin_shell", n).astype(np.float64)
    s = STRUCTURE["thin_shell"]
    r, h = _radius(n)
    half = 0.5 * s["thickness_voxels"] * h
    np.testing.assert_allclose(a[r < s["radius"] - half - h], s["interior_value"], atol=1e-6)
    np.testing.assert_array_equal(a[r > s["radius"] + half + h], 0.0)
    assert abs(a.max() - s["shell_value"]) < 1e-6
    band = np.abs(r - s["radius"]) < half
    assert (a[band] > s["interior_value"]).all()


@pytest.mark.parametrize("size", [16, 33, (40, 9, 5)])
def test_slab_closed_form(size):
    a = make("slab", size).astype(np.float64)
    s = STRUCTURE["slab"]
    x0, x1 = s["x_range"]
    _, _, x = grid_coordinates(size)
    x = x[0, 0].astype(np.float64)
    hx = x[1] - x[0]
    # every x-line is the same and integrates to value * width exactly
    np.testing.assert_array_equal(a, np.broadcast_to(a[:1, :1], a.shape))
    np.testing.assert_allclose(a[0, 0].sum() * hx, s["value"] * (x1 - x0), rtol=1e-6)
    np.testing.assert_allclose(a[0, 0][(x > x0 + hx / 2) & (x < x1 - hx / 2)], s["value"], atol=1e-6)
    np.testing.assert_array_equal(a[0, 0][(x < x0 - hx / 2) | (x > x1 + hx / 2)], 0.0)


def test_constant():
    assert np.all(make("constant", 16) == STRUCTURE["constant"]["value"])
    assert np.unique(make("constant", (5, 6, 7), dtype="uint16")).tolist() == [2048]


def test_eccentric_blob_off_centre():
    n = 32
    a = make("eccentric_blob", n).astype(np.float64)
    z, y, x = grid_coordinates(n)
    m = a.sum()
    centroid = [(a * c).sum() / m for c in (x, y, z)]
    np.testing.assert_allclose(centroid, STRUCTURE["eccentric_blob"]["centre"], atol=0.03)
    assert abs(a.max() - STRUCTURE["eccentric_blob"]["peak"]) < 0.05


def test_vortex_smooth_and_spread():
    a = make("vortex", 32, seed=2).astype(np.float64)
    assert a.max() < 1.0
    for axis in range(3):
        assert np.abs(np.diff(a, axis=axis)).max() < 0.25
    counts, _ = np.histogram(a, bins=5, range=(0.0, 1.0))
    assert (counts[:4] > 0).all()


def test_head_phantom_uint16_ct_values():
    n = 48
    s = STRUCTURE["head_phantom"]
    ct = s["ct_values"]
    a = make("head_phantom", n, seed=4, dtype="uint16").astype(np.int64)
    assert a.max() == 4095
    n_hi = s["n_outliers"]["high"]
    assert 1 <= (a >= s["outlier_range_ct"][0]).sum() <= n_hi
    assert (a == 0).sum() >= 1
    assert ((a >= 1900) & (a <= 2600)).sum() > 100  # bone
    assert ((a >= 1000) & (a <= 1100)).sum() > 100  # soft tissue
    assert a[0, 0, 0] <= 50 and a[-1, -1, -1] <= 50  # air corners
    c = n // 2
    assert abs(np.median(a[c - 2 : c + 2, c - 2 : c + 2, c - 2 : c + 2]) - ct["brain"]) < 10
    assert ct["muscle"] < ct["vessel"] < ct["bone"]


def test_head_phantom_bone_shell_and_vessels():
    n = 48
    s = STRUCTURE["head_phantom"]
    a = make("head_phantom", n, seed=1).astype(np.float64) * 4095
    z, y, x = grid_coordinates(n)
    ax, ay, az = s["semi_axes"]
    rho = np.sqrt((x / ax) ** 2 + (y / ay) ** 2 + (z / az) ** 2)
    rho_out = dict(s["layers"])
    bone = (rho > rho_out["brain"] + 0.035) & (rho < rho_out["bone"] - 0.035)
    assert bone.any()
    assert abs(np.median(a[bone]) - s["ct_values"]["bone"]) < 10
    brain = rho < rho_out["brain"] - 0.05
    vessel_voxels = np.abs(a[brain] - s["ct_values"]["vessel"]) < 50
    assert vessel_voxels.sum() >= 5
    assert not vessel_voxels.all()


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"name": "nope"}, "name"),
        ({"name": "slab", "size": 1}, "size"),
        ({"name": "slab", "size": (4, 4)}, "size"),
        ({"name": "slab", "size": (4, 1, 4)}, "size"),
        ({"name": "slab", "dtype": "float64"}, "dtype"),
        ({"name": "slab", "dtype": "banana"}, "dtype"),
        ({"name": "vortex", "seed": -1}, "seed"),
    ],
)
def test_bad_arguments_raise_value_error(kwargs, word):
    name = kwargs.pop("name")
    with pytest.raises(ValueError, match=word):
        make(name, **kwargs)


@pytest.mark.parametrize(
    ("kwargs", "word"), [({"size": 4.0}, "size"), ({"size": "8"}, "size"), ({"seed": 1.5}, "seed")]
)
def test_bad_argument_types_raise_type_error(kwargs, word):
    with pytest.raises(TypeError, match=word):
        make("constant", **kwargs)


def test_suggested_tf_unknown_name():
    with pytest.raises(ValueError, match="name"):
        suggested_tf("nope")
