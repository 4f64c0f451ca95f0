"""Camera and view-independent extremes: tilted and polar up vectors, wide fields of view from inside the volume,
hand-made views, launch sizes, and validation errors that name their argument."""

from __future__ import annotations

import numpy as np
import pytest
from support import l1, scene_tf
from warpvh.data_gen import make

import warpvh as vh
from warpvh import independent as ind
from warpvh import reference, viewsets

SHELLS = vh.Volume(make("nested_shells", 12), spacing=(1.0, 1.2, 0.8), origin=(-3.0, 2.0, 0.5))
SHELLS_TF = scene_tf("nested_shells")


def conserved(h: vh.VisibilityHistogram) -> bool:
    total = h.vh.sum() + h.exit_transmittance + h.dropped_visibility
    return bool(np.isclose(total, h.rays_hit, rtol=2e-5, atol=1e-4))


@pytest.mark.parametrize("up", [(1.0, 0.0, 0.0), (0.3, -0.2, 1.0), (1.0, 1.0, 1.0), (0.0, -1.0, 0.0)])
def test_elevation_is_measured_from_the_plane_normal_to_up(up):
    """Azimuth 0 was world x and elevation was added to x's own elevation about ``up``: an up along x put every
    elevation-0 eye on the pole (all azimuths one view), a cylinder about x collapsed onto the pole, and a Fibonacci
    sphere about any tilted up crowded one side (all 400 views of a full sphere about x within 86 degrees of it).
    Eyes now sit at the set's `directions` in the frame (world x made normal to up, ..., up)."""
    u = np.asarray(up) / np.linalg.norm(up)
    x = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])  # world y for up along x
    base = (x - u * (x @ u)) / np.linalg.norm(x - u * (x @ u))
    frame = np.stack([base, np.cross(u, base), u])
    for vs in (viewsets.sphere(200, up=up), viewsets.sphere(60, hemisphere=True, up=up),
               viewsets.cylinder(6, 3, max_elevation=40.0, up=up, orthographic=False)):  # fmt: skip
        eyes = np.array([-v.forward for v in vs.views(SHELLS, 4, 4)])
        np.testing.assert_allclose(eyes, vs.directions() @ frame, atol=1e-12)
    full = np.array([-v.forward for v in viewsets.sphere(200, up=up).views(SHELLS, 4, 4)])
    assert np.linalg.norm(full.mean(axis=0)) < 0.01  # balanced about the centre
    hemi = np.array([-v.forward for v in viewsets.sphere(60, hemisphere=True, up=up).views(SHELLS, 4, 4)])
    assert (hemi @ u).min() > 0 and abs((hemi @ u).mean() - 0.5) < 0.01
    ring = [vh.Camera(azimuth=a, up=up).place(SHELLS, 4, 4) for a in (0.0, 90.0, 180.0)]
    for v in ring:
        assert abs(v.forward @ u) < 1e-12 and abs(np.linalg.norm(v.forward) - 1) < 1e-12
    assert abs(ring[0].forward @ ring[1].forward) < 1e-12 and ring[0].forward @ ring[2].forward < -1 + 1e-12
    # the poles: finite frames, continuous with the orbit just below them
    for el in (90.0, -90.0):
        pole = vh.Camera(azimuth=30.0, elevation=el, up=up).place(SHELLS, 4, 4)
        near = vh.Camera(azimuth=30.0, elevation=el * (1 - 1e-9), up=up).place(SHELLS, 4, 4)
        np.testing.assert_allclose(pole.forward, -np.sign(el) * u, atol=1e-12)
        for name in ("forward", "right", "up"):
            np.testing.assert_allclose(getattr(pole, name), getattr(near, name), atol=1e-6)


def test_an_omni_histogram_about_a_tilted_up_is_the_one_about_z_of_the_turned_volume(device):
    """The omni-directional VH of a sphere of views about up = x is that about z of the volume turned to bring x
    onto z, to float32 rounding: the same directions and image frames relative to the data (the old sphere about x
    had crowded one side of the volume: L1 0.5 on this scene)."""
    vol = vh.Volume(make("nested_hemispheres", 10))
    turned = vh.Volume(np.ascontiguousarray(np.transpose(vol.data, (2, 0, 1))))  # world (x, y, z) -> (y, z, x)
    kw = dict(rays=12, bins=16, gradient_bins=None, device=device)
    tf = scene_tf("nested_hemispheres")
    about_x = ind.omni_histogram(vol, tf, viewsets.sphere(24, up=(1.0, 0.0, 0.0)), **kw)
    about_z = ind.omni_histogram(turned, tf, viewsets.sphere(24), **kw)
    assert about_x.vh.sum() > 10.0 and conserved(about_x)
    assert l1(about_x.vh, about_z.vh) < 1e-5


