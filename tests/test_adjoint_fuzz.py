"""The optimiser's energy and exact gradient against the float64 reference: seeded property fuzz over random scenes.

Tiny random scenes (4^3 to 10^3 volumes of every stored dtype: plateaus, ramps, CT-like int16 with padding, air,
tissue and bone under windows such as (-1000, 3000) and (0, 80), thin opaque shells), 2x2 to 5x5 rays per view, and
random thetas: amplitudes 0, 1e-6, near 1 (1 - 1e-7: alpha reaches 1 - 1e-6 over a few unit distances) and 1, widths
from delta-like (1e-4) to wide (1), centres outside [0, 1], exponents from 0 to 40, boxes active or not, frozen
subsets. Every parameter kind and flag the energy supports: transmittance, contribution and target visibility; no,
global and per-Gaussian modulation; a fixed 2D table, 2D widgets (with the mixture or a fixed 1D opacity); the
analytic mixture, its node table and "auto"; camera views, view sets, spherical and cylindrical rays; skipping on and
off; importance as the TF's opacity, intervals or a table. No early termination (the reference has none).

Asserted at every theta:

1. the energy equals `reference_energy` within float32's reach (`float32_tolerance`);
2. each free parameter's gradient equals central differences of the float64 reference, except where the FD step
   straddles a kink of the model (`kinks`: a Gaussian's cut at GAUSS_CUTOFF_SIGMAS, the mixture's or the widgets'
   clip at 1, the alpha clamp, a knot of K(x) crossing a sample, the k = 0 hold, a switch of "auto"'s model), read
   from the model's discrete state over every sample at the FD points (`fd_scheme`); one-sided differences where
   theta sits on a kink (an amplitude at 0) or a bound, and a step cut tenfold where the FD has not converged;
3. energy and gradient are finite.

Float32 tolerance: the kernels see theta and the sample values in float32. The reference is evaluated once more at
theta rounded to float32 with every sample's x (and g / g_max) moved by the kernels' rounding bound (`x_rounding`),
and the difference, a few times over, is added to a float32 floor: where the model is sensitive (delta-like
Gaussians, alpha near 1, where 1 - a itself rounds) the tolerance widens exactly as much as float32 noise can move the
result, and no further. The target term adds the cancellation of its amplitude derivatives (KL is invariant to the
VH's scale, so at a near-transparent TF they are the remainder of terms 1 / a larger), and thetas whose VH mass
underflows float32 are not compared (`VH_UNDERFLOW`).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_energy_skip_fuzz import ct_data
from test_skip_fuzz import random_data, random_view
from warpvh.kernels.numerics import GAUSS_CUTOFF_SIGMAS

import warpvh as vh
from warpvh import energy as en
from warpvh.camera import radial_frame
from warpvh.energy import ReferenceSamples, VisibilityEnergy, reference_energy, reference_samples
from warpvh.engine import MarchSettings
from warpvh.target import TARGET_EPS, kl_divergence
from warpvh.tf import GaussianMixture, PiecewiseLinear, TransferFunction, Widgets2D
from warpvh.viewsets import sphere

# --- random scenes ---------------------------------------------------------------------------------------------------


def shell_data(rng, dtype: str, shape) -> np.ndarray:
    """A thin (one voxel) shell of a high value around a ball of a middle one, over a low background."""
    grid = np.stack(np.meshgrid(*(np.arange(n) for n in shape), indexing="ij"), axis=-1).astype(np.float64)
    r = np.linalg.norm(grid - rng.uniform(0.4, 0.6, 3) * (np.array(shape) - 1), axis=-1)
    r0 = rng.uniform(0.25, 0.4) * min(shape)
    lo, mid, hi = (10.0, 100.0, 200.0) if dtype != "float32" else (0.1, 0.5, 0.9)
    data = np.where(np.abs(r - r0) < 0.6, hi, np.where(r < r0, mid, lo))
    return data.astype(dtype)


def random_volume(rng, dtype: str) -> vh.Volume:
    shape = tuple(int(n) for n in rng.integers(4, 11, 3))
    kind = rng.random()
    if dtype == "int16" and kind < 0.5:
        data = ct_data(rng, shape)
    elif kind < 0.75:
        data = random_data(rng, dtype, shape)
    else:
        data = shell_data(rng, dtype, shape)
    spacing = tuple(10.0 ** rng.uniform(-0.3, 0.3, 3)) if rng.random() < 0.5 else (1.0, 1.0, 1.0)
    return vh.Volume(data, spacing=spacing, origin=tuple(rng.uniform(-3, 3, 3)))


def random_window(rng, vol: vh.Volume):
    lo, hi = vol.data_range
    if vol.data.dtype == np.int16 and rng.random() < 0.5:
        return [(-1000.0, 3000.0), (0.0, 80.0), (-160.0, 240.0)][int(rng.integers(0, 3))]
    if rng.random() < 0.5 or not hi > lo:
        return None
    window = tuple(sorted(rng.uniform(lo - 0.2 * (hi - lo), hi + 0.2 * (hi - lo), 2)))
    return window if window[1] > window[0] else None


def random_mixture(rng, n: int) -> GaussianMixture:
    return GaussianMixture(rng.uniform(0.1, 0.9, n), rng.uniform(0.05, 0.95, n), 10.0 ** rng.uniform(-1.7, -0.5, n))


def random_widgets(rng) -> Widgets2D:
    n = int(rng.integers(1, 3))
    return Widgets2D(rng.uniform(0.2, 0.9, n), rng.uniform(0.1, 0.9, n), rng.uniform(0.1, 0.9, n),
                     10.0 ** rng.uniform(-1.5, -0.5, n), 10.0 ** rng.uniform(-1.2, -0.3, n))  # fmt: skip


def random_tf(rng, window, opacity: str, modulation: str, two_d: str | None) -> TransferFunction:
    if opacity == "gaussians":
        op = random_mixture(rng, int(rng.integers(1, 5)))
    else:  # a fixed 1D opacity under widgets
        op = PiecewiseLinear(np.sort(rng.uniform(0, 1, 3)), rng.uniform(0.1, 1.0, 3))
    t2 = None
    if two_d == "table":
        t2 = rng.uniform(0, 1, tuple(rng.integers(2, 6, 2)))
    elif two_d == "widgets":
        t2 = random_widgets(rng)
    k = float(rng.uniform(0.2, 3)) if modulation == "global" else None
    unit = float(10 ** rng.uniform(-1.5, 0.5)) if rng.random() < 0.4 else None
    return TransferFunction(op, gradient_exponent=k, opacity_2d=t2, unit_distance=unit, value_range=window)


def random_importance(rng, vol: vh.Volume):
    r = rng.random()
    if r < 0.3:
        return None
    if r < 0.7:
        lo, hi = vol.data_range
        a, b = sorted(rng.uniform(lo, hi + 1.0, 2))
        return [(a, b + 1e-3)] if rng.random() < 0.6 else [(a, b + 1e-3, float(rng.uniform(0.5, 3)))]
    table = rng.uniform(0, 1, int(rng.integers(2, 20)))
    table[rng.random(table.size) < 0.3] = 0.0
    table[int(rng.integers(0, table.size))] = 1.0
    return table


def random_views(rng, vol, rays: str, w: int, h: int) -> list:
    if rays != "camera":
        center = rng.uniform(*vol.box) if rng.random() < 0.5 else None
        return [radial_frame(vol, rays, center=center, axis=rng.normal(size=3))]
    if rng.random() < 0.3:
        return sphere(int(rng.integers(2, 4)), orthographic=bool(rng.random() < 0.5)).views(vol, w, h)
    return [random_view(rng, vol, w, h)]


#: Amplitudes, widths, centres and exponents the thetas draw from: the extremes the brief names, and ordinary values.
AMPLITUDES = (0.0, 1e-6, 1.0 - 1e-7, 1.0, 0.05, 0.3, 0.7, 0.95)
SIGMAS = (1e-4, 1e-3, 0.02, 0.06, 0.2, 1.0)
CENTRES = (-0.3, -0.02, 1.02, 1.3)
EXPONENTS = (0.0, 1e-3, 0.5, 2.0, 8.0, 40.0)


def random_theta(rng, e: VisibilityEnergy) -> np.ndarray:
    """theta0 with each group redrawn (often at an extreme) or kept."""
    lay, th = e.layout, e.theta0.copy()

    def draw(group, ordinary, extremes, p=0.4):
        sl = lay.group(group)
        m = sl.stop - sl.start
        pick = np.where(rng.random(m) < p, rng.choice(extremes, m), ordinary(m))
        th[sl] = np.where(rng.random(m) < 0.3, th[sl], pick)

    draw("a", lambda m: rng.uniform(0, 1, m), AMPLITUDES)
    draw("mu", lambda m: rng.uniform(0, 1, m), CENTRES, 0.2)
    draw("sigma", lambda m: 10.0 ** rng.uniform(-2, -0.3, m), SIGMAS)
    draw("k", lambda m: rng.uniform(0, 4, m), EXPONENTS)
    draw("wa", lambda m: rng.uniform(0, 1, m), AMPLITUDES)
    draw("wx", lambda m: rng.uniform(0, 1, m), CENTRES, 0.1)
    return th


# --- float32 tolerance -----------------------------------------------------------------------------------------------


def x_rounding(e: VisibilityEnergy) -> float:
    """A bound on the kernels' float32 error of a sample's x: the trilinear value, its offset and scale round at
    ulps of the largest magnitude (values and the window's lo), and the sample position (f ~ the volume's extent in
    voxels, float32) moves the value by the steepest voxel step times its rounding; four times over."""
    data = e.volume.data.astype(np.float64)
    lo, scale = e.classified.value_range[0], e.classified.value_scale
    step = max((np.abs(np.diff(data, axis=ax)).max() if data.shape[ax] > 1 else 0.0) for ax in range(3))
    magnitude = np.abs(data).max() + abs(lo) + step * max(data.shape)
    return 4.0 * 2.0**-24 * (magnitude * scale + 1.0)


def perturbed(samples: ReferenceSamples, dx: float, rng) -> ReferenceSamples:
    """The samples with x and g / g_max each moved by +-dx (random signs), clipped as the kernels clip."""

    def move(v):
        return None if v is None else np.clip(v + dx * rng.choice([-1.0, 1.0], v.shape), 0.0, 1.0)

    return dataclasses.replace(samples, steps=[(iv, r, move(x), move(gn), rr, jw)
                                               for iv, r, x, gn, rr, jw in samples.steps])  # fmt: skip


def as_float32(e: VisibilityEnergy, theta: np.ndarray) -> np.ndarray:
    """theta as the kernels get it: float32, widths through their float32 reciprocal."""
    th = theta.astype(np.float32).astype(np.float64)
    sig = e.layout.group("sigma")
    th[sig] = 1.0 / (1.0 / theta[sig]).astype(np.float32).astype(np.float64)
    return th


# --- kinks -----------------------------------------------------------------------------------------------------------


def model_state(e: VisibilityEnergy, theta: np.ndarray, x: np.ndarray, gn: np.ndarray | None) -> dict:
    """The discrete state of the model at theta over the samples (x, gn): whether the node table is used, which
    Gaussians are inside their cut (at the samples, or at the table's nodes), where the mixture is clipped at 1 or
    below 0, where the widgets' sum and alpha are clipped, each sample's knot interval of K(x) and where a zero
    exponent meets a zero gradient. The energy is smooth in theta wherever this stays the same."""
    lay = e.layout
    n = lay.n
    table = e.uses_table(theta)
    a, mu, sig = theta[:n], theta[n : 2 * n], theta[2 * n : 3 * n]
    xs = np.linspace(0.0, 1.0, e.settings.table_size) if table else x
    z = (xs[:, None] - mu) / sig
    inside = np.abs(z) <= GAUSS_CUTOFF_SIGMAS
    state = {"table": table, "inside": inside}
    if n:
        s = (a * np.where(inside, np.exp(-0.5 * z * z), 0.0)).sum(axis=1)
        s = np.interp(x, xs, s) if table else s
        state["clip"] = s >= 1.0
        state["negative"] = s < 0.0  # A = max(S, 0) (an amplitude stepped below its bound 0)
    if lay.nk:
        if lay.modulation == "per-gaussian":
            state["knot"] = np.searchsorted(np.sort(mu), x, side="right")
            k = np.interp(x, *en._knots(theta, lay)[:2])
        else:
            k = np.full_like(x, theta[lay.group("k")][0])
        state["hold"] = (k == 0.0) & (gn == 0.0)  # 0^0 = 1: opaque at k = 0 only (the k = 0 hold)
    if lay.nw:
        state["widget_clip"] = en.bilinear(lay.widgets(theta).nodes(), x, gn) >= 1.0
    A = en.model(theta, lay, x, gn, table=e.settings.table_size if table else 0, tf0=e.tf0, widget_nodes=True)
    state["alpha_clip"] = A >= en._F32_ALPHA_MAX
    return state


def changed(s0: dict, s1: dict, keys) -> list[str]:
    if "bounds" in s1:
        return ["bounds"]
    return [k for k in keys if k in s0 and not np.array_equal(s0[k], s1[k])]


def fd_steps(e: VisibilityEnergy, theta: np.ndarray) -> np.ndarray:
    """Central-difference steps: 1e-5 of each parameter's scale (centres and widths: the width; amplitudes and
    exponents: 1; widgets: their widths). Where that is too coarse (alpha near 1, the stiff target term) `check_theta`
    refines it."""
    lay = e.layout
    scale = np.ones(lay.size)
    scale[lay.group("mu")] = scale[lay.group("sigma")] = theta[lay.group("sigma")]
    scale[lay.group("wx")] = scale[lay.group("wsx")] = theta[lay.group("wsx")]
    scale[lay.group("wg")] = scale[lay.group("wsg")] = theta[lay.group("wsg")]
    return 1e-5 * scale


#: The state the float32 noise of the kernels must not change: a Gaussian's cut (a jump of a exp(-18)) and the model
#: choice (decided on the device from the same float32 theta) move the kernels' gradient by nothing that shows.
NOISE_STATE = ("clip", "knot", "widget_clip", "alpha_clip")


def sample_arrays(e: VisibilityEnergy, samples: ReferenceSamples):
    """Every sample's x and g / g_max (None where the energy reads no gradient), flat."""
    x = np.concatenate([np.zeros(0)] + [st[2] for st in samples.steps])
    reads_g = e.layout.nk or e.tf0.opacity_2d is not None
    return x, np.concatenate([np.zeros(0)] + [st[3] for st in samples.steps]) if reads_g else None


