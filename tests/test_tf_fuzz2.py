"""Transfer-function edge cases: kernels against the float64 reference on tiny volumes, equality and digests (the
caches depend on them), and ParaView export of points beyond [0, 1]."""

from __future__ import annotations

import dataclasses
import re
import warnings

import numpy as np
import pytest
from support import l1
from warpvh.data_gen import make

import warpvh as vh
from warpvh import engine, reference
from warpvh.tf import PiecewiseLinear, Widgets2D, widget_table_error
from warpvh.tf_io import paraview_preset, tf_from_dict, tf_from_paraview

SHELLS = vh.Volume(make("nested_shells", 8))
CAM = vh.Camera(azimuth=30, elevation=20)
X = np.linspace(0.0, 1.0, 1001)


def blocks() -> vh.Volume:
    """Background 0 (the data minimum, x = 0 exactly) around blocks of 200 and 255."""
    data = np.zeros((8, 8, 8), np.uint8)
    data[2:6, 2:6, 2:6] = 200
    data[3:5, 3:5, 3:5] = 255
    return vh.Volume(data)


def plateau() -> tuple[vh.Volume, float]:
    """A plateau of 200 (the 8^3 voxels inside) in a background of 0, and its x (200 / 255)."""
    data = np.zeros((10, 10, 10), np.uint8)
    data[1:9, 1:9, 1:9] = 200
    return vh.Volume(data, value_range=(0, 255)), 200 / 255


def against_reference(vol, tf, rays=4, bins=16, gradient_bins=0, **kw):
    h = vh.visibility_histogram(vol, tf, CAM, rays=rays, bins=bins, gradient_bins=gradient_bins or None,
                                early_termination=0.0, device="cpu", **kw)  # fmt: skip
    ref = reference.march(vol, tf, CAM.place(vol, rays, rays), rays, rays, bins=bins, gradient_bins=gradient_bins,
                          gradient_max=h.settings["gradient_max"], early_termination=0.0)  # fmt: skip
    return h, ref


# ---------------------------------------------------------------------------------------------------------------
# bugs


@pytest.mark.parametrize("tf_eval", ["auto", "analytic"])
def test_a_step_at_the_first_point_matches_the_reference(tf_eval):
    """np.interp (the TF, its tables, the reference) takes a step's last value at its x, also at the first point; the
    march kernel's piecewise evaluation returned ys[0] for every x <= xs[0], so the background at x = 0 took the
    value before a step at x = 0 (0 instead of 0.3: VH L1 0.94, auto included, the other step making it analytic).
    The kernel now returns ys[0] only for x < xs[0]."""
    points = [(0.0, 0.0), (0.0, 0.3), (0.5, 0.3), (0.5, 0.2), (1.0, 0.2)]
    tf = vh.piecewise(points)
    xs, ys = np.array(points).T
    np.testing.assert_array_equal(tf.opacity(X), np.interp(X, xs, ys))  # the same function
    np.testing.assert_array_equal(tf.opacity(np.array([-3.0, 0.0])), [0.0, 0.3])
    h, ref = against_reference(blocks(), tf, tf_eval=tf_eval)
    assert h.settings["tf_eval"] == "analytic"
    assert ref["vh"][0] > 2.0 and l1(h.vh, ref["vh"]) < 1e-5
    assert tf.to_dict()["opacity"]["points"] == [list(p) for p in points]  # kept as given
    # a step at an inner first point: the value before it stays for x < x0
    inner = PiecewiseLinear([0.4, 0.4, 1.0], [0.1, 0.7, 0.7])
    np.testing.assert_array_equal(inner(np.array([0.0, 0.39, 0.4, 0.9])), [0.1, 0.1, 0.7, 0.7])
    h, ref = against_reference(blocks(), vh.TransferFunction(inner), tf_eval=tf_eval)
    assert l1(h.vh, ref["vh"]) < 1e-5


