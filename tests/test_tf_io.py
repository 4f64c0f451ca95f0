"""Tests for warpvh.tf_io: our JSON, ParaView presets, built-in presets, errors and atomic writes."""

from __future__ import annotations

import json
import os
import re
import warnings

import numpy as np
import pytest

from warpvh.tf import ColorMap, GaussianMixture, PiecewiseLinear, TransferFunction, Widgets2D, widget_table_error
from warpvh.tf_io import (
    PARAVIEW_MAX_EXTRA_POINTS,
    PARAVIEW_SEGMENT_SAMPLES,
    PRESETS,
    TFFormatError,
    _vtk_segment,
    check_tf_range,
    get_tf,
    paraview_preset,
    read_tf,
    tf_from_dict,
    tf_from_paraview,
    write_paraview,
    write_tf,
)
from warpvh.volume import Volume

X = np.linspace(0.0, 1.0, 201)
G = np.linspace(0.0, 1.0, 201)

# A ParaView-style export: a list of presets, one in [0, 1] with non-linear opacity segments, one in data units.
PARAVIEW_LIST = [
    {
        "Name": "Cool to Warm",
        "ColorSpace": "Diverging",
        "NanColor": [1, 1, 0],
        "RGBPoints": [
            0,
            0.23137,
            0.298039,
            0.752941,
            0.5,
            0.865003,
            0.865003,
            0.865003,
            1,
            0.705882,
            0.0156863,
            0.14902,
        ],
        "Points": [0, 0, 0.5, 0, 0.4, 0.2, 0.25, 0, 0.7, 0.8, 0.5, 0.5, 1, 1, 0.5, 0],
    },
    {
        "Name": "CT data",
        "ColorSpace": "RGB",
        "RGBPoints": [-1000, 0, 0, 0, 3000, 1, 1, 1],
        "Points": [-1000, 0, 0.5, 0, 1000, 0.5, 0.5, 0, 3000, 1, 0.5, 0],
    },
]


def _same(a: TransferFunction, b: TransferFunction) -> None:
    np.testing.assert_allclose(a.opacity(X), b.opacity(X), atol=1e-12)
    np.testing.assert_allclose(a.color(X), b.color(X), atol=1e-12)
    if a.uses_gradient:
        xx, gg = np.meshgrid(X, G, indexing="ij")
        np.testing.assert_allclose(a.opacity_at(xx, gg), b.opacity_at(xx, gg), atol=1e-12)
    assert a.uses_gradient == b.uses_gradient
    assert a.unit_distance == b.unit_distance
    assert a.value_range == b.value_range
    assert a.name == b.name


def _write(tmp_path, content, name="tf.json"):
    p = tmp_path / name
    p.write_text(content if isinstance(content, str) else json.dumps(content))
    return p


def _tfs() -> list[TransferFunction]:
    cmap = ColorMap([0.0, 0.5, 1.0], [[0, 0, 1], [0.5, 0.5, 0.5], [1, 0, 0]])
    return [
        TransferFunction(PiecewiseLinear([0.1, 0.4, 0.4, 0.9], [0.0, 0.3, 0.7, 1.0]), cmap, name="pw"),
        TransferFunction(GaussianMixture([0.5, 0.8], [0.3, 0.7], [0.05, 0.1]), cmap, name="gm"),
        TransferFunction(PiecewiseLinear([0, 1], [0, 1]), gradient_exponent=2.0, unit_distance=0.5, name="k"),
        TransferFunction(
            PiecewiseLinear([0, 1], [0, 1]),
            gradient_exponent=PiecewiseLinear([0.0, 1.0], [0.0, 4.0], name="k", hi=1e3),
            value_range=(-1000.0, 3000.0),
        ),
        TransferFunction(PiecewiseLinear([0, 1], [1, 1]), opacity_2d=np.array([[0.0, 1.0], [0.5, 0.25], [1, 1]])),
        TransferFunction(
            PiecewiseLinear([0, 1], [1, 1]),
            opacity_2d=Widgets2D([0.9, 0.4], [0.3, 0.7], [0.5, 0.2], [0.05, 0.1], [0.1, 0.3]),
        ),
    ]


