"""View-independent histograms: view sets, OVH, RVH and hybrid against hand-computable cases and references."""

from __future__ import annotations

import numpy as np
import pytest
from support import l1, scene_tf
from warpvh.data_gen import make

import warpvh as vh
from warpvh import independent as ind
from warpvh import reference, viewsets
from warpvh.camera import radial_frame

SHELLS = vh.Volume(make("nested_shells", 20))
SHELLS_TF = scene_tf("nested_shells")
#: Almost transparent: T stays ~1, so a Jacobian-weighted radial march measures volume.
GLASS = vh.piecewise([(0.0, 1e-6), (1.0, 1e-6)])


def box_histogram(volume, bins, k=3):
    """Histogram of trilinear samples at the midpoints of a k-times finer grid of cells over the box (the T ~ 1 limit
    of any radial VH). The grid had run from face to face (np.linspace), weighting the faces' samples in full: 0.03
    off the volume's histogram (L1, vortex 16^3; the midpoints: 0.003, as 3e6 random points)."""
    g = np.stack(np.meshgrid(*((np.arange(k * n) + 0.5) / (k * n) * (n - 1) for n in volume.dims), indexing="ij"),
                 axis=-1)  # fmt: skip
    vals = reference._trilinear(volume.data.astype(np.float64), g.reshape(-1, 3))
    x = np.clip((vals - volume.value_range[0]) * volume.value_scale, 0, 1)
    return np.bincount(np.minimum((x * bins).astype(int), bins - 1), minlength=bins).astype(np.float64)


# --- view sets ------------------------------------------------------------------------------------------------


def test_fibonacci_sphere_is_uniform_and_deterministic():
    s = viewsets.sphere(200)
    d = s.directions()
    assert d.shape == (200, 3) and np.allclose(np.linalg.norm(d, axis=1), 1)
    assert np.linalg.norm(d.mean(axis=0)) < 0.01  # balanced
    assert np.array_equal(d, viewsets.sphere(200).directions())
    # equal-area bands: as many points above z = 0.5 as 1/4 of them
    assert abs((d[:, 2] > 0.5).sum() - 50) <= 1
    h = viewsets.sphere(50, hemisphere=True).directions()
    assert (h[:, 2] > 0).all() and abs(h[:, 2].mean() - 0.5) < 0.01
    assert viewsets.ViewSet.from_dict(s.to_dict()) == s


def test_cylinder_rings_and_heights():
    c = viewsets.cylinder(8, 3, max_elevation=30)
    a = c.angles()
    assert len(c) == 24 and a.shape == (24, 2)
    assert np.allclose(a[:8, 1], 30) and np.allclose(a[8:16, 1], 0) and np.allclose(a[16:, 1], -30)
    assert np.allclose(a[:8, 0], np.arange(8) * 45)
    with pytest.raises(ValueError, match="hemisphere"):
        viewsets.ViewSet("cylinder", 4, hemisphere=True)
    with pytest.raises(ValueError, match="count"):
        viewsets.sphere(0)


def test_views_look_at_the_centre():
    vs = viewsets.sphere(10, orthographic=False)
    for v, e in zip(vs.views(SHELLS, 8, 8), vs.directions()):
        assert np.allclose(-v.forward, e, atol=1e-9)
        assert np.allclose(v.eye + np.dot(SHELLS.center - v.eye, v.forward) * v.forward, SHELLS.center, atol=1e-9)


def test_view_sets_are_placed_as_their_cameras():
    """`ViewSet.views` places all views at once (`Camera.place_orbits`): bit-identical to placing each camera; polar
    orbits get a finite frame."""
    for vs in (viewsets.sphere(65), viewsets.sphere(9, hemisphere=True, orthographic=False, up=(0.3, -0.2, 1.0)),
               viewsets.cylinder(5, 3, max_elevation=80.0)):  # fmt: skip
        together = vs.views(SHELLS, 12, 7)
        one_by_one = [c.place(SHELLS, 12, 7) for c in vs.cameras()]
        for a, b in zip(together, one_by_one, strict=True):
            for field in ("eye", "forward", "right", "up"):
                assert np.array_equal(getattr(a, field), getattr(b, field))
    polar = vh.Camera(azimuth=30.0, elevation=90.0)
    v = polar.place_orbits(SHELLS, 8, 8, [30.0, 30.0], [90.0, -90.0])
    assert v[0].up.tolist() == polar.place(SHELLS, 8, 8).up.tolist() and np.isfinite(v[1].right).all()


