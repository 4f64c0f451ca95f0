"""Stiff and extreme cases: no NaN/Inf anywhere, and the per-ray bookkeeping still adds up."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from support import l1, scene_tf
from warpvh.data_gen import make

import warpvh as vh
from warpvh import reference
from warpvh.energy import VisibilityEnergy
from warpvh.tf import SIGMA_MIN

SHELL = vh.Volume(make("thin_shell", 24))


def finite_and_conserved(h: vh.VisibilityHistogram) -> None:
    for a in (h.vh, h.vh2d, h.data_hist):
        if a is not None:
            assert np.isfinite(a).all() and a.min() >= 0
    total = h.vh.sum() + h.exit_transmittance + h.dropped_visibility
    assert np.isclose(total, h.rays_hit, rtol=2e-5, atol=1e-4)


@pytest.mark.parametrize("a", [1e-9, 1.0 - 1e-7, 1.0])
@pytest.mark.parametrize("step", [1e-3, 8.0])
def test_extreme_opacity_and_steps(device, a, step):
    tf = vh.piecewise([(0.0, 0.0), (0.5, a), (1.0, a)])
    rays = 4 if step < 0.01 else 16
    h = vh.visibility_histogram(SHELL, tf, rays=rays, step=step, early_termination=0.0, device=device)
    finite_and_conserved(h)
    img = vh.render(SHELL, tf, size=rays, step=step, device=device)
    assert np.isfinite(img.rgba).all() and np.isfinite(img.depth).all()
    assert img.rgba.min() >= 0 and img.rgba[..., 3].max() <= 1.0


@pytest.mark.parametrize("step", [30.0, 1e3, 1e30, 1e39])
def test_steps_longer_than_the_volume_match_the_reference(device, step):
    """A step longer than a ray is one segment of the ray's length. A full step's transparency had underflowed the
    step table there, and its partial segment (1 - T^f) had come out far too transparent (VH L1 0.2 to 1); a step of
    1e39 voxels had become Inf in float32 (an empty VH). A full step is now at most the diagonal (33 voxels here),
    where the step table holds."""
    vol = vh.Volume(make("nested_shells", 20))
    tf, cam = vh.gaussians([(0.5, 0.5, 0.3)]), vh.Camera(azimuth=30, elevation=20)
    h = vh.visibility_histogram(vol, tf, cam, rays=12, bins=32, gradient_bins=None, step=step, device=device)
    ref = reference.march(vol, tf, cam.place(vol, 12, 12), 12, 12, step=step, bins=32)
    assert ref["vh"].sum() > 0.5 * h.rays_hit and l1(h.vh, ref["vh"]) < 1e-5
    assert h.settings["table_form"] == "step" and h.settings["step_world"] <= 2.0 * vol.radius


def test_tiny_steps_keep_their_absorption(device):
    """A step table stores a full step's transparency T ~ 1 - 1e-4 in float32, to 3e-8: a bias of 3e-4 of each step's
    absorption that every step repeats (VH L1 5.4e-5 at step 5e-4). Auto takes the opacity table there."""
    vol = vh.Volume(make("head_phantom", 16))
    tf, cam = vh.gaussians([(0.3, 0.5, 0.2)]), vh.Camera(azimuth=30, elevation=20)
    h = vh.visibility_histogram(vol, tf, cam, rays=3, bins=32, gradient_bins=None, step=5e-4, early_termination=0.0,
                                device=device)  # fmt: skip
    ref = reference.march(vol, tf, cam.place(vol, 3, 3), 3, 3, step=5e-4, bins=32, early_termination=0.0)
    assert h.settings["table_form"] == "opacity" and l1(h.vh, ref["vh"]) < 1e-5


def test_thin_opaque_shell_absorbs_everything_behind_it(device):
    tf = vh.piecewise([(0.0, 0.0), (0.8, 0.0), (0.85, 1.0), (1.0, 1.0)])
    h = vh.visibility_histogram(
        SHELL, tf, vh.Camera(view="+x", orthographic=True), rays=24, early_termination=0.0, device=device
    )
    finite_and_conserved(h)
    assert h.vh[: int(0.8 * 256)].sum() == 0.0 and h.vh.sum() > 0.3 * h.rays_hit  # the shell covers ~38%


def test_delta_like_gaussian(device):
    vol = vh.Volume(make("nested_shells", 20))
    tf = vh.gaussians([(1.0, 0.45, SIGMA_MIN), (0.3, 0.25, 1e-4)])
    for tf_eval in ("analytic", "table", "auto"):
        h = vh.visibility_histogram(vol, tf, rays=16, tf_eval=tf_eval, device=device)
        finite_and_conserved(h)
        assert h.settings["tf_eval"] == ("table" if tf_eval == "table" else "analytic")  # auto: peaks unresolved
    with pytest.raises(ValueError, match="sigma"):
        vh.gaussians([(1.0, 0.5, 0.0)])


def test_sixteen_bit_ct_range_with_outliers(device):
    vol = vh.Volume(make("head_phantom", 32, dtype="uint16"), spacing=(0.9, 0.9, 1.6))
    assert vol.data.dtype == np.uint16 and vol.data_range[1] == 4095
    tf = vh.gaussians([(0.8, 2300 / 4095, 0.05), (0.05, 1100 / 4095, 0.01)], value_range=(0, 4095))
    h = vh.visibility_histogram(vol, tf, rays=16, device=device)
    finite_and_conserved(h)
    window = vh.visibility_histogram(
        vol.with_value_range((900, 2600)), scene_tf("head_phantom"), rays=16, device=device
    )
    finite_and_conserved(window)
    signed = vh.Volume(make("head_phantom", 20, dtype="int16"))
    finite_and_conserved(vh.visibility_histogram(signed, tf, rays=12, sampling="texture", device=device))


def test_nan_voxels_rejected_or_masked(device):
    data = make("nested_shells", 16)
    data[3, 4, 5] = np.nan
    data[8, 8, 8] = np.inf
    with pytest.raises(ValueError, match="NaN/Inf"):
        vh.Volume(data)
    vol = vh.Volume(data, nan_as=0.0)
    finite_and_conserved(vh.visibility_histogram(vol, scene_tf("nested_shells"), rays=12, device=device))


@pytest.mark.parametrize("name", ["constant", "empty"])
def test_constant_and_empty_volumes(device, name):
    data = np.zeros((8, 8, 8), np.float32) if name == "empty" else make("constant", 8)
    vol = vh.Volume(data)
    h = vh.visibility_histogram(vol, vh.piecewise([(0, 0.1), (1, 0.1)]), rays=8, device=device)
    finite_and_conserved(h)
    assert np.count_nonzero(h.vh) == 1 and np.count_nonzero(h.vh2d) == 1  # zero gradient everywhere


@pytest.mark.parametrize(
    "camera",
    [vh.Camera(view=v, orthographic=o) for v in ("+x", "-x", "+y", "-y", "+z", "-z") for o in (False, True)]
    + [vh.Camera(elevation=e, azimuth=a) for e in (90.0, -90.0) for a in (0.0, 33.0)]
    + [vh.Camera(distance=3.0), vh.Camera(view="+z", orthographic=True, distance=2.0)],  # eye inside the box
)
def test_axis_aligned_polar_and_inside_cameras(device, camera):
    vol = vh.Volume(make("nested_shells", 16), spacing=(1.0, 1.0, 2.0))
    h = vh.visibility_histogram(vol, scene_tf("nested_shells"), camera, rays=(9, 7), device=device)
    finite_and_conserved(h)
    assert h.rays_hit > 0


def test_cameras_beyond_float32_are_refused():
    """An eye 1e300 away or an image 1e301 wide had become Inf in the kernels: an orthographic render then wrote Inf
    depths, and a zoom of 1e-300 counted 64 rays as hits that absorbed nothing. Up to 1e37 they stay finite."""
    vol = vh.Volume(make("nested_shells", 8))
    with pytest.raises(ValueError, match=r"^distance 1e\+300 puts the eye 1e\+300 world units from the volume"):
        vh.Camera(distance=1e300, orthographic=True).place(vol, 4, 4)
    with pytest.raises(ValueError, match=r"^zoom 1e-300 makes the image .* wide at the volume, beyond 1e\+37"):
        vh.Camera(zoom=1e-300).place(vol, 4, 4)
    with pytest.raises(ValueError, match=r"^center"):
        vh.Camera(center=(1e38, 0.0, 0.0)).place(vol, 4, 4)
    with pytest.raises(ValueError, match=r"^fov 1e-36 \(fitting the volume from"):
        vh.Camera(fov=1e-36).place(vol, 4, 4)
    far = vh.View(np.array([-1e300, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]),
                  np.array([0.0, 0.0, 1.0]), 0.1, 0.1, False)  # fmt: skip
    with pytest.raises(ValueError, match=r"^view 0: its eye or image lies 1e\+300 world units from the volume"):
        vh.visibility_histogram(vol, scene_tf("nested_shells"), far, rays=4, device="cpu")
    img = vh.render(vol, scene_tf("nested_shells"), vh.Camera(distance=1e36, orthographic=True), size=8,
                    device="cpu")  # fmt: skip
    assert np.isfinite(img.depth).all() and np.isfinite(img.rgba).all() and img.rgba[..., 3].max() > 0.1


def test_angles_beyond_the_bound_are_refused():
    """cos / sin of a roll of 1e300 degrees had turned the image by an angle nobody asked for; the library refuses
    angles beyond `MAX_ANGLE`, the CLI's bound too."""
    import click
    from warpvh.cli.options import ANGLE

    from warpvh.camera import MAX_ANGLE

    vol = vh.Volume(make("nested_shells", 8))
    for name in ("azimuth", "elevation", "roll"):
        for bad in (1e300, -MAX_ANGLE * (1 + 1e-9)):
            with pytest.raises(ValueError, match=rf"^{name} must be within \+-360000 degrees, got"):
                vh.Camera(**{name: bad})
        vh.Camera(**{name: -MAX_ANGLE})
    with pytest.raises(ValueError, match=r"^elevation must be within"):
        vh.Camera().place_orbits(vol, 4, 4, [0.0, 1.0], [0.0, 1e300])
    assert ANGLE.convert(str(MAX_ANGLE), None, None) == MAX_ANGLE
    with pytest.raises(click.BadParameter, match=r"in \[-360000, 360000\]"):
        ANGLE.convert(str(MAX_ANGLE * 1.001), None, None)