# ---------------------------------------------------------------------------------------------------------------
# our format


@pytest.mark.parametrize("index", range(6))
def test_roundtrip_our_json(tmp_path, index):
    tf = _tfs()[index]
    assert tf_from_dict(tf.to_dict()).to_dict() == tf.to_dict()
    path = write_tf(tf, tmp_path / "tf.json")
    back = read_tf(path)
    _same(tf, back)
    assert back.digest == tf.digest
    assert isinstance(back.opacity, type(tf.opacity))


def test_data_units_dict():
    d = {
        "format": "warpvh-tf",
        "units": "data",
        "value_range": [1000, 3000],
        "opacity": {"type": "piecewise", "points": [[1000, 0], [2000, 1]]},
        "color": {"points": [[1000, 0, 0, 0], [3000, 1, 1, 1]]},
        "gradient_modulation": {"points": [[1000, 0], [3000, 2]]},
    }
    tf = tf_from_dict(d)
    assert tf.value_range == (1000.0, 3000.0)
    np.testing.assert_allclose(tf.opacity.xs, [0.0, 0.5])
    np.testing.assert_allclose(tf.color.xs, [0.0, 1.0])
    np.testing.assert_allclose(tf.gradient_exponent.xs, [0.0, 1.0])
    # inferred from the min / max point x (colour points included)
    del d["value_range"]
    assert tf_from_dict(d).value_range == (1000.0, 3000.0)
    # Gaussians in data units: mu and sigma scale with the range
    g = tf_from_dict(
        {"units": "data", "value_range": [0, 200], "opacity": {"type": "gaussians", "gaussians": [[1, 50, 10]]}}
    )
    np.testing.assert_allclose([g.opacity.mu[0], g.opacity.sigma[0]], [0.25, 0.05])
    with pytest.raises(TFFormatError, match="degenerate"):
        tf_from_dict({"units": "data", "opacity": {"type": "piecewise", "points": [[5, 0.1]]}})


def test_widgets_2d():
    """Data units map the widgets' x centres and widths; M is the clipped sum; the kernels' node table is within
    its measured error of M, and that error shrinks as the square of the cell."""
    d = {"units": "data", "value_range": [0, 200], "opacity": {"type": "piecewise", "points": [[0, 1], [200, 1]]},
         "widgets_2d": [[0.9, 50, 0.2, 10, 0.1], [0.8, 60, 0.3, 20, 0.2]]}  # fmt: skip
    tf = tf_from_dict(d)
    w = tf.widgets
    np.testing.assert_allclose(w.mx, [0.25, 0.3])
    np.testing.assert_allclose(w.sx, [0.05, 0.1])
    xx, gg = np.meshgrid(X, G, indexing="ij")
    zx, zg = (xx[..., None] - w.mx) / w.sx, (gg[..., None] - w.mg) / w.sg
    total = (w.a * np.exp(-0.5 * (zx**2 + zg**2)) * ((np.abs(zx) <= 6) & (np.abs(zg) <= 6))).sum(-1)
    np.testing.assert_allclose(tf.opacity_at(xx, gg), np.minimum(total, 1.0), atol=1e-15)
    assert total.max() > 1.0  # the clip is exercised
    err = widget_table_error(w)
    assert 0 < err < 1e-3
    coarse = widget_table_error(w, (256, 128))
    assert 3.0 < coarse / err < 5.0  # O(h^2)
    narrow = Widgets2D([1], [0.5], [0.5], [0.003], [0.1])
    assert widget_table_error(narrow) == np.inf  # under two cells
    with pytest.warns(UserWarning, match="not resolved"):
        TransferFunction(tf.opacity, opacity_2d=narrow).table_2d()
    assert tf.table_2d().shape == (512, 256) and tf.table_2d().max() > 1.0
    with pytest.raises(ValueError, match="widths must be"):
        Widgets2D([1], [0.5], [0.5], [0.1], [0.0])


# ---------------------------------------------------------------------------------------------------------------
# ParaView


