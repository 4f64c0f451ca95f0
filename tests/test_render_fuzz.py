"""Rendering against the float64 reference: seeded property fuzz of `warpvh.render` and `reference.march`.

Tiny random scenes (3^3 to 12^3 volumes of every stored dtype, plateaus, ramps and constant volumes, anisotropic
spacing; images of 3 x 3 to 7 x 7 rays) under a few kernel variants (each compiles once; the cases vary runtime
parameters): piecewise opacities with steps, Gaussian mixtures, opacity and step tables, global and per-interval
gradient modulation, 2D tables and widgets, colour maps with steps and points outside [0, 1], shading on and off,
skipping on and off, early termination from 0 to near 1, steps from tiny to longer than the volume, perspective and
orthographic cameras along the axes, at the poles and inside the volume, TF windows that clip the data, opacities
near 0 and near 1, unit distances, backgrounds. Every channel is compared per pixel: premultiplied rgba over the
background (``rgba + T * bg``), the final transmittance and the depth, within `tolerance`, a float32 error bound.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_skip_fuzz import random_data
from warpvh.kernels.numerics import ALPHA_MAX

import warpvh as vh
from warpvh import engine, reference
from warpvh.image_io import read_image, to_png_pixels, write_image
from warpvh.tf import ColorMap, GaussianMixture, PiecewiseLinear, TransferFunction, Widgets2D

pytestmark = pytest.mark.filterwarnings("ignore::warpvh.engine.UndersamplingWarning",
                                        "ignore:value_range .* float32 values")  # fmt: skip

#: float32's unit roundoff.
EPS32 = 2.0**-24
#: Roundings that a sample's opacity takes in float32 (its lookup or evaluation, the value's 3 lerps, the clip), and
#: its (alpha, transparency): the series or log and exp are accurate to ~6 roundings (kernels/numerics.py).
OPACITY_ROUNDINGS = 16
#: Roundings of T *= 1 - alpha a sample (1 - alpha, then the product): T near 1 holds 1 - alpha to 2^-24 whatever the
#: alpha, so that a plateau of tiny opacities, sampled at the same alpha every step, repeats one rounding (a bias).
COMPOSITE_ROUNDINGS = 2
#: Roundings of a sample's classification value x: 3 nested lerps of the corners (each within a rounding of the
#: largest magnitude), the subtraction of the window's low end, the product by the scale and the scale itself.
X_ROUNDINGS = 6
#: Largest shaded colour: ambient + diffuse (1) plus specular (0.35), times a colour of at most 1.
SHADED_MAX = 1.35
#: The specular term's sensitivity to n.l (0.35 * 24 n.l^23) plus the diffuse one's (0.75).
SHADE_SLOPE = 9.2

#: Nearly every pixel's rgba error (less the tables') is within this: float32 rounding of ~sqrt(n) random roundings per
#: sample over n <= 1000 samples, ~1e-5, with room for the slopes of steep TFs.
TYPICAL = 1e-4
#: The fraction of pixels of a variant's cases that may lie beyond `TYPICAL` (within the bound).
TYPICAL_OUTLIERS = 0.005

#: (dtype, opacity, tf_eval, table_form, modulation, 2D term, shading, skip): one kernel variant each.
VARIANTS = {
    "uint8-piecewise-shaded": ("uint8", "piecewise", "analytic", "auto", None, None, True, True),
    "uint16-gauss-noskip": ("uint16", "gaussians", "analytic", "auto", None, None, False, False),
    "int16-table-shaded": ("int16", "gaussians", "table", "opacity", None, None, True, True),
    "float32-steptable-shaded-noskip": ("float32", "piecewise", "table", "step", None, None, True, False),
    "uint8-gauss-k-shaded": ("uint8", "gaussians", "analytic", "auto", "global", None, True, True),
    "int16-piecewise-K": ("int16", "piecewise", "analytic", "auto", "table", None, False, True),
    "float32-gauss-2dtable-shaded": ("float32", "gaussians", "analytic", "auto", None, "table", True, True),
    "uint16-widgets-K-shaded-noskip": ("uint16", "piecewise", "table", "opacity", "table", "widgets", True, False),
    "uint8-steptable": ("uint8", "gaussians", "table", "step", None, None, False, True),
    "float32-piecewise-k-noskip": ("float32", "piecewise", "analytic", "auto", "global", None, False, False),
}
CASES = 50


# --- random scenes ---------------------------------------------------------------------------------------------------


def random_volume(rng, dtype: str) -> vh.Volume:
    """Plateaus, ramps and noise (`random_data`), or a constant volume; anisotropic spacing."""
    shape = tuple(int(n) for n in rng.integers(3, 13, 3))
    data = random_data(rng, dtype, shape)
    if rng.random() < 0.1:
        data[...] = data.flat[0]
    spacing = tuple(10.0 ** rng.uniform(-0.3, 0.3, 3)) if rng.random() < 0.6 else (1.0, 1.0, 1.0)
    return vh.Volume(data, spacing=spacing, origin=tuple(rng.uniform(-3, 3, 3)))


def random_xs(rng, n: int, steps: bool, lo: float = -0.3, hi: float = 1.3) -> np.ndarray:
    """n sorted positions, some outside [0, 1]; with ``steps`` often two equal ones (a step)."""
    xs = np.sort(rng.uniform(lo, hi, n))
    if steps and n > 2 and rng.random() < 0.6:
        i = int(rng.integers(1, n))
        xs[i] = xs[i - 1]
    return xs


def random_opacity(rng, kind: str, smooth: bool) -> PiecewiseLinear | GaussianMixture:
    """Peak opacity near 0, mid or near 1 (1 itself clips to the kernels' largest opacity)."""
    peak = float(rng.choice([1e-4, 0.5, 0.99, 1.0]))
    if kind == "piecewise":
        n = int(rng.integers(2, 7))
        return PiecewiseLinear(random_xs(rng, n, steps=not smooth), rng.uniform(0, 1, n) * peak)
    n = int(rng.integers(1, 4))
    sigma = rng.uniform(0.02, 0.3, n) if smooth else 10.0 ** rng.uniform(-2.5, -0.5, n)
    return GaussianMixture(rng.uniform(0.2, 1, n) * peak, rng.uniform(-0.1, 1.1, n), sigma)


def random_tf(rng, vol: vh.Volume, opacity: str, smooth: bool, modulation, tf2d) -> TransferFunction:
    """``smooth`` (table variants): no steps, where a table's error is one cell's jump."""
    nc = int(rng.integers(1, 6))
    color = ColorMap(random_xs(rng, nc, steps=not smooth), rng.uniform(0, 1, (nc, 3)))
    k = None
    if modulation == "global":
        k = float(rng.choice([0.0, 0.5, 1.0, 2.5]))
    elif modulation == "table":
        nk = int(rng.integers(2, 5))
        k = PiecewiseLinear(random_xs(rng, nk, steps=False, lo=0.0, hi=1.0), rng.uniform(0.5, 3, nk), name="k", hi=5.0)
    t2 = None
    if tf2d == "table":
        t2 = rng.uniform(0, 1, tuple(rng.integers(2, 6, 2)))
    elif tf2d == "widgets":
        nw = int(rng.integers(1, 3))
        t2 = Widgets2D(rng.uniform(0.3, 1, nw), rng.uniform(0, 1, nw), rng.uniform(0, 1, nw),
                       rng.uniform(0.1, 0.4, nw), rng.uniform(0.1, 0.5, nw))  # fmt: skip
    window = None
    lo, hi = vol.data_range
    if rng.random() < 0.3 and hi > lo:  # a CT window: the data clipped at one or both ends
        a, b = sorted(rng.uniform(lo, hi, 2))
        window = (a, b) if b - a > 1e-3 * (hi - lo) else None
    unit = float(10 ** rng.uniform(-1.5, 0.3)) if rng.random() < 0.5 else None
    return TransferFunction(random_opacity(rng, opacity, smooth), color, gradient_exponent=k, opacity_2d=t2,
                            unit_distance=unit, value_range=window)  # fmt: skip


def random_camera(rng, vol: vh.Volume) -> vh.Camera:
    """An orbit, an axis view (odd image sizes put the middle rays on the voxel planes of odd dims) or a pole; a
    third from inside the volume."""
    kw = {"orthographic": bool(rng.random() < 0.4)}
    r = rng.random()
    if r < 0.3:
        kw["view"] = str(rng.choice(list(vh.AXIS_VIEWS)))
    elif r < 0.45:
        kw.update(azimuth=float(rng.uniform(0, 360)), elevation=float(rng.choice([90.0, -90.0])))
    else:
        kw.update(azimuth=float(rng.uniform(0, 360)), elevation=float(rng.uniform(-89, 89)))
    if rng.random() < 0.3:
        kw["distance"] = float(rng.uniform(0, 0.8) * vol.radius)
        kw["fov"] = float(rng.uniform(40, 120))
    return vh.Camera(**kw)


def random_case(rng, variant: str) -> dict:
    dtype, opacity, tf_eval, form, modulation, tf2d, shading, skip = VARIANTS[variant]
    vol = random_volume(rng, dtype)
    tf = random_tf(rng, vol, opacity, tf_eval == "table", modulation, tf2d)
    bg = rng.uniform(0, 1, 4) if rng.random() < 0.5 else np.zeros(4)
    settings = dict(step=float(rng.choice([0.04, 0.3, 0.5, 1.3, 7.0, 60.0])), jitter=0, tf_eval=tf_eval,
                    early_termination=float(rng.choice([0.0, 1e-4, 0.3, 0.999])), table_form=form,
                    skip_empty=skip)  # fmt: skip
    size = (int(rng.integers(3, 8)), int(rng.integers(3, 8)))
    return dict(vol=vol, tf=tf, camera=random_camera(rng, vol), size=size, shading=shading, background=bg, **settings)


# --- the float32 error bound -----------------------------------------------------------------------------------------


def slopes(f) -> float:
    """Largest |df/dx| of a piecewise-linear function or colour (steps excluded: samples there flip) or a mixture."""
    if isinstance(f, GaussianMixture):
        return float(np.sum(f.a / f.sigma) * np.exp(-0.5))
    ys = f.rgb if isinstance(f, ColorMap) else f.ys[:, None]
    dx = np.diff(f.xs)
    run = dx > 0
    return float((np.abs(np.diff(ys, axis=0))[run] / dx[run, None]).max()) if run.any() else 0.0


def alpha_gain(q: float, s: float) -> float:
    """Largest d alpha / dA of a segment of s unit distances, alpha = 1 - (1 - A)^s, for 1 - A >= q (at least the
    kernels' 2^-24): s (1 - A)^(s - 1), which exceeds s where A is near 1 and the segment is short."""
    q = max(q, 1.0 - float(ALPHA_MAX))
    return max(s * q ** (s - 1.0), s)


def partial_gain(q: float, s: float) -> float:
    """`alpha_gain` of the longest of all segments up to s unit distances (a ray's first and last are any length)."""
    q = max(q, 1.0 - float(ALPHA_MAX))
    return alpha_gain(q, min(-1.0 / np.log(q), s)) if q < 1.0 else s


def tolerance(case: dict, img: vh.Image) -> tuple[float, float, float]:
    """A float32 error bound per pixel of rgba and the transmittance, and the part of rgba's that the tables' errors
    make, from the scene: n samples of a ray (the box diagonal over the step), each of whose alpha is off by at most
    ``alpha_gain * dA``, where dA is the opacity's float32 error (`OPACITY_ROUNDINGS`), its slope times x's
    (`X_ROUNDINGS` of the values' magnitude over the window), and the tables' reported errors (relative to the peak);
    the transmittance is off by at most the sum and `COMPOSITE_ROUNDINGS` a sample, rgba by twice that (each sample's
    weight T * alpha) times the brightest colour, plus the colour's own error: its slope times x's, the colour
    table's, and shading's (`gradient_error` over `engine.shade_gradient`, over which shading fades in: the fade and
    n.l of a gradient that short move by about that much)."""
    vol, tf, s = case["vol"], case["tf"], img.settings
    lo, hi = vol.with_value_range(tf.value_range).value_range if tf.value_range else vol.value_range
    scale = 1.0 / (hi - lo) if hi > lo else 0.0
    magnitude = max(abs(vol.data_range[0]), abs(vol.data_range[1]), abs(lo))
    dx = X_ROUNDINGS * EPS32 * (magnitude * scale + 1.0)
    peak = min(float(tf.opacity(np.linspace(0, 1, 1 << 16)).max()), 1.0)  # the largest opacity, to ~1e-5
    tables = sum(s[k] or 0.0 for k in ("table_error", "table_2d_error", "modulation_table_error")) * peak
    da = slopes(tf.opacity) * dx + OPACITY_ROUNDINGS * EPS32 + tables
    if tf.gradient_exponent is not None:  # g^k off by g's rounding (its magnitude ~1 on the device's scale)
        da += peak * 4.0 * (X_ROUNDINGS * EPS32) ** 0.5
    n = np.ceil(2.0 * vol.radius / s["step_world"])
    q, step = 1.0 - peak, s["step_world"] / s["unit_distance"]
    gain = n * alpha_gain(q, step) + 2.0 * partial_gain(q, step)
    t_tol = min(gain * da + (n + 2) * COMPOSITE_ROUNDINGS * EPS32, 1.0) + 1e-6
    dc = slopes(tf.color) * dx + (s["color_table_error"] or 0.0) + 8 * EPS32
    if case["shading"]:
        dc += (1.0 + SHADE_SLOPE) * gradient_error(vol) / engine.shade_gradient(vol)
    tables = 2.0 * SHADED_MAX * gain * tables + (s["color_table_error"] or 0.0)
    return 2.0 * SHADED_MAX * t_tol + dc, t_tol, tables


def gradient_error(vol: vh.Volume) -> float:
    """A float32 bound of an interpolated gradient's error: its corners' differences round by an ulp of the values
    (over the smallest spacing), the sample's position f = f0 + df * t by 3 roundings of the largest index (times the
    gradient's change per voxel, at most twice its largest length), and the lerps by a few roundings of that length."""
    g_max = float(np.linalg.norm(reference.gradient(vol), axis=-1).max())
    corners = 2.0 * EPS32 * max(abs(v) for v in vol.data_range) / min(vol.spacing)
    return corners + EPS32 * (6.0 * max(vol.dims) + 4.0) * g_max


# --- the comparison --------------------------------------------------------------------------------------------------


def march_reference(case: dict, gradient_max: float, **kw) -> dict:
    w, h = case["size"]
    return reference.march(case["vol"], case["tf"], case["camera"].place(case["vol"], w, h), w, h, step=case["step"],
                           early_termination=case["early_termination"], render=True, shading=case["shading"],
                           gradient_max=gradient_max, **kw)  # fmt: skip


def render_both(case: dict, device) -> tuple[vh.Image, dict]:
    kw = {k: v for k, v in case.items() if k not in ("vol", "tf", "camera")}
    img = vh.render(case["vol"], case["tf"], case["camera"], device=device, **kw)
    w, h = case["size"]
    ref = march_reference(case, img.settings["gradient_max"])
    bg = case["background"].copy()
    bg[:3] *= bg[3]
    t = ref["transmittance"].reshape(h, w)
    ref["rgba"] = ref["rgba"] + t[..., None] * bg  # over the (premultiplied) background
    ref["transmittance"], ref["depth"] = t, ref["depth"].reshape(h, w)
    return img, ref


def check_case(case: dict, img: vh.Image, ref: dict, where: str) -> None:
    for name in ("rgba", "depth", "transmittance"):
        assert np.isfinite(getattr(img, name)).all(), f"{where}: {name} holds NaN or Inf"
    rgba_tol, t_tol, tables = tolerance(case, img)
    errors = np.abs(img.rgba - ref["rgba"]).max(axis=2)
    err = errors.max()
    assert err <= rgba_tol, f"{where}: rgba off by {err:.3g} > {rgba_tol:.3g}"
    err = np.abs(img.transmittance - ref["transmittance"]).max()
    assert err <= t_tol, f"{where}: transmittance off by {err:.3g} > {t_tol:.3g}"
    # depth: where the accumulated opacity reaches 0.5, at a sample's midpoint (float32 positions: a few roundings of
    # the eye's distance and the box's)
    reach = np.abs(np.asarray(case["camera"].place(case["vol"], 1, 1).eye) - case["vol"].center).max()
    depth_tol = 64 * EPS32 * (reach + 2 * case["vol"].radius)
    off = np.abs(img.depth - ref["depth"]) > depth_tol
    if off.any():  # where the opacity reaches 0.5 within the transmittance's error, the depth is any sample's there
        w, h = case["size"]
        first, last = (march_reference(case, img.settings["gradient_max"], depth_opacity=0.5 + sign * t_tol)["depth"]
                       .reshape(h, w) for sign in (-1.0, 1.0))  # fmt: skip
        last = np.where(last > 0, last, np.inf)  # never reached
        within = (img.depth >= first - depth_tol) & (img.depth <= last + depth_tol) & (img.depth > 0)
        within |= (img.depth == 0) & np.isinf(last)
        assert within[off].all(), f"{where}: depth off by {np.abs(img.depth - ref['depth'])[off & ~within].max():.3g}"
    return np.maximum(errors - tables, 0.0).ravel()


def run_variant(variant: str, cases: int, seed: int, device) -> None:
    """Every pixel within the bound, and nearly all within `TYPICAL` (less the tables' errors): the bound holds for
    the rare sensitive sample (a short segment at an opacity near 1, a normal at a plateau's edge), and so is loose
    for the others, where a systematic error would show."""
    rng = np.random.default_rng([seed, list(VARIANTS).index(variant)])
    errors = []
    for i in range(cases):
        case = random_case(rng, variant)
        img, ref = render_both(case, device)
        errors.append(check_case(case, img, ref, f"{variant} case {i}"))
    errors = np.concatenate(errors)
    assert np.mean(errors > TYPICAL) <= TYPICAL_OUTLIERS, (
        f"{variant}: {np.mean(errors > TYPICAL):.2%} of the pixels beyond {TYPICAL:g} (largest {errors.max():.3g})"
    )


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_render_matches_the_reference(device, variant):
    run_variant(variant, CASES, 0, device)


@pytest.mark.slow
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_render_matches_the_reference_sweep(device, variant):
    run_variant(variant, 4 * CASES, 1, device)


# --- regressions and outputs -----------------------------------------------------------------------------------------


def test_shading_fades_in_with_the_gradient(device):
    """Shading had switched on at a gradient length of 1e-12 (in the reference; the kernels at 1e-12 of their own
    scale): a sample whose gradient is a rounding away from zero, on a plateau's boundary plane or made by cancellation
    in the lerps, was lit by a normal of noise (the reference at 1.9e-12 shaded it, the kernels did not: a pixel 0.3
    off). Shading fades in over gradients up to `SHADE_GRADIENT` of the data's range per voxel: a plateau tilted by
    1e-6 of the range per voxel renders as the flat one, to within that fraction, and both match the reference."""
    x = np.arange(12, dtype=np.float64)
    data = np.full((8, 10, 12), 0.5, np.float32)
    data[0, 0, 0] = 1.5  # the data's range: 1
    orange = vh.ColorMap([0, 1], [[1, 0.5, 0], [1, 0.5, 0]])
    tf = vh.TransferFunction(vh.PiecewiseLinear([0.0, 1.0], [0.3, 0.3]), orange)
    cam = vh.Camera(azimuth=30, elevation=20)
    images = []
    for tilt in (0.0, 1e-6):
        vol = vh.Volume(data + (tilt * x).astype(np.float32), spacing=(1.0, 0.8, 1.2))
        img = vh.render(vol, tf, cam, size=6, shading=True, jitter=0, early_termination=0.0, device=device)
        ref = reference.march(vol, tf, cam.place(vol, 6, 6), 6, 6, render=True, shading=True, early_termination=0.0)
        np.testing.assert_allclose(img.rgba, ref["rgba"], atol=2e-5)
        images.append(img.rgba)
    assert np.isfinite(images[0]).all() and images[0][..., 3].max() > 0.9
    assert np.abs(images[1] - images[0]).max() < 2e-3  # the tilt's fade: 1e-6 / 2^-10 of the full shading


@pytest.mark.parametrize("variant", ["uint8-piecewise-shaded", "uint16-widgets-K-shaded-noskip"])
def test_image_files_round_trip(device, tmp_path, variant):
    """A fuzzed render written as EXR reads back bit for bit in every channel (premultiplied RGBA, Z = depth,
    transmittance), and as PNG as `to_png_pixels` makes it (8-bit sRGB, straight alpha); no NaN or Inf anywhere."""
    rng = np.random.default_rng([2, list(VARIANTS).index(variant)])
    for i in range(4):
        case = random_case(rng, variant)
        img, ref = render_both(case, device)
        check_case(case, img, ref, f"{variant} case {i}")
        exr = write_image(img, tmp_path / f"{i}.exr")
        pixels, names, attrs = read_image(exr)
        assert names == ["R", "G", "B", "A", "Z", "transmittance"]
        assert np.isfinite(pixels).all()
        np.testing.assert_array_equal(pixels[..., :4], img.rgba)
        np.testing.assert_array_equal(pixels[..., 4], img.depth)
        np.testing.assert_array_equal(pixels[..., 5], img.transmittance)
        assert attrs["warpvh:settings"]["shading"] == case["shading"]
        png, names, _ = read_image(write_image(img, tmp_path / f"{i}.png"))
        expected = to_png_pixels(img.rgba)
        assert names == ["R", "G", "B", "A"][: expected.shape[2]]
        np.testing.assert_array_equal(png, expected)
