"""The adjoint march against float64 central differences of an independent float64 NumPy energy.

Tiny scenes (16^3, 8x8 rays, no early termination). The error measure is ``max |g - fd| / max |fd|``. Both opacity
models are checked where they differ: "analytic" (the Gaussians per sample) and "table" (the mixture from 8192 nodes,
its gradient through dE/dS at the nodes); the reference follows the model the energy uses.
"""

from __future__ import annotations

import numpy as np
import pytest
from warpvh.data_gen import make
from warpvh.kernels import march as mk

import warpvh
from warpvh.energy import VisibilityEnergy, reference_energy
from warpvh.engine import MarchSettings, _opacity_kind
from warpvh.tf import GaussianMixture, PiecewiseLinear, TransferFunction, Widgets2D

N, RAYS = 16, 8
EXACT = MarchSettings(early_termination=0.0)


def shells_tf(**kw):
    return warpvh.gaussians([(0.6, 0.25, 0.05), (0.5, 0.45, 0.05), (0.8, 0.65, 0.05), (0.7, 0.85, 0.06)], **kw)


def energy_for(scene, tf, device, tf_eval="auto", **kw):
    vol = warpvh.Volume(make(scene, N))
    view = warpvh.Camera(azimuth=30, elevation=20).place(vol, RAYS, RAYS)
    kw.setdefault("weights", (0.0, 1.0, 0.0))
    settings = MarchSettings(early_termination=0.0, tf_eval=tf_eval)
    return VisibilityEnergy(vol, tf, [view], RAYS, RAYS, settings=settings, device=device, **kw)


MODELS = pytest.mark.parametrize("tf_eval", ["analytic", "table"])


def central_differences(energy, theta, rel: float = 1e-5) -> np.ndarray:
    lay = energy.layout
    scale = np.ones(lay.size)
    scale[lay.group("mu")] = scale[lay.group("sigma")] = theta[lay.group("sigma")]
    scale[lay.group("wx")] = scale[lay.group("wsx")] = theta[lay.group("wsx")]
    scale[lay.group("wg")] = scale[lay.group("wsg")] = theta[lay.group("wsg")]
    fd = np.zeros(lay.size)
    for i in range(lay.size):
        h = rel * scale[i]
        tp, tm = theta.copy(), theta.copy()
        tp[i] += h
        tm[i] -= h
        fd[i] = (reference_energy(energy, tp).total - reference_energy(energy, tm).total) / (2 * h)
    return fd


def gradient_error(energy, theta, rel: float = 1e-5) -> float:
    _, g, _ = energy(theta)
    fd = central_differences(energy, theta, rel)
    assert np.abs(fd).max() > 0
    return float(np.abs(g - fd).max() / np.abs(fd).max())


def test_transparent_tf_has_visibility_minus_one(device):
    """All amplitudes 0: every T is 1, so the normalised E_V is exactly -1 (and E_C = 0 without boxes)."""
    tf = warpvh.gaussians([(0.0, 0.5, 0.1)])
    e = energy_for("nested_shells", tf, device, importance=[(0.0, 1.0)])
    _total, g, parts = e(e.theta0)
    assert parts.visibility == pytest.approx(-1.0, abs=1e-12)
    assert g[0] > 0  # any opacity hides something: the energy rises with the amplitude


@MODELS
def test_energy_matches_reference(device, tf_eval):
    e = energy_for("nested_shells", shells_tf(), device, tf_eval, weights=(1.0, 1.0, 1.0), boxes={"a": (0.0, 0.5)})
    _, _, parts = e(e.theta0)
    ref = reference_energy(e, e.theta0)
    assert parts.visibility == pytest.approx(ref.visibility, rel=1e-5)
    assert parts.satisfaction == ref.satisfaction
    assert parts.context == pytest.approx(0.1**2 + 0.3**2 + 0.2**2)  # amplitudes above 0.5