def test_paraview_list_normalized_with_midpoint(tmp_path):
    path = _write(tmp_path, PARAVIEW_LIST, "presets.json")
    tf = read_tf(path)  # the first preset
    assert tf.name == "Cool to Warm" and tf.value_range is None
    np.testing.assert_allclose(tf.color(np.array([0.5])), [[0.865003] * 3])
    # segment 0..0.4 is linear; 0.4..0.7 has midpoint 0.25: half way up at x = 0.4 + 0.25 * 0.3
    np.testing.assert_allclose(tf.opacity(np.array([0.2, 0.475])), [0.1, 0.5], atol=1e-3)
    assert tf.opacity(np.array([0.55]))[0] > 0.5 + 0.05  # above the straight line (0.5)
    # segment 0.7..1 has sharpness 0.5: monotone, ends exact, mid value at its midpoint
    seg = tf.opacity(np.linspace(0.7, 1.0, 50))
    assert np.all(np.diff(seg) >= -1e-12)
    np.testing.assert_allclose(tf.opacity(np.array([0.7, 0.85, 1.0])), [0.8, 0.9, 1.0], atol=1e-3)
    assert tf.opacity.xs.size <= 4 + 2 * PARAVIEW_SEGMENT_SAMPLES
    assert read_tf(path, name="CT data").name == "CT data"
    with pytest.raises(TFFormatError, match=r"no preset named 'nope'.*'Cool to Warm', 'CT data'"):
        read_tf(path, name="nope")


def test_vtk_segment_semantics():
    s = np.linspace(0, 1, 11)
    np.testing.assert_allclose(_vtk_segment(s, 0.0, 1.0, 0.5, 0.0), s)  # linear
    np.testing.assert_allclose(_vtk_segment(np.array([0.3]), 0.0, 1.0, 0.3, 0.0), [0.5])  # midpoint -> half
    np.testing.assert_allclose(_vtk_segment(np.array([0.3]), 0.0, 1.0, 0.3, 0.7), [0.5])
    v = _vtk_segment(s, 0.2, 0.6, 0.5, 0.9)
    assert v.min() >= 0.2 and v.max() <= 0.6 and v[0] == pytest.approx(0.2) and v[-1] == pytest.approx(0.6)


def test_paraview_step_sharpness_one(tmp_path):
    p = _write(tmp_path, {"Name": "s", "RGBPoints": [0, 0, 0, 0, 1, 1, 1, 1], "Points": [0, 0, 0.5, 1.0, 1, 1, 0.5, 0]})
    np.testing.assert_allclose(read_tf(p).opacity(np.array([0.49, 0.51])), [0.0, 1.0])


def test_paraview_units(tmp_path):
    path = _write(tmp_path, PARAVIEW_LIST, "presets.json")
    tf = read_tf(path, name="CT data")  # auto: x outside [0, 1] -> data units
    assert tf.value_range == (-1000.0, 3000.0)
    np.testing.assert_allclose(tf.opacity(np.array([0.5])), [0.5])
    tf = read_tf(path, name="CT data", value_range=(-1000, 1000))
    np.testing.assert_allclose(tf.opacity(np.array([1.0])), [0.5])
    # normalized points read as data units
    tf = read_tf(path, paraview_units="data", value_range=(0, 2))
    assert tf.value_range == (0.0, 2.0)
    np.testing.assert_allclose(tf.color.xs, [0.0, 0.25, 0.5])
    # normalized points with value_range: stored as they are
    tf = read_tf(path, paraview_units="normalized", value_range=(0, 255))
    assert tf.value_range == (0.0, 255.0)
    np.testing.assert_allclose(tf.color.xs, [0.0, 0.5, 1.0])
    with pytest.raises(TFFormatError, match=r"outside \[0, 1\].*paraview_units='data'"):
        read_tf(path, name="CT data", paraview_units="normalized")


def test_paraview_without_points_is_ramp(tmp_path):
    p = _write(tmp_path, {"Name": "c", "RGBPoints": [0.2, 0, 0, 0, 0.6, 1, 1, 1]})
    np.testing.assert_allclose(read_tf(p).opacity(np.array([0.0, 0.4, 1.0])), [0.0, 0.5, 1.0])