def test_value_ranges_and_boxes_beyond_float_precision_are_refused():
    """A value range float32 cannot hold (0..1e-300, +-1e200) had classified every sample to 0 (an empty VH); a box
    1e16 voxels from the origin cannot be placed to a voxel in float64, nor one 1e38 wide in float32."""
    data = make("nested_shells", 8)
    for bad in ((0.0, 1e-300), (-1e200, 1e200)):
        with pytest.raises(ValueError, match=r"value_range .* float32"):
            vh.Volume(data, value_range=bad)
        with pytest.raises(ValueError, match=r"value_range .* float32"):
            vh.gaussians([(0.5, 0.5, 0.1)], value_range=bad)
    vh.Volume(data, value_range=(0.0, 1e-30))  # fine in float32
    with pytest.raises(ValueError, match=r"^origin .* voxels from 0"):
        vh.Volume(data, origin=(1e16, 0.0, 0.0))
    with pytest.raises(ValueError, match=r"^spacing .* beyond 1e\+37"):
        vh.Volume(data, spacing=1e37)
    with pytest.raises(ValueError, match=r"^spacing .* below 1e-35"):
        vh.Volume(data, spacing=(1.0, 1e-300, 1.0))
    vh.Volume(data, origin=(1e9, 0.0, 0.0), spacing=1e-3)  # 1e12 voxels out: still resolved