#: Finite-difference schemes: offsets in steps h and weights (the derivative is sum w f(theta + o h) / h).
SCHEMES = {"central": ((-1.0, 1.0), (-0.5, 0.5)), "forward": ((0.0, 1.0, 2.0), (-1.5, 2.0, -0.5)),
           "backward": ((0.0, -1.0, -2.0), (1.5, -2.0, 0.5))}  # fmt: skip
#: Offsets (in steps h) at which each scheme checks the model's state against theta's.
SCHEME_SPAN = {"central": (-2.0, 2.0), "forward": (0.01, 2.5), "backward": (-0.01, -2.5)}


def domain(e: VisibilityEnergy, i: int) -> tuple[float, float]:
    """Where parameter i is part of the model: amplitudes (A = min(S, 1) for S >= 0), exponents and widths from their
    lower bound, the widgets (`Widgets2D` refuses others) within their bounds; centres anywhere."""
    lay = e.layout
    group = next(g for g in en.GROUPS if lay.group(g).start <= i < lay.group(g).stop)
    if group in ("mu", "wx", "wg"):
        return -np.inf, np.inf
    return e.lower[i], e.upper[i] if group[0] == "w" else np.inf


def fd_scheme(e: VisibilityEnergy, theta: np.ndarray, samples: ReferenceSamples, i: int, h: float):
    """The finite-difference scheme for parameter i at theta, or None, and what of the model's discrete state
    (`model_state`) changes. Central differences where the state stays that of theta over [theta_i - 2h,
    theta_i + 2h]; else one-sided ones where it does on one side (theta on a kink whose other side the FD step
    would reach: an amplitude at its bound 0, where A would clip at 0 below it; the kernels take theta's side);
    None (not compared) where it does on neither, or where the kernels' float32 noise (theta rounded to float32,
    every x and g / g_max moved by `x_rounding`) changes it."""
    x, gn = sample_arrays(e, samples)

    def state(th, x, gn):
        try:
            return model_state(e, th, x, gn)
        except ValueError:  # a widget parameter beyond its bounds (`Widgets2D` refuses it): not evaluated there
            return {"bounds": th[i]}

    base = model_state(e, theta, x, gn)
    dx = x_rounding(e)
    noise = []
    for sign in (-1.0, 1.0):
        g = None if gn is None else np.clip(gn + sign * dx, 0.0, 1.0)
        noise += changed(base, state(as_float32(e, theta), np.clip(x + sign * dx, 0.0, 1.0), g), NOISE_STATE)
    if noise:
        return None, sorted(set(noise))
    kinked = []
    lo, hi = domain(e, i)
    for scheme, span in SCHEME_SPAN.items():
        if not lo <= theta[i] + min(span) * h or not theta[i] + max(span) * h <= hi:
            kinked.append("domain")
            continue
        out = []
        for d in span:
            th = theta.copy()
            th[i] += d * h
            out += changed(base, state(th, x, gn), base)
        if not out:
            return scheme, sorted(set(kinked))
        kinked += out
    return None, sorted(set(kinked))


