"""Optimisers of visibility-driven TFs: decrease, bounds, stiff cases, validation, refinement, logs."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_adjoint import EXACT, gradient_error, shells_tf
from warpvh.data_gen import make

import warpvh
from warpvh.energy import VisibilityEnergy
from warpvh.engine import MarchSettings
from warpvh.optimize import minimize, optimize, refine
from warpvh.tf import SIGMA_MIN

N, RAYS = 20, 8
BONE = [(0.4, 0.7)]  # the phantom's bone (0.56 as float) and the values interpolated next to it


@pytest.fixture(scope="module")
def head():
    return warpvh.Volume(make("head_phantom", N))


def head_tf():
    return warpvh.gaussians([(0.3, 0.25, 0.01), (0.4, 0.27, 0.01), (0.5, 0.35, 0.02), (0.6, 0.56, 0.04)])


def problem(vol, device, **kw):
    view = warpvh.Camera(azimuth=30).place(vol, RAYS, RAYS)
    kw.setdefault("importance", BONE)
    return VisibilityEnergy(vol, head_tf(), [view], RAYS, RAYS, device=device, **kw)


@pytest.mark.parametrize("method", ["cg", "sd"])
def test_energy_decreases_monotonically_and_bounds_hold(head, device, method):
    e = problem(head, device, visibility="contribution", boxes={"a": (0.05, 0.8)})
    r = minimize(e, method=method, max_iter=15)
    E = r.energies
    assert np.all(np.diff(E) <= 1e-12) and E[-1] < E[0]
    assert np.all(r.theta >= e.lower) and np.all(r.theta <= e.upper)
    assert r.reason and len(r.iterations) >= 2
    assert all(b.seconds >= a.seconds for a, b in zip(r.iterations, r.iterations[1:]))


def test_visible_share_of_bone_rises(head, device):
    """Contribution mode with importance on bone: the normalised VH mass of bone values grows."""
    r = optimize(head, head_tf(), warpvh.Camera(azimuth=30), rays=RAYS, importance=BONE, visibility="contribution",
                 max_iter=20, device=device)  # fmt: skip

    def share(tf):
        h = warpvh.visibility_histogram(head, tf, warpvh.Camera(azimuth=30), rays=RAYS, bins=64, gradient_bins=None,
                                        device=device)  # fmt: skip
        x = (np.arange(64) + 0.5) / 64
        return h.normalized()[(x >= 0.4) & (x <= 0.7)].sum()

    assert share(r.tf) > 1.5 * share(head_tf())


def test_opacity_kept_flags_the_transparent_optimum(head, device):
    """With E_V's transmittance form and the TF itself as importance (the paper's eq. 10 as it stands), equal
    weights make everything transparent; the result says so. The contribution form keeps the opacity."""
    kept = {}
    for vis in ("transmittance", "contribution"):
        e = problem(head, device, importance=None, visibility=vis)
        r = minimize(e, max_iter=30)
        assert r.opacity_kept == pytest.approx(e.important_opacity(r.theta) / e.important_opacity(e.theta0))
        kept[vis] = r.opacity_kept
    assert kept["transmittance"] < 0.05 < 0.5 < kept["contribution"]
    # a target objective has no importance: nothing to compare
    e = problem(head, device, importance=None, target="uniform", target_bins=8)
    assert e.important_opacity(e.theta0) is None and minimize(e, max_iter=1).opacity_kept is None


def test_cg_and_sd_converge(head, device):
    """Both methods go far down (E0 < 0) and stop at a minimum: converged, or the line search flat to float
    precision (SD on CUDA: 37 iterations, 2e-4 above the CPU's converged SD energy). Which needs fewer iterations
    here depends on the basin each ends in (CG 15 and SD 16 to 1e-3 of their own final energy on the CPU, CG 19
    and SD 16 on an H100): `test_cg_beats_sd_on_a_recovery` compares them where the minimum is known."""
    e = problem(head, device, visibility="contribution", weights=(1.0, 1.0, 1.0),
                settings=MarchSettings(tf_eval="analytic"))  # fmt: skip
    runs = [minimize(e, method=m, max_iter=60, tol=1e-7) for m in ("cg", "sd")]
    assert all(r.converged or "flat to float precision" in r.reason for r in runs)
    assert all(r.energy < 10 * r.energies[0] for r in runs)


def test_cg_beats_sd_on_a_recovery(head, device):
    """Satisfaction alone from a perturbed TF: the minimum is the user's TF (E_S = 0), in one basin. CG reduces
    E_S 1000-fold in 35 iterations on the CPU, SD in 186 (the Gaussians' centres, widths and amplitudes are
    coupled: SD zigzags)."""
    e = problem(head, device, visibility="contribution", weights=(1.0, 0.0, 0.0), satisfaction="uniform",
                settings=MarchSettings(tf_eval="analytic"))  # fmt: skip
    lay = e.layout
    th = e.theta0.copy()
    th[lay.group("a")] *= [0.8, 1.2, 0.9, 1.1]
    th[lay.group("mu")] += [0.003, -0.003, 0.006, -0.012]
    th[lay.group("sigma")] *= [1.2, 0.85, 1.15, 0.9]

    def reach(method, max_iter):  # iterations to E_S <= 1e-3 E_S(start), or None
        es = minimize(e, method=method, theta0=th, max_iter=max_iter, tol=0.0).energies
        assert es[0] > 0 and np.all(np.diff(es) <= 0)
        return int(np.argmax(es <= 1e-3 * es[0])) if (es <= 1e-3 * es[0]).any() else None

    cg = reach("cg", 60)
    assert cg is not None and reach("sd", 3 * cg) is None


def test_raw_parameters_descend_too(head, device):
    """scaling="none" (the paper's coordinates, for its fig. 11 comparison) still descends within the bounds."""
    e = problem(head, device, visibility="contribution")
    r = minimize(e, method="sd", max_iter=4, scaling="none")
    assert np.all(np.diff(r.energies) <= 1e-12) and r.energy < r.energies[0]
    assert np.all(r.theta >= e.lower) and np.all(r.theta <= e.upper)
    with pytest.raises(ValueError, match="scaling"):
        minimize(e, scaling="raw")


def test_stiff_weights_stay_finite(head, device):
    e = problem(head, device, weights=(1.0, 1e6, 1.0))
    r = minimize(e, method="cg", max_iter=10)
    assert np.isfinite(r.energies).all() and np.isfinite(r.theta).all()
    assert r.reason.startswith(("converged", "stopped"))


@pytest.mark.parametrize("method", ["cg", "sd", "lbfgs"])
def test_zero_iterations_change_nothing(head, device, method):
    """scipy's L-BFGS-B takes a step even at maxiter=0: max_iter=0 had changed the TF."""
    r = minimize(problem(head, device), method=method, max_iter=0)
    np.testing.assert_allclose(r.theta, r.theta0, rtol=1e-12, atol=1e-15)  # the scaling round trip
    assert len(r.iterations) == 1 and "max_iter=0" in r.reason


def test_freeze_and_boxes_take_their_natural_forms(head, device):
    """freeze="mu" had been read letter by letter ("unknown parameter 'm'"); a list of boxes gave an AttributeError."""
    e = problem(head, device, freeze="mu")
    assert not e.free[e.layout.group("mu")].any() and e.free[e.layout.group("a")].all()
    with pytest.raises(TypeError, match="boxes must be a dict"):
        problem(head, device, boxes=[("a", (0.0, 1.0))])


@pytest.mark.parametrize("method", ["cg", "sd", "lbfgs"])
def test_energy_scale_does_not_change_the_path(head, device, method):
    """Weights of 1e200 or 1e-200 (the gradient's squares over- or underflow float64) give the iterates of weights 1;
    a mixture 1e600 apart stays finite and stops with a reason (it had divided by a zero slope)."""
    ref = minimize(problem(head, device, visibility="contribution"), method=method, max_iter=8)
    for c in (1e200, 1e-200):
        r = minimize(problem(head, device, visibility="contribution", weights=(c, c, c)), method=method, max_iter=8)
        assert len(r.iterations) == len(ref.iterations)
        np.testing.assert_allclose(r.theta, ref.theta, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(r.energies / c, ref.energies, rtol=1e-9)
    r = minimize(problem(head, device, weights=(1e-300, 1e300, 1.0)), method=method, max_iter=8)
    assert np.isfinite(r.theta).all() and np.isfinite(r.energies).all()
    assert r.reason.startswith(("converged", "stopped"))


def test_all_zero_start_grows_where_visibility_pays(head, device):
    """a = 0 everywhere: transmittance mode is already optimal (a bound stops it); contribution mode grows."""
    zero = warpvh.gaussians([(0.0, 0.26, 0.01), (0.0, 0.56, 0.03)])  # skin (an occluder), bone
    view = warpvh.Camera(azimuth=30).place(head, RAYS, RAYS)
    e = VisibilityEnergy(head, zero, [view], RAYS, RAYS, importance=BONE, device=device)
    r = minimize(e, max_iter=5)
    assert r.converged and "projected gradient is zero" in r.reason and np.all(r.theta == e.theta0)
    e = VisibilityEnergy(head, zero, [view], RAYS, RAYS, importance=BONE, visibility="contribution", device=device)
    r = minimize(e, max_iter=10)
    assert r.theta[1] > 0.1 and r.theta[0] == 0.0  # bone up, the occluder stays off


def test_delta_like_gaussian_stays_finite(head, device):
    tf = warpvh.gaussians([(0.5, 0.35, SIGMA_MIN), (0.6, 0.56, 0.04)])
    view = warpvh.Camera(azimuth=30).place(head, RAYS, RAYS)
    e = VisibilityEnergy(head, tf, [view], RAYS, RAYS, importance=BONE, device=device)
    r = minimize(e, max_iter=10)
    assert np.isfinite(r.theta).all() and r.theta[4] >= SIGMA_MIN and r.reason


def test_frozen_parameters_do_not_move(head, device):
    e = problem(head, device, freeze=("mu", "sigma", "a3"))
    r = minimize(e, max_iter=5)
    lay = e.layout
    frozen = np.r_[lay.select("mu", "freeze"), lay.select("sigma", "freeze"), lay.select("a3", "freeze")]
    assert np.array_equal(r.theta[frozen], e.theta0[frozen])


def test_gradient_modulation_is_optimised(head, device):
    e = problem(head, device, modulation="global", visibility="contribution")
    r = minimize(e, max_iter=5)
    assert r.tf.gradient_exponent is not None and r.energy < r.energies[0]


@pytest.mark.parametrize(
    "kwargs, match",
    [({"weights": (1, -1, 1)}, "weights"), ({"weights": (0, 0, 0)}, "weights"), ({"weights": (1, 1)}, "weights"),
     ({"importance": [(3.0, 4.0)]}, r"nothing to make visible \(intervals are in data units; the TF covers \[0, 1\]"),
     ({"importance": [(0.5, 0.4)]}, "empty"),
     ({"boxes": {"a": (0.6, 0.5)}}, "infeasible"), ({"boxes": {"sigma": (2.0, 3.0)}}, "infeasible"),
     ({"boxes": {"q1": (0, 1)}}, "unknown parameter"), ({"freeze": ("a", "mu", "sigma")}, "every parameter"),
     ({"visibility": "x"}, "visibility"), ({"modulation": "x"}, "modulation"),
     ({"boxes": {"k": (0, 1)}}, "needs gradient modulation"), ({"satisfaction_bins": 1}, "satisfaction_bins"),
     ({"satisfaction_bins": 2.5}, "satisfaction_bins")],
)  # fmt: skip
def test_bad_arguments_are_named(head, kwargs, match):
    with pytest.raises(ValueError, match=match):
        problem(head, "cpu", **kwargs)


def test_satisfaction_bins_converge_to_the_voxel_mean():
    """E_S's binned quadrature approaches the exact mean over the voxels (paper eq. 9) as the bins shrink."""
    from warpvh.energy import model

    vol = warpvh.Volume(make("head_phantom", 24, dtype="uint16"))
    errors = []
    for nb in (64, 256, 4096):
        e = problem(vol, "cpu", importance=None, satisfaction_bins=nb)
        c = e.classified
        x = np.clip((vol.data.astype(np.float64).ravel() - c.value_range[0]) * c.value_scale, 0.0, 1.0)
        theta = e.theta0.copy()
        theta[e.layout.group("sigma")] *= 1.5  # away from the user's TF
        binned, _ = e.satisfaction_term(theta, grad=False)
        exact = float(np.mean((model(theta, e.layout, x, None) - head_tf().opacity(x)) ** 2))
        errors.append(abs(binned - exact) / exact)
    # 4096 bins hold one 12-bit value each: exact; A0's corners cost nothing at any binning
    assert errors[2] < 1e-9 and errors[1] < 0.03 and errors[1] < errors[0]


def a0_forms():
    """TFs with every term `voxel_bins` compiles: 1D opacity (Gaussians, piecewise), 2D term (widgets, table),
    gradient modulation (global k, K(x))."""
    from warpvh.energy import fit_gaussians
    from warpvh.tf import PiecewiseLinear, TransferFunction, Widgets2D

    gauss = head_tf().opacity
    ramp = PiecewiseLinear([0.0, 0.2, 0.2, 0.5, 1.0], [0.0, 0.1, 0.6, 0.3, 0.9])  # with a step at 0.2
    widgets = Widgets2D([0.9, 0.5, 0.0], [0.3, 0.6, 0.5], [0.2, 0.7, 0.5], [0.05, 0.1, 0.1], [0.1, 0.2, 0.1])
    table = np.random.default_rng(5).random((7, 5))
    k_of_x = PiecewiseLinear([0.0, 0.4, 1.0], [0.0, 2.5, 1.0], name="k", hi=64.0)
    return {
        "gaussians": TransferFunction(gauss),
        "piecewise": TransferFunction(ramp),
        "widgets": TransferFunction(gauss, opacity_2d=widgets),
        "table+k": TransferFunction(ramp, opacity_2d=table, gradient_exponent=1.5),
        "K(x)": TransferFunction(gauss, gradient_exponent=k_of_x),
        "20 gaussians": TransferFunction(fit_gaussians(gauss, 20)),  # padded to 32: beyond the unrolled loops
    }


@pytest.mark.parametrize("dtype", ["uint8", "uint16", "int16", "float32"])
@pytest.mark.parametrize("form", list(a0_forms()))
def test_voxel_bins_match_a_per_voxel_evaluation(device, dtype, form):
    """E_S's bins (a float64 kernel; for an integer volume the 1D terms looked up per stored value) give the
    counts and means of a plain per-voxel NumPy evaluation of `TransferFunction.opacity_at`."""
    import warp as wp

    import warpvh.energy as en

    data = make("head_phantom", 18, dtype="uint16")
    data = (data // 16 if dtype == "uint8" else data).astype(dtype)
    if dtype == "int16":
        data = data - 1000  # negative stored values: the lookup's offset
    if dtype == "float32":
        data = data * np.float32(1.0 + 1e-3) + np.float32(0.25)  # off the integers
    vol = warpvh.Volume(data).with_value_range((float(data.min()) + 50, float(data.max()) - 50))  # values clip
    gmag = (np.random.default_rng(3).random(data.shape) * 2.0).astype(np.float32)
    tf = a0_forms()[form]
    nb, gb, gmax = 64, (8 if tf.uses_gradient or form == "gaussians" else 0), 1.6
    values, g_dev = (wp.array(a, device=device) for a in (data, gmag))
    h, xm, gm, am, a0_sq = en.voxel_bins(vol, tf, values, g_dev if gb else None, nb, gb, gmax)
    x = vol.normalized().ravel()
    gn = np.clip(gmag.ravel().astype(np.float64) / gmax, 0.0, 1.0)
    a0 = tf.opacity_at(x, gn) if tf.uses_gradient else tf.opacity(x)
    b = np.minimum((x * nb).astype(int), nb - 1)
    if gb:
        b = b * gb + np.minimum((gn * gb).astype(int), gb - 1)
    count = np.bincount(b, minlength=nb * max(gb, 1))
    assert np.array_equal(h.ravel(), count) and count.sum() == data.size
    full = count > 0
    for got, w in ((xm, x), (gm, gn), (am, a0)):
        if got is None:
            assert not gb and w is gn
            continue
        want = np.bincount(b, weights=w, minlength=count.size)[full] / count[full]
        assert np.allclose(got.ravel()[full], want, rtol=1e-12, atol=1e-15) and np.isnan(got.ravel()[~full]).all()
    assert a0_sq == pytest.approx(np.mean(a0 * a0), rel=1e-12) and a0.max() > 0.3 and np.ptp(a0) > 0.1


def test_voxel_bins_need_gradient_bins_for_a_gradient_tf():
    import warp as wp

    import warpvh.energy as en

    data = make("head_phantom", 8, dtype="uint16")
    with pytest.raises(ValueError, match="gradient magnitude"):
        en.voxel_bins(warpvh.Volume(data), a0_forms()["widgets"], wp.array(data, device="cpu"), None, 16, 0, 1.0)


def test_a_sweep_over_bins_keeps_a_bounded_cache():
    """The data histograms of every (value range, bins, gradient max) had been kept on the volume for good: a sweep
    over bins or gradient ranges grew its resources without bound. The last few are kept."""
    from warpvh._resources import resolve_device, volume_resources

    vol = warpvh.Volume(make("nested_shells", 8))
    res = volume_resources(vol, resolve_device("cpu"))

    def entries() -> int:  # every cached thing, nested caches counted by their entries
        return sum(len(v) if isinstance(v, dict) else 1 for v in res._cache.values())

    def sweep(bins):
        for b in bins:
            h = warpvh.visibility_histogram(vol, shells_tf(), warpvh.Camera(), rays=2, bins=b, device="cpu")
            assert h.data_hist.sum() == vol.data.size

    sweep(range(2, 14))
    full = entries()
    sweep(range(14, 26))
    assert entries() == full


@pytest.mark.parametrize("two_d", [False, True])
def test_data_histograms_count_every_voxel(device, two_d):
    """The data histograms count every voxel once, in its float64 (value, g / g_max) bin, values and gradients
    beyond the bin ranges in the end bins."""
    import warp as wp

    import warpvh.histogram as hist

    vol = warpvh.Volume(make("head_phantom", 18, dtype="int16") - 500).with_value_range((-400.0, 2000.0))
    gmag = (np.random.default_rng(4).random(vol.data.shape) * 3.0).astype(np.float32)
    g = wp.array(gmag, device=device) if two_d else None
    h1, h2 = hist.data_histograms(vol, wp.array(vol.data, device=device), g, 32, 8, 2.0)
    b = np.minimum((vol.normalized().ravel() * 32).astype(int), 31)
    if two_d:
        gb = np.minimum((np.clip(gmag.ravel().astype(np.float64) / 2.0, 0, 1) * 8).astype(int), 7)
        assert np.array_equal(h2.ravel(), np.bincount(b * 8 + gb, minlength=256)) and np.array_equal(h1, h2.sum(1))
    else:
        assert h2 is None
    assert np.array_equal(h1, np.bincount(b, minlength=32)) and h1.sum() == vol.data.size


def test_widgets_total_matches_the_dense_sum():
    """`Widgets2D.total` (per widget, only inside its x cut) equals the dense sum of the separable factors."""
    from warpvh.tf import Widgets2D

    w = Widgets2D([0.9, 0.0, 0.6], [0.2, 0.5, 0.9], [0.3, 0.5, 0.8], [0.02, 0.1, 0.3], [0.05, 0.1, 0.4])
    rng = np.random.default_rng(5)
    x, g = rng.random(5000), rng.random(5000)
    gx, _ = Widgets2D.factors(x, w.mx, w.sx)
    gg, _ = Widgets2D.factors(g, w.mg, w.sg)
    dense = (w.a * gx * gg).sum(axis=-1)
    assert np.allclose(w.total(x, g), dense, rtol=1e-14, atol=1e-300) and dense.max() > 0.5
    assert w.total(x[:, None], g[None, :10]).shape == (5000, 10)  # broadcasting, as before


def test_mixture_total_matches_the_dense_sum():
    """`GaussianMixture.total` (per term, only inside its cut) equals the sum of `terms`, the cut included."""
    from warpvh.kernels.numerics import GAUSS_CUTOFF_SIGMAS

    from warpvh.tf import GaussianMixture

    g = GaussianMixture([0.9, 0.0, 0.7, 1.0], [0.2, 0.5, 0.25, 0.9], [0.01, 0.1, 0.2, 0.05])
    x = np.concatenate([np.random.default_rng(6).random(5000), [0.2 + GAUSS_CUTOFF_SIGMAS * 0.01 * (1 + 1e-12)]])
    dense = g.terms(x).sum(axis=-1)
    assert np.allclose(g.total(x), dense, rtol=1e-14, atol=1e-300) and dense.max() > 1.0
    assert np.array_equal(g(x), np.clip(g.total(x), 0.0, 1.0)) and g.total(x[:, None]).shape == (5001, 1)


def test_non_gaussian_tf_needs_a_fit(head):
    tf = warpvh.piecewise([(0.0, 0.0), (1.0, 1.0)])
    view = warpvh.Camera().place(head, RAYS, RAYS)
    with pytest.raises(ValueError, match="gaussians=N"):
        VisibilityEnergy(head, tf, [view], RAYS, RAYS, importance=BONE, device="cpu")
    e = VisibilityEnergy(head, tf, [view], RAYS, RAYS, importance=BONE, gaussians=6, device="cpu")
    assert e.layout.n == 6


def test_refine_along_one_parameter(head, device):
    e = problem(head, device, visibility="contribution")
    seen = []
    r = refine(e, "a2", callback=seen.append)
    assert seen == r.iterations
    moved = np.flatnonzero(r.theta != r.theta0)
    assert set(moved) <= {2} and r.energy <= r.energies[0]
    # the same through optimize(), which builds the energy
    r2 = optimize(head, head_tf(), warpvh.Camera(azimuth=30), rays=RAYS, importance=BONE, visibility="contribution",
                  refine_along="a2", device=device)  # fmt: skip
    assert r2.method == "refine" and np.allclose(r2.theta, r.theta) and r2.opacity_kept is not None
    # a user direction: only the named parameters move, in the given ratio
    r3 = refine(e, {"a1": 1.0, "mu2": -0.5}, t_max=0.05)
    dth = r3.theta - r3.theta0
    assert set(np.flatnonzero(dth)) <= {1, 6} and np.isclose(dth[6], -0.5 * dth[1])
    with pytest.raises(ValueError, match="finite"):
        refine(e, {"a1": np.nan})
    for kw, match in (({"steps": 0}, "steps"), ({"bisections": -1}, "bisections"), ({"t_max": 0.0}, "t_max")):
        with pytest.raises(ValueError, match=match):
            refine(e, "a2", **kw)


def test_logs(head, device, tmp_path):
    r = optimize(head, head_tf(), rays=RAYS, importance=BONE, max_iter=3, device=device)
    d = json.loads(r.log_json())
    assert d["iterations"][0]["iteration"] == 0 and d["tf"]["format"] == "warpvh-tf"
    rows = r.log_csv().splitlines()
    assert rows[0].startswith("iteration,energy") and len(rows) == len(r.iterations) + 1


def two_views(vol, n_rays=RAYS):
    """Two placed views of a Fibonacci sphere (the omni-directional set of `warpvh.viewsets`)."""
    from warpvh.viewsets import sphere

    return sphere(2).views(vol, n_rays, n_rays)


@pytest.mark.parametrize("visibility", ["transmittance", "contribution"])
def test_view_set_energy_is_the_sum_over_its_views(device, visibility):
    """E_V over [v1, v2] is the sum over [v1] and [v2]: raw sums add, and so do the normalisations (the
    transparent TF's E_V: the importance-weighted path length, or the rays that meet the volume), so
    E_V(v1, v2) = (n1 E_V(v1) + n2 E_V(v2)) / (n1 + n2). The gradients add the same way."""
    vol = warpvh.Volume(make("nested_shells", 16))
    v1, v2 = two_views(vol)
    kw = dict(importance=[(0.2, 0.7)], visibility=visibility, settings=EXACT, device=device)
    es = [VisibilityEnergy(vol, shells_tf(), vs, RAYS, RAYS, **kw) for vs in ([v1, v2], [v1], [v2])]
    norms = [e._norm_d if visibility == "transmittance" else e._norm_rays for e in es]
    assert norms[0] == pytest.approx(norms[1] + norms[2], rel=1e-12)
    th = es[0].theta0
    (ev12, g12), (ev1, g1), (ev2, g2) = (e.visibility_term(th) for e in es)
    assert ev1 != pytest.approx(ev2)  # the two views see different things
    assert es[0](th)[2].visibility == ev12
    assert ev12 * norms[0] == pytest.approx(ev1 * norms[1] + ev2 * norms[2], rel=1e-6)
    np.testing.assert_allclose(g12 * norms[0], g1 * norms[1] + g2 * norms[2], rtol=1e-5, atol=1e-9 * norms[0])


def test_view_set_gradient_matches_finite_differences(device):
    """The adjoint gradient over a 2-view set against float64 central differences (as in test_adjoint)."""
    vol = warpvh.Volume(make("nested_shells", 16))
    e = VisibilityEnergy(vol, shells_tf(), two_views(vol), RAYS, RAYS, weights=(1.0, 1.0, 1.0),
                         boxes={"a": (0.0, 0.55)}, settings=EXACT, device=device)  # fmt: skip
    assert len(e.views) == 2
    assert gradient_error(e, e.theta0.copy()) < 1e-4


def test_lbfgs(head, device):
    pytest.importorskip("scipy")
    e = problem(head, device, visibility="contribution")
    r = minimize(e, method="lbfgs", max_iter=10)
    assert r.energy < r.energies[0] and np.all(r.theta >= e.lower) and np.all(r.theta <= e.upper)


def test_widgets_stiff_cases_stay_finite(head, device):
    """2D widgets over a flat 1D opacity: all-zero amplitudes grow where visibility pays (contribution), weights
    1e6 apart, widths at their lower bound (two table cells) and centres at the table's edges (g / g_max 0 and 1)
    stay finite, inside the bounds, and stop with a reason; the gradient at the edges matches central differences."""
    from warpvh.energy import WIDGET_SIGMA_MIN
    from warpvh.tf import PiecewiseLinear, TransferFunction, Widgets2D

    view = warpvh.Camera(azimuth=30).place(head, RAYS, RAYS)
    flat = PiecewiseLinear([0, 1], [1, 1])
    zero = TransferFunction(flat, opacity_2d=Widgets2D([0.0, 0.0], [0.26, 0.56], [0.5, 0.3], [0.02, 0.05], [0.3, 0.3]))
    e = VisibilityEnergy(head, zero, [view], RAYS, RAYS, importance=BONE, visibility="contribution", device=device)
    r = minimize(e, max_iter=10)
    wa = r.theta[e.layout.group("wa")]
    assert wa[1] > 0.1 and wa[0] == 0.0  # the bone widget grows, the skin occluder stays off
    edges = TransferFunction(flat, opacity_2d=Widgets2D([0.5, 0.7], [0.3, 0.56], [0.0, 1.0], WIDGET_SIGMA_MIN[:1] * 2,
                                                         [WIDGET_SIGMA_MIN[1], 0.2]))  # fmt: skip
    for weights in ((1.0, 1e6, 1.0), (1e6, 1.0, 1.0)):
        e = VisibilityEnergy(head, edges, [view], RAYS, RAYS, importance=BONE, weights=weights, device=device)
        r = minimize(e, method="cg", max_iter=8)
        assert np.isfinite(r.energies).all() and np.isfinite(r.theta).all() and r.reason
        assert np.all(r.theta >= e.lower) and np.all(r.theta <= e.upper)
    e = VisibilityEnergy(head, edges, [view], RAYS, RAYS, importance=BONE, weights=(1.0, 1.0, 0.0),
                         settings=EXACT, device=device)  # fmt: skip
    th = e.theta0.copy()
    th[e.layout.group("wsx")] = 0.02  # off the bound, so central differences stay inside it
    assert gradient_error(e, th) < 1e-4