@pytest.mark.parametrize("fov", [179.9, 179.99999])
def test_wide_fov_from_inside_the_volume_matches_the_reference(device, fov):
    """Perspective rays had started where they cross the plane through the volume centre: from an eye inside the
    box, a ray at 89.999995 degrees crosses it 2e7 units away, where float32 lost the chord (VH L1 0.39 at fov
    179.99999, 7e-5 at 179.9). An eye within two radii now starts its rays at itself."""
    cam = vh.Camera(azimuth=20, elevation=10, distance=2.0, fov=fov)
    h = vh.visibility_histogram(SHELLS, SHELLS_TF, cam, rays=6, bins=32, gradient_bins=None, device=device)
    ref = reference.march(SHELLS, SHELLS_TF, cam.place(SHELLS, 6, 6), 6, 6, bins=32)
    assert h.rays_hit == 36 and ref["vh"].sum() > 10.0
    assert l1(h.vh, ref["vh"]) < 2e-5 and conserved(h)
    img = vh.render(SHELLS, SHELLS_TF, cam, size=6, jitter=0, device=device)
    ref = reference.march(SHELLS, SHELLS_TF, cam.place(SHELLS, 6, 6), 6, 6, render=True)
    np.testing.assert_allclose(img.transmittance.ravel(), ref["transmittance"], atol=1e-5)
    hit = ref["depth"] > 0  # depth is still measured from the eye
    assert hit.sum() > 10
    np.testing.assert_allclose(img.depth.ravel()[hit], ref["depth"][hit], rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("where", ["corner", "edge", "face"])
def test_an_eye_on_the_box_counts_the_rays_the_reference_counts(device, where):
    """A perspective eye exactly on a corner or an edge of the box: rays leaving the box at once had come out of the
    plane through the centre with chords of ~1e-6 (float32 rounding of a point 10 units away) and counted as hits
    (13 rays for the reference's 8, each absorbing ~1e-6)."""
    lo, hi = SHELLS.box
    c = SHELLS.center
    eye = {"corner": hi, "edge": np.array([hi[0], hi[1], c[2]]), "face": np.array([c[0], lo[1], c[2]])}[where]
    for forward in ((-1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, 1.0), (-1.0, -1.0, -1.0)):
        f = np.asarray(forward) / np.linalg.norm(forward)
        right = np.cross(f, [0.3, 0.5, 0.8])
        right /= np.linalg.norm(right)
        view = vh.View(eye, f, right, np.cross(right, f), 0.8, 0.6, False)
        h = vh.visibility_histogram(SHELLS, SHELLS_TF, view, rays=(7, 5), bins=32, gradient_bins=None, device=device)
        ref = reference.march(SHELLS, SHELLS_TF, view, 7, 5, bins=32)
        assert h.rays_hit == int((ref["state"] != 0).sum()) and conserved(h)
        assert l1(h.vh, ref["vh"]) < 1e-4 if ref["vh"].sum() > 0.1 else h.vh.sum() < 1e-5


def test_hand_made_views_are_checked():
    """A View of forward 0 had hit nothing (an empty VH, no error); an orthographic one of forward length 2 had
    stepped in half-lengths, its opacity halved; NaN was reported as an eye 'nan units away'; list fields had passed
    the march and failed in the report (AttributeError)."""

    def view(eye=(-10.0, 8.6, 4.9), forward=(1.0, 0.0, 0.0), hw=4.0, ortho=True):
        return vh.View(np.asarray(eye, float), np.asarray(forward, float), np.array([0.0, 1.0, 0.0]),
                       np.array([0.0, 0.0, 1.0]), hw, hw, ortho)  # fmt: skip

    for bad, match in ((view(forward=(0.0, 0.0, 0.0)), r"view 0: forward must be a unit vector"),
                       (view(forward=(2.0, 0.0, 0.0)), r"view 0: forward must be a unit vector"),
                       (view(forward=(0.0, 0.0, 0.0), ortho=False), r"view 0: forward must be a unit vector"),
                       (view(eye=(np.nan, 0.0, 0.0)), r"view 0: eye must be three finite numbers"),
                       (view(hw=np.inf), r"view 0: half_width must be a finite number")):  # fmt: skip
        with pytest.raises(ValueError, match=match):
            vh.visibility_histogram(SHELLS, SHELLS_TF, bad, rays=4, device="cpu")
    with pytest.raises(ValueError, match=r"view 1: forward must be a unit vector"):
        ind.omni_histogram(SHELLS, SHELLS_TF, [view(), view(forward=(0.0, 0.5, 0.0))], rays=4, device="cpu")
    listed = vh.View([-10.0, 8.6, 4.9], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], 4.0, 4.0, True)
    a = vh.visibility_histogram(SHELLS, SHELLS_TF, listed, rays=4, gradient_bins=None, device="cpu")
    b = vh.visibility_histogram(SHELLS, SHELLS_TF, view(), rays=4, gradient_bins=None, device="cpu")
    assert a.vh.sum() > 0.5 and np.array_equal(a.vh, b.vh) and a.settings["camera"]["eye"] == [-10.0, 8.6, 4.9]