def test_replace_gives_a_fresh_digest():
    """`dataclasses.replace` passed the digest list on: the new TF kept the old digest, and the caches keyed by it
    returned the old TF's tables (VH L1 1.67 against the reference)."""
    tf1 = vh.gaussians([(0.5, 0.3, 0.1)])
    h1, ref1 = against_reference(SHELLS, tf1)
    tf2 = dataclasses.replace(tf1, opacity=vh.GaussianMixture([0.9], [0.7], [0.05]))
    assert tf2.digest != tf1.digest and tf2.digest == vh.gaussians([(0.9, 0.7, 0.05)]).digest
    h2, ref2 = against_reference(SHELLS, tf2)
    assert l1(h1.vh, ref1["vh"]) < 1e-4 and l1(h2.vh, ref2["vh"]) < 1e-4
    assert l1(ref1["vh"], ref2["vh"]) > 0.5
    table = np.full((3, 3), 0.5)
    t3 = vh.TransferFunction(tf1.opacity, opacity_2d=table)
    assert dataclasses.replace(t3, name="other").opacity_2d is t3.opacity_2d  # its own arrays are kept, not copied


def test_a_tf_does_not_share_the_callers_arrays():
    """A TF made from float64 arrays had kept views of them: changing the caller's array changed the TF under its
    old digest (the cached tables of the old values came back: VH L1 1.67 against the reference)."""
    peaks = np.array([[0.5, 0.3, 0.1]])
    tf = vh.gaussians(peaks)
    digest = tf.digest
    h, _ = against_reference(SHELLS, tf)
    peaks[0] = [0.9, 0.7, 0.05]
    assert tf.opacity.a[0] == 0.5 and tf.digest == digest
    again, ref = against_reference(SHELLS, tf)
    assert l1(again.vh, ref["vh"]) < 1e-4 and np.array_equal(again.vh, h.vh)
    xs, ys, table, k = np.array([0.0, 1.0]), np.array([0.2, 0.2]), np.ones((2, 2)), np.array([1.0, 2.0])
    rgb = np.ones((2, 3))
    w = [np.array([v]) for v in (0.5, 0.5, 0.5, 0.1, 0.2)]
    full = vh.TransferFunction(PiecewiseLinear(xs, ys), vh.ColorMap(xs, rgb), PiecewiseLinear(xs, k, hi=10),
                               opacity_2d=table)  # fmt: skip
    widgets = Widgets2D(*w)
    before = (full.to_dict(), widgets.to_dict())
    for arr in (xs, ys, table, k, rgb, *w):
        arr[...] = 0.0
    assert (full.to_dict(), widgets.to_dict()) == before


def test_equal_tfs_are_equal_and_hash_alike():
    """``tf == tf2`` had raised (the dataclass compared NumPy arrays with ==) and TFs could not be hashed; -0.0 and
    0.0, 1 and 1.0 gave different digests; an np.float32 unit distance crashed the digest; NumPy exponents were
    refused and True taken for k = 1."""
    a = vh.gaussians([(0.5, 0.5, 0.1), (0.3, 0.2, 0.05)])
    b = vh.gaussians([(0.5, 0.5, 0.1), (0.3, 0.2, 0.05)])
    assert a == b and hash(a) == hash(b) and {a: 1}[b] == 1 and a.opacity == b.opacity
    assert a != vh.gaussians([(0.5, 0.5, 0.1), (0.3, 0.2, 0.06)]) and a != dataclasses.replace(a, name="x")
    assert a != vh.piecewise([(0.0, 0.0), (1.0, 1.0)]) and a.opacity != a.color
    pairs = [
        (vh.gaussians([(0.5, 0.0, 0.1)]), vh.gaussians([(0.5, -0.0, 0.1)])),
        (vh.piecewise([(-0.0, 0.0), (1.0, 0.5)]), vh.piecewise([(0.0, -0.0), (1.0, 0.5)])),
        (vh.piecewise([(0, 1), (1, 1)], unit_distance=1), vh.piecewise([(0, 1), (1, 1)], unit_distance=1.0)),
        (vh.piecewise([(0, 1)], unit_distance=np.float32(0.5)), vh.piecewise([(0, 1)], unit_distance=0.5)),
        (vh.piecewise([(0, 1)], gradient_exponent=np.float32(2)), vh.piecewise([(0, 1)], gradient_exponent=2)),
        (vh.piecewise([(0, 1)], gradient_exponent=np.int64(3)), vh.piecewise([(0, 1)], gradient_exponent=3.0)),
        (vh.piecewise([(0, 1)], opacity_2d=[[-0.0, 1], [0, 1]]), vh.piecewise([(0, 1)], opacity_2d=[[0, 1], [0, 1]])),
        (vh.piecewise([(0, 1)], value_range=(-0.0, 1)), vh.piecewise([(0, 1)], value_range=(0.0, 1.0))),
    ]
    for p, q in pairs:
        assert p.digest == q.digest and p == q and hash(p) == hash(q)
        assert tf_from_dict(p.to_dict()).digest == p.digest
    for bad in (dict(gradient_exponent=True), dict(unit_distance=True), dict(gradient_exponent=np.nan),
                dict(unit_distance=np.nan), dict(value_range=(np.nan, 1.0)), dict(value_range=(1.0, 0.0))):  # fmt: skip
        with pytest.raises(ValueError, match=next(iter(bad))):
            vh.piecewise([(0, 1)], **bad)
    with pytest.raises(TypeError, match="name"):
        vh.piecewise([(0, 1)], name=3)