@pytest.mark.parametrize("index", [0, 1, 3])
def test_paraview_roundtrip(tmp_path, index):
    tf = _tfs()[index]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        path = write_paraview(tf, tmp_path / "pv.json")
    (preset,) = json.loads(path.read_text())
    assert set(preset) >= {"Name", "ColorSpace", "RGBPoints", "Points"}
    back = read_tf(path, paraview_units="data" if tf.value_range else "auto")
    assert back.value_range == tf.value_range
    atol = 2e-3 if isinstance(tf.opacity, GaussianMixture) else 1e-9
    np.testing.assert_allclose(back.opacity(X), tf.opacity(X), atol=atol)
    np.testing.assert_allclose(back.color(X), tf.color(X), atol=1e-9)
    assert bool(caught) == tf.uses_gradient  # dropped gradient modulation is reported
    if isinstance(tf.opacity, GaussianMixture):
        assert 256 <= len(preset["Points"]) // 4 <= 320


def test_paraview_data_units_written():
    tf = PRESETS["ct-bone"]()
    pts = np.asarray(paraview_preset(tf)["Points"]).reshape(-1, 4)
    assert pts[0, 0] == 0.0 and pts[-1, 0] == 4095.0 and 1600.0 in pts[:, 0]


# ---------------------------------------------------------------------------------------------------------------
# presets and range checks


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_presets_finite(name, tmp_path):
    tf = get_tf(name)
    assert isinstance(tf, TransferFunction) and tf.name == name
    a = tf.opacity(np.linspace(0, 1, 4097))
    assert np.isfinite(a).all() and a.min() >= 0.0 and a.max() <= 1.0 and a.max() > 0.0
    c = tf.color(X)
    assert np.isfinite(c).all() and c.min() >= 0.0 and c.max() <= 1.0
    _same(tf, read_tf(write_tf(tf, tmp_path / f"{name}.json")))


def test_ct_presets_classify_head_phantom():
    tf = get_tf("ct-skin-muscle-bone")
    lo, hi = tf.value_range
    a = dict(
        zip(
            ["air", "brain", "skin", "muscle", "bone"],
            tf.opacity((np.array([24, 1030, 1070, 1100, 2300]) - lo) / (hi - lo)),
            strict=True,
        )
    )
    assert a["air"] < 1e-6 and a["brain"] < 0.01 < a["skin"] < a["muscle"] < 0.5 < a["bone"]
    bone = get_tf("ct-bone")
    assert bone.opacity(np.array([1100 / 4095]))[0] == 0.0 and bone.opacity(np.array([2600 / 4095]))[0] > 0.8


def test_check_tf_range():
    tf = TransferFunction(PiecewiseLinear([0, 1], [0, 1]), value_range=(2000, 3000), name="b")
    vol = Volume(np.arange(27, dtype=np.uint8).reshape(3, 3, 3) * 9)
    assert check_tf_range(tf, (0, 255)) == "TF value range [2000, 3000] lies outside the data range [0, 255]"
    assert check_tf_range(tf, vol) == "TF value range [2000, 3000] lies outside the data range [0, 234]"
    with pytest.raises(TFFormatError, match="outside the data range"):
        check_tf_range(tf, (0, 255), strict=True)
    assert check_tf_range(tf, (0, 2500)) is None
    assert check_tf_range(TransferFunction(PiecewiseLinear([0, 1], [0, 1])), (0, 1)) is None
    assert "zero over the whole data range" in check_tf_range(get_tf("ct-bone"), (0, 255))
    with pytest.warns(UserWarning, match="ct-bone: TF opacity is zero"):
        get_tf("ct-bone", volume=vol)


def test_get_tf_paths_and_unknown(tmp_path):
    path = write_tf(get_tf("ramp"), tmp_path / "r.json")
    assert get_tf(str(path)).name == "ramp"
    tf = get_tf("gaussians-4")
    assert get_tf(tf) is tf
    with pytest.raises(TFFormatError, match=r"unknown transfer function preset 'bone'; known presets: ramp, .*ct-bone"):
        get_tf("bone")
    with pytest.raises(FileNotFoundError, match="not found"):
        get_tf(str(tmp_path / "missing.json"))


# ---------------------------------------------------------------------------------------------------------------
# errors


GOOD = {"format": "warpvh-tf", "version": 1, "opacity": {"type": "piecewise", "points": [[0, 0], [1, 1]]}}