# --- the comparison --------------------------------------------------------------------------------------------------


def finite_differences(e: VisibilityEnergy, theta: np.ndarray, samples: ReferenceSamples, idx, steps,
                       schemes) -> np.ndarray:  # fmt: skip
    """dE/dtheta_i of the float64 reference for i in idx, each by its scheme (`SCHEMES`) and step."""
    fd = np.zeros(len(idx))
    for j, (i, scheme) in enumerate(zip(idx, schemes)):
        for o, w in zip(*SCHEMES[scheme]):
            th = theta.copy()
            th[i] += o * steps[i]
            fd[j] += w * reference_energy(e, th, samples).total / steps[i]
    return fd


#: Float32 floors: the energy's relative error (float32 samples, float64 sums) and the gradient's, relative to the
#: largest compared derivative; the noise estimate is widened by NOISE_FACTOR.
ENERGY_RTOL = 1e-5
GRAD_RTOL = 1e-4
NOISE_FACTOR = 4.0
#: Where kernel and FD disagree, the FD step is cut tenfold up to this many times: the kernel is wrong only where
#: the FD no longer moves (the target's KL is stiff where the VH holds almost no mass: dE/dV ~ q / (eps S)).
REFINEMENTS = 4
#: The target term's VH mass below which float32 holds none of it (a sample's T alpha underflows): KL normalises the
#: VH, so its shape there (the reference's, from masses of 1e-70) is beyond the kernels; such thetas are not compared.
VH_UNDERFLOW = 1e-30