def test_points_beyond_the_kernels_float32_are_refused():
    """Piecewise points +-3e38 apart made the kernel's slope denominator infinite (an empty analytic VH: L1 1) and a
    mean beyond float32 an infinite one (a zero Gaussian where the reference has 0.5 exp(-0.005)). A huge sigma
    (flat Gaussian) within float32 stays exact."""
    with pytest.raises(ValueError, match="x positions"):
        vh.piecewise([(-3e38, 0.0), (3e38, 1.0)])
    with pytest.raises(ValueError, match="mu"):
        vh.gaussians([(0.5, 1e39, 1e40)])
    with pytest.raises(ValueError, match="gradient"):  # K(x) too
        vh.TransferFunction(vh.PiecewiseLinear([0, 1], [1, 1]),
                            gradient_exponent=PiecewiseLinear([-1e38, 1], [1, 2], name="gradient", hi=10))  # fmt: skip
    big = float(np.finfo(np.float32).max) / 4  # `warpvh.tf.COORD_MAX`
    for tf in (vh.piecewise([(-big, 0.0), (big, 1.0)]), vh.gaussians([(0.5, 3e37, 8e37)])):
        h, ref = against_reference(SHELLS, tf, tf_eval="analytic")
        assert ref["vh"].sum() > 0.5 and l1(h.vh, ref["vh"]) < 1e-5


def test_a_value_window_float32_cannot_resolve_warns():
    """The kernels classify float32 samples: float32 data 1000 + 0.01 f in the window [1000, 1000.01] holds ~160
    float32 values, and its VH was off by L1 0.026 (0.72 for a width of 0.001), silently. Such a window warns."""
    with pytest.warns(UserWarning, match=r"holds only ~164 float32 values"):
        vh.gaussians([(0.5, 0.5, 0.1)], value_range=(1000.0, 1000.01))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for vr in ((0.0, 4095.0), (900.0, 1200.0), (0.0, 1e-30), (-1e30, 1e30), (1e6, 1e6 + 1000)):
            vh.gaussians([(0.5, 0.5, 0.1)], value_range=vr)


@pytest.mark.parametrize(
    "tf",
    [
        vh.piecewise([(-1.0, 0.0), (2.0, 0.9)]),
        vh.piecewise([(-1.0, 0.0), (2.0, 0.9)], value_range=(10.0, 20.0)),
        vh.piecewise([(0.0, 0.0), (0.0, 0.8), (1.0, 0.8), (1.0, 0.1), (1.5, 0.4)]),
        vh.piecewise([(-2.0, 0.3), (-1.0, 0.6)]),
        vh.TransferFunction(vh.PiecewiseLinear([0, 1], [0, 1]), vh.ColorMap([-0.5, 1.5], [[0, 0, 0], [1, 1, 1]])),
    ],
    ids=["beyond", "beyond-data-units", "steps-on-the-ends", "all-below", "colour-beyond"],
)
def test_paraview_preset_of_points_beyond_the_range(tf):
    """A preset has no value range: read back in data units (which points beyond [0, 1] make it) it spans its points,
    so x = -1..2 had become 0..1: value_range (0, 30) for (10, 20) and opacity off by 0.3. Presets are cropped to the
    range the kernels evaluate."""
    preset = paraview_preset(tf)
    back = tf_from_paraview(preset, paraview_units="data" if tf.value_range else "auto")
    assert back.value_range == tf.value_range
    np.testing.assert_allclose(back.opacity(X), tf.opacity(X), atol=1e-12)
    np.testing.assert_allclose(back.color(X), tf.color(X), atol=1e-12)
    pts = np.asarray(preset["Points"]).reshape(-1, 4)
    lo, hi = tf.value_range or (0.0, 1.0)
    assert pts[0, 0] == lo and pts[-1, 0] == hi


