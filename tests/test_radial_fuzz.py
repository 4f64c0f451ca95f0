"""Radial and hybrid VHs against the float64 reference: seeded property fuzz of `warpvh.radial_histogram`.

Tiny random scenes (2^3 to 9^3 volumes of every stored dtype, int16 with CT padding, constant volumes; spacings from
1e-6 to 1e6, anisotropic, origins up to 1e5 away) with random TFs (steps, delta-like Gaussians, opacities near 0 and
near 1, thin opaque shells, all transparent), centres at the box centre, inside, on a face, an edge or a corner, axes
along x, y, z exactly or anywhere, of any length (1e-20 to 1e5), 1 x 1 to 9 x 7 rays, steps from 0.05 voxel to beyond
the box, early termination off to 0.3. A few kernel variants only (each compiles once): the cases vary runtime
parameters. Compared with `reference.march(rays=kind)`: every ray's final transmittance and outcome (`engine.march`),
the bookkeeping, the masses and the normalised 1D and 2D VHs, within a float32 bound (`bounds`); the metadata against
`radial_frame`.

Rays that only touch the box (at the centre, or along an edge) or run in one of its face planes are measure-zero
cases that float32 and float64 clip either way (an odd ray count puts rays on the frame's planes): they may go either
way, and their whole contribution is allowed for (`ambiguous`). Nearest classification of a sample on a voxel
boundary is a tie that rounding breaks either way: nearest-mode cases move the box centre off the symmetric point, and
rays with such a sample are ambiguous too.
"""

from __future__ import annotations

import numpy as np
import pytest
import test_independent
from support import l1
from test_independent import GLASS
from test_render_fuzz import EPS32, random_opacity, tolerance
from test_skip_fuzz import random_data

import warpvh as vh
from warpvh import engine, reference
from warpvh import independent as ind
from warpvh.camera import radial_frame
from warpvh.tf import GaussianMixture, PiecewiseLinear, TransferFunction

pytestmark = pytest.mark.filterwarnings("ignore::warpvh.engine.UndersamplingWarning",
                                        "ignore:value_range .* float32 values")  # fmt: skip

#: (dtype, opacity, mode, gradient bins, kind): one kernel variant each.
VARIANTS = {
    "uint8-piecewise-post-spherical": ("uint8", "piecewise", "post", 0, "spherical"),
    "int16-gauss-fractional-2d-cylindrical": ("int16", "gaussians", "fractional", 4, "cylindrical"),
    "uint16-piecewise-nearest-cylindrical": ("uint16", "piecewise", "nearest", 0, "cylindrical"),
    "float32-gauss-post-2d-spherical": ("float32", "gaussians", "post", 4, "spherical"),
    "float64-piecewise-fractional-spherical": ("float64", "piecewise", "fractional", 0, "spherical"),
}
CASES = 40
BINS = 16
#: Rays within this fraction of R of touching the box, or of a face plane along their whole chord, are `ambiguous`.
AMBIGUOUS = 1e-5
#: float32 roundings of a sample's Jacobian weight (1 - t / R, its square, sin(phi), the position t itself).
WEIGHT_ROUNDINGS = 16
#: Cases (of a variant) whose normalised VH may lie beyond the bound: a sample whose value lies within float32 noise of
#: a bin edge or a TF step goes to either side (all of its visibility moves).
FLIP_OUTLIERS = 0.1


# --- random scenes ---------------------------------------------------------------------------------------------------


def random_volume(rng, dtype: str) -> vh.Volume:
    """`random_data` (float64: float32's, widened), CT padding for int16, sometimes constant; any scale and origin."""
    shape = tuple(int(n) for n in rng.integers(2, 10, 3))
    data = random_data(rng, "float32" if dtype == "float64" else dtype, shape).astype(dtype)
    if dtype == "int16" and rng.random() < 0.5:  # CT: the scanner's padding outside the field of view
        data[: int(rng.integers(1, shape[0] + 1))] = rng.choice([-32768, -1024])
    if rng.random() < 0.1:
        data[...] = data.flat[0]
    scale = float(rng.choice([1.0, 1e-6, 1e6])) if rng.random() < 0.3 else 1.0
    spacing = 10.0 ** rng.uniform(-0.5, 0.5, 3) if rng.random() < 0.6 else np.ones(3)
    origin = rng.uniform(-3, 3, 3) + (1e5 if rng.random() < 0.2 else 0.0)
    return vh.Volume(data, spacing=tuple(scale * spacing), origin=tuple(scale * origin))