def check_theta(e: VisibilityEnergy, theta: np.ndarray, samples: ReferenceSamples, rng, where: str) -> dict:
    """Asserts (1)-(3) of the module docstring at theta; returns what was compared, each parameter's FD scheme and
    the kinks it avoids, and how many FDs did not converge (`REFINEMENTS`)."""
    total, g, parts = e(theta)
    assert np.isfinite(total) and np.isfinite(parts.visibility), f"{where}: energy {total}"
    assert np.isfinite(g).all(), f"{where}: gradient {g}"
    cancel = np.zeros(e.layout.size)
    if e.target is not None:
        vh_k = e.vh(theta)
        if not vh_k.sum() > VH_UNDERFLOW:
            return {"compared": 0, "schemes": {}, "underflow": True}
        size = 2.0**-24 * np.abs(kl_divergence(vh_k, e.target, TARGET_EPS, True)[1] * vh_k).sum()
        for group in ("a", "wa"):  # the VH scales with each amplitude where its term dominates
            a = e.layout.group(group)
            cancel[a] = size / np.maximum(theta[a], 2.0**-24)
    noisy = perturbed(samples, x_rounding(e), rng)
    th32 = as_float32(e, theta)
    ref, ref32 = reference_energy(e, theta, samples), reference_energy(e, th32, noisy)
    tol = ENERGY_RTOL * abs(ref.visibility) + 1e-12 + NOISE_FACTOR * abs(ref32.visibility - ref.visibility)
    assert abs(parts.visibility - ref.visibility) <= tol, (
        f"{where}: E_V {parts.visibility!r} vs reference {ref.visibility!r} (tol {tol:.3g})"
    )
    steps = fd_steps(e, theta)
    free = np.nonzero(e.free)[0]
    schemes = {int(i): fd_scheme(e, theta, samples, i, steps[i]) for i in free}
    idx = np.array([i for i in free if schemes[i][0] is not None], dtype=np.int64)
    use = [schemes[i][0] for i in idx]
    out = {"compared": idx.size, "schemes": schemes}
    if idx.size == 0:
        return out
    fd = finite_differences(e, theta, samples, idx, steps, use)
    fd32 = finite_differences(e, th32, noisy, idx, steps, use)
    settled = np.zeros(idx.size, bool)  # the step's refinement no longer moved the FD
    steps = steps.copy()
    magnitude = sum(b * abs(v) for b, v in zip(e.weights, (ref.satisfaction, ref.visibility, ref.context)))
    for _ in range(REFINEMENTS + 1):
        roundoff = NOISE_FACTOR * 2.0**-52 * magnitude / steps[idx]  # float64 rounding of the differences
        tol = GRAD_RTOL * np.abs(fd).max() + NOISE_FACTOR * (np.abs(fd32 - fd) + cancel[idx]) + roundoff + 1e-12
        bad = np.abs(g[idx] - fd) > tol
        todo = np.nonzero(bad & ~settled)[0]
        if todo.size == 0 or _ == REFINEMENTS:
            break
        steps[idx[todo]] *= 0.1
        sub, sub_use = idx[todo], [use[j] for j in todo]
        new = finite_differences(e, theta, samples, sub, steps, sub_use)
        settled[todo] = np.abs(new - fd[todo]) <= tol[todo]
        fd[todo], fd32[todo] = new, finite_differences(e, th32, noisy, sub, steps, sub_use)
    names = e.layout.names()
    wrong = bad & settled
    assert not wrong.any(), f"{where}: gradient off at " + ", ".join(
        f"{names[i]}: {g[i]:.6g} vs fd {f:.6g} (tol {t:.3g})" for i, f, t in zip(idx[wrong], fd[wrong], tol[wrong])
    )
    out["unresolved"] = int((bad & ~settled).sum())
    return out


