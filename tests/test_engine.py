"""The march: hand-computable cases, per-ray invariants, and agreement with the float64 reference."""

from __future__ import annotations

import numpy as np
import pytest
from support import l1, scene_tf
from warpvh.data_gen import make

import warpvh as vh
from warpvh import reference

SHELLS = vh.Volume(make("nested_shells", 20), spacing=(1.0, 1.2, 0.8), origin=(-3.0, 2.0, 0.5))
SHELLS_TF = scene_tf("nested_shells")


def conserved(h: vh.VisibilityHistogram, rtol=2e-5) -> bool:
    total = h.vh.sum() + h.exit_transmittance + h.dropped_visibility
    return bool(np.isclose(total, h.rays_hit, rtol=rtol, atol=1e-4))


def test_transparent_tf_gives_empty_histogram(device):
    tf = vh.piecewise([(0.0, 0.0), (1.0, 0.0)])
    h = vh.visibility_histogram(SHELLS, tf, rays=12, device=device)
    assert h.vh.sum() == 0.0 and h.vh2d.sum() == 0.0
    assert h.rays_hit > 0 and h.exit_transmittance == h.rays_hit and h.dropped_visibility == 0.0


@pytest.mark.parametrize("mode", ["post", "nearest", "fractional"])
def test_1d_vh_is_the_same_with_and_without_2d_bins(device, mode):
    """With 2D bins the 1D VH is the 2D VH's row sums (`engine.vh_from_2d`), binned by the kernel without: the two
    agree in every mode, also in deterministic mode."""
    kw = dict(rays=16, mode=mode, device=device)
    both = vh.visibility_histogram(SHELLS, SHELLS_TF, **kw)
    alone = vh.visibility_histogram(SHELLS, SHELLS_TF, gradient_bins=None, **kw)
    assert both.vh.sum() > 0 and both.vh2d is not None and alone.vh2d is None
    np.testing.assert_allclose(both.vh, alone.vh, rtol=1e-5, atol=1e-6 * both.vh.max())
    np.testing.assert_allclose(both.vh2d.sum(axis=1), both.vh, rtol=1e-5, atol=1e-6 * both.vh.max())
    fixed = [vh.visibility_histogram(SHELLS, SHELLS_TF, deterministic=True, gradient_bins=g, **kw) for g in (64, None)]
    np.testing.assert_allclose(fixed[0].vh, fixed[1].vh, rtol=1e-6, atol=1e-9)


def test_constant_volume_fills_one_bin(device):
    vol = vh.Volume(np.full((6, 7, 8), 42, np.uint8))
    h = vh.visibility_histogram(vol, vh.piecewise([(0.0, 0.2), (1.0, 0.2)]), rays=10, gradient_bins=None, device=device)
    assert np.count_nonzero(h.vh) == 1 and h.vh[0] > 0 and h.vh2d is None
    assert conserved(h)


@pytest.mark.parametrize("a", [1e-9, 0.05, 0.5, 1.0 - 1e-7])
@pytest.mark.parametrize("tf_eval, form", [("analytic", "auto"), ("table", "opacity"), ("table", "step")])
def test_homogeneous_slab_closed_form(device, a, tf_eval, form):
    vol = vh.Volume(np.ones((5, 6, 9), np.float32), spacing=(0.5, 1.0, 1.0))
    tf = vh.piecewise([(0.0, a), (1.0, a)], unit_distance=0.7)
    cam = vh.Camera(view="+x", orthographic=True)
    h = vh.visibility_histogram(vol, tf, cam, rays=16, early_termination=0.0, step=0.37, tf_eval=tf_eval,
                                table_form=form, device=device)  # fmt: skip
    assert h.settings["table_form"] == (None if tf_eval == "analytic" else form)
    length = 8 * 0.5
    expected = -np.expm1(length / 0.7 * np.log1p(-min(a, 1 - 2**-24)))
    opacity_per_ray = h.vh.sum() / h.rays_hit
    assert h.rays_hit > 0
    np.testing.assert_allclose(opacity_per_ray, expected, rtol=1e-5, atol=1e-12)
    assert conserved(h)