def _with(**changes):
    d = json.loads(json.dumps(GOOD))
    d.update(changes)
    return d


@pytest.mark.parametrize(
    ("content", "match"),
    [
        ("", "empty file"),
        ("  \n", "empty file"),
        ('{"format": "warpvh-tf",\n "opacity": }', "invalid JSON at line 2, column 13"),
        ("42", "expected a JSON object or list"),
        ({"hello": 1}, "neither a warpvh-tf file"),
        ({"format": "other"}, "unknown format 'other'"),
        ({"format": "warpvh-tf"}, "missing key 'opacity'"),
        (_with(version=7), "unsupported version 7"),
        (_with(opacity={"type": "spline"}), "opacity.type must be 'piecewise' or 'gaussians'"),
        (_with(opacity={"type": "piecewise"}), "missing key 'points' in opacity"),
        (_with(opacity={"type": "piecewise", "points": [[0, 0, 1]]}), r"\[x, a\] rows"),
        (_with(opacity={"type": "piecewise", "points": [[0, 0], [1]]}), "unequal length"),
        (_with(opacity={"type": "piecewise", "points": [[0, "a"]]}), "numbers only"),
        (_with(opacity={"type": "piecewise", "points": [[0, 1.5]]}), r"opacity must lie in \[0, 1\]"),
        (_with(opacity={"type": "piecewise", "points": [[0, -0.1]]}), r"opacity must lie in \[0, 1\]"),
        (_with(opacity={"type": "piecewise", "points": [[0.5, 0], [0.2, 1]]}), "non-decreasing, point 1 has x=0.2"),
        ('{"format": "warpvh-tf", "opacity": {"type": "piecewise", "points": [[0, NaN]]}}', "NaN or infinite"),
        (_with(opacity={"type": "gaussians", "gaussians": [[1.2, 0.5, 0.1]]}), "amplitudes must lie"),
        (_with(opacity={"type": "gaussians", "gaussians": [[1, 0.5, 0]]}), "sigma must be > 0"),
        (_with(color={"points": [[0, 1, 2, 0]]}), "colour components must lie"),
        (_with(color={"points": [[1, 0, 0, 0], [0, 1, 1, 1]]}), "color.points: x positions"),
        (_with(gradient_modulation={"k": -1}), "k must lie"),
        (_with(gradient_modulation={"k": 1, "points": [[0, 1]]}), "gradient_modulation must be"),
        (_with(opacity_2d=[[0, 1]]), "opacity_2d must be"),
        (_with(opacity_2d=[[0, 1], [2, 1]]), "opacity_2d: values must lie"),
        (_with(widgets_2d=[[0.5, 0.5, 0.5, 0.1]]), r"\[a, mx, mg, sx, sg\] rows"),
        (_with(widgets_2d=[[1.5, 0.5, 0.5, 0.1, 0.1]]), "widgets_2d: amplitudes must lie"),
        (_with(widgets_2d=[[0.5, 0.5, 1.5, 0.1, 0.1]]), "widgets_2d: gradient centres mg must lie"),
        (_with(widgets_2d=[[0.5, 0.5, 0.5, 0.1, 0]]), "widths sx, sg must be > 0"),
        (_with(widgets_2d=[[0.5, 0.5, 0.5, 0.1, 0.1]], opacity_2d=[[0, 1], [1, 1]]), "cannot both be given"),
        (_with(unit_distance=0), "unit_distance must be > 0"),
        (_with(value_range=[3, 3]), r"value_range \[3, 3\] is degenerate"),
        (_with(value_range=[5, 1]), "degenerate"),
        (_with(value_range=[0]), r"value_range must be \[lo, hi\]"),
        (_with(units="mm"), "units must be"),
        ([], "empty list of ParaView presets"),
        ([{"Name": "x"}], "missing key 'RGBPoints'"),
        ({"RGBPoints": [0, 0, 0]}, "4 numbers per point"),
        ({"RGBPoints": [[0, 0, 0, 0]]}, "flat list of numbers"),
        ({"RGBPoints": [0, 0, 0, 0, 1, 1, 1, 1.5]}, "RGBPoints: colour components"),
        ({"RGBPoints": [1, 0, 0, 0, 0, 1, 1, 1]}, "RGBPoints: x positions must be non-decreasing"),
        ({"RGBPoints": [0, 0, 0, 0, 1, 1, 1, 1], "Points": [0, 2, 0.5, 0]}, r"Points: opacity must lie in \[0, 1\]"),
        ({"RGBPoints": [0, 0, 0, 0, 1, 1, 1, 1], "Points": [0, 1, 1.5, 0]}, "midpoint and sharpness"),
        ({"RGBPoints": [5, 0, 0, 0]}, "degenerate"),
    ],
)
def test_malformed(tmp_path, content, match):
    path = _write(tmp_path, content)
    with pytest.raises(TFFormatError, match=match) as info:
        read_tf(path)
    msg = str(info.value)
    assert msg.startswith(str(path)) and "\n" not in msg


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found") as info:
        read_tf(tmp_path / "nope.json")
    assert "\n" not in str(info.value)