def test_launches_stay_within_the_int32_ray_index(monkeypatch):
    """``rays_per_launch`` is capped so that a launch never holds more rays than the kernels' int32 ray index (the
    view of a ray is ray // (width * height)): 3 views of 2^30 rays had been asked for in one launch."""
    seen = []

    class Spy(ind.Marcher):
        def __init__(self, volume, tf, views, *args, **kwargs):
            seen.append(len(views))
            super().__init__(volume, tf, views, *args, **kwargs)

    monkeypatch.setattr(ind, "Marcher", Spy)
    monkeypatch.setattr(ind, "MAX_LAUNCH_RAYS", 2 * 16 + 5)  # stands for 2^31 - 1: two 4 x 4 views a launch
    views = viewsets.sphere(5).views(SHELLS, 4, 4)
    part = ind.march_views(SHELLS, SHELLS_TF, views, 4, 4, settings=vh.MarchSettings(), bins=8, gradient_bins=0,
                           mode="post", gradient_range=None, device="cpu", rays_per_launch=1 << 40)  # fmt: skip
    assert max(seen) == 2 and part.n_views == 5
    kw = dict(rays=4, bins=8, gradient_bins=None, device="cpu")
    whole = ind.omni_histogram(SHELLS, SHELLS_TF, viewsets.sphere(5), rays_per_launch=np.int64(1 << 40), **kw)
    np.testing.assert_allclose(whole.vh, part.histograms()[0], rtol=1e-6)


BAD_ARGUMENTS = [
    # numbers that are not numbers: numpy's "ufunc 'isfinite' not supported" (a TypeError naming nothing)
    (lambda: vh.Camera(azimuth="10"), TypeError, "azimuth"),
    (lambda: vh.Camera(fov=None), TypeError, "fov"),
    (lambda: vh.Camera(distance="3"), TypeError, "distance"),
    (lambda: vh.Camera(azimuth=np.array([1.0, 2.0])), TypeError, "azimuth"),  # "truth value of an array ..."
    (lambda: vh.Camera(distance=np.array([1.0, 2.0])), TypeError, "distance"),
    (lambda: vh.Camera(elevation=1j), TypeError, "elevation"),  # had been accepted
    (lambda: vh.Camera(up="z"), TypeError, "up"),  # "could not convert string to float"
    (lambda: vh.Camera(up=None), TypeError, "up"),
    (lambda: vh.Camera(center="c"), TypeError, "center"),
    (lambda: vh.Camera(view=["+x"]), ValueError, "view"),  # "unhashable type: 'list'"
    (lambda: vh.Camera(orthographic="no"), TypeError, "orthographic"),  # had been taken as True
    (lambda: vh.Camera().place(SHELLS, 0, 4), ValueError, "width"),  # ZeroDivisionError
    (lambda: vh.Camera().place_orbits(SHELLS, 4, 4, [0.0, 1.0], [0.0]), ValueError, "azimuth and elevation"),
    (lambda: vh.Camera().place_orbits(SHELLS, 4, 4, [np.nan], [0.0]), ValueError, "azimuth"),
    (lambda: viewsets.sphere(True), ValueError, "count"),  # had been one view
    (lambda: viewsets.sphere(4, hemisphere="no"), TypeError, "hemisphere"),  # had been a hemisphere
    (lambda: viewsets.sphere(4, orthographic="no"), TypeError, "orthographic"),
    (lambda: viewsets.cylinder(4, 2, max_elevation="10"), TypeError, "max_elevation"),
    (lambda: ind.radial_histogram(SHELLS, SHELLS_TF, "spherical", "c", rays=4), TypeError, "center"),
    (lambda: ind.radial_histogram(SHELLS, SHELLS_TF, axis="z", rays=4), TypeError, "axis"),
    (lambda: ind.hybrid_histogram(SHELLS, SHELLS_TF, True, rays=4), TypeError, "centers"),  # had been 1 centre
    (lambda: ind.hybrid_histogram(SHELLS, SHELLS_TF, "octants", rays=4), TypeError, "centers"),
    (lambda: ind.hybrid_histogram(SHELLS, SHELLS_TF, [[1, 2, 3], [1, 2]], rays=4), TypeError, "centers"),
    (lambda: ind.omni_histogram(SHELLS, SHELLS_TF, 2, rays=4, rays_per_launch=True), ValueError, "rays_per_launch"),
    (lambda: ind.omni_histogram(SHELLS, SHELLS_TF, 2, rays=True), TypeError, "rays"),  # had been 1 x 1
    (lambda: vh.visibility_histogram(SHELLS, SHELLS_TF, rays=4, skip_empty="no"), TypeError, "skip_empty"),  # Warp
    (lambda: vh.MarchSettings(deterministic="yes"), TypeError, "deterministic"),
    (lambda: vh.MarchSettings(early_termination="0"), ValueError, "early_termination"),  # "'<=' not supported"
]