def random_case(rng, variant, device):
    """One random energy of the variant and its reference samples (None where no ray meets an important value)."""
    dtype, opacity, modulation, two_d, visibility, tf_eval, rays, skip = variant
    vol = random_volume(rng, dtype)
    window = random_window(rng, vol)
    tf = random_tf(rng, window, opacity, modulation, two_d)
    w, h = (int(n) for n in rng.integers(2, 6, 2))
    views = random_views(rng, vol, rays, w, h)
    settings = MarchSettings(step=float(10 ** rng.uniform(-0.3, 0.3)), tf_eval=tf_eval, early_termination=0.0,
                             table_size=int(rng.choice([16, 256, 4096])), skip_empty=skip)  # fmt: skip
    weights = (float(rng.choice([0.0, 1.0])), 1.0, float(rng.choice([0.0, 1.0])))
    kw = dict(modulation=modulation, visibility=visibility, rays=rays, weights=weights, device=device,
              satisfaction=str(rng.choice(["data", "uniform"])))  # fmt: skip
    if visibility == "target":
        kw.update(target="uniform" if rng.random() < 0.5 else rng.uniform(0, 1, int(rng.integers(4, 20))))
        kw["target_bins"] = int(rng.integers(4, 20)) if isinstance(kw["target"], str) else None
    else:
        kw["importance"] = random_importance(rng, vol)
    lay = en.Layout(tf.opacity.a.size if isinstance(tf.opacity, GaussianMixture) else 0, modulation,
                    tf.widgets.n if tf.widgets is not None else 0)  # fmt: skip
    groups = [g for g in en.GROUPS if lay.group(g).stop > lay.group(g).start]
    if rng.random() < 0.5:  # a box over the lower half of a group's bounds: active wherever theta is above it
        g = str(rng.choice(groups))
        lo, hi = (b[lay.group(g)].max() for b in lay.bounds())
        kw["boxes"] = {g: (lo, lo + 0.5 * (min(hi, 1.0) - lo))}
    if rng.random() < 0.3 and len(groups) > 1:
        kw["freeze"] = [str(rng.choice(groups))]
    try:
        e = VisibilityEnergy(vol, tf, views, w, h, settings=settings, **kw)
    except ValueError as err:
        assert "importance" in str(err) or "freeze" in str(err), err
        return None
    return e, reference_samples(e)


