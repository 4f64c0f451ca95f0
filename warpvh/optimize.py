"""Visibility-driven transfer functions (paper section 4): minimise the energy of `warpvh.energy` with exact
gradients.

Optimisers (all respect the parameter bounds by projection, all log energy per iteration and per second):

- ``"sd"``: projected steepest descent (paper eq. 14 with ``Lambda = -grad E``);
- ``"cg"``: projected nonlinear conjugate gradient, Polak-Ribiere+ (``beta = max(0, ...)``), restarted to steepest
  descent when the direction is not a descent direction, when successive gradients are far from orthogonal
  (Powell's test) or when progress stalls (paper section 4.3's resetting mechanism);
- ``"lbfgs"``: scipy's L-BFGS-B with our gradient (needs scipy).

SD and CG use a backtracking Armijo line search along the projected path with a quadratic-interpolation step.
All of them work in scaled coordinates (amplitudes and exponents as they are, centres and widths in units of each
Gaussian's initial width) so that one step moves every parameter by a comparable amount: this is what keeps
delta-like Gaussians (sigma -> 1e-6) and weights that differ by 1e6 well conditioned (``scaling="none"``: the raw
parameters, as the paper).

`refine` is the single-direction refinement of section 4.4: the minimum of ``E(theta0 + t * dtheta)``.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from warpvh._checks import is_int, is_real
from warpvh.camera import Camera, View, radial_frame
from warpvh.energy import SATISFACTION_BINS, Parts, VisibilityEnergy
from warpvh.engine import MarchSettings, _check_inputs, _check_size, resolve_settings
from warpvh.tf import TransferFunction
from warpvh.volume import Volume

log = logging.getLogger("warpvh")

METHODS = ("cg", "sd", "lbfgs")
#: Coordinates the optimisers work in: "width" (centres and widths in units of each initial width, the default) or
#: "none" (the raw parameters, as in the paper: for comparisons with its fig. 11; see benchmarks/RESULTS.md).
SCALINGS = ("width", "none")
#: Armijo sufficient-decrease constant.
ARMIJO_C1 = 1e-4
#: Largest first step, in scaled units (inf-norm): no parameter moves more than this before the energy's scale
#: along the search directions is known.
MAX_STEP = 0.25
#: Largest later step, in scaled units (inf-norm).
MAX_JUMP = 4.0
#: Backtracking halvings before a line search gives up.
MAX_BACKTRACKS = 30
#: Powell's restart test: restart CG when |g_k . g_{k-1}| >= this * |g_k|^2 (the gradient barely turned: the
#: conjugate direction made little progress). Powell's 0.2 restarted nearly every iteration on our problems.
POWELL_RESTART = 1.0
#: Iterations whose relative decrease stays below tol this many times in a row stop the optimiser.
STALL_ITERATIONS = 2
#: Smallest scale of a centre or width (scaled units never get finer than this).
MIN_SCALE = 1e-6


@dataclass
class Iteration:
    """One logged iteration (iteration 0 is the starting point)."""

    iteration: int
    energy: float
    satisfaction: float
    visibility: float
    context: float
    gradient_norm: float  # inf-norm of the projected gradient, scaled units
    step: float  # inf-norm of the parameter change, scaled units
    seconds: float  # since the start
    evaluations: int  # energy evaluations so far
    restart: bool = False


@dataclass
class OptimizationResult:
    """What `optimize` / `minimize` / `refine` return."""

    tf: TransferFunction
    theta: np.ndarray
    theta0: np.ndarray
    method: str
    reason: str
    converged: bool
    iterations: list[Iteration]
    seconds: float
    evaluations: int
    gradient_evaluations: int
    problem: dict = field(default_factory=dict)
    parameter_names: list[str] = field(default_factory=list)
    #: the important values' opacity at ``theta`` over that at ``theta0`` (`VisibilityEnergy.important_opacity`;
    #: None for a target objective or where the start has none). Near 0 the optimum is a transparent TF.
    opacity_kept: float | None = None

    @property
    def energy(self) -> float:
        return self.iterations[-1].energy

    @property
    def energies(self) -> np.ndarray:
        return np.array([it.energy for it in self.iterations])

    def to_dict(self) -> dict:
        return {"method": self.method, "reason": self.reason, "converged": self.converged, "seconds": self.seconds,
                "evaluations": self.evaluations, "gradient_evaluations": self.gradient_evaluations,
                "energy_initial": self.iterations[0].energy, "energy_final": self.energy,
                "problem": self.problem, "parameters": self.parameter_names, "opacity_kept": self.opacity_kept,
                "theta0": self.theta0.tolist(), "theta": self.theta.tolist(),
                "iterations": [asdict(it) for it in self.iterations], "tf": self.tf.to_dict()}  # fmt: skip

    def log_csv(self) -> str:
        """The convergence log as CSV (one row per iteration)."""
        buf = io.StringIO()
        names = list(Iteration.__dataclass_fields__)
        wr = csv.writer(buf, lineterminator="\n")
        wr.writerow(names)
        for it in self.iterations:
            wr.writerow([getattr(it, k) for k in names])
        return buf.getvalue()

    def log_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2) + "\n"


class _Scaled:
    """The energy over the free parameters in scaled coordinates u = theta[free] / scale (what the optimisers see)."""

    def __init__(self, energy: VisibilityEnergy, theta0: np.ndarray, scaling: str = "width"):
        self.e = energy
        lay = energy.layout
        self.theta0 = np.asarray(theta0, np.float64).copy()
        scale = np.ones(lay.size)
        if scaling == "width":
            sig0 = np.maximum(self.theta0[lay.group("sigma")], MIN_SCALE)
            scale[lay.group("mu")] = sig0
            scale[lay.group("sigma")] = sig0
            for centre, width in (("wx", "wsx"), ("wg", "wsg")):  # widgets likewise along each axis
                w0 = np.maximum(self.theta0[lay.group(width)], MIN_SCALE)
                scale[lay.group(centre)] = scale[lay.group(width)] = w0
        self.free = energy.free
        self.scale = scale[self.free]
        self.lo = energy.lower[self.free] / self.scale
        self.hi = energy.upper[self.free] / self.scale
        self.u0 = self.project(self.theta0[self.free] / self.scale)
        #: the free modulation exponents (k or K_i): the energy jumps at their bound 0 (see `_descent`)
        self.exponent = np.isin(np.flatnonzero(self.free), np.arange(lay.size)[lay.group("k")])
        self.t_start = time.perf_counter()

    def theta(self, u: np.ndarray) -> np.ndarray:
        """The full parameters of u, exactly inside the bounds (``(lo / s) * s`` may round an ulp past lo)."""
        th = self.theta0.copy()
        th[self.free] = np.clip(u * self.scale, self.e.lower[self.free], self.e.upper[self.free])
        return th

    def project(self, u: np.ndarray) -> np.ndarray:
        return np.clip(u, self.lo, self.hi)

    def __call__(self, u: np.ndarray, grad: bool = True):
        e, g, parts = self.e(self.theta(u), grad=grad)
        return e, (g[self.free] * self.scale if grad else None), parts

    def projected_gradient(self, u: np.ndarray, g: np.ndarray) -> np.ndarray:
        pg = g.copy()
        pg[(u <= self.lo) & (g > 0)] = 0.0
        pg[(u >= self.hi) & (g < 0)] = 0.0
        return pg


def _line_search(f: _Scaled, u, e0, g0, d, t0):
    """Backtracking Armijo search along the projected path P(u + t d); returns (t, u, e, g, parts) or None.

    The first trial (the generous step of `_descent`, often too long) probes the energy alone; later trials,
    usually accepted, take the gradient with the energy (one pass more, not a second evaluation)."""
    t = t0
    probe = True
    for _ in range(MAX_BACKTRACKS):
        un = f.project(u + t * d)
        du = un - u
        slope = float(g0 @ du)
        if not slope < 0:  # the projection killed the descent
            t *= 0.5
            continue
        e, g, parts = f(un, grad=not probe)
        if np.isfinite(e) and e <= e0 + ARMIJO_C1 * slope:
            if probe:
                e, g, parts = f(un)
            return t, un, e, g, parts
        probe = False
        # quadratic interpolation of e(s) = e0 + slope s + c s^2 on s in [0, 1] (the projected segment)
        curv = e - e0 - slope if np.isfinite(e) else np.inf
        s = -slope / (2.0 * curv) if curv > 0 and np.isfinite(curv) else 0.5
        t *= float(np.clip(s, 0.1, 0.5))
    return None


def minimize(
    energy: VisibilityEnergy,
    *,
    method: str = "cg",
    max_iter: int = 50,
    tol: float = 1e-5,
    theta0: np.ndarray | None = None,
    callback: Callable[[Iteration], None] | None = None,
    scaling: str = "width",
) -> OptimizationResult:
    """Minimise ``energy`` from ``theta0`` (default: the user's TF).

    Args:
        energy: the problem (`VisibilityEnergy`).
        method: "cg" (default), "sd" or "lbfgs".
        max_iter: iterations at most.
        tol: stop when the relative decrease of the energy stays below ``tol`` for `STALL_ITERATIONS`
            iterations in a row (or the projected gradient vanishes).
        theta0: starting parameters (full layout; projected onto the bounds).
        callback: called with every logged `Iteration`.
        scaling: the optimisers' coordinates, one of `SCALINGS`.
    """
    _check_options(method, scaling, max_iter, tol, callback)
    th0 = _start(energy, theta0)
    f = _Scaled(energy, th0, scaling)
    ev0, gev0 = energy.evaluations, energy.grad_evaluations
    if method == "lbfgs":
        u, reason, converged, its = _lbfgs(f, max_iter, tol, callback)
    else:
        u, reason, converged, its = _descent(f, method, max_iter, tol, callback)
    theta = f.theta(u)
    return OptimizationResult(tf=energy.to_tf(theta), theta=theta, theta0=f.theta0, method=method, reason=reason,
                              converged=converged, iterations=its, seconds=time.perf_counter() - f.t_start,
                              evaluations=energy.evaluations - ev0,
                              gradient_evaluations=energy.grad_evaluations - gev0, problem=energy.describe(),
                              parameter_names=energy.layout.names(),
                              opacity_kept=_opacity_kept(energy, f.theta0, theta))  # fmt: skip


def _check_options(method, scaling, max_iter, tol, callback) -> None:
    if not (isinstance(method, str) and method in METHODS):
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if not (isinstance(scaling, str) and scaling in SCALINGS):
        raise ValueError(f"scaling must be one of {SCALINGS}, got {scaling!r}")
    if not (is_int(max_iter) and max_iter >= 0):
        raise ValueError(f"max_iter must be an integer >= 0, got {max_iter!r}")
    if not (is_real(tol) and np.isfinite(tol) and tol >= 0):
        raise ValueError(f"tol must be a number >= 0, got {tol!r}")
    if callback is not None and not callable(callback):
        raise TypeError(f"callback must be callable, got {type(callback).__name__}")


def _start(energy: VisibilityEnergy, theta0) -> np.ndarray:
    """The starting parameters: ``theta0`` (default: the user's TF), a finite vector of the energy's layout,
    projected onto the bounds."""
    if theta0 is None:
        return energy.theta0.copy()
    size = energy.layout.size
    try:
        th = np.array(theta0, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"theta0 must be a vector of {size} numbers, got {type(theta0).__name__}") from None
    if th.shape != (size,) or not np.isfinite(th).all():
        raise ValueError(f"theta0 must be a finite vector of the {size} parameters "
                         f"({', '.join(energy.layout.names())}), got shape {th.shape}")  # fmt: skip
    return np.clip(th, energy.lower, energy.upper)


def _record(f: _Scaled, its: list, k: int, parts: Parts, pg, step: float, restart: bool, callback) -> Iteration:
    it = Iteration(k, parts.total, parts.satisfaction, parts.visibility, parts.context,
                   float(np.abs(pg).max()) if pg.size else 0.0, step, time.perf_counter() - f.t_start,
                   f.e.evaluations, restart)  # fmt: skip
    its.append(it)
    if callback is not None:
        callback(it)
    return it


#: The reason of a stall (`STALL_ITERATIONS` iterations below tol).
STALLED = f"converged: relative decrease below tol={{tol:g}} for {STALL_ITERATIONS} iterations"
#: Appended to the reason where `_descent` held exponents at 0.
HELD_NOTE = " (k held at 0, where the energy jumps: 0^0 = 1 keeps zero-gradient samples opaque only at k = 0)"


def _descent(f: _Scaled, method: str, max_iter: int, tol: float, callback):
    """Projected SD / CG. Where a line search fails with a modulation exponent at its bound 0 that the direction
    raises, the energy's jump at k = 0 is to blame (0^0 = 1: samples of zero gradient magnitude are opaque at k = 0
    and transparent for any k > 0, so no step off 0 is small enough), not a flat energy: those exponents are held
    at 0 (as active bounds) from then on and the search is repeated along the other parameters."""
    u = f.u0
    e, g, parts = f(u)
    its: list[Iteration] = []
    held = np.zeros(u.size, bool)

    def gradient(u, g):  # the projected gradient the directions see (held exponents as active bounds)
        pg = f.projected_gradient(u, g)
        return pg, np.where(held, 0.0, pg)

    def why(reason):
        return reason + (HELD_NOTE if held.any() else "")

    pg_log, pg = gradient(u, g)
    _record(f, its, 0, parts, pg_log, 0.0, False, callback)
    if not np.isfinite(e):
        return u, "stopped: the starting energy is not finite", False, its
    # Steps and slopes are taken along directions of unit inf-norm and dot products of gradients over their largest
    # entry, so that no product over- or underflows, whatever the energy's scale (weights 1e-300 and 1e300 alike)
    d = -pg
    t_prev = None
    stalls = 0
    pg_old = None
    restart = True
    slope_prev = 0.0
    for k in range(1, max_iter + 1):
        gmax = float(np.abs(pg).max()) if pg.size else 0.0
        if not np.isfinite(gmax):
            return u, "stopped: the gradient is not finite", False, its
        if not gmax > 0:
            return u, why("converged: the projected gradient is zero"), True, its
        d = np.where(pg == 0, 0.0, d)  # keep active bounds
        if not float((pg / gmax) @ d) < 0:
            d, restart = -pg, True
        dn = d / float(np.abs(d).max())
        slope = float((pg / gmax) @ dn) * gmax
        t0 = MAX_STEP
        if t_prev is not None:  # expect the same first-order decrease as last time (Nocedal & Wright eq. 3.60)
            t0 = min(MAX_JUMP, max(t0, 2.0 * t_prev * (slope_prev / slope)))
        slope_prev = slope
        ls = _line_search(f, u, e, g, dn, t0)
        if ls is None and not restart:  # a CG direction that does not work: fall back to steepest descent
            d, restart = -pg, True
            ls = _line_search(f, u, e, g, d / gmax, MAX_STEP)
        jump = f.exponent & (u <= f.lo) & (pg < 0)  # exponents at 0 that the direction raises
        if ls is None and jump.any():
            held |= jump
            pg = np.where(held, 0.0, pg)
            gmax = float(np.abs(pg).max())
            if not gmax > 0:
                return u, why("converged: the projected gradient is zero"), True, its
            d, restart = -pg, True
            ls = _line_search(f, u, e, g, d / gmax, MAX_STEP)
        if ls is None:
            return u, why("stopped: the line search found no decrease (flat to float precision)"), False, its
        t_prev, un, en, gn, parts = ls
        step = float(np.abs(un - u).max())
        decrease = e - en
        u, e, g = un, en, gn
        pg_old = pg
        pg_log, pg = gradient(u, g)
        _record(f, its, k, parts, pg_log, step, restart, callback)
        stalls = stalls + 1 if decrease <= tol * max(abs(e), 1e-300) else 0
        if stalls >= STALL_ITERATIONS:
            return u, why(STALLED.format(tol=tol)), True, its
        restart = False
        if method == "sd":
            d = -pg
            continue
        s = max(float(np.abs(pg).max()), float(np.abs(pg_old).max()))
        pn, po = (pg / s, pg_old / s) if s > 0 else (pg, pg_old)
        denom = float(po @ po)
        beta = max(0.0, float(pn @ (pn - po)) / denom) if denom > 0 else 0.0
        if (abs(float(pn @ po)) >= POWELL_RESTART * float(pn @ pn) or beta == 0.0
                or k % max(pg.size, 1) == 0):  # fmt: skip
            d, restart = -pg, True
        else:
            d = -pg + beta * d
    return u, why(f"stopped: max_iter={max_iter} reached"), False, its


def _lbfgs(f: _Scaled, max_iter: int, tol: float, callback):
    """scipy's L-BFGS-B, stopped by the test of `_descent` (the relative decrease below ``tol`` for
    `STALL_ITERATIONS` iterations in a row, checked in its callback): scipy's own ``ftol`` test divides by
    ``max(|E|, 1)``, an absolute test wherever |E| < 1 (and |E| / max(b) is, with weights 1e6 apart, or at E = 0).
    Where scipy stops without progress before that (an iteration without decrease, or its line search failing:
    a curvature memory spoilt by a jump of the energy, as the target objective's at a transparent TF), it is
    restarted from there with an empty memory while the previous run decreased the energy. Where it stalls or
    stops with a modulation exponent at 0 that the gradient would raise, the exponent is held at 0 (its upper
    bound set to 0) and scipy restarted, as `_descent` holds it."""
    try:
        from scipy.optimize import minimize as sp_minimize
    except ImportError:
        raise ImportError("method 'lbfgs' needs scipy (pip install scipy)") from None
    its: list[Iteration] = []
    last: dict = {}

    c = 1.0 / max(f.e.weights)  # scipy sees E / max(b): 1e300 would overflow its sums

    def fun(u):
        e, g, parts = f(u)
        last.update(u=u.copy(), g=g, parts=parts)
        return c * e, c * g

    _e0, g0, parts0 = f(f.u0)
    _record(f, its, 0, parts0, f.projected_gradient(f.u0, g0), 0.0, False, callback)
    if max_iter == 0:  # scipy takes a step even at maxiter=0
        return f.u0, "stopped: max_iter=0 reached", False, its
    if not np.isfinite(parts0.total):
        return f.u0, "stopped: the starting energy is not finite", False, its
    prev = [f.u0]
    stalls = [0]
    restart = [False]

    def cb(uk):
        if np.array_equal(last.get("u"), uk):
            parts, g = last["parts"], last["g"]
        else:
            _, g, parts = f(uk)
        e_prev = its[-1].energy
        _record(f, its, len(its), parts, f.projected_gradient(uk, g), float(np.abs(uk - prev[0]).max()),
                restart[0], callback)  # fmt: skip
        prev[0] = uk.copy()
        restart[0] = False
        stalls[0] = stalls[0] + 1 if e_prev - parts.total <= tol * max(abs(parts.total), 1e-300) else 0
        if stalls[0] >= STALL_ITERATIONS:
            raise StopIteration

    u = f.u0
    held = np.zeros(u.size, bool)

    def why(reason):
        return reason + (HELD_NOTE if held.any() else "")

    while True:  # u is prev[0], the last iterate logged
        done, e_start = len(its) - 1, its[-1].energy
        hi = np.where(held, f.lo, f.hi)
        try:  # scipy >= 1.11 halts on the callback's StopIteration, older ones let it through
            res = sp_minimize(fun, u, jac=True, method="L-BFGS-B", bounds=list(zip(f.lo, hi)), callback=cb,
                              options={"maxiter": max_iter - done, "ftol": 0.0, "gtol": 0.0})  # fmt: skip
        except StopIteration:
            res = None
        u = f.project(prev[0])  # the last iterate logged (scipy's x, unless its line search failed)
        if len(its) - 1 >= max_iter:
            return u, why(f"stopped: max_iter={max_iter} reached"), False, its
        stalled = stalls[0] >= STALL_ITERATIONS
        if stalled or not its[-1].energy < e_start:  # exponents at 0 that the gradient raises: the jump, held
            jump = f.exponent & ~held & (u <= f.lo) & (f.projected_gradient(u, f(u)[1]) < 0)
            if jump.any():
                held |= jump
                stalls[0], restart[0] = 0, True
                continue
        if stalled:
            return u, why(STALLED.format(tol=tol)), True, its
        if res.status == 0 and "GRADIENT" in str(res.message).upper():  # gtol = 0: the projected gradient is 0
            return u, why(f"converged: L-BFGS-B: {res.message}"), True, its
        if not its[-1].energy < e_start:  # no progress since the last (re)start
            return u, why(f"stopped: L-BFGS-B made no progress: {res.message}"), False, its
        restart[0] = True


def refine(
    energy: VisibilityEnergy,
    direction: str | dict | np.ndarray,
    *,
    theta0: np.ndarray | None = None,
    steps: int = 16,
    t_max: float | None = None,
    bisections: int = 12,
    callback: Callable[[Iteration], None] | None = None,
) -> OptimizationResult:
    """Single-direction refinement (section 4.4): the first local minimum of ``E(theta0 + t * dtheta)``, t >= 0.

    Args:
        energy: the problem.
        direction: a parameter spec ("a2", "sigma", ...: downhill along those parameters), a user direction
            ``{spec: component}`` (``{"a1": 1.0, "mu2": -0.5}``; a group spec gives each of its parameters that
            component) or a full-layout vector.
        theta0: the start (default: the user's TF).
        steps: scan points over [0, t_max] (the paper's t in [1..n]).
        t_max: the scan range in parameter units (default: up to the bounds, at most 1 per parameter unit).
        bisections: refinements of the bracketed minimum on the exact directional derivative.
        callback: called with every logged `Iteration` (the start, each scan point, the result).
    """
    if not (is_int(steps) and steps >= 1):
        raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
    if not (is_int(bisections) and bisections >= 0):
        raise ValueError(f"bisections must be an integer >= 0, got {bisections!r}")
    if t_max is not None and not (is_real(t_max) and np.isfinite(t_max) and t_max > 0):
        raise ValueError(f"t_max must be a number > 0, got {t_max!r}")
    if callback is not None and not callable(callback):
        raise TypeError(f"callback must be callable, got {type(callback).__name__}")
    lay = energy.layout
    th0 = _start(energy, theta0)
    t_start = time.perf_counter()
    ev0, gev0 = energy.evaluations, energy.grad_evaluations
    e0, g0, p0 = energy(th0)
    if isinstance(direction, str):
        d = np.zeros(lay.size)
        idx = lay.select(direction, "direction")
        d[idx] = -np.sign(g0[idx])
    elif isinstance(direction, dict):
        d = np.zeros(lay.size)
        for spec, v in direction.items():
            if not (is_real(v) and np.isfinite(v)):
                raise ValueError(f"direction: component of {spec!r} must be finite, got {v!r}")
            d[lay.select(spec, "direction")] = float(v)
    else:
        d = np.asarray(direction, np.float64).copy()
        if d.shape != (lay.size,) or not np.isfinite(d).all():
            raise ValueError(f"direction must be a finite vector of {lay.size} parameters")
    if not isinstance(direction, str) and not np.abs(d).max() > 0:
        raise ValueError("direction: a user direction must have a non-zero component")
    d[~energy.free] = 0.0
    its = []

    def log(it: Iteration):
        its.append(it)
        if callback is not None:
            callback(it)

    log(Iteration(0, e0, p0.satisfaction, p0.visibility, p0.context, float(np.abs(g0).max()), 0.0,
                  time.perf_counter() - t_start, 1))  # fmt: skip
    if not np.abs(d).max() > 0:
        return _refined(energy, th0, th0, its, "stopped: the direction is zero", False, t_start, ev0, gev0)
    # largest t keeping theta0 + t d inside the bounds
    with np.errstate(divide="ignore", invalid="ignore"):
        room = np.where(d > 0, (energy.upper - th0) / d, np.where(d < 0, (energy.lower - th0) / d, np.inf))
    t_hi = float(room.min())
    if t_max is not None:
        t_hi = min(t_hi, float(t_max))
    elif not np.isfinite(t_hi):
        t_hi = 1.0 / float(np.abs(d).max())
    if not t_hi > 0:
        return _refined(energy, th0, th0, its, "stopped: at a bound along the direction", False, t_start, ev0, gev0)
    ts = np.linspace(0.0, t_hi, steps + 1)

    def at(t: float) -> np.ndarray:  # th0 + t d inside the bounds (t_hi d may round an ulp past one)
        return np.clip(th0 + t * d, energy.lower, energy.upper)

    es = [e0]
    slopes = [float(g0 @ d)]
    best = 0
    for i, t in enumerate(ts[1:], start=1):
        e, g, p = energy(at(t))
        es.append(e)
        slopes.append(float(g @ d))
        step = float(t * np.abs(d).max())
        log(Iteration(i, e, p.satisfaction, p.visibility, p.context, float(np.abs(g).max()), step,
                      time.perf_counter() - t_start, energy.evaluations - ev0))  # fmt: skip
        if e < es[best]:
            best = i
        elif e > es[best]:
            break  # past the first local minimum
    # bracket [ts[best-1], ts[best+1]]: bisect on the sign of the exact directional derivative
    lo, hi = ts[max(best - 1, 0)], ts[min(best + 1, len(es) - 1)]
    t_best, e_best = ts[best], es[best]
    for _ in range(bisections if hi > lo else 0):
        mid = 0.5 * (lo + hi)
        e, g, p = energy(at(mid))
        if e < e_best:
            t_best, e_best = mid, e
        if float(g @ d) > 0:
            hi = mid
        else:
            lo = mid
    th = at(t_best)
    e, g, p = energy(th)
    step = float(t_best * np.abs(d).max())
    log(Iteration(len(its), e, p.satisfaction, p.visibility, p.context, float(np.abs(g).max()), step,
                  time.perf_counter() - t_start, energy.evaluations - ev0))  # fmt: skip
    reason = (
        "converged: minimum along the direction"
        if 0 < t_best < t_hi
        else ("stopped: no decrease along the direction" if t_best == 0 else "stopped: minimum at the end of the range")
    )
    return _refined(energy, th0, th, its, reason, 0 < t_best < t_hi, t_start, ev0, gev0)


def _refined(energy, th0, th, its, reason, ok, t_start, ev0, gev0) -> OptimizationResult:
    return OptimizationResult(tf=energy.to_tf(th), theta=th, theta0=th0, method="refine", reason=reason, converged=ok,
                              iterations=its, seconds=time.perf_counter() - t_start,
                              evaluations=energy.evaluations - ev0, gradient_evaluations=energy.grad_evaluations - gev0,
                              problem=energy.describe(), parameter_names=energy.layout.names(),
                              opacity_kept=_opacity_kept(energy, th0, th))  # fmt: skip


def _opacity_kept(energy: VisibilityEnergy, theta0: np.ndarray, theta: np.ndarray) -> float | None:
    w0 = energy.important_opacity(theta0)
    return None if w0 is None or not w0 > 0 else energy.important_opacity(theta) / w0


def optimize(
    volume: Volume,
    tf: TransferFunction,
    camera: Camera | View | Sequence[Camera | View] | None = None,
    *,
    rays: int | tuple[int, int] = 128,
    weights: Sequence[float] = (1.0, 1.0, 1.0),
    method: str = "cg",
    max_iter: int = 50,
    tol: float = 1e-5,
    importance=None,
    visibility: str | None = None,
    target=None,
    target_bins: int | None = None,
    satisfaction: str = "data",
    satisfaction_bins: int = SATISFACTION_BINS,
    modulation: str = "none",
    boxes: dict | None = None,
    freeze: Sequence[str] = (),
    gaussians: int | None = None,
    radial: str | None = None,
    center=None,
    axis=(0.0, 0.0, 1.0),
    settings: MarchSettings | None = None,
    device=None,
    callback: Callable[[Iteration], None] | None = None,
    scaling: str = "width",
    refine_along: str | dict | None = None,
    refine_steps: int = 16,
    **setting_overrides,
) -> OptimizationResult:
    """Optimise the opacity of ``tf`` for the visibility of important values seen by ``camera`` (section 4).

    Args:
        volume: the volume.
        tf: the user's TF (``A0``): a Gaussian mixture, or any TF with ``gaussians=N`` to fit one as the start.
        camera: a `Camera`/`View` or a list of them (a viewpoint set: the energy sums over all); default Camera().
        rays: rays per view, an int (square) or (width, height); radial: (azimuth, polar angle or height).
        weights: (b1, b2, b3) of satisfaction, visibility and context (eq. 12).
        method: "cg", "sd" or "lbfgs".
        max_iter, tol, scaling: see `minimize`.
        importance, visibility, target, target_bins, satisfaction, satisfaction_bins, modulation, boxes, freeze,
            gaussians: see `VisibilityEnergy`.
        radial: "spherical" or "cylindrical": E_V over the radial rays about ``center`` (default: the volume
            centre; ``axis`` the polar / cylinder axis) instead of a camera (`warpvh.radial_histogram`'s rays).
        settings: `MarchSettings`; keyword overrides (``step=...``) build one.
        device: "cpu", "cuda:N" or None.
        callback: called with every `Iteration`.
        refine_along: instead of minimising, the single-direction refinement of section 4.4 (`refine`): downhill
            along these parameters ("a2", "sigma", ...) or along a user direction ``{spec: component}``, with
            ``refine_steps`` scan points (``method``, ``max_iter``, ``tol``, ``scaling`` unused).

    Returns:
        An `OptimizationResult` (``.tf`` is the optimised TF).
    """
    settings = resolve_settings(settings, setting_overrides)
    if refine_along is None:  # before the energy's set-up
        _check_options(method, scaling, max_iter, tol, callback)
    elif not (is_int(refine_steps) and refine_steps >= 1):
        raise ValueError(f"refine_steps must be an integer >= 1, got {refine_steps!r}")
    if radial is not None and radial not in ("spherical", "cylindrical"):
        raise ValueError(f"radial must be 'spherical', 'cylindrical' or None, got {radial!r}")
    if radial is not None and camera is not None:
        raise ValueError("radial rays replace the camera: pass camera=None with radial")
    if radial is None and center is not None:
        raise ValueError("center is the centre of radial rays: it needs radial='spherical' or 'cylindrical'")
    cams = [Camera()] if camera is None else list(camera) if isinstance(camera, list | tuple) else [camera]
    _check_inputs(volume, tf, cams)
    width, height = _check_size(rays, "rays")
    if radial is not None:
        views = [radial_frame(volume, radial, center, axis)]
    else:
        views = [c if isinstance(c, View) else c.place(volume, width, height) for c in cams]
    energy = VisibilityEnergy(volume, tf, views, width, height, weights=weights, importance=importance,
                              visibility=visibility, target=target, target_bins=target_bins,
                              satisfaction=satisfaction, satisfaction_bins=satisfaction_bins, modulation=modulation,
                              boxes=boxes, freeze=freeze, gaussians=gaussians, settings=settings,
                              rays=radial or "camera", device=device)  # fmt: skip
    if refine_along is not None:
        return refine(energy, refine_along, steps=refine_steps, callback=callback)
    return minimize(energy, method=method, max_iter=max_iter, tol=tol, callback=callback, scaling=scaling)
