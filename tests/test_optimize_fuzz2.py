"""Optimisers on stiff cases (second pass): exact bounds, the stopping tests of L-BFGS-B, the energy's jump at a
modulation exponent of 0, importance intervals narrower than the importance table's cells, NaN gradients and the
validation of arguments. Tiny scenes (12^3, 6x6 rays)."""

from __future__ import annotations

import numpy as np
import pytest
from warpvh.data_gen import make

import warpvh
from warpvh.energy import IMPORTANCE_SIZE, VisibilityEnergy, importance_table
from warpvh.optimize import _Scaled, minimize, optimize, refine
from warpvh.tf import SIGMA_MIN

N, RAYS = 12, 6
BONE = [(0.4, 0.7)]


@pytest.fixture(scope="module")
def head():
    return warpvh.Volume(make("head_phantom", N))


def energy(vol, tf, **kw):
    kw.setdefault("device", "cpu")
    if "target" not in kw:
        kw.setdefault("importance", BONE)
    view = warpvh.Camera(azimuth=30, elevation=20).place(vol, RAYS, RAYS)
    return VisibilityEnergy(vol, tf, [view], RAYS, RAYS, **kw)


def head_tf():
    return warpvh.gaussians([(0.3, 0.25, 0.01), (0.4, 0.27, 0.01), (0.5, 0.35, 0.02), (0.6, 0.56, 0.04)])


def test_bounds_hold_exactly(head):
    """Scaled coordinates u = theta / sigma0 put the bound SIGMA_MIN at (1e-6 / 0.0321) * 0.0321 =
    9.999999999999997e-07: an occluder shrinking to its narrowest ended an ulp below SIGMA_MIN."""
    tf = warpvh.gaussians([(0.5, 0.25, 0.0321), (0.6, 0.56, 0.04)])
    e = energy(head, tf, weights=(0.0, 1.0, 0.0), freeze=("a", "mu", "sigma1"))
    for method in ("cg", "sd"):
        r = minimize(e, method=method, max_iter=20)
        assert r.theta[4] == SIGMA_MIN and np.all(r.theta >= e.lower) and np.all(r.theta <= e.upper)
    f = _Scaled(e, e.theta0)
    for u in (f.lo, f.hi):
        th = f.theta(u)
        assert np.all(th >= e.lower) and np.all(th <= e.upper)


def test_lbfgs_tol_is_relative(head):
    """scipy's ftol test divides the decrease by max(|f|, 1), and it saw E / max(b): at E = 0 (an all-zero TF in
    contribution mode) or with weights 1e6 apart (E / 1e6 ~ 3e-5) it was an absolute test, and L-BFGS-B stopped as
    "converged" after one iteration (E 0 -> -1.6e-6 where CG reaches -0.3). It now stops by the relative test of
    SD and CG."""
    zero = warpvh.gaussians([(0.0, 0.25, 0.01), (0.0, 0.56, 0.04)])
    e = energy(head, zero, visibility="contribution")
    r = minimize(e, method="lbfgs", max_iter=6)
    assert r.energy < -0.1 and len(r.iterations) == 7 and r.reason == "stopped: max_iter=6 reached"
    e = energy(head, head_tf(), weights=(1e6, 1.0, 1.0))
    r = minimize(e, method="lbfgs", max_iter=6)
    cg = minimize(e, method="cg", max_iter=6)
    assert len(r.iterations) > 3 and r.energy < r.energies[0] - 1e-3 * abs(r.energies[0])
    assert r.energy <= cg.energy + 1e-3 * abs(cg.energy)


def test_lbfgs_restarts_after_a_jump(head):
    """The target objective jumps at a transparent TF (dE/da = -q / eps there, ~1e7): the curvature pair of
    L-BFGS-B's first step spoilt its memory, and it stopped without decrease at E = 0.999, reported as converged;
    a restart with an empty memory goes on (CG reaches 0.01)."""
    tf = warpvh.gaussians([(0.0, 0.3, 0.05), (0.0, 0.8, 0.05)])
    e = energy(head, tf, target=[0, 0, 1, 1, 0, 0, 0, 0])
    r = minimize(e, method="lbfgs", max_iter=8)
    assert r.energy < 0.1 and any(it.restart for it in r.iterations)