@pytest.mark.parametrize("tf_eval", ["auto", "analytic"])
def test_a_colour_step_at_a_plateau_value_matches_the_reference(tf_eval):
    """Renders took the colour from a 1024-entry table whatever tf_eval (only the opacity was analytic): a colour step
    at the plateau's x was smeared over one cell, the centre pixel's rgba 0.52 off the reference. The colour is
    evaluated from its points now where tf_eval is "analytic", or "auto" and the table's error is above TABLE_RTOL
    (the opacity, a smooth ramp, stays tabulated there)."""
    vol, s = plateau()
    red, blue = [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]
    tf = vh.TransferFunction(vh.PiecewiseLinear([0, 1], [0, 0.6]), vh.ColorMap([0, s, s, 1], [red, red, blue, blue]))
    kw = dict(size=8, shading=False, jitter=0, early_termination=0.0, device="cpu")
    ref = reference.march(vol, tf, CAM.place(vol, 8, 8), 8, 8, render=True, early_termination=0.0)
    img = vh.render(vol, tf, CAM, tf_eval=tf_eval, **kw)
    np.testing.assert_allclose(img.rgba, ref["rgba"], atol=1e-5)
    assert ref["rgba"][4, 4, 2] > 0.7  # blue, the colour at the plateau's x
    assert img.settings["color_eval"] == "analytic" and img.settings["color_table_error"] is None
    assert img.settings["tf_eval"] == ("table" if tf_eval == "auto" else "analytic")
    table = vh.render(vol, tf, CAM, tf_eval="table", **kw)  # asked for: the table's error is reported
    assert table.settings["color_eval"] == "table" and table.settings["color_table_error"] > 0.4
    assert np.abs(table.rgba - ref["rgba"]).max() > 0.4


def test_a_colour_table_within_tolerance_is_kept():
    """With tf_eval "auto" a render keeps the colour table where its error, of the colour emitted per unit distance
    (c * A, relative to the peak opacity), is within TABLE_RTOL: a linear colour map, or a colour step where the TF
    is transparent. A histogram has no colour."""
    opacity = vh.GaussianMixture([0.8], [0.5], [0.05])  # zero beyond its cut at 0.5 -+ 0.3
    ramp = vh.ColorMap([0, 1], [[1, 0, 0], [0, 0, 1]])
    hidden = vh.ColorMap([0, 0.9, 0.9, 1], [[1, 0, 0], [1, 0, 0], [0, 0, 1], [0, 0, 1]])
    shown = vh.ColorMap([0, 0.5, 0.5, 1], [[1, 0, 0], [1, 0, 0], [0, 0, 1], [0, 0, 1]])
    for color in (ramp, hidden):
        tf = vh.TransferFunction(opacity, color)
        img = vh.render(SHELLS, tf, CAM, size=6, device="cpu")
        assert img.settings["color_eval"] == "table" and img.settings["color_table_error"] <= engine.TABLE_RTOL
        assert img.settings["color_table_error"] == engine.color_table_error(tf)
    assert engine.color_table_error(vh.TransferFunction(opacity, hidden)) == 0.0
    assert engine.color_table_error(vh.TransferFunction(opacity, shown)) > 0.1
    h = vh.visibility_histogram(SHELLS, vh.TransferFunction(opacity, shown), rays=4, device="cpu")
    assert h.settings["color_eval"] is None and h.settings["color_table_error"] is None