def test_spacings_too_anisotropic_for_float32_positions_are_refused_or_warned_about():
    """The kernels' float32 positions (relative to the volume centre) are off by ~radius / min(spacing) * 2^-24
    smallest spacings: spacing (1e-3, 1, 1e3) at 16^3 is 0.45 of a voxel, whose VH had been 0.44-1.1 off the float64
    reference (L1) without a word. Refused from 1/16 of a voxel, naming the spacing (at (1e-6, 1, 1e6) the message had
    blamed the origin (0, 0, 0)), warned about from 2^-12; uniform scales and mild anisotropy pass quietly."""
    data = make("nested_shells", 16)
    for spacing in ((1e-3, 1.0, 1e3), (1e-6, 1.0, 1e6), (1.0, 1e-5, 1.0), (1.0, 1.0, 5e-6)):
        with pytest.raises(ValueError, match=r"^spacing .* float32 positions are off by ~[\d.e+]+ of a voxel \(at "
                                             r"most 0.0625; VHs would be garbage\)"):  # fmt: skip
            vh.Volume(data, spacing=spacing)
    from warpvh.volume import PrecisionWarning

    with pytest.warns(PrecisionWarning, match=r"^spacing \(0.01, 1.0, 100.0\) puts the box's corners 7.5e\+04 "
                                              r"smallest spacings from its centre, .* ~0.0045 of a voxel"):  # fmt: skip
        assert vh.Volume(data, spacing=(1e-2, 1.0, 1e2)).position_error == pytest.approx(0.0045, rel=0.01)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for spacing in (1e-30, 1e30, (0.1, 1.0, 10.0), (1e-2, 1.0, 1.0)):
            assert vh.Volume(data, spacing=spacing).position_error < 2.0**-12
    with pytest.raises(ValueError, match=r"^origin .* voxels from 0"):  # the origin's doing: named
        vh.Volume(data, spacing=(1e-2, 1.0, 1.0), origin=(0.0, 0.0, 1e11))