def test_tf_from_dict_errors_name_source():
    with pytest.raises(TFFormatError, match=r"^<dict>: missing key 'opacity'"):
        tf_from_dict({})
    with pytest.raises(TFFormatError, match="must be a JSON object"):
        tf_from_dict([1, 2])


# ---------------------------------------------------------------------------------------------------------------
# writing


def test_overwrite_refused(tmp_path):
    tf = get_tf("ramp")
    path = write_tf(tf, tmp_path / "a.json")
    before = path.read_text()
    with pytest.raises(FileExistsError, match="exists; pass overwrite=True") as info:
        write_tf(get_tf("gaussians-4"), path)
    assert "\n" not in str(info.value) and path.read_text() == before
    with pytest.raises(FileExistsError):
        write_paraview(tf, path)
    write_tf(get_tf("gaussians-4"), path, overwrite=True)
    assert read_tf(path).name == "gaussians-4"
    assert sorted(os.listdir(tmp_path)) == ["a.json"]


@pytest.mark.parametrize("overwrite", [False, True])
def test_atomic_no_temp_left_on_failure(tmp_path, monkeypatch, overwrite):
    path = tmp_path / "a.json"
    if overwrite:
        write_tf(get_tf("ramp"), path)
    before = sorted(os.listdir(tmp_path))

    def boom(*args, **kwargs):
        raise OSError("disk on fire")

    monkeypatch.setattr("warpvh.tf_io.os.replace", boom)
    monkeypatch.setattr("warpvh.tf_io.os.link", boom)
    with pytest.raises(OSError, match="disk on fire"):
        write_tf(get_tf("gaussians-4"), path, overwrite=overwrite)
    assert sorted(os.listdir(tmp_path)) == before
    if overwrite:
        assert read_tf(path).name == "ramp"


def test_write_into_missing_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match="folder does not exist"):
        write_tf(get_tf("ramp"), tmp_path / "no" / "a.json")


# ---------------------------------------------------------------------------------------------------------------
# numbers: huge integers, float32 range, booleans, versions


HUGE = 10**400  # a valid JSON integer that no float holds
_PV = {"RGBPoints": [0, 0, 0, 0, 1, 1, 1, 1], "Points": [0, 0, 0.5, 0, 1, 1, 0.5, 0]}