# (dtype, 1D opacity, modulation, 2D term, visibility, tf_eval, rays, skip_empty): one kernel variant each (most as in
# test_energy_skip_fuzz, so their kernels are cached alike)
VARIANTS = {
    "int16-transmittance-analytic": ("int16", "gaussians", "none", None, "transmittance", "analytic", "camera", True),
    "uint16-contribution-table-global": ("uint16", "gaussians", "global", None, "contribution", "table", "camera",
                                         True),
    "int16-target-per-gaussian": ("int16", "gaussians", "per-gaussian", None, "target", "analytic", "camera", True),
    "uint8-widgets-fixed-1d": ("uint8", "piecewise", "none", "widgets", "transmittance", "analytic", "camera", True),
    "float32-2dtable-spherical": ("float32", "gaussians", "none", "table", "contribution", "analytic", "spherical",
                                  True),
    "int16-per-gaussian-table-cylindrical": ("int16", "gaussians", "per-gaussian", None, "transmittance", "table",
                                             "cylindrical", True),
    "uint16-target-widgets-table-global": ("uint16", "gaussians", "global", "widgets", "target", "table", "camera",
                                           True),
    "float32-contribution-auto-per-gaussian-noskip": ("float32", "gaussians", "per-gaussian", None, "contribution",
                                                      "auto", "camera", False),
}  # fmt: skip
#: Further variants for the slow sweep.
SLOW_VARIANTS = {
    "uint8-transmittance-global-widgets-auto-noskip": ("uint8", "gaussians", "global", "widgets", "transmittance",
                                                       "auto", "camera", False),
    "int16-contribution-per-gaussian-2dtable-spherical": ("int16", "gaussians", "per-gaussian", "table",
                                                          "contribution", "table", "spherical", True),
    "float32-target-cylindrical-auto": ("float32", "gaussians", "none", None, "target", "auto", "cylindrical", True),
    "uint16-transmittance-per-gaussian-widgets-table": ("uint16", "gaussians", "per-gaussian", "widgets",
                                                        "transmittance", "table", "camera", True),
}  # fmt: skip
CASES, THETAS = 4, 2  # random scenes per variant, random thetas per scene (besides theta0)