@pytest.mark.parametrize("mode", ["post", "fractional", "nearest"])
@pytest.mark.parametrize(
    "camera",
    [
        vh.Camera(azimuth=30, elevation=25),
        vh.Camera(view="-y", orthographic=True),
        vh.Camera(view="+z", fov=50),
        vh.Camera(azimuth=7.0, elevation=90.0, orthographic=True),
    ],
    ids=["orbit", "axis-ortho", "axis-persp", "polar"],
)
def test_matches_float64_reference(device, mode, camera):
    w, hgt = 18, 14
    h = vh.visibility_histogram(
        SHELLS, SHELLS_TF, camera, rays=(w, hgt), bins=64, gradient_bins=16, mode=mode, step=0.5731, device=device
    )
    view = camera.place(SHELLS, w, hgt)
    ref = reference.march(
        SHELLS,
        SHELLS_TF,
        view,
        w,
        hgt,
        step=0.5731,
        bins=64,
        gradient_bins=16,
        gradient_max=h.settings["gradient_max"],
        mode=mode,
    )
    assert ref["vh"].sum() > 1.0
    assert l1(h.vh, ref["vh"]) < 2e-3
    assert l1(h.vh2d, ref["vh2d"]) < 5e-3
    assert conserved(h)


@pytest.mark.parametrize("dtype", ["uint8", "uint16", "int16", "float32"])
def test_every_stored_dtype_matches_float64_reference(device, dtype):
    """The native cell loads read each stored dtype at its own strides (1D bins, and the (value, |gradient|) pairs
    of 2D bins): every dtype agrees with the float64 reference of the same volume."""
    vol = vh.Volume(make("head_phantom", 20, dtype=dtype))
    tf = vh.gaussians([(0.3, 0.3, 0.08), (0.7, 0.6, 0.06)])
    cam = vh.Camera(azimuth=25, elevation=15)
    for gbins in (None, 8):
        h = vh.visibility_histogram(vol, tf, cam, rays=12, bins=32, gradient_bins=gbins, step=0.6, device=device)
        ref = reference.march(vol, tf, cam.place(vol, 12, 12), 12, 12, step=0.6, bins=32, gradient_bins=gbins or 0,
                              gradient_max=h.settings["gradient_max"])  # fmt: skip
        assert ref["vh"].sum() > 1.0 and l1(h.vh, ref["vh"]) < 2e-3
        if gbins:
            assert l1(h.vh2d, ref["vh2d"]) < 5e-3


def test_render_matches_reference(device):
    tf = vh.TransferFunction(SHELLS_TF.opacity, color=vh.ColorMap([0, 0.5, 1], [[1, 0, 0], [0, 1, 0], [0, 0, 1]]))
    cam = vh.Camera(azimuth=-40, elevation=10)
    img = vh.render(SHELLS, tf, cam, size=(16, 12), shading=True, step=0.5, jitter=0, device=device)
    ref = reference.march(SHELLS, tf, cam.place(SHELLS, 16, 12), 16, 12, step=0.5, render=True, shading=True)
    np.testing.assert_allclose(img.rgba, ref["rgba"], atol=2e-3)
    assert np.isfinite(img.depth).all() and img.depth.max() > 0
    # the background is composited in the kernel: rgba + T * bg, misses get the background itself
    bg = np.array([0.2, 0.4, 0.6, 1.0], np.float32)
    over = vh.render(SHELLS, tf, cam, size=(16, 12), shading=True, step=0.5, jitter=0, background=bg, device=device)
    np.testing.assert_allclose(over.rgba, img.rgba + img.transmittance[..., None] * bg, atol=1e-6)
    assert (img.transmittance == 1.0).any() and np.allclose(over.rgba[img.transmittance == 1.0], bg)
    assert over.rgba.dtype == np.float32
    # the background is a straight colour: half-transparent blue is (0, 0, 0.5, 0.5) premultiplied (it had been taken
    # as premultiplied already, so colour exceeded alpha)
    half = vh.render(SHELLS, tf, cam, size=(16, 12), jitter=0, background=(0.0, 0.0, 1.0, 0.5), device=device)
    assert np.allclose(half.rgba[img.transmittance == 1.0], [0.0, 0.0, 0.5, 0.5])
    assert np.all(half.rgba[..., :3] <= half.rgba[..., 3:] + 1e-6)


@pytest.mark.parametrize("orthographic", [True, False], ids=["ortho", "persp"])
def test_a_far_camera_is_as_precise_as_a_near_one(device, orthographic):
    """Camera rays start from the plane through the volume centre (made in float64), not from the eye: a float32
    eye 1000 radii away had rounded every ray's origin and samples (VH L1 1.9e-2 orthographic, 3.1e-2
    perspective against 4e-6 near), and so had a volume far from the world origin (a CT's table position: 4.1e-3
    at 1000 units), before positions became relative to the volume centre. Per-ray transmittance and depth
    against the float64 reference."""
    tf = vh.gaussians([(0.3, 0.25, 0.01), (0.4, 0.27, 0.01), (0.5, 0.35, 0.02), (0.6, 0.56, 0.04)])
    for radii, origin in ((1.5, 0.0), (1e3, 0.0), (1.5, 1e5)):
        vol = vh.Volume(make("head_phantom", 24), origin=(origin, -origin, 0.5 * origin))
        fov = 30.0 if orthographic else 2.0 * np.degrees(np.arcsin(1.0 / radii))  # the volume fills the image
        cam = vh.Camera(azimuth=20, elevation=10, distance=radii * vol.radius, orthographic=orthographic, fov=fov)
        img = vh.render(vol, tf, cam, size=16, jitter=0, device=device)
        ref = reference.march(vol, tf, cam.place(vol, 16, 16), 16, 16, render=True)
        assert (ref["transmittance"] < 0.9).sum() > 20
        np.testing.assert_allclose(img.transmittance.ravel(), ref["transmittance"].ravel(), atol=1e-4)
        hit = ref["depth"].ravel() > 0
        assert hit.sum() > 20
        np.testing.assert_allclose(img.depth.ravel()[hit], ref["depth"].ravel()[hit], rtol=1e-6, atol=0.6)