# --- omni-directional -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["post", "fractional", "nearest"])
def test_omni_of_one_view_is_the_view_histogram(device, mode):
    cam = vh.Camera(azimuth=30, elevation=20)
    # deterministic (int64) bins: exact on every device; float32 atomics on CUDA add in any order
    a = vh.visibility_histogram(SHELLS, SHELLS_TF, cam, rays=16, mode=mode, deterministic=True, device=device)
    b = ind.omni_histogram(SHELLS, SHELLS_TF, [cam], rays=16, mode=mode, deterministic=True, device=device)
    assert np.array_equal(a.vh, b.vh) and np.array_equal(a.vh2d, b.vh2d)
    c = ind.omni_histogram(SHELLS, SHELLS_TF, [cam], rays=16, mode=mode, device=device)
    np.testing.assert_allclose(c.vh, a.vh, rtol=1e-5, atol=1e-9)
    assert np.array_equal(a.data_hist, b.data_hist) and np.array_equal(a.data_hist2d, b.data_hist2d)
    assert a.rays_hit == b.rays_hit
    assert np.isclose(a.exit_transmittance, b.exit_transmittance, rtol=1e-9)
    assert b.settings["n_views"] == 1 and b.settings["histogram"] == "omni"


def test_omni_is_the_sum_of_view_histograms_in_any_batching(device):
    vs = viewsets.sphere(7, orthographic=False)
    views = vs.views(SHELLS, 12, 12)
    one = [vh.visibility_histogram(SHELLS, SHELLS_TF, v, rays=12, device=device) for v in views]
    for per_launch in (1, 3, 1000):
        o = ind.omni_histogram(SHELLS, SHELLS_TF, vs, rays=12, device=device, rays_per_launch=per_launch * 144)
        np.testing.assert_allclose(o.vh, sum(h.vh for h in one), rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(o.vh2d, sum(h.vh2d for h in one), rtol=1e-6, atol=1e-9)
        assert o.rays_hit == sum(h.rays_hit for h in one)
        total = o.vh.sum() + o.exit_transmittance + o.dropped_visibility
        assert np.isclose(total, o.rays_hit, rtol=2e-5)


def test_deterministic_omni_is_bit_identical_in_any_batching(device):
    vs = viewsets.sphere(6)
    runs = [ind.omni_histogram(SHELLS, SHELLS_TF, vs, rays=12, deterministic=True, device=device,
                               rays_per_launch=k * 144) for k in (1, 4, 6)]  # fmt: skip
    for r in runs[1:]:
        assert np.array_equal(r.vh, runs[0].vh) and np.array_equal(r.vh2d, runs[0].vh2d)
        assert (r.rays_hit, r.exit_transmittance) == (runs[0].rays_hit, runs[0].exit_transmittance)


def test_sphere_omni_of_a_symmetric_volume_does_not_depend_on_the_view_count(device):
    """Nested shells about the centre look the same from everywhere: the OVHs of 6 and of 48 views agree in shape
    (at 32 bins) and per view in mass, up to the sampling of the rotated ray grids (a few percent here)."""
    kw = dict(rays=24, bins=32, gradient_bins=None, device=device)
    few = ind.omni_histogram(SHELLS, SHELLS_TF, viewsets.sphere(6), **kw)
    many = ind.omni_histogram(SHELLS, SHELLS_TF, viewsets.sphere(48), **kw)
    assert l1(few.normalized(), many.normalized()) < 0.06
    assert np.isclose(few.vh.sum() / 6, many.vh.sum() / 48, rtol=0.03)


def test_cylinder_omni_runs_in_2d(device):
    vs = viewsets.cylinder(4, 2, orthographic=False)
    h = ind.omni_histogram(SHELLS, SHELLS_TF, vs, rays=10, device=device)
    assert h.settings["n_views"] == 8 and h.settings["views"]["kind"] == "cylinder"
    assert h.vh.sum() > 0 and h.vh2d is not None
    alone = ind.omni_histogram(SHELLS, SHELLS_TF, vs, rays=10, gradient_bins=None, device=device)  # kernel 1D bins
    np.testing.assert_allclose(h.vh, alone.vh, rtol=1e-5, atol=1e-6 * h.vh.max())


# --- radial and hybrid ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["spherical", "cylindrical"])
def test_radial_of_nested_shells_matches_the_float64_reference(device, kind):
    h = ind.radial_histogram(SHELLS, SHELLS_TF, kind, rays=(24, 12), bins=32, gradient_bins=None, device=device)
    frame = radial_frame(SHELLS, kind)
    ref = reference.march(SHELLS, SHELLS_TF, frame, 24, 12, bins=32, rays=kind)["vh"]
    assert h.settings["radius"] == frame.half_width and h.settings["histogram"] == "radial"
    np.testing.assert_allclose(h.vh, ref, rtol=2e-4, atol=2e-5 * ref.max())


def test_radial_about_an_off_centre_point_matches_the_reference(device):
    c = (6.0, 11.0, 8.0)
    h = ind.radial_histogram(SHELLS, SHELLS_TF, "spherical", c, rays=(24, 12), bins=32, gradient_bins=None,
                             device=device)  # fmt: skip
    frame = radial_frame(SHELLS, "spherical", c)
    ref = reference.march(SHELLS, SHELLS_TF, frame, 24, 12, bins=32, rays="spherical")["vh"]
    np.testing.assert_allclose(h.vh, ref, rtol=2e-4, atol=2e-5 * ref.max())


@pytest.mark.parametrize("kind", ["spherical", "cylindrical"])
def test_jacobian_off_centre_and_hybrid_give_the_data_histogram(device, kind):
    """With T ~ 1 every radial VH, about any centre, measures the volume of each value: the data histogram of
    the box in shape; and R_p^k-weighted sums of different centres agree in magnitude."""
    vol = vh.Volume(make("vortex", 24))
    expected = box_histogram(vol, 16)
    kw = dict(rays=(96, 64), bins=16, gradient_bins=None, settings=vh.MarchSettings(step=0.25), device=device)
    c = vol.center + np.array([5.0, -3.0, 4.0])
    off = ind.radial_histogram(vol, GLASS, kind, c, **kw)
    mid = ind.radial_histogram(vol, GLASS, kind, **kw)
    hyb = ind.hybrid_histogram(vol, GLASS, kind=kind, **kw)
    for h in (off, mid, hyb):  # 0.006 at most (against a face-to-face grid it had passed at 0.03 by luck)
        assert l1(h.vh / h.vh.sum(), expected / expected.sum()) < 0.012
    # a ray stands for d(theta) d(phi) with weight r^2 / R^2, or d(theta) * 2 H / height with weight r / R
    scale = [h.settings["radius"] ** 2 if kind == "spherical" else h.settings["radius"] * h.settings["half_height"]
             for h in (off, mid)]  # fmt: skip
    assert np.isclose(off.vh.sum() * scale[0], mid.vh.sum() * scale[1], rtol=0.02)
    assert np.allclose(hyb.settings["weights"], 1.0)  # octant centres all have the same radius
    mixed = ind.hybrid_histogram(vol, GLASS, [c, vol.center], kind=kind, **kw)
    w = mixed.settings["weights"]
    assert w[0] == 1.0 and w[1] < 1.0
    np.testing.assert_allclose(mixed.vh, off.vh + w[1] * mid.vh, rtol=1e-6)


@pytest.mark.parametrize("scale", [1e-15, 1e18])
def test_radial_histograms_do_not_depend_on_the_units(device, scale):
    """Radii below 1e-12 had been floored to it (an empty VH at spacing 1e-15), and an off-centre radial frame had
    been refused as a camera beyond float32 (its radius taken for an image's extent at unit depth)."""
    c = np.array([6.0, 11.0, 8.0])
    kw = dict(rays=(16, 8), bins=32, gradient_bins=8, device=device)
    scaled = vh.Volume(SHELLS.data, spacing=scale)
    for kind in ("spherical", "cylindrical"):
        a = ind.radial_histogram(SHELLS, SHELLS_TF, kind, c, **kw)
        b = ind.radial_histogram(scaled, SHELLS_TF, kind, c * scale, **kw)
        assert a.vh.sum() > 0.1 and l1(b.vh, a.vh) < 1e-4 and l1(b.vh2d, a.vh2d) < 1e-4
    a, b = (ind.hybrid_histogram(v, SHELLS_TF, 8, **kw) for v in (SHELLS, scaled))
    assert l1(b.vh, a.vh) < 1e-4


def test_hybrid_of_one_centre_is_the_radial_histogram(device):
    kw = dict(rays=(16, 8), bins=32, gradient_bins=8, deterministic=True, device=device)
    a = ind.radial_histogram(SHELLS, SHELLS_TF, **kw)
    b = ind.hybrid_histogram(SHELLS, SHELLS_TF, 1, **kw)
    assert np.array_equal(a.vh, b.vh) and np.array_equal(a.vh2d, b.vh2d)


def test_octant_centres():
    c = ind.octant_centers(SHELLS)
    lo, hi = SHELLS.box
    assert c.shape == (8, 3)
    assert np.allclose(np.sort(np.unique(c[:, 0])), [lo[0] + (hi[0] - lo[0]) / 4, lo[0] + 3 * (hi[0] - lo[0]) / 4])
    assert ind.octant_centers(SHELLS, 27).shape == (27, 3)
    with pytest.raises(ValueError, match="cube"):
        ind.octant_centers(SHELLS, 6)


def test_bad_arguments_name_themselves():
    with pytest.raises(ValueError, match="kind"):
        ind.radial_histogram(SHELLS, SHELLS_TF, "conical")
    with pytest.raises(ValueError, match="center"):
        ind.radial_histogram(SHELLS, SHELLS_TF, "spherical", (1.0, 2.0))
    with pytest.raises(ValueError, match="centers"):
        ind.hybrid_histogram(SHELLS, SHELLS_TF, [[1.0, 2.0]])
    with pytest.raises(TypeError, match="views"):
        ind.omni_histogram(SHELLS, SHELLS_TF, ["+x"])
    with pytest.raises(ValueError, match="bins"):
        ind.omni_histogram(SHELLS, SHELLS_TF, 2, bins=0)
    with pytest.raises(ValueError, match="cuda:all"):
        if not vh.engine.wp.get_cuda_devices():
            ind.omni_histogram(SHELLS, SHELLS_TF, 2, device="cuda:all")
        else:
            raise ValueError("cuda:all present")


def test_partials_of_different_bins_rays_or_kinds_are_not_added():
    """Adding partial sums that do not match had been a numpy broadcast error (4 and 3 bins), silently garbage (a
    1-bin side broadcast over 4 bins, a 2D sum on one side dropped, other rays per view) or a TypeError (None + 2D);
    now a ValueError naming what differs, in either order and through `sum_partials`."""

    def part(bins=4, bins2d=8, rays=(2, 3), fixed=False, scale=None):
        dtype = np.int64 if fixed else np.float64
        return ind.Partial(vh=np.ones(bins, dtype), vh2d=None if bins2d is None else np.ones(bins2d, dtype),
                           tally=np.array([6, 0, 0], np.int64), n_views=1, fixed=fixed,
                           settings={"fixed_point_scale": scale}, width=rays[0], height=rays[1])  # fmt: skip

    cases = [(part(bins2d=None), r"vh2d bins \(none and 8\)"), (part(bins=1), r"vh bins \(1 and 4\)"),
             (part(bins=3), r"vh bins \(3 and 4\)"), (part(bins2d=6), r"vh2d bins \(6 and 8\)"),
             (part(rays=(3, 2)), r"rays per view \(3x2 and 2x3\)"), (part(fixed=True), r"kinds")]  # fmt: skip
    for other, message in cases:
        with pytest.raises(ValueError, match=rf"^cannot add partial sums of different {message}"):
            other + part()
        with pytest.raises(ValueError, match=r"^cannot add partial sums of different "):
            part() + other
        with pytest.raises(ValueError, match=rf"^cannot add partial sums of different {message}"):
            ind.sum_partials([other, other, part()])
    with pytest.raises(ValueError, match=r"fixed-point scales \(4.29497e\+09 and 8\)"):
        part(fixed=True) + part(fixed=True, scale=8.0)
    merged = part(rays=(0, 0))  # merged shards do not record their rays
    total = ind.sum_partials([merged, part(), part()])
    assert (total.width, total.height, total.n_views) == (2, 3, 3) and total.vh.tolist() == [3.0] * 4
    assert total.vh2d.tolist() == [3.0] * 8 and total.tally.tolist() == [18, 0, 0]