def run_variant(variant: str, spec, cases: int, seed: int, device):
    rng = np.random.default_rng(seed)
    compared = thetas = 0
    schemes = set()
    for case in range(cases):
        made = random_case(rng, spec, device)
        if made is None:
            continue
        e, samples = made
        for j in range(THETAS + 1):
            theta = e.theta0 if j == 0 else random_theta(rng, e)
            out = check_theta(e, theta, samples, rng, f"{variant} case {case} theta {j}")
            compared += out["compared"]
            thetas += 1
            schemes |= {sc for sc, _ in out["schemes"].values()}
    return compared, thetas, schemes


@pytest.mark.filterwarnings("ignore:value_range .* float32 values")
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_energy_and_gradient_match_the_reference(device, variant):
    compared, thetas, _ = run_variant(variant, VARIANTS[variant], CASES, 500 + list(VARIANTS).index(variant), device)
    assert thetas >= CASES and compared >= 2 * thetas  # most scenes made, most parameters compared


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:value_range .* float32 values")
@pytest.mark.parametrize("variant", list(VARIANTS) + list(SLOW_VARIANTS))
def test_energy_and_gradient_sweep(device, variant):
    spec = {**VARIANTS, **SLOW_VARIANTS}[variant]
    compared, thetas, schemes = run_variant(variant, spec, 16, 900 + len(variant), device)
    assert thetas >= 16 and compared >= 2 * thetas and "central" in schemes