WIDGETS = vh.tf.Widgets2D([0.9, 0.8], [0.4, 0.7], [0.2, 0.5], [0.1, 0.1], [0.2, 0.3])


def test_gradient_modulation_and_2d_tf_match_reference(device):
    k_points = vh.PiecewiseLinear([0.0, 0.5, 1.0], [0.5, 2.0, 1.0], name="k", hi=100)
    table = np.outer(np.linspace(1, 0.2, 5), np.linspace(0.3, 1, 4))
    for tf in (
        vh.TransferFunction(SHELLS_TF.opacity, gradient_exponent=1.5),
        vh.TransferFunction(SHELLS_TF.opacity, gradient_exponent=k_points),
        vh.TransferFunction(SHELLS_TF.opacity, opacity_2d=table),
        vh.TransferFunction(SHELLS_TF.opacity, opacity_2d=WIDGETS),
    ):
        h = vh.visibility_histogram(SHELLS, tf, rays=14, bins=32, gradient_bins=8, device=device)
        ref = reference.march(
            SHELLS,
            tf,
            vh.Camera().place(SHELLS, 14, 14),
            14,
            14,
            bins=32,
            gradient_bins=8,
            gradient_max=h.settings["gradient_max"],
        )
        assert ref["vh"].sum() > 0.5
        assert l1(h.vh, ref["vh"]) < 2e-3 and l1(h.vh2d, ref["vh2d"]) < 5e-3


def test_fractional_histogram_only_holds_voxel_values(device):
    """Fig. 5: pre-interpolation gives no visibility to values absent from the data; post-interpolation does."""
    data = np.zeros((16, 16, 16), np.uint8)
    data[4:12, 4:12, 4:12] = 200  # two values only: 0 and 200
    vol = vh.Volume(data)
    tf = vh.piecewise([(0.0, 0.0), (0.1, 0.3), (1.0, 0.3)])
    post = vh.visibility_histogram(vol, tf, rays=16, bins=32, gradient_bins=None, mode="post", device=device)
    pre = vh.visibility_histogram(vol, tf, rays=16, bins=32, gradient_bins=None, mode="fractional", device=device)
    present = {0, 31}
    assert set(np.nonzero(pre.vh)[0]) <= present
    assert np.count_nonzero(post.vh[1:31]) > 10
    assert conserved(post) and conserved(pre)