def test_the_widget_table_reports_its_error():
    """2D widgets are always looked up in a 512 x 256 node table, whose error was not reported (the 1D opacity
    table's and K(x)'s are): relative to the widgets' peak, at least the error at the cells' centres
    (`widget_table_error`, absolute), inf for a widget narrower than two cells. A 2D table is the TF itself."""
    base = vh.PiecewiseLinear([0, 1], [0.5, 0.5])
    errors = []
    for sx in (0.1, 0.005):
        w = Widgets2D([0.9], [0.5], [0.0], [sx], [0.1])
        h = against_reference(SHELLS, vh.TransferFunction(base, opacity_2d=w), gradient_bins=4)[0]
        errors.append(h.settings["table_2d_error"])
        np.testing.assert_allclose(errors[-1], widget_table_error(w) / 0.9, rtol=0.05)  # the peak: 0.9 at (0.5, 0)
    assert errors[0] < 1e-3 < 1e-2 < errors[1] < 0.1
    with pytest.warns(UserWarning, match="not resolved"):
        narrow = vh.TransferFunction(base, opacity_2d=Widgets2D([0.9], [0.5], [0.0], [0.001], [0.1]))
        assert against_reference(SHELLS, narrow, gradient_bins=4)[0].settings["table_2d_error"] == np.inf
    for tf in (vh.TransferFunction(base, opacity_2d=np.full((3, 3), 0.5)), vh.TransferFunction(base)):
        assert against_reference(SHELLS, tf, gradient_bins=4)[0].settings["table_2d_error"] is None


def test_a_delta_like_feature_between_plateaus_is_reported():
    """A Gaussian far narrower than the change of x over one step is hit or missed at random (here: missed, an empty
    VH), and nothing said so. It is reported now (settings, a warning) where the voxel edges that reach it mostly step
    over it: the blocks' edges 0 -> 200 (x 0 -> 0.78 in one voxel, 0.39 in a step of 0.5); one at the plateau's value
    is seen on the plateau, one beyond x = 1 never (the kernels clamp x), neither a broad one; a scene that needs no
    gradients does not compute them for the report."""
    vol = blocks()
    with pytest.warns(engine.UndersamplingWarning, match=r"x in \[0.449999, 0.450001\]"):
        h, ref = against_reference(vol, vh.gaussians([(1.0, 0.45, 1e-6)]))
    assert ref["vh"].sum() == 0.0 and h.settings["undersampled"]
    ((x0, x1, dx),) = h.settings["undersampled_features"]
    assert (x0, x1) == (0.45 - 1e-6, 0.45 + 1e-6) and dx == pytest.approx(100 / 255)
    assert not {"gradient", "gradient_magnitude"} & set(engine.volume_resources(vol, "cpu")._cache)
    box = vh.piecewise([(0.3, 0.0), (0.3, 0.8), (0.31, 0.8), (0.31, 0.0)])
    with pytest.warns(engine.UndersamplingWarning, match=r"x in \[0.3, 0.31\]"):
        assert against_reference(vol, box)[0].settings["undersampled"]
    pvol, s = plateau()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        beyond = vh.piecewise([(1.2, 0.0), (1.2, 0.8), (1.21, 0.8), (1.21, 0.0)], value_range=(0, 100))  # x <= 1
        for v, tf in ((vol, vh.gaussians([(1.0, 0.45, 0.3)])), (pvol, vh.gaussians([(1.0, s, 1e-6)])), (vol, beyond),
                      (vol, vh.piecewise([(0.3, 0.0), (0.31, 0.8), (1.0, 0.8)]))):  # fmt: skip
            h, ref = against_reference(v, tf)
            assert not h.settings["undersampled"] and h.settings["undersampled_features"] == []
    assert ref["vh"].sum() > 1.0  # the ramp up to a plateau: a step between plateaus, seen on them