def random_tf(rng, opacity: str) -> TransferFunction:
    """`random_opacity` (steps, peaks near 0 and 1), or a delta-like Gaussian, a thin opaque shell, nothing."""
    r = rng.random()
    if r < 0.1:
        op = PiecewiseLinear([0.0, 1.0], [0.0, 0.0])
    elif r < 0.25 and opacity == "gaussians":
        op = GaussianMixture([float(rng.choice([0.5, 1.0]))], [rng.uniform(0, 1)], [1e-4])
    elif r < 0.25:
        x = rng.uniform(0.05, 0.9)
        op = PiecewiseLinear([x, x, x + 0.05, x + 0.05], [0.0, 1.0, 1.0, 0.0])
    else:
        op = random_opacity(rng, opacity, smooth=False)
    return TransferFunction(op, unit_distance=float(10 ** rng.uniform(-1, 0.3)) if rng.random() < 0.3 else None)


def random_center(rng, vol: vh.Volume, nearest: bool):
    """None (the box centre), a point inside, or on a face, an edge or a corner; nearest mode: off the voxel
    boundaries that symmetric points lie on (the face coordinates are voxel centres, not boundaries)."""
    lo, hi = vol.box
    r = rng.random()
    c = rng.uniform(lo, hi)
    if r < 0.2:
        if not nearest:
            return None
        c = vol.center + 1e-3 * np.asarray(vol.spacing) * np.array([0.31, -0.27, 0.23])
    elif r >= 0.4:
        for a in rng.choice(3, 1 if r < 0.6 else 2 if r < 0.8 else 3, replace=False):
            c[a] = (lo if rng.random() < 0.5 else hi)[a]
    return c


def random_axis(rng) -> np.ndarray:
    """Along x, y or z exactly, or anywhere; of any length."""
    if rng.random() < 0.4:
        a = np.zeros(3)
        a[rng.integers(3)] = rng.choice([-1.0, 1.0])
    else:
        a = rng.normal(size=3)
    return a * 10.0 ** float(rng.choice([0.0, -20.0, -3.0, 5.0]))


def random_case(rng, variant: str) -> dict:
    dtype, opacity, mode, gbins, kind = VARIANTS[variant]
    vol = random_volume(rng, dtype)
    return dict(vol=vol, tf=random_tf(rng, opacity), kind=kind, center=random_center(rng, vol, mode == "nearest"),
                axis=random_axis(rng), rays=(int(rng.choice([1, 2, 4, 5, 9])), int(rng.choice([1, 3, 4, 7]))),
                mode=mode, gradient_bins=gbins,
                settings=vh.MarchSettings(step=float(rng.choice([0.05, 0.3, 0.5, 1.3, 7.0, 1e4])), jitter=0,
                                          early_termination=float(rng.choice([0.0, 1e-4, 0.3])),
                                          tf_eval="analytic"))  # fmt: skip


# --- the comparison --------------------------------------------------------------------------------------------------


def ambiguous(case: dict, frame, ds: float) -> np.ndarray:
    """Rays (reference order) that touch the box only, or run within `AMBIGUOUS` R of one of its face planes; in
    nearest mode also those with a sample within `AMBIGUOUS` R of a voxel boundary (the chord's midpoint between
    opposite faces is one where it spans an odd number of voxels)."""
    vol = case["vol"]
    lo, hi = vol.box
    o, d, t0, t1, _ = reference.view_rays(frame, case["kind"], *case["rays"], lo, hi)
    eps = AMBIGUOUS * frame.half_width
    out = t1 - t0 <= eps
    t0, t1 = np.clip(t0, 0, frame.half_width), np.clip(t1, 0, frame.half_width)
    for a in range(3):
        for face in (lo[a], hi[a]):
            out |= (np.abs(o[:, a] + t0 * d[:, a] - face) <= eps) & (np.abs(o[:, a] + t1 * d[:, a] - face) <= eps)
    if case["mode"] == "nearest":  # the reference's sample midpoints, in voxels
        ta = t0[:, None] + ds * np.arange(int(np.ceil((t1 - t0).max(initial=0) / ds)) + 1)
        tm = ta + 0.5 * np.minimum(ds, t1[:, None] - ta)
        f = (o[:, None] + tm[..., None] * d[:, None] - vol.origin) / np.asarray(vol.spacing)
        tie = np.abs(f - np.floor(f) - 0.5) * np.asarray(vol.spacing) <= eps
        out |= (tie.any(axis=2) & (ta < t1[:, None])).any(axis=1)
    return out