def test_empty_space_skipping_is_exact(device):
    vol = vh.Volume(make("eccentric_blob", 40))
    tf = scene_tf("eccentric_blob")
    on = vh.visibility_histogram(vol, tf, rays=24, skip_empty=True, device=device)
    off = vh.visibility_histogram(vol, tf, rays=24, skip_empty=False, device=device)
    np.testing.assert_allclose(on.vh, off.vh, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(on.vh2d, off.vh2d, rtol=1e-6, atol=1e-9)
    tab_on = vh.visibility_histogram(vol, tf, rays=24, tf_eval="table", device=device)
    np.testing.assert_allclose(
        tab_on.vh,
        vh.visibility_histogram(vol, tf, rays=24, tf_eval="table", skip_empty=False, device=device).vh,
        rtol=1e-6,
    )


def test_table_and_texture_paths_are_close(device):
    analytic = vh.visibility_histogram(SHELLS, SHELLS_TF, rays=20, tf_eval="analytic", device=device)
    table = vh.visibility_histogram(SHELLS, SHELLS_TF, rays=20, tf_eval="table", device=device)
    texture = vh.visibility_histogram(SHELLS, SHELLS_TF, rays=20, sampling="texture", tf_eval="analytic", device=device)
    assert l1(table.vh, analytic.vh) < 5e-3
    # The CPU texture filters in float32; CUDA's hardware uses 8-bit fractional weights, which on these
    # partial-volume edges under narrow peaks moves the VH by L1 ~0.26 (measured on H200): why "auto" is "array".
    assert l1(texture.vh, analytic.vh) < (1e-4 if device == "cpu" else 0.5)
    # the (value, |gradient|) texture (its VH is the 2D one's row sums) against the value texture of a 1D-only
    # march: the same filtering of the same values; the 2D bins match where the filtering is float32
    value_only = vh.visibility_histogram(SHELLS, SHELLS_TF, rays=20, sampling="texture", tf_eval="analytic",
                                         gradient_bins=None, device=device)  # fmt: skip
    assert l1(texture.vh, value_only.vh) < (1e-6 if device == "cpu" else 0.5)
    if device == "cpu":
        assert l1(texture.vh2d, analytic.vh2d) < 1e-4
    assert conserved(texture)


@pytest.mark.parametrize(
    "tf, kind",
    [
        (SHELLS_TF, "step"),  # smooth peaks (sigma 0.02): table error ~2e-5 of the peak
        (vh.gaussians([(0.8, 0.5, 1e-4)]), "analytic"),  # narrower than two table cells
        (vh.piecewise([(0.0, 0.0), (1.0, 0.7)]), "step"),  # linear: the opacity table is exact, the step one ~1e-8
        # overlapping above 1: the opacity table holds the sum and the lookup clips, so the clip's kink costs
        # nothing; a step's opacity has a kink there that its table does not resolve
        (vh.gaussians([(0.8, 0.45, 0.05), (0.8, 0.52, 0.05)]), "opacity"),
        (vh.piecewise([(0.0, 0.0), (0.25, 0.0), (0.5, 0.7), (1.0, 0.7)]), "analytic"),  # corners between nodes
        (vh.piecewise([(0.0, 0.0), (0.3, 0.0), (0.3, 0.9), (1.0, 0.9)]), "analytic"),  # a step
        (vh.piecewise([(0.0, 0.0), (1.0, 0.0)]), "step"),  # transparent: the table is exact
        (vh.gaussians([(0.5, 0.5, 0.05)], gradient_exponent=1.0), "opacity"),  # modulated: no step table
    ],
)
def test_auto_tf_eval_tabulates_only_within_tolerance(device, tf, kind):
    auto = vh.visibility_histogram(SHELLS, tf, rays=16, device=device)
    assert auto.settings["tf_eval"] == ("analytic" if kind == "analytic" else "table")
    assert auto.settings["table_form"] == (None if kind == "analytic" else kind)
    if kind != "analytic":
        assert auto.settings["table_error"] <= vh.engine.TABLE_RTOL
        if kind == "opacity" and tf.gradient_exponent is None:
            assert vh.engine.table_error(tf, vh.MarchSettings().table_size, 0.5) > vh.engine.TABLE_RTOL
        analytic = vh.visibility_histogram(SHELLS, tf, rays=16, tf_eval="analytic", device=device)
        assert l1(auto.vh, analytic.vh) < 1e-3
    else:
        assert auto.settings["table_error"] is None
        assert vh.engine.table_error(tf, vh.MarchSettings().table_size) > vh.engine.TABLE_RTOL


def test_step_table_needs_an_unmodulated_tf(device):
    tf = vh.gaussians([(0.5, 0.5, 0.05)], gradient_exponent=1.0)
    with pytest.raises(ValueError, match="table_form='step'"):
        vh.visibility_histogram(SHELLS, tf, rays=8, table_form="step", device=device)
    with pytest.raises(ValueError, match="table_form"):
        vh.MarchSettings(table_form="logarithmic")


def test_early_termination_is_accounted(device):
    tf = vh.piecewise([(0.0, 0.0), (0.2, 0.9), (1.0, 0.9)])
    h = vh.visibility_histogram(SHELLS, tf, rays=16, early_termination=0.05, device=device)
    assert h.dropped_visibility > 0 and conserved(h)
    full = vh.visibility_histogram(SHELLS, tf, rays=16, early_termination=0.0, device=device)
    assert 0 < full.vh.sum() - h.vh.sum() <= h.dropped_visibility * (1 + 1e-5)


def test_deterministic_mode_is_bit_identical_and_close(device):
    cam = vh.Camera(azimuth=20, elevation=-35)
    runs = [vh.visibility_histogram(SHELLS, SHELLS_TF, cam, rays=20, deterministic=True, device=device) for _ in "ab"]
    assert np.array_equal(runs[0].vh, runs[1].vh) and np.array_equal(runs[0].vh2d, runs[1].vh2d)
    plain = vh.visibility_histogram(SHELLS, SHELLS_TF, cam, rays=20, device=device)
    np.testing.assert_allclose(runs[0].vh, plain.vh, rtol=1e-5, atol=1e-8)
    assert conserved(runs[0])


@pytest.mark.parametrize("kind", ["spherical", "cylindrical"])
def test_radial_jacobian_gives_the_opacity_weighted_data_histogram(device, kind):
    """With an almost transparent TF (T ~ 1), the Jacobian-weighted radial march measures volume, so the RVH has
    the shape of the opacity-weighted histogram of the values in the covered region."""
    from warpvh.camera import radial_frame
    from warpvh.engine import MarchSettings, march

    vol = vh.Volume(make("vortex", 24))
    tf = vh.piecewise([(0.0, 1e-6), (1.0, 1e-6)])
    frame = radial_frame(vol, kind)
    out = march(vol, tf, [frame], 96, 64, settings=MarchSettings(step=0.25), bins=16, rays=kind, device=device)
    # the covered region is the whole box: compare with the histogram of trilinear samples on a fine grid
    g = np.stack(np.meshgrid(*(np.linspace(0, n - 1, 3 * n) for n in vol.dims), indexing="ij"), axis=-1)
    vals = reference._trilinear(vol.data.astype(np.float64), g.reshape(-1, 3))
    x = np.clip((vals - vol.value_range[0]) * vol.value_scale, 0, 1)
    expected = np.bincount(np.minimum((x * 16).astype(int), 15), minlength=16)
    assert l1(out.vh / out.vh.sum(), expected / expected.sum()) < 0.03


def test_jittered_rays_keep_the_closed_form_and_the_bookkeeping(device):
    vol = vh.Volume(np.ones((5, 6, 9), np.float32), spacing=(0.5, 1.0, 1.0))
    tf = vh.piecewise([(0.0, 0.3), (1.0, 0.3)])
    cam = vh.Camera(view="+x", orthographic=True)
    h = vh.visibility_histogram(vol, tf, cam, rays=16, early_termination=0.0, step=0.37, jitter=7, device=device)
    np.testing.assert_allclose(h.vh.sum() / h.rays_hit, -np.expm1(4.0 / 0.5 * np.log1p(-0.3)), rtol=1e-5)  # L / unit
    a = vh.visibility_histogram(SHELLS, SHELLS_TF, rays=20, jitter=3, device=device)
    b = vh.visibility_histogram(SHELLS, SHELLS_TF, rays=20, jitter=3, device=device)
    plain = vh.visibility_histogram(SHELLS, SHELLS_TF, rays=20, device=device)
    # same seed, same samples: equal up to the order of float atomics (not guaranteed on CUDA outside
    # deterministic mode); another seed moves the samples by far more
    assert conserved(a) and l1(a.vh, b.vh) < 1e-6 and l1(a.vh, plain.vh) > 1e-3
    # on this stiff scene (narrow peaks on partial-volume edges) jitter trades banding bias for noise: the
    # jittered VH is closer to the converged one (measured L1 0.32 vs 0.54 at step 0.5)
    fine = vh.visibility_histogram(SHELLS, SHELLS_TF, rays=20, step=0.05, device=device)
    assert l1(a.vh, fine.vh) < 0.8 * l1(plain.vh, fine.vh)


def test_package_names_resolve_to_the_api():
    import importlib

    importlib.import_module("warpvh.rendering")
    importlib.import_module("warpvh.histogram")
    assert callable(vh.render) and callable(vh.visibility_histogram) and callable(vh.omni_histogram)


BAD_ARGUMENTS = [
    (lambda: vh.visibility_histogram(SHELLS, SHELLS_TF, rays=(8.5, 8)), TypeError, "rays"),
    (lambda: vh.visibility_histogram(SHELLS, SHELLS_TF, rays=(0, 8)), ValueError, "rays"),
    (lambda: vh.visibility_histogram(SHELLS, SHELLS_TF, settings={"step": 1}), TypeError, "settings"),
    (lambda: vh.visibility_histogram(SHELLS, SHELLS_TF, gradient_range=(0, 1, 2)), ValueError, "gradient_range"),
    (lambda: vh.visibility_histogram(SHELLS, SHELLS_TF, gradient_range="big"), ValueError, "gradient_range"),
    (lambda: vh.render(SHELLS, SHELLS_TF, background="white"), ValueError, "background"),
    (lambda: vh.render(SHELLS, SHELLS_TF, settings=vh.MarchSettings(), step=-1), ValueError, "step"),
    (lambda: vh.Camera(center=(1.0, 2.0)), ValueError, "center"),
    (lambda: vh.Camera(center=(np.inf, 0.0, 0.0)), ValueError, "center"),
    (lambda: vh.gaussians([(0.5, 0.1)]), ValueError, "triples"),
    (lambda: vh.gaussians([]), ValueError, "triples"),
    (lambda: vh.piecewise([(0.0, 0.5, 1.0)]), ValueError, "pairs"),
    (lambda: vh.visibility_histogram(SHELLS, SHELLS_TF, bins=True), ValueError, "bins"),
    (lambda: vh.render(SHELLS, SHELLS_TF, shading=None), TypeError, "shading"),
]


@pytest.mark.parametrize("call, error, name", BAD_ARGUMENTS)
def test_bad_arguments_raise_errors_naming_them(call, error, name):
    with pytest.raises(error, match=name):
        call()


def test_volumes_and_tfs_are_read_only():
    """Results are cached by a digest made once: editing a TF's or a volume's arrays in place had been ignored
    (the old histogram came back). The arrays are read-only views; the caller's own array stays writable."""
    data = make("nested_shells", 8)
    vol, tf = vh.Volume(data), vh.gaussians([(0.5, 0.5, 0.1)])
    for arr in (vol.data, tf.opacity.a, tf.opacity.sigma, tf.color.rgb):
        with pytest.raises(ValueError, match="read-only"):
            arr[...] = 0
    data[...] = 0  # the caller's array is not frozen (shared, not copied: a 16-bit CT stays one copy)


def test_numpy_integers_are_bin_counts(device):
    """np.int64 bins had passed validation and then failed inside Warp."""
    h = vh.visibility_histogram(SHELLS, SHELLS_TF, rays=4, bins=np.int64(16), gradient_bins=np.int32(4), device=device)
    assert h.vh.shape == (16,) and h.vh2d.shape == (16, 4)


def test_setting_overrides_apply_to_given_settings(device):
    base = vh.MarchSettings(step=1.0, early_termination=0.0)
    h = vh.visibility_histogram(SHELLS, SHELLS_TF, rays=8, settings=base, step=0.25, device=device)
    assert h.settings["step"] == 0.25 and h.settings["early_termination"] == 0.0


def test_camera_roll_turns_the_image():
    up = vh.Camera(view="+y").place(SHELLS, 8, 8)
    turned = vh.Camera(view="+y", roll=180).place(SHELLS, 8, 8)
    quarter = vh.Camera(view="+y", roll=90).place(SHELLS, 8, 8)
    np.testing.assert_allclose(turned.up, -up.up, atol=1e-12)
    np.testing.assert_allclose(turned.right, -up.right, atol=1e-12)
    np.testing.assert_allclose(quarter.right, up.up, atol=1e-12)
    np.testing.assert_allclose(turned.forward, up.forward)


def test_radial_centre_must_lie_in_the_volume():
    from warpvh.camera import radial_frame

    lo, hi = SHELLS.box
    radial_frame(SHELLS, "spherical", center=lo)  # on the box is fine
    for bad in (hi + 1e-3, (1e40, 0.0, 0.0), (np.nan, 0.0, 0.0)):
        with pytest.raises(ValueError, match="center"):
            radial_frame(SHELLS, "cylindrical", center=bad)


@pytest.mark.parametrize("stretched", [False, True])
def test_step_table_corrects_partial_segments(device, monkeypatch, stretched):
    """The step table holds full steps; jittered first segments, last segments and stretched rays (more samples
    than MAX_STEPS) are corrected for their own length: every ray's transmittance matches the analytic TF."""
    if stretched:
        monkeypatch.setattr(vh.engine, "MAX_STEPS", 9)
    view = vh.Camera(azimuth=25, elevation=40).place(SHELLS, 12, 12)
    runs = {}
    for tf_eval, form in (("analytic", "auto"), ("table", "opacity"), ("table", "step")):
        settings = vh.MarchSettings(step=0.7, early_termination=0.0, jitter=7, tf_eval=tf_eval, table_form=form)
        runs[form] = vh.engine.march(SHELLS, SHELLS_TF, [view], 12, 12, settings=settings, bins=64, device=device)
    assert runs["step"].settings["table_form"] == "step"
    hit = runs["auto"].state != 0
    assert hit.sum() > 50 and (runs["auto"].transmittance[hit] < 0.99).sum() > 20
    for form in ("opacity", "step"):
        np.testing.assert_allclose(runs[form].transmittance, runs["auto"].transmittance, atol=2e-5)
        assert l1(runs[form].vh, runs["auto"].vh) < 1e-3


def test_capped_steps_are_reported(device, monkeypatch):
    """A ray needing more than MAX_STEPS samples is marched with longer steps, and the result says so."""
    h = vh.visibility_histogram(SHELLS, SHELLS_TF, rays=8, device=device)
    assert h.settings["steps_capped"] is False and h.settings["max_steps"] == vh.engine.MAX_STEPS
    monkeypatch.setattr(vh.engine, "MAX_STEPS", 9)
    h = vh.visibility_histogram(SHELLS, SHELLS_TF, rays=8, device=device)
    assert h.settings["steps_capped"] is True and h.settings["max_steps"] == 9 and conserved(h)


@pytest.mark.parametrize("step", [1e-9, 1e-40])
def test_tiny_steps_are_stretched_not_lost(device, monkeypatch, step):
    """Steps far below the diagonal over MAX_STEPS: ceil(L / ds) had overflowed an int (no samples: an empty VH
    and image) and 1 / ds float32 (every ray opaque). The march takes the diagonal over MAX_STEPS instead: the
    float64 reference at that step, and the energy stays finite."""
    from warpvh.energy import VisibilityEnergy

    for module in (vh.engine, vh.energy):
        monkeypatch.setattr(module, "MAX_STEPS", 64)
    cam = vh.Camera(azimuth=30, elevation=20)
    h = vh.visibility_histogram(SHELLS, SHELLS_TF, cam, rays=8, bins=32, gradient_bins=None, step=step,
                                early_termination=0.0, device=device)  # fmt: skip
    ds = h.settings["step_world"]
    assert h.settings["steps_capped"] and ds == pytest.approx(2.0 * SHELLS.radius / 64)
    ref = reference.march(SHELLS, SHELLS_TF, cam.place(SHELLS, 8, 8), 8, 8, step=ds / min(SHELLS.spacing),
                          bins=32, early_termination=0.0)  # fmt: skip
    assert l1(h.vh, ref["vh"]) < 1e-4 and conserved(h)
    img = vh.render(SHELLS, SHELLS_TF, cam, size=8, step=step, jitter=0, early_termination=0.0, device=device)
    assert np.abs(img.transmittance.ravel() - ref["transmittance"]).max() < 1e-4
    settings = vh.MarchSettings(step=step, early_termination=0.0)
    e = VisibilityEnergy(SHELLS, SHELLS_TF, [cam.place(SHELLS, 8, 8)], 8, 8, settings=settings, device=device)
    total, grad, parts = e(e.theta0)
    assert np.isfinite(total) and np.isfinite(grad).all() and -1.0 <= parts.visibility < -0.1


def test_plots_show_a_2d_tf(device):
    """The 1D plot draws a 2D TF's largest opacity over the gradient (not its flat 1D factor); the 2D plot draws
    iso-opacity lines of A(value, |gradient|)."""
    pytest.importorskip("matplotlib")
    from warpvh.plot import _tf_curves, plot_vh2d

    tf = vh.TransferFunction(vh.PiecewiseLinear([0, 1], [1, 1]), opacity_2d=WIDGETS)
    h = vh.visibility_histogram(SHELLS, tf, rays=8, bins=32, gradient_bins=8, device=device)
    _, opacity, _ = _tf_curves(tf, h)
    assert 0.9 <= opacity.max() <= 1.0 and opacity.min() < 1e-2  # the flat 1D factor is 1 everywhere
    ax = plot_vh2d(h, tf).axes[0]
    assert ax.get_legend().get_texts()[0].get_text().startswith("opacity TF A(value, |gradient|)")
    assert len(ax.collections) > 0


def _plain_histogram(data_hist, vh_, vh2d=None, data_hist2d=None):
    """What the plots read of a `VisibilityHistogram`, made by hand."""
    from types import SimpleNamespace

    n = len(data_hist)
    return SimpleNamespace(vh=np.asarray(vh_, float), data_hist=np.asarray(data_hist, float), vh2d=vh2d,
                           data_hist2d=data_hist2d, value_edges=np.linspace(0.0, 1.0, n + 1),
                           gradient_edges=None if vh2d is None else np.linspace(0.0, 1.0, vh2d.shape[1] + 1),
                           settings={}, rays_hit=10, exit_transmittance=5.0, dropped_visibility=0.0)  # fmt: skip


def test_labels_of_clipped_bins_do_not_overlap():
    """Two neighbouring data bins taller than the rest (hydrogen's and ironProt's zeros: 70% and 7%, 66% and 5%) are
    both clipped; their labels had been drawn on top of each other ("↑ 77%0%")."""
    pytest.importorskip("matplotlib")
    from warpvh.plot import plot_vh

    data = np.full(64, 1.0)
    data[:2] = 700.0, 70.0
    fig = plot_vh(_plain_histogram(data, np.linspace(1.0, 2.0, 64)))
    fig.canvas.draw()
    labels = [t for t in fig.axes[0].texts if t.get_text().startswith("↑")]
    assert len(labels) == 2
    a, b = (t.get_window_extent() for t in labels)
    assert not a.overlaps(b), (a, b)


def test_2d_plot_leaves_cells_below_its_colour_bar_clear():
    """Cells of the 2D VH below the colour bar's floor (a TF's float32 tail, 1e-10 of the total on the tooth) had
    been painted at the floor's colour: solid rectangles over the data histogram, as visible as cells 1e5 times
    larger."""
    pytest.importorskip("matplotlib")
    from warpvh.plot import LOG_DECADES, plot_vh2d

    vh2d = np.zeros((8, 4))
    vh2d[1, 1], vh2d[2, 1], vh2d[5, 2] = 1.0, 10.0 ** (-LOG_DECADES + 1), 10.0 ** (-LOG_DECADES - 5)
    ax = plot_vh2d(_plain_histogram(np.ones(8), vh2d.sum(axis=1), vh2d, np.ones((8, 4)))).axes[0]
    alpha = np.asarray(ax.images[1].get_array())[..., 3].T  # (value, gradient) as vh2d
    assert alpha[1, 1] == 1.0 and alpha[2, 1] > 0.35 and alpha[5, 2] == 0.0 and alpha[vh2d == 0].max() == 0.0


@pytest.mark.parametrize("dtype", ["float32", "uint16"])
def test_shape_constants_change_nothing(device, dtype):
    """The volume's shape compiled into the kernel gives the same histograms and image, bit for bit. Histograms
    are compared in deterministic mode: CUDA's float atomics add in an order that varies between launches
    (measured on the H100: one 2D bin in 256 differed by 2e-11 of its value between two launches of one kernel)."""
    from warpvh.engine import MarchSettings

    vol = vh.Volume(make("nested_shells", 18, dtype=dtype), spacing=(1.0, 1.2, 0.8))
    cam = vh.Camera(azimuth=30, elevation=20)
    off, on = MarchSettings(deterministic=True), MarchSettings(deterministic=True, shape_constants=True)
    for kw in (dict(gradient_bins=8), dict(gradient_bins=None, mode="fractional")):
        a = vh.visibility_histogram(vol, SHELLS_TF, cam, rays=12, bins=32, device=device, settings=off, **kw)
        b = vh.visibility_histogram(vol, SHELLS_TF, cam, rays=12, bins=32, device=device, settings=on, **kw)
        assert a.vh.sum() > 0.1 and np.array_equal(a.vh, b.vh)
        assert (a.vh2d is None) or np.array_equal(a.vh2d, b.vh2d)
    a = vh.render(vol, SHELLS_TF, cam, size=12, settings=MarchSettings(jitter=7), device=device)
    b = vh.render(vol, SHELLS_TF, cam, size=12, settings=MarchSettings(jitter=7, shape_constants=True), device=device)
    assert a.rgba[..., 3].max() > 0.1 and np.array_equal(a.rgba, b.rgba)


@pytest.mark.parametrize("shape", [(2, 2, 2), (3, 4, 5), (20, 18, 16)])
def test_gradient_resources_on_the_device(device, shape):
    """The robust gradient maximum is np.percentile's linear interpolation between the same order statistics on
    every device (float64 of those float32 numbers), and the (value, |gradient|) pairs are built on the device."""
    from warpvh._resources import GRADIENT_PERCENTILE, resolve_device, volume_resources

    data = (np.random.default_rng(sum(shape)).random(shape) * 900).astype(np.uint16)
    if shape == (2, 2, 2):
        data[:] = 7  # constant: no gradient anywhere, the maximum falls back to 1
    res = volume_resources(vh.Volume(data), resolve_device(device))
    g = res.gradient_magnitude.numpy()
    want = float(np.percentile(g, GRADIENT_PERCENTILE)) / res.gradient_scale
    assert res.gradient_max == (pytest.approx(want, rel=1e-6) if want > 0 else 1.0)
    assert res.gradient_max == volume_resources(vh.Volume(data), resolve_device("cpu")).gradient_max
    pair = res.value_gradient.numpy()
    assert np.array_equal(pair[..., 0], data.astype(np.float32)) and np.array_equal(pair[..., 1], g)


def test_read_back_copies_every_array_once(device):
    """`read_back`: one host copy per array (None kept), same-shaped arrays in one call kept apart, and a later
    call's staging never changes an earlier result on CUDA."""
    import warp as wp

    from warpvh._resources import read_back

    a = wp.array(np.arange(6, dtype=np.float32), device=device)
    b = wp.array(np.arange(6, dtype=np.float32) * 2, device=device)
    c = wp.array(np.ones((2, 3), dtype=np.int64), device=device)
    ha, none, hb, hc = read_back(a, None, b, c)
    assert none is None and hc.dtype == np.int64 and hc.shape == (2, 3) and hc.sum() == 6
    assert np.array_equal(ha, np.arange(6)) and np.array_equal(hb, np.arange(6) * 2)
    a.fill_(7.0)
    (again,) = read_back(a)
    assert np.all(again == 7.0)
    if wp.get_device(device).is_cuda:
        assert np.array_equal(ha, np.arange(6))