def test_kink_detection_picks_the_scheme(device):
    """The FD scheme follows the model's kinks: an amplitude at 0 (A would clip at 0 below it) takes forward
    differences, a zero exponent over a plateau (0^0 = 1: the k = 0 hold) is not compared, a centre whose Gaussian's
    cut lies half a step from a sample takes the one-sided differences that keep the sample on theta's side, and an
    ordinary parameter takes central ones."""
    data = np.zeros((6, 6, 6), np.uint8)
    data[1:5, 1:5, 1:5] = 100  # plateaus: g = 0 inside and outside
    vol = vh.Volume(data)
    tf = TransferFunction(GaussianMixture([0.0, 0.5], [0.3, 100 / 255], [0.05, 0.1]), gradient_exponent=0.0)
    view = vh.Camera(azimuth=30, elevation=20).place(vol, 3, 3)
    e = VisibilityEnergy(vol, tf, [view], 3, 3, modulation="global", importance=[(0.0, 255.0)], device=device,
                         weights=(0.0, 1.0, 0.0),
                         settings=MarchSettings(early_termination=0.0, tf_eval="analytic"))  # fmt: skip
    samples = reference_samples(e)
    th = e.theta0.copy()
    steps = fd_steps(e, th)
    names = e.layout.names()
    scheme = {n: fd_scheme(e, th, samples, i, steps[i]) for i, n in enumerate(names)}
    assert scheme["a0"][0] == "forward" and scheme["a1"][0] == "central"
    assert scheme["k"] == (None, ["domain", "hold"])
    x, _ = sample_arrays(e, samples)
    cut = th.copy()
    cut[3] = x.max() - GAUSS_CUTOFF_SIGMAS * th[5] - 0.5 * steps[3]  # mu1: its cut half a step below a sample
    assert fd_scheme(e, cut, samples, 3, steps[3]) == ("backward", ["inside"])  # the side that keeps it out