@pytest.mark.parametrize(
    "visibility, modulation, tol",
    [("transmittance", "none", 1e-4), ("contribution", "none", 1e-4), ("transmittance", "global", 1e-4),
     ("transmittance", "per-gaussian", 1e-4)],
)  # fmt: skip
@MODELS
def test_gradient_matches_finite_differences(device, visibility, modulation, tol, tf_eval):
    e = energy_for("nested_shells", shells_tf(), device, tf_eval, visibility=visibility, modulation=modulation,
                   weights=(1.0, 1.0, 1.0), boxes={"a": (0.0, 0.55), "sigma1": (0.06, 0.2)})  # fmt: skip
    th = e.theta0.copy()
    if modulation == "global":
        th[-1] = 1.5
    elif modulation == "per-gaussian":
        th[-4:] = [0.5, 2.0, 1.0, 3.0]  # distinct K_i: the knots' positions (the centres) matter too
    assert gradient_error(e, th) < tol


@MODELS
def test_thin_opaque_shell(device, tf_eval):
    """Segment opacity up to 1 - 3e-7 (a = 0.95 over 5 opacity units per sample) stays accurate."""
    tf = warpvh.gaussians([(0.3, 0.32, 0.04), (0.95, 0.9, 0.05)], unit_distance=0.1)
    e = energy_for("thin_shell", tf, device, tf_eval, importance=[(0.0, 1.0)])
    assert 1.0 - (1.0 - 0.95) ** (0.5 / 0.1) > 1.0 - 1e-6
    assert gradient_error(e, e.theta0) < 1e-4


@pytest.mark.parametrize("gap", [1e-4, 1e-6])
@MODELS
def test_near_one_opacity(device, gap, tf_eval):
    """a = 1 - gap: d lt / da = -r / (1 - a) is large (float32 rounding of 1 - a bounds its own accuracy)."""
    tf = warpvh.gaussians([(0.3, 0.32, 0.04), (1.0 - gap, 0.9, 0.05)])
    e = energy_for("thin_shell", tf, device, tf_eval, importance=[(0.0, 1.0)])
    assert gradient_error(e, e.theta0, rel=min(1e-5, 0.1 * gap)) < 1e-4


@pytest.mark.parametrize("visibility", ["transmittance", "target"])
def test_opaque_rays_over_many_unit_distances(device, visibility):
    """A unit distance of 1e-6 makes an opaque sample's lt ~ -1e7: pass 2's exp(L - Lsuf), a difference of two such
    float32 sums, had been off by factors of e (gradient error 1.9). Samples clamp lt at LT_DEAD and pass 2 starts
    where T has underflowed."""
    tf = warpvh.gaussians([(0.3, 0.25, 0.05), (1.0, 0.85, 0.06)], unit_distance=1e-6)
    kw = dict(target="uniform", target_bins=16) if visibility == "target" else dict(importance=[(0.0, 1.0)])
    e = energy_for("nested_shells", tf, device, "analytic", visibility=visibility, **kw)
    assert e(e.theta0)[2].visibility == pytest.approx(reference_energy(e, e.theta0).visibility, rel=1e-5)
    assert gradient_error(e, e.theta0) < 1e-4


def test_delta_like_gaussian(device):
    """sigma = 1e-3: derivatives of order 1 / sigma^2; float32 sample values (~1e-7) bound the accuracy. The table
    does not resolve the peak, so "auto" takes the analytic model, as the forward march does."""
    tf = warpvh.gaussians([(0.9, 0.25, 1e-3), (0.5, 0.45, 0.05)])
    e = energy_for("nested_shells", tf, device, importance=[(0.4, 0.5)])
    assert not e.uses_table(e.theta0) and _opacity_kind(tf, MarchSettings()) not in mk.TABULATED
    _, g, _ = e(e.theta0)
    assert abs(g[2]) > 0.1 * np.abs(g).max()  # the narrow peak is hit and matters
    assert gradient_error(e, e.theta0, rel=1e-4) < 5e-3