def cube_energy(**kw):
    """Plateaus (gradient magnitude exactly 0) of values 0.5 and 1 with an opaque TF on both."""
    d = np.zeros((N, N, N), np.float32)
    d[2:10, 2:10, 2:10] = 0.5
    d[4:8, 4:8, 4:8] = 1.0
    x = np.linspace(0.0, 1.0, 64)
    tf = warpvh.gaussians([(0.5, 0.5, 0.05), (0.8, 1.0, 0.05)])
    return energy(warpvh.Volume(d), tf, importance=(x > 0.4).astype(float), modulation="global", **kw)


@pytest.mark.parametrize("method", ["cg", "sd", "lbfgs"])
def test_exponent_held_where_the_energy_jumps(method):
    """0^0 = 1: at k = 0 samples of zero gradient magnitude keep their opacity, for any k > 0 they lose it, so E
    jumps at k = 0 and its gradient there (that of the k = 0 model) is no slope of E for k > 0. Here dE/dk < 0 at
    k = 0 after the first step, but every step raising k costs the jump: the line search failed at every step
    length and CG and SD had stopped after one iteration as "flat to float precision" (E -0.84, where the other
    parameters reach -0.96; L-BFGS-B stalled at -0.84 as "converged"). k is now held at 0 and the rest goes on."""
    e = cube_energy(visibility="contribution")
    th = e.theta0.copy()
    e0 = e(th)[0]
    th[-1] = 1e-9
    assert e(th)[0] > e0 + 1e-3  # the jump
    r = minimize(e, method=method, max_iter=15)
    assert r.theta[-1] == 0.0 and r.energy < -0.95 and "k held at 0" in r.reason and "flat" not in r.reason
    assert np.all(np.diff(r.energies) <= 0)


def test_importance_intervals_narrower_than_a_cell():
    """The table had only the nodes inside an interval: (100, 100.2) of 8-bit data lies between two nodes and was
    refused as "zero for every value in the TF's range", (99.9, 100.1) gave value 100 weight 0.82. The nodes
    enclosing an interval now carry its weight: every value in it has the full weight."""
    vol = warpvh.Volume((np.arange(8**3).reshape(8, 8, 8) % 256).astype(np.uint8))
    tf = warpvh.gaussians([(0.5, 100 / 255, 0.05)])
    nodes = np.linspace(0.0, 1.0, IMPORTANCE_SIZE)
    for lo, hi in ((100.0, 100.2), (99.9, 100.1), (40.0, 160.0)):
        w = importance_table(vol, tf, [(lo, hi, 2.0)])
        inside = np.linspace(lo, hi, 101) / 255
        assert np.all(np.interp(inside, nodes, w) == 2.0)
        support = nodes[w > 0]
        cell = 1.0 / (IMPORTANCE_SIZE - 1)
        assert support[0] > lo / 255 - cell and support[-1] < hi / 255 + cell
    w = importance_table(vol, tf, [(-50.0, 0.0), (255.0, 300.0)])  # touching the range's ends only
    assert w[0] == w[-1] == 1.0 and w[1:-1].max() == 0.0
    with pytest.raises(ValueError, match="nothing to make visible"):
        importance_table(vol, tf, [(300.0, 400.0)])


def test_nan_gradient_is_no_convergence(head):
    """A NaN gradient had passed `not gmax > 0` as "converged: the projected gradient is zero"."""
    e = energy(head, head_tf())

    class NaNGradient(VisibilityEnergy):
        def __call__(self, theta, grad=True):
            total, g, parts = super().__call__(theta, grad)
            return total, (None if g is None else np.full_like(g, np.nan)), parts

    e.__class__ = NaNGradient
    for method in ("cg", "sd"):
        r = minimize(e, method=method, max_iter=3)
        assert not r.converged and r.reason == "stopped: the gradient is not finite"