@pytest.mark.parametrize("call, error, name", BAD_ARGUMENTS)
def test_bad_arguments_raise_errors_naming_them(call, error, name):
    with pytest.raises(error, match=name):
        call()


def test_numbers_of_every_kind_are_accepted():
    """numpy numbers are numbers (a float32 step had been refused), tiny and huge up vectors are directions (their
    squares had under- or overflowed: 'up must be non-zero', a RuntimeWarning), and settings stay JSON numbers."""
    import json

    s = vh.MarchSettings(step=np.float32(0.5), early_termination=np.float64(1e-3))
    assert type(s.step) is float and json.dumps(vars(s))
    for up in ((1e-300, 0.0, 0.0), (1e300, 1e300, 0.0)):
        with np.errstate(all="raise"):
            v = vh.Camera(azimuth=10.0, up=up).place(SHELLS, 4, 4)
        assert np.isfinite(v.forward).all() and abs(v.forward @ (np.asarray(up) / max(up))) < 1e-12
    vh.Camera(azimuth=np.float32(10.0), distance=np.int64(40), zoom=np.float16(2.0)).place(SHELLS, 4, 4)


def test_float32_data_over_a_narrow_value_range_warns():
    """float32 data 1000 + [0, 0.01] (~164 float32 values) had given VH L1 0.26 against float64 without a word."""
    import warnings

    f = np.linspace(0.0, 1.0, 4**3, dtype=np.float32).reshape(4, 4, 4)
    with pytest.warns(UserWarning, match=r"holds only ~\d+ float32 values"):
        vh.Volume(np.float32(1000) + np.float32(0.01) * f)
    wide = vh.Volume(f)
    with pytest.warns(UserWarning, match=r"value_range \[0.5, 0.5001\] holds only"):
        wide.with_value_range((0.5, 0.5001))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        vh.Volume(np.float32(1000) + np.float32(100) * f)
        vh.Volume((f * 255).astype(np.uint8), value_range=(100, 101))  # integers interpolate exactly


def test_cinema_launches_stay_within_the_int32_ray_index(tmp_path, monkeypatch):
    """`render_views` computed its own views per launch without the int32 cap of the histograms."""
    from warpvh import cinema

    seen = []
    real = cinema.Marcher

    def spy(volume, tf, chunk, *args, **kw):
        seen.append(len(chunk))
        return real(volume, tf, chunk, *args, **kw)

    monkeypatch.setattr(cinema, "Marcher", spy)
    monkeypatch.setattr(cinema, "MAX_LAUNCH_RAYS", 2 * 4 * 4)
    vol = vh.Volume(make("nested_shells", 8))
    cinema.render_sweep(vol, scene_tf("nested_shells"), viewsets.sphere(5), tmp_path / "a.cdb", size=4,
                        rays_per_launch=1 << 20, device="cpu")  # fmt: skip
    assert seen == [2, 2, 1]
    with pytest.raises(ValueError, match="rays_per_launch must be a positive integer"):
        cinema.render_sweep(vol, scene_tf("nested_shells"), viewsets.sphere(5), tmp_path / "b.cdb", size=4,
                            rays_per_launch=True, device="cpu")  # fmt: skip


@pytest.mark.parametrize("camera", [vh.Camera(view="+z"), vh.Camera(view="-y", roll=180.0),
                                    vh.Camera(azimuth=30.0, elevation=90.0)])  # fmt: skip
def test_settings_record_the_image_up(camera):
    """settings["camera"]["up"] had been the camera's world up (0, 0, 1) (its settings overwrote the placed view's):
    a +z view (image up +y), a roll of 180 or a polar view recorded an up that was not the image's, along the
    viewing direction at the pole. It is the view's up now; the camera's own is ``world_up``."""
    placed = camera.place(SHELLS, 4, 4)
    h = vh.visibility_histogram(SHELLS, SHELLS_TF, camera, rays=4, bins=8, gradient_bins=None, device="cpu")
    img = vh.render(SHELLS, SHELLS_TF, camera, size=4, device="cpu")
    for described in (h.settings["camera"], img.settings["camera"]):
        assert np.allclose(described["up"], placed.up) and np.allclose(described["forward"], placed.forward)
        assert abs(np.dot(described["up"], described["forward"])) < 1e-12 and described["world_up"] == camera.up
    assert h.settings["histogram"] == "view"  # its kind, as omni, radial and hybrid histograms say theirs