@MODELS
def test_large_exponent(device, tf_eval):
    tf = shells_tf()
    e = energy_for("nested_shells", tf, device, tf_eval, modulation="global")
    th = e.theta0.copy()
    th[-1] = 12.0
    assert gradient_error(e, th) < 1e-4


@MODELS
def test_clipped_mixture_gradient(device, tf_eval):
    """Two Gaussians overlapping above 1: the opacity is clipped over a range of values (table: after the lookup),
    where the parameters have no derivative; elsewhere the gradient still matches central differences."""
    tf = warpvh.gaussians([(0.8, 0.45, 0.05), (0.8, 0.52, 0.05), (0.4, 0.25, 0.05)])
    e = energy_for("nested_shells", tf, device, tf_eval, importance=[(0.0, 1.0)], visibility="contribution")
    x = np.linspace(0.0, 1.0, 4001)
    assert (tf.opacity.terms(x).sum(axis=-1) > 1.0).any()
    assert gradient_error(e, e.theta0) < 1e-4


def test_auto_takes_the_model_the_forward_march_takes(device):
    """ "auto" tabulates exactly where the engine does (smooth mixtures, not a peak narrower than the table
    resolves), and there the table model's energy and gradient are close to the analytic model's."""
    smooth, sharp = shells_tf(), warpvh.gaussians([(0.6, 0.25, 0.004), (0.5, 0.45, 0.05)])
    for tf, tabulated in ((smooth, True), (sharp, False)):
        e = energy_for("nested_shells", tf, device, weights=(1.0, 1.0, 1.0))
        assert e.uses_table(e.theta0) is tabulated
        assert (_opacity_kind(tf, MarchSettings()) in mk.TABULATED) is tabulated
    table, analytic = (energy_for("nested_shells", smooth, device, m, weights=(1.0, 1.0, 1.0))
                       for m in ("table", "analytic"))  # fmt: skip
    (et, gt, _), (ea, ga, _) = table(table.theta0), analytic(analytic.theta0)
    assert et == pytest.approx(ea, rel=1e-4)
    assert np.abs(gt - ga).max() < 1e-3 * np.abs(ga).max()


def test_auto_corrects_a_wrong_guess_of_the_model(device):
    """ "auto" marches with the last evaluation's model and re-marches when the device check disagrees: a sharp
    theta after a smooth one (and back) gives exactly the energy and gradient of the right model."""
    e = energy_for("nested_shells", shells_tf(), device, weights=(1.0, 1.0, 1.0))
    n = e.layout.n
    sharp = e.theta0.copy()
    sharp[2 * n] = 0.002  # the first Gaussian narrower than the table resolves (wider than two cells)
    fixed = {m: energy_for("nested_shells", shells_tf(), device, m, weights=(1.0, 1.0, 1.0))
             for m in ("table", "analytic")}  # fmt: skip
    for theta, model in ((e.theta0, "table"), (sharp, "analytic"), (e.theta0, "table")):
        (E, g, _), (E_ref, g_ref, _) = e(theta), fixed[model](theta)
        assert e._model == (model == "table")
        assert E == pytest.approx(E_ref, rel=1e-12) and np.allclose(g, g_ref, rtol=1e-12, atol=0)


def test_clipped_mixture_has_no_amplitude_gradient_where_clipped():
    """Where the sum exceeds 1 the opacity is 1 whatever the amplitudes: the model's Jacobian is 0 there."""
    from warpvh.energy import Layout, model

    lay = Layout(2, "none")
    th = np.array([0.8, 0.7, 0.5, 0.5, 0.1, 0.1])
    x = np.array([0.5, 0.9])
    A, J = model(th, lay, x, None, jac=True)
    assert A[0] == 1.0 and np.all(J[0] == 0)
    assert np.all(J[1, :2] > 0)