def march_both(case: dict, device):
    vol, tf, (w, h) = case["vol"], case["tf"], case["rays"]
    kw = dict(bins=BINS, gradient_bins=case["gradient_bins"] or None, mode=case["mode"], settings=case["settings"])
    hist = ind.radial_histogram(vol, tf, case["kind"], case["center"], axis=case["axis"], rays=(w, h), device=device,
                                **kw)  # fmt: skip
    frame = radial_frame(vol, case["kind"], case["center"], case["axis"])
    rays = engine.march(vol, tf, [frame], w, h, rays=case["kind"], device=device, **{**kw, "gradient_bins": kw[
        "gradient_bins"] or 0})  # fmt: skip
    s = case["settings"]
    ref = reference.march(vol, tf, frame, w, h, step=hist.settings["step_world"] / min(vol.spacing), bins=BINS,
                          gradient_bins=case["gradient_bins"], gradient_max=hist.settings["gradient_max"],
                          mode=case["mode"], early_termination=s.early_termination, rays=case["kind"])  # fmt: skip
    return hist, rays, ref, frame


def bounds(case: dict, hist) -> tuple[float, float]:
    """Per ray: the float32 bound of its final T (`test_render_fuzz.tolerance`: a radial ray is at most the box's
    diagonal long, as a camera ray), and of its visibility's sum (twice that: each sample's T * alpha) plus its weights'
    roundings."""
    _, t_tol, _ = tolerance({"vol": case["vol"], "tf": case["tf"], "shading": False}, hist)
    return t_tol, 2.0 * t_tol + WEIGHT_ROUNDINGS * EPS32


def check_case(case: dict, hist, rays, ref: dict, frame, where: str) -> bool:
    """Assert what holds ray by ray and in total; returns whether the normalised VHs are within their bound."""
    for name in ("vh", "vh2d"):
        a = getattr(hist, name)
        assert a is None or (np.isfinite(a).all() and (a >= 0).all()), f"{where}: {name} holds NaN, Inf or < 0"
    t = rays.transmittance.ravel()
    assert np.isfinite(t).all() and ((t >= 0) & (t <= 1)).all(), f"{where}: T outside [0, 1]"
    # the metadata: the frame's, and the same sums as the per-ray march
    s = hist.settings
    assert (s["histogram"], s["kind"]) == ("radial", case["kind"])
    assert s["radius"] == frame.half_width and s["half_height"] == frame.half_height
    assert np.array_equal(s["center"], frame.eye) and np.array_equal(s["axis"], frame.up)
    assert np.isclose(np.linalg.norm(s["axis"]), 1.0, rtol=1e-12)
    np.testing.assert_allclose(hist.vh, rays.vh, rtol=1e-12, atol=1e-300, err_msg=where)
    # the weights are <= 1: the VH holds at most the visibility the rays lost, to the rounding of their float32 T: a
    # sample's 1 - alpha below 2^-25 rounds to 1, so that T of tiny opacities stays 1 (0.99999864 in float64)
    lost = hist.rays_hit - hist.exit_transmittance - hist.dropped_visibility
    samples = np.ceil(2.0 * case["vol"].radius / hist.settings["step_world"]) + 2
    slack = 1e-5 * lost + EPS32 * samples * hist.rays_hit
    assert hist.vh.sum() <= lost + slack, f"{where}: VH {hist.vh.sum():.6g} > visibility {lost:.6g}"
    # ray by ray, less the ambiguous ones
    t_tol, v_tol = bounds(case, hist)
    odd = ambiguous(case, frame, hist.settings["step_world"])
    ok = ~odd
    err = np.abs(t - ref["transmittance"])[ok]
    assert (err <= t_tol).all(), f"{where}: T off by {err.max():.3g} > {t_tol:.3g}"
    ert = case["settings"].early_termination
    state = rays.state.ravel()
    near_ert = np.abs(ref["transmittance"] - ert) <= t_tol
    wrong = ok & (state != ref["state"]) & ~near_ert
    assert not wrong.any(), f"{where}: ray outcome {state[wrong]} != {ref['state'][wrong]}"
    # the bookkeeping and the masses: each ambiguous ray may count in full or not at all
    n_odd = int(odd.sum())
    assert abs(hist.rays_hit - int((ref["state"] > 0).sum())) <= n_odd, f"{where}: rays_hit"
    for name, code in (("exit_transmittance", 1), ("dropped_visibility", 2)):
        expected = ref["transmittance"][ref["state"] == code].sum()
        slack = len(t) * t_tol + n_odd + 1e-6 * len(t) + (near_ert.sum() if code else 0)
        assert abs(getattr(hist, name) - expected) <= slack, f"{where}: {name} {getattr(hist, name)} != {expected}"
    odd_mass = float((1.0 - t[odd]).sum() + (1.0 - ref["transmittance"][odd]).sum())
    slack = len(t) * v_tol + odd_mass + 1e-300
    mass, ref_mass = hist.vh.sum(), ref["vh"].sum()
    assert abs(mass - ref_mass) <= slack * (1 + 1e-6), f"{where}: VH mass {mass:.8g} != {ref_mass:.8g} (+-{slack:.3g})"
    # the normalised VHs: all of the mass's bound may move between bins
    within = True
    for name in ("vh", "vh2d") if case["gradient_bins"] else ("vh",):
        a, b = getattr(hist, name).ravel(), ref[name].ravel()
        if b.sum() > 0:
            within &= l1(a, b) <= 2.0 * slack / b.sum()
    return within