def test_a_tf_lists_its_features():
    """`TransferFunction.features`: the x intervals samples must land in for a feature to be seen."""
    features = [
        (vh.piecewise([(0.2, 0.0), (0.3, 1.0), (0.4, 0.0), (0.5, 1.0), (0.55, 0.0)]), [[0.2, 0.4], [0.4, 0.55]]),
        (vh.piecewise([(0.2, 0.0), (0.3, 0.5), (0.3, 0.9), (0.4, 0.0)]), [[0.2, 0.4]]),  # a step inside a peak
        (vh.piecewise([(0.3, 0.0), (0.3001, 0.5), (1.0, 0.5)]), []),  # up to a plateau to the end: not a feature
        (vh.piecewise([(0.0, 0.0), (1.0, 0.0)]), []),
        (vh.gaussians([(0.5, 0.5, 0.1), (0.0, 0.3, 0.01), (0.5, 3.0, 0.1)]), [[0.4, 0.6]]),  # a = 0; cut beyond 1
        (vh.TransferFunction(vh.PiecewiseLinear([0, 1], [1, 1]), opacity_2d=Widgets2D([0.5], [0.2], [0], [0.1], [1])),
         [[0.1, 0.3]]),
    ]  # fmt: skip
    for tf, expected in features:
        np.testing.assert_allclose(tf.features(), np.reshape(expected, (-1, 2)))


# ---------------------------------------------------------------------------------------------------------------
# cases that were fine: the kernels against the float64 reference


WIDGETS = Widgets2D([0.9], [0.5], [0.0], [0.1], [0.1])
K_STEP = PiecewiseLinear([0.0, 0.5, 0.5, 1.0], [0.5, 0.5, 2.0, 2.0], name="k", hi=100)
FINE = [
    (vh.piecewise([(0.5, 0.3)]), "auto"),  # one point: constant
    (vh.piecewise([(0.0, 1.0), (1.0, 1.0)]), "auto"),  # opaque: clamped to 1 - 2^-24 as in the reference
    (vh.piecewise([(0.0, 0.0), (1.0, 0.0)]), "auto"),  # transparent
    (vh.piecewise([(0.0, 1e-9), (1.0, 1e-9)]), "analytic"),
    (vh.piecewise([(0.0, 1 - 1e-7), (1.0, 1 - 1e-7)]), "table"),
    (vh.piecewise([(0.0, 0.0), (0.3, 0.0), (0.3, 0.9), (0.3, 0.2), (1.0, 0.2)]), "auto"),  # a triple x
    (vh.piecewise([(0.0, 0.2), (1.0, 0.2), (1.0, 0.9)]), "analytic"),  # a step at the last point
    (vh.gaussians([(0.9, 0.5, 0.1), (0.9, 0.52, 0.1)]), "auto"),  # overlapping above 1: clipped
    (vh.gaussians([(0.0, 0.5, 0.1), (0.6, 0.3, 0.2)]), "auto"),  # amplitude 0
    (vh.gaussians([(0.9, 5.0, 0.1), (0.9, -0.3, 0.2)]), "auto"),  # means outside [0, 1]
    (vh.gaussians([(0.5, 0.5, 1e6)]), "analytic"),  # flat
    (vh.gaussians([(1.0, 0.45, 1e-6)]), "auto"),  # delta-like: unresolved by the table, analytic (and missed)
    (vh.piecewise([(0.0, 0.5), (1.0, 0.5)], gradient_exponent=0.0), "auto"),
    (vh.piecewise([(0.0, 0.5), (1.0, 0.5)], gradient_exponent=100.0), "auto"),
    (vh.TransferFunction(vh.PiecewiseLinear([0, 1], [0.5, 0.5]), gradient_exponent=K_STEP), "auto"),
    (vh.TransferFunction(vh.PiecewiseLinear([0, 1], [0.5, 0.5]), opacity_2d=WIDGETS), "auto"),
]


@pytest.mark.parametrize("tf, tf_eval", FINE, ids=[f"{i}-{e}" for i, (_, e) in enumerate(FINE)])
def test_edge_tfs_match_the_reference(tf, tf_eval):
    h, ref = against_reference(SHELLS, tf, gradient_bins=4 if tf.uses_gradient else 0, tf_eval=tf_eval)
    assert np.isfinite(h.vh).all()
    tol = 2e-3 if tf.opacity_2d is not None else 1e-4  # the widgets' 512 x 256 table: 2e-4 of the peak
    assert l1(h.vh, ref["vh"]) < tol or abs(h.vh - ref["vh"]).sum() < 1e-9
    total = h.vh.sum() + h.exit_transmittance + h.dropped_visibility
    assert np.isclose(total, h.rays_hit, rtol=2e-5, atol=1e-4)
    if isinstance(tf.opacity, vh.GaussianMixture) and tf.opacity.sigma.min() < 1e-4:
        assert h.settings["tf_eval"] == "analytic" and ref["vh"].sum() == 0.0  # missed between samples, and
        assert h.settings["undersampled"]  # reported (`test_a_delta_like_feature_between_plateaus_is_reported`)