@pytest.mark.parametrize("big", [HUGE, 1e39, -1e39], ids=["huge-int", "1e39", "-1e39"])
@pytest.mark.parametrize(
    ("content", "field"),
    [
        (lambda b: {"RGBPoints": [0, 0, 0, 0, b, 1, 1, 1]}, "RGBPoints"),
        (lambda b: {**_PV, "Points": [0, 0, 0.5, 0, b, 1, 0.5, 0]}, "Points"),
        (lambda b: _with(opacity={"type": "piecewise", "points": [[0, 0], [b, 1]]}), "opacity.points"),
        (lambda b: _with(opacity={"type": "gaussians", "gaussians": [[0.5, b, 0.1]]}), "opacity.gaussians"),
        (lambda b: _with(color={"points": [[0, 0, 0, 0], [b, 1, 1, 1]]}), "color.points"),
        (lambda b: _with(gradient_modulation={"points": [[0, 1], [b, 1]]}), "gradient_modulation.points"),
        (lambda b: _with(gradient_modulation={"k": b}), "gradient_modulation.k"),
        (lambda b: _with(widgets_2d=[[0.5, b, 0.5, 0.1, 0.1]]), "widgets_2d"),
        (lambda b: _with(opacity_2d=[[0, 1], [b, 1]]), "opacity_2d"),
        (lambda b: _with(unit_distance=b), "unit_distance"),
        (lambda b: _with(value_range=[0, b] if b > 0 else [b, 0]), "value_range"),
    ],
)
def test_numbers_too_large_are_file_errors(tmp_path, content, field, big):
    path = _write(tmp_path, content(big))
    with pytest.raises(TFFormatError) as info:
        read_tf(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: {field}") and "\n" not in msg and len(msg) < 200


def test_integer_too_long_for_python_is_a_file_error(tmp_path):
    path = _write(
        tmp_path, '{"format": "warpvh-tf", "opacity": {"type": "piecewise", "points": [[0, 1%s]]}}' % ("0" * 5000)
    )
    with pytest.raises(TFFormatError, match="too many digits"):
        read_tf(path)


def test_large_integers_that_fit_are_numbers(tmp_path):
    """Integers beyond int64 but within float32 (numpy would make them objects) are ordinary numbers."""
    tf = read_tf(_write(tmp_path, {"RGBPoints": [0, 0, 0, 0, 10**20, 1, 1, 1]}))
    assert tf.value_range == (0.0, 1e20)


def test_data_points_mapped_beyond_float32(tmp_path):
    d = _with(units="data", opacity={"type": "piecewise", "points": [[0, 0], [3e38, 1]]})
    with pytest.raises(TFFormatError, match=r"opacity.points: point 1 .* too far outside value_range"):
        tf_from_dict(d, value_range=(0, 1e-30))


@pytest.mark.parametrize(
    ("content", "field"),
    [
        (_with(opacity={"type": "piecewise", "points": [[0, False], [True, 1]]}), "opacity.points"),
        (_with(opacity={"type": "gaussians", "gaussians": [[True, 0.5, 0.1]]}), "opacity.gaussians"),
        (_with(color={"points": [[0, 0, 0, 0], [1, True, 1, 1]]}), "color.points"),
        (_with(gradient_modulation={"points": [[0, True], [1, 1]]}), "gradient_modulation.points"),
        (_with(widgets_2d=[[0.5, 0.5, 0.5, 0.1, True]]), "widgets_2d"),
        (_with(opacity_2d=[[0, True], [1, 1]]), "opacity_2d"),
        (_with(value_range=[False, 1]), "value_range"),
        (_with(unit_distance=True), "unit_distance"),
        ({"RGBPoints": [0, 0, 0, 0, True, 1, 1, 1]}, "RGBPoints"),
        ({**_PV, "Points": [0, 0, 0.5, False, 1, 1, 0.5, 0]}, "Points"),
    ],
)
def test_booleans_are_not_numbers(tmp_path, content, field):
    path = _write(tmp_path, content)
    with pytest.raises(TFFormatError, match=rf"^{re.escape(str(path))}: {field}.*numbers?\b"):
        read_tf(path)


def test_integral_float_version_accepted(tmp_path):
    assert read_tf(_write(tmp_path, _with(version=1.0))).name == "tf"
    for bad in (1.5, 2.0, True, "1"):
        with pytest.raises(TFFormatError, match="unsupported version"):
            read_tf(_write(tmp_path, _with(version=bad)))


# ---------------------------------------------------------------------------------------------------------------
# a value_range override is the caller's argument, not the file's


@pytest.mark.parametrize(
    "bad",
    [(0, float("inf")), (0, HUGE), (0, 1e39), (True, 2), (3, 3), (0,), (1e7, 1e7 + 1e-9), (-3e38, 3e38)],
    ids=["inf", "huge-int", "1e39", "bool", "degenerate", "short", "narrow", "wide"],
)
@pytest.mark.parametrize("content", [GOOD, PARAVIEW_LIST], ids=["warpvh-tf", "paraview"])
def test_bad_override_is_a_value_error_naming_it(tmp_path, content, bad):
    path = _write(tmp_path, content)
    with pytest.raises(ValueError, match=r"^value_range override") as info:
        read_tf(path, value_range=bad)
    assert not isinstance(info.value, TFFormatError) and str(path) not in str(info.value)
    with pytest.raises(ValueError, match=r"^value_range override"):
        get_tf(str(path), value_range=bad)
    with pytest.raises(ValueError, match=r"^value_range override"):
        tf_from_dict(GOOD, value_range=bad)
    with pytest.raises(ValueError, match=r"^value_range override"):
        read_tf(_write(tmp_path, "not json", "broken.json"), value_range=bad)  # the option is checked first


def test_bad_range_in_file_still_names_the_file(tmp_path):
    path = _write(tmp_path, _with(value_range=[0, 1e39]))
    with pytest.raises(TFFormatError, match=rf"^{re.escape(str(path))}: value_range"):
        read_tf(path)
    assert read_tf(path, value_range=(0, 10)).value_range == (0.0, 10.0)  # a good override replaces it


# ---------------------------------------------------------------------------------------------------------------
# ParaView presets with many non-linear segments


def _curved_preset(n: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    x = np.sort(rng.random(n))
    x[0], x[-1] = 0.0, 1.0
    pts = np.stack([x, rng.random(n), rng.uniform(0.1, 0.9, n), rng.uniform(0.05, 0.9, n)], axis=1)
    return {"Name": "curved", "RGBPoints": [0, 0, 0, 0, 1, 1, 1, 1], "Points": pts.ravel().tolist()}


def _reference_opacity(preset: dict, x: np.ndarray) -> np.ndarray:
    """vtkPiecewiseFunction evaluated segment by segment (no resampling)."""
    pts = np.asarray(preset["Points"]).reshape(-1, 4)
    out = np.empty_like(x)
    for (x1, y1, mid, sharp), (x2, y2) in zip(pts[:-1], pts[1:, :2], strict=True):
        inside = (x >= x1) & (x <= x2)
        out[inside] = _vtk_segment((x[inside] - x1) / (x2 - x1), y1, y2, mid, sharp)
    return out


def test_paraview_many_curved_segments_match_vtk():
    preset = _curved_preset(200)
    tf = tf_from_paraview(preset)
    assert tf.opacity.xs.size == 1 + 199 * PARAVIEW_SEGMENT_SAMPLES
    x = tf.opacity.xs  # the samples lie on the vtk curve
    np.testing.assert_allclose(tf.opacity(x), _reference_opacity(preset, x), atol=1e-12)
    pts = np.asarray(preset["Points"]).reshape(-1, 4)
    np.testing.assert_array_equal(tf.opacity(pts[:, 0]), pts[:, 1])  # every node is hit exactly


def test_paraview_too_many_curved_segments_refused_fast(tmp_path):
    import time

    path = _write(tmp_path, [_curved_preset(20_000)], "pv.json")
    t0 = time.perf_counter()
    with pytest.raises(TFFormatError, match=rf"^{re.escape(str(path))}: Points: 19999 non-linear segments"):
        read_tf(path)
    assert time.perf_counter() - t0 < 5.0
    # linear nodes add no points: many of them are fine
    n = PARAVIEW_MAX_EXTRA_POINTS + 10
    flat = np.stack([np.linspace(0, 1, n), np.zeros(n), np.full(n, 0.5), np.zeros(n)], axis=1)
    tf = tf_from_paraview({"RGBPoints": [0, 0, 0, 0, 1, 1, 1, 1], "Points": flat.ravel().tolist()})
    assert tf.opacity.xs.size == n


def test_get_tf_applies_a_value_range_to_presets_and_refuses_file_options():
    """A preset's value_range override had been dropped without a word (only files took it)."""
    tf = get_tf("ct-bone", value_range=(0.0, 1.0))
    assert tf.value_range == (0.0, 1.0) and get_tf("ct-bone").value_range != (0.0, 1.0)
    with pytest.raises(TypeError, match="paraview_units: only for TF files"):
        get_tf("ct-bone", paraview_units="data")
    with pytest.raises(ValueError, match="value_range override"):
        get_tf("ct-bone", value_range=(1.0, 0.0))