def test_grazing_rays_along_box_faces(device):
    """Orthographic rays exactly on the faces of the box (direction components exactly zero)."""
    vol = vh.Volume(np.ones((3, 3, 3), np.float32))
    view = vh.View(
        eye=np.array([-5.0, 0.0, 0.0]),
        forward=np.array([1.0, 0.0, 0.0]),
        right=np.array([0.0, 1.0, 0.0]),
        up=np.array([0.0, 0.0, 1.0]),
        half_width=2.0,
        half_height=2.0,
        orthographic=True,
    )
    h = vh.visibility_histogram(
        vol, vh.piecewise([(0, 0.5), (1, 0.5)]), view, rays=4, early_termination=0.0, device=device
    )
    finite_and_conserved(h)
    # 4x4 rays over [-2, 2]^2 at -1.5, -0.5, 0.5, 1.5: those at 0.5 and 1.5 lie in [0, 2]
    assert h.rays_hit == 4


def test_float64_beyond_float32_is_refused_and_a_coarse_conversion_warns():
    """float64 data is stored as float32: values it cannot hold are an error (they had become Inf and were reported
    as NaN/Inf voxels), and a range far from 0 that float32 resolves into few values warns."""
    with pytest.raises(ValueError, match=r"beyond float32's range \(\|v\| up to 1e\+300\)"):
        vh.Volume(np.full((4, 4, 4), 1e300))
    with pytest.warns(UserWarning, match=r"keeps ~16 distinct values over its range \[1000000, 1000001\]"):
        vh.Volume(1e6 + np.linspace(0.0, 1.0, 64).reshape(4, 4, 4))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        vh.Volume(np.linspace(0.0, 1.0, 64).reshape(4, 4, 4))  # near 0: ~8e6 float32 values across the range
        vh.Volume(np.full((4, 4, 4), 1e6))  # constant: nothing to resolve
        vh.Volume(np.arange(64, dtype=np.int64).reshape(4, 4, 4) * 100_000)


@pytest.mark.parametrize("scale, spacing", [(1.0, 1e-30), (1.0, 1e30), (1e-24, 1e20), (1e20, 1e-20)])
def test_gradients_in_any_units(device, scale, spacing):
    """Gradients of 1e29, 1e-31 or 1e-44 per world unit (the last: a density of 1e-24 g/cm^3 over cells of 1e20 cm,
    as astrophysics codes write): their squares over- or underflow float32, and 1e-44 itself does, which had put
    every sample in one gradient bin. The device stores gradients times a power of two (`gradient_scale`): the 2D
    VH matches float64, and a gradient-modulated energy is the one of the same volume in unit sizes."""
    data = make("head_phantom", 16).astype(np.float64)
    vol = vh.Volume(data * scale, spacing=(spacing, 1.2 * spacing, 0.8 * spacing))
    tf = scene_tf("head_phantom")
    cam = vh.Camera(azimuth=20, elevation=10)
    h = vh.visibility_histogram(vol, tf, cam, rays=16, bins=32, gradient_bins=8, device=device)
    gmax = h.settings["gradient_max"]
    assert np.isfinite(gmax) and 0.1 < gmax * spacing / scale < 10.0
    ref = reference.march(vol, tf, cam.place(vol, 16, 16), 16, 16, bins=32, gradient_bins=8, gradient_max=gmax)
    assert np.abs(h.vh2d / h.vh2d.sum() - ref["vh2d"] / ref["vh2d"].sum()).sum() < 5e-3
    unit = vh.Volume(data, spacing=(1.0, 1.2, 0.8))
    tf_k = vh.gaussians([(0.5, 0.3, 0.05), (0.6, 0.56, 0.04)], gradient_exponent=0.5)

    def energy(v):
        e = VisibilityEnergy(v, tf_k, [cam.place(v, 8, 8)], 8, 8, modulation="global", device=device)
        return e(e.theta0)

    (e1, g1, _), (e0, g0, _) = energy(vol), energy(unit)
    assert e1 == pytest.approx(e0, rel=1e-5) and np.allclose(g1, g0, rtol=1e-4, atol=1e-7)