def test_constant_volume_with_gradient_terms():
    """g = 0 exactly everywhere (gradient_max falls back to 1): g^k is 0 for k > 0, 1 for k = 0; a widget at g = 0."""
    vol = vh.Volume(np.full((8, 8, 8), 7.0, np.float32))
    for tf in (vh.TransferFunction(vh.PiecewiseLinear([0, 1], [0.5, 0.5]), opacity_2d=WIDGETS),
               vh.piecewise([(0, 0.5), (1, 0.5)], gradient_exponent=2.0),
               vh.piecewise([(0, 0.5), (1, 0.5)], opacity_2d=[[0.2, 1.0], [0.2, 1.0]])):  # fmt: skip
        h, ref = against_reference(vol, tf, gradient_bins=4)
        assert h.settings["gradient_max"] == 1.0
        assert np.allclose(h.vh, ref["vh"], rtol=1e-5, atol=1e-9) and np.allclose(h.vh2d, ref["vh2d"], atol=1e-6)


def test_a_step_at_a_plateau_value_matches_the_reference():
    """The reference interpolated as a weighted sum of the 8 corners, off by ~1e-13 on a plateau, so a TF step at
    the plateau's value flipped at random there (VH L1 0.02-0.08); it lerps as the kernels do now."""
    vol, s = plateau()
    for points in ([(0, 0), (s, 0), (s, 0.5), (1, 0.5)], [(0, 0), (s, 0.5), (s, 0.2), (1, 0.2)]):
        h, ref = against_reference(vol, vh.piecewise(points), rays=6)
        assert ref["vh"].sum() > 1.0 and l1(h.vh, ref["vh"]) < 1e-5


def test_the_tabulated_per_interval_exponent_reports_its_error():
    """K(x) is always looked up in a table (also with tf_eval="analytic"); its error is reported now: a K step is
    interpolated over one cell (k ~1.3 instead of 3 at a step on a data value)."""
    smooth = PiecewiseLinear([0.0, 1.0], [0.5, 3.0], name="k", hi=100)
    step = PiecewiseLinear([0.0, 0.5, 0.5, 1.0], [0.5, 0.5, 3.0, 3.0], name="k", hi=100)
    errors = []
    for k in (smooth, step, 2.0):
        tf = vh.TransferFunction(vh.GaussianMixture([0.9], [0.5], [0.2]), gradient_exponent=k)
        h, _ = against_reference(SHELLS, tf, tf_eval="analytic")
        errors.append(h.settings["modulation_table_error"])
    assert errors[0] < 1e-6 and errors[1] > 0.3 and errors[2] is None


def test_the_undersampling_warning_names_a_step_that_resolves_the_feature():
    """The warning had said "a step ~0.84 times as long resolves it" (on the real data from ~0.33 to "~1 times as
    long", a ratio rounded up to 1): it names the step now, in the smallest voxel spacings of MarchSettings.step and
    --step, rounded down, and that step is reported no more. The spacing here is headsq's (3.2, 3.2, 1.5)."""
    vol = vh.Volume(make("nested_shells", 16), spacing=(3.2, 3.2, 1.5))
    tf = vh.gaussians([(1.0, 0.5, 0.02)])

    def report(step):
        settings = vh.MarchSettings(step=step)
        return vh.visibility_histogram(vol, tf, CAM, rays=4, bins=8, gradient_bins=None, settings=settings,
                                       device="cpu").settings["undersampled"]  # fmt: skip

    with pytest.warns(engine.UndersamplingWarning, match=r"a step of ([0-9.]+) voxels resolves it, not 0\.5\)") as w:
        assert report(0.5)
    step = float(re.search(r"a step of ([0-9.]+) voxels", str(w[0].message)).group(1))
    assert 0.1 < step < 0.5
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert not report(step)
    with pytest.warns(engine.UndersamplingWarning):
        assert report(step * 1.01)