def run_variant(variant: str, cases: int, seed: int, device) -> None:
    rng = np.random.default_rng([seed, list(VARIANTS).index(variant)])
    beyond = []
    for i in range(cases):
        case = random_case(rng, variant)
        hist, rays, ref, frame = march_both(case, device)
        if not check_case(case, hist, rays, ref, frame, f"{variant} case {i}"):
            beyond.append(i)
    assert len(beyond) <= FLIP_OUTLIERS * cases, f"{variant}: cases {beyond} beyond the bound"


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_radial_matches_the_reference(device, variant):
    run_variant(variant, CASES, 0, device)


@pytest.mark.slow
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_radial_matches_the_reference_sweep(device, variant):
    run_variant(variant, 10 * CASES, 1, device)


# --- the Jacobian, hybrid sums and refusals --------------------------------------------------------------------------


def box_centres(vol: vh.Volume) -> list:
    """The box centre, a point inside, the middle of a face, of an edge, and a corner."""
    lo, hi, c = *vol.box, vol.center
    return [None, c + 0.2 * (hi - lo) * np.array([0.4, -0.3, 0.7]), [lo[0], c[1], c[2]], [c[0], hi[1], lo[2]], hi]


@pytest.mark.parametrize("kind", ["spherical", "cylindrical"])
def test_jacobian_measures_the_volume_about_any_centre(device, kind):
    """With T ~ 1 (opacity a = 1e-6 per unit distance) a radial VH times the measure of one ray (2 pi^2 R^2 / n rays
    for spheres, 4 pi R H / n rays for cylinders) over a is the volume of each value, about any centre, whatever the
    axis: the box's volume to 0.5% (the ray grid's quadrature: 0.1% at most here, 1% at 64 x 48 rays), the data
    histogram in shape (0.011 at most here; it falls as 1 / rays, 0.002 at 256 x 192)."""
    vol = vh.Volume(test_independent.make("vortex", 16), spacing=(1.0, 0.6, 1.4), origin=(1e5, -2.0, 3.0))
    expected = test_independent.box_histogram(vol, 16)
    lo, hi = vol.box
    w, h = 128, 96
    for c, axis in zip(box_centres(vol), [(0, 0, 1), (1e-20, 0, 0), (0, -3, 0), (1, 2, -0.5), (0.3, -1, 0.2)]):
        vr = ind.radial_histogram(vol, GLASS, kind, c, axis=axis, rays=(w, h), bins=16, gradient_bins=None, step=0.25,
                                  device=device)  # fmt: skip
        R, H = vr.settings["radius"], vr.settings["half_height"]
        per_ray = (2 * np.pi**2 * R**2 if kind == "spherical" else 4 * np.pi * R * H) / (w * h)
        volume = vr.vh.sum() * per_ray * vr.settings["unit_distance"] / 1e-6
        assert np.isclose(volume, np.prod(hi - lo), rtol=0.005), (c, axis, volume)
        assert l1(vr.vh / vr.vh.sum(), expected / expected.sum()) < 0.02, (c, axis)