def test_host_terms_match_finite_differences(device):
    """E_S and E_C gradients (host) against central differences, with gradient modulation on the bins."""
    e = energy_for("nested_shells", shells_tf(gradient_exponent=1.0), device, modulation="per-gaussian",
                   weights=(1.0, 0.0, 1.0), boxes={"mu": (0.3, 0.7)})  # fmt: skip
    th = e.theta0.copy()
    th[-4:] = [0.5, 2.0, 1.0, 3.0]
    _, g, _ = e(th)
    fd = np.zeros_like(th)
    for i in range(th.size):
        h = 1e-6
        tp, tm = th.copy(), th.copy()
        tp[i] += h
        tm[i] -= h
        fd[i] = (e(tp, grad=False)[0] - e(tm, grad=False)[0]) / (2 * h)
    assert np.abs(g - fd).max() <= 1e-6 * np.abs(fd).max()


def boundary_table() -> np.ndarray:
    """A 2D TF table over (x, g / g_max) that favours boundaries, not separable: 0.2 at g = 0 up to 1."""
    x, g = np.meshgrid(np.linspace(0, 1, 9), np.linspace(0, 1, 5), indexing="ij")
    return np.clip(0.2 + 0.8 * g * (0.5 + 0.5 * np.cos(3 * x)), 0.0, 1.0)


@pytest.mark.parametrize("modulation", ["none", "global"])
@MODELS
def test_fixed_2d_table_gradient(device, modulation, tf_eval):
    """The user TF's 2D table multiplies the optimised opacity: energy against the reference, gradient against
    central differences, with every term on (E_S over (value, gradient) bins)."""
    tf = shells_tf(opacity_2d=boundary_table())
    e = energy_for("nested_shells", tf, device, tf_eval, modulation=modulation, weights=(1.0, 1.0, 1.0),
                   boxes={"a": (0.0, 0.55)})  # fmt: skip
    th = e.theta0.copy()
    if modulation == "global":
        th[-1] = 1.5
    parts = e(th)[2]
    assert parts.visibility == pytest.approx(reference_energy(e, th).visibility, rel=1e-5)
    plain = energy_for("nested_shells", shells_tf(), device, tf_eval, modulation=modulation,
                       weights=(1.0, 1.0, 1.0), boxes={"a": (0.0, 0.55)})  # fmt: skip
    assert parts.visibility < plain(th)[2].visibility - 1e-3  # the table lets more through
    assert gradient_error(e, th) < 1e-4
    assert e.to_tf(th).opacity_2d is tf.opacity_2d


WIDGETS = Widgets2D([0.7, 0.5], [0.45, 0.7], [0.3, 0.6], [0.1, 0.08], [0.2, 0.25])


@pytest.mark.parametrize("fixed_1d", [False, True])
@MODELS
def test_widgets_gradient(device, fixed_1d, tf_eval):
    """2D widgets as parameters: their node table in both passes, dE/dM splatted onto its nodes and the chain rule
    on the host. Energy against the reference, gradient against central differences (every term on, a box on the
    widget amplitudes), with the mixture optimised alongside or the 1D opacity fixed (a ramp: widgets only)."""
    opacity = PiecewiseLinear([0.0, 1.0], [0.3, 0.9]) if fixed_1d else shells_tf().opacity
    tf = TransferFunction(opacity, opacity_2d=WIDGETS)
    e = energy_for("nested_shells", tf, device, tf_eval, weights=(1.0, 1.0, 1.0), boxes={"wa": (0.0, 0.6)},
                   modulation="global")  # fmt: skip
    lay = e.layout
    assert (lay.n, lay.nw, lay.size) == ((0, 2, 11) if fixed_1d else (4, 2, 23))
    th = e.theta0.copy()
    th[lay.group("k")] = 0.5
    parts = e(th)[2]
    assert parts.visibility == pytest.approx(reference_energy(e, th).visibility, rel=1e-5)
    assert gradient_error(e, th) < 1e-4
    _, g, _ = e(th)
    assert np.abs(g[lay.group("wsg")]).min() > 0  # every widget parameter gets a gradient
    out = e.to_tf(th)
    np.testing.assert_array_equal(out.widgets.mx, WIDGETS.mx)
    assert out.opacity is opacity if fixed_1d else isinstance(out.opacity, GaussianMixture)