def test_bad_arguments_name_themselves(head):
    e = energy(head, head_tf())
    view = warpvh.Camera().place(head, 4, 4)
    cases = [
        (lambda: minimize(e, tol=None), ValueError, "tol"),
        (lambda: minimize(e, tol="1e-5"), ValueError, "tol"),
        (lambda: minimize(e, max_iter=True), ValueError, "max_iter"),
        (lambda: minimize(e, theta0=np.zeros(3)), ValueError, "theta0"),
        (lambda: minimize(e, theta0=np.full(12, np.nan)), ValueError, "theta0"),
        (lambda: minimize(e, theta0="x"), TypeError, "theta0"),
        (lambda: minimize(e, callback=3), TypeError, "callback"),
        (lambda: refine(e, "a", t_max="1"), ValueError, "t_max"),
        (lambda: refine(e, "a", steps=True), ValueError, "steps"),
        (lambda: refine(e, {"a0": "x"}), ValueError, "direction: component of 'a0'"),
        (lambda: refine(e, {3: 1.0}), TypeError, "direction"),
        (lambda: refine(e, "a", theta0=np.zeros(2)), ValueError, "theta0"),
        (lambda: energy(head, head_tf(), freeze=[3]), TypeError, "freeze"),
        (lambda: energy(head, head_tf(), freeze=3), TypeError, "freeze"),
        (lambda: energy(head, head_tf(), boxes={3: (0.0, 1.0)}), TypeError, "boxes"),
        (lambda: energy(head, head_tf(), weights="1,1,1"), TypeError, "weights"),
        (lambda: energy(head, head_tf(), gaussians=0), ValueError, "gaussians"),
        (lambda: VisibilityEnergy(head, head_tf(), [view], 0, 4, importance=BONE, device="cpu"), ValueError, "width"),
        (lambda: optimize(head, head_tf(), rays=RAYS, importance=BONE, refine_along="a", refine_steps=0),
         ValueError, "refine_steps"),
    ]  # fmt: skip
    for fn, kind, match in cases:
        with pytest.raises(kind, match=match):
            fn()
    assert minimize(e, theta0=np.r_[e.theta0[:-1], 7.0], max_iter=0).theta0[-1] == 1.0  # projected: sigma <= 1


STIFF = {
    "weights 1e6 apart": dict(weights=(1.0, 1e6, 1.0)),
    "delta and huge widths": dict(tf=[(0.5, 0.35, SIGMA_MIN), (0.6, 0.56, 1.0)], visibility="contribution"),
    "centres beyond [0, 1]": dict(tf=[(0.5, -0.3, 0.1), (0.6, 1.4, 0.2)], visibility="contribution"),
    "amplitudes at bounds": dict(tf=[(1.0, 0.35, 0.05), (0.0, 0.56, 0.04)], visibility="contribution"),
    "one gaussian": dict(tf=[(0.6, 0.56, 0.04)], visibility="contribution"),
    "boxes min == max": dict(boxes={"a": (0.3, 0.3), "mu1": (0.5, 0.5)}),
    "K_i = 50": dict(modulation="per-gaussian", k=50.0),
    "K_i = 0": dict(modulation="per-gaussian", k=0.0, visibility="contribution"),
    "k = 64": dict(modulation="global", k=64.0),
    "target with zeros": dict(target=[0, 0, 1, 1, 0, 0, 0, 0], importance=None),
    "importance everywhere": dict(importance=[(-10.0, 10.0)]),
}


@pytest.mark.parametrize("case", list(STIFF))
@pytest.mark.parametrize("method", ["cg", "lbfgs"])
def test_stiff_cases_stay_finite_and_inside(head, case, method):
    kw = dict(STIFF[case])
    tf = warpvh.gaussians(kw.pop("tf")) if "tf" in kw else head_tf()
    k = kw.pop("k", None)
    if kw.get("importance", 0) is None:
        kw.pop("importance")
    e = energy(head, tf, **kw)
    th = e.theta0.copy()
    if k is not None:
        th[e.layout.group("k")] = k
    r = minimize(e, method=method, max_iter=6, theta0=th)
    assert np.isfinite(r.energies).all() and np.isfinite(r.theta).all()
    assert np.all(r.theta >= e.lower) and np.all(r.theta <= e.upper)
    assert r.reason.startswith(("converged", "stopped")) and r.energy <= r.energies[0]
    if method == "cg":
        assert np.all(np.diff(r.energies) <= 0)


def test_refine_scans_inside_the_bounds(head):
    """The scan's last point th0 + t_hi d rounded an ulp past the bound (sigma 0.01 -> 9.999999999992654e-07 <
    SIGMA_MIN); every point refine evaluates is inside the bounds now."""
    tf = warpvh.gaussians([(0.5, 0.25, 0.01), (0.6, 0.56, 0.04)])
    e = energy(head, tf, weights=(0.0, 1.0, 0.0))
    seen = []
    real = e.__call__

    class Spy:
        def __getattr__(self, name):
            return getattr(e, name)

        def __call__(self, theta, *args, **kw):
            seen.append(np.array(theta))
            return real(theta, *args, **kw)

    r = refine(Spy(), {"sigma0": -1.0}, steps=4, bisections=2)
    assert len(seen) >= 5 and all(np.all(th >= e.lower) and np.all(th <= e.upper) for th in seen)
    assert np.all(r.theta >= e.lower)