@pytest.mark.parametrize("kind", ["spherical", "cylindrical"])
def test_hybrid_is_the_weighted_sum_of_radial_histograms(device, kind):
    """Centres on the box centre, inside, on a face, an edge and a corner; an axis along y and an arbitrary one: the
    hybrid VH (1D and 2D) is the sum of the radial VHs weighted by R^2 (R H) over the largest, its bookkeeping their
    sum, its metadata theirs."""
    vol = vh.Volume(test_independent.SHELLS.data[:14, :12], spacing=(1.0, 0.7, 1.3), origin=(1e5, -3.0, 2.0))
    centres = [vol.center if c is None else c for c in box_centres(vol)]
    for axis, det in (((0.0, 2.0, 0.0), True), ((1.0, 2.0, 3.0), False)):
        kw = dict(axis=axis, rays=(8, 6), bins=16, gradient_bins=4, deterministic=det, device=device)
        hy = ind.hybrid_histogram(vol, test_independent.SHELLS_TF, centres, kind, **kw)
        rs = [ind.radial_histogram(vol, test_independent.SHELLS_TF, kind, c, **kw) for c in centres]
        radii = np.array([r.settings["radius"] for r in rs])
        scale = radii**2 if kind == "spherical" else radii * np.array([r.settings["half_height"] for r in rs])
        w = np.asarray(hy.settings["weights"])
        np.testing.assert_allclose(w, scale / scale.max(), rtol=1e-12)
        assert hy.settings["radii"] == radii.tolist() and np.allclose(hy.settings["centers"], centres, rtol=0, atol=0)
        assert hy.settings["axis"] == rs[0].settings["axis"] and hy.settings["n_views"] == len(centres)
        for name in ("vh", "vh2d"):
            total = sum(wi * getattr(r, name) for wi, r in zip(w, rs))
            np.testing.assert_allclose(getattr(hy, name), total, rtol=1e-9, atol=1e-15 * total.max())
        assert hy.rays_hit == sum(r.rays_hit for r in rs)
        for name in ("exit_transmittance", "dropped_visibility"):
            assert np.isclose(getattr(hy, name), sum(getattr(r, name) for r in rs), rtol=1e-9, atol=1e-12)
        assert np.array_equal(hy.data_hist, rs[0].data_hist)


def test_centres_outside_the_box_and_degenerate_axes_are_refused():
    """The paper's centres lie in the volume domain (eq. 8): one a float64 ulp outside the box is refused, naming the
    centre, by the radial and the hybrid VH alike; so is an axis of zero length or not finite."""
    vol = test_independent.SHELLS
    lo, hi = vol.box
    for bad in (np.nextafter(lo, -np.inf), np.nextafter(hi, np.inf) * [1, 0, 0] + vol.center * [0, 1, 1],
                (np.nan, 1.0, 1.0), vol.center + np.array([0.0, 0.0, 1e300])):  # fmt: skip
        with pytest.raises(ValueError, match="center"):
            ind.radial_histogram(vol, GLASS, "spherical", bad, rays=2)
        with pytest.raises(ValueError, match="center"):
            ind.hybrid_histogram(vol, GLASS, [vol.center, bad], "cylindrical", rays=2)
    for axis in ((0.0, 0.0, 0.0), (np.inf, 0.0, 0.0), (np.nan, 1.0, 0.0)):
        with pytest.raises(ValueError, match="axis"):
            ind.radial_histogram(vol, GLASS, "cylindrical", axis=axis, rays=2)
