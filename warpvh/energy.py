"""The energy of visibility-driven transfer functions (paper section 4.2, eqs. 9-13) and its exact gradient.

``E(theta) = b1 * E_S + b2 * E_V + b3 * E_C`` over the parameters of a Gaussian-mixture opacity (eq. 13),
``A(x, g) = min(sum_i a_i exp(-(x - mu_i)^2 / (2 sigma_i^2)), 1) * (g / g_max)^k``, each Gaussian cut at 6 sigma,
times the user TF's 2D term ``M(x, g / g_max)`` where it has one: a table stays fixed (its mixture and k are
optimised); 2D widgets (`warpvh.tf.Widgets2D`) are parameters too, looked up in their node table by the kernels,
and a TF with widgets may keep a fixed non-Gaussian 1D opacity (then only the widgets and k are optimised):

- ``E_S`` (eq. 9), user satisfaction: ``sum_p (A(X(p)) - A0(X(p)))^2`` over the voxels p of the volume, as the
  paper's ``p in Omega``, normalised by the voxel count (``satisfaction="data"``, the default: it is view
  independent, weighs values by how much of the volume has them, and costs nothing per view). It is summed over
  the (value[, gradient]) bins of the data: the fitted TF at the mean of each bin's voxels against the mean of
  ``A0`` over them, plus the fixed spread of ``A0`` within the bins, which is exact where the fitted TF is linear
  within a bin. ``"uniform"`` weighs every value bin alike at its centre (the L2 distance of the two curves).
- ``E_V`` (eq. 10), visibility: ``-sum_p w(x_p) T_p`` over the ray samples of every view, ``T_p`` the transmittance
  in front of sample p (eq. 1, ``visibility="transmittance"``, the paper's), weighted by the segment length and
  normalised by its value for a transparent TF, so ``E_V`` lies in [-1, 0]; or ``-sum_p w T_p alpha_p``
  (``visibility="contribution"``: the importance-weighted VH mass), normalised by the rays that meet any importance.
  ``w`` is the importance: the user TF's opacity ``A0(x)`` (paper) or intervals the user marks. Or
  (``visibility="target"``, an alternative objective) ``KL(q || p)``: the divergence of the normalised VH p over
  ``nb`` value bins from a target distribution q (`warpvh.target`; no importance).
- ``E_C`` (eq. 11), context: ``sum_i [lo_i - theta_i]_+^2 + [theta_i - hi_i]_+^2`` over user boxes.

Gradients: ``E_S`` and ``E_C`` analytically on the host (float64), ``E_V`` by the adjoint march of
`warpvh.kernels.adjoint` (float32 samples, float64 sums). The target term takes two launches per gradient: pass 1
alone gives the raw VH V and keeps each ray's total log-transparency and stopping index (8 bytes a ray; energy-only
evaluations stop there), then ``dKL/dV`` (host, float64) is the per-bin weight of a contribution-mode adjoint pass
2 from that state, since ``sum_c (dE/dV_c) dV_c/dtheta`` is the gradient of ``-sum_k w(x_k) T_k alpha_k`` with
``w = -dE/dV`` binned by ``bin(x)``: the same work as one contribution-mode gradient. `reference_energy` is an
independent float64 NumPy evaluation for tests.

Views may be camera views or, with ``rays="spherical"|"cylindrical"``, `radial_frame`s (paper eq. 7): every
sample's importance (and VH mass) is then weighted by the Jacobian ``sin(phi) r^2 / R^2`` or ``r / R``, as in
the radial VH.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
import warp as wp

from warpvh._checks import is_int
from warpvh._resources import add_rows, read_back, resolve_device, volume_resources
from warpvh.camera import View
from warpvh.engine import (
    MASK_ROUNDING,
    MAX_STEPS,
    RAYS,
    TABLE_RTOL,
    MarchSettings,
    classified,
    cpu_workers,
    resolve_settings,
    run_threads,
    set_geometry,
    step_world,
    steps_capped,
    view_table,
    worker_params,
)
from warpvh.histogram import voxel_pass
from warpvh.kernels import adjoint as ak
from warpvh.kernels import march as mk
from warpvh.kernels import voxels as vk
from warpvh.kernels.numerics import GAUSS_CUTOFF_SIGMAS
from warpvh.target import TARGET_EPS, kl_divergence, target_distribution
from warpvh.tf import SIGMA_MIN, WIDGET_TABLE, GaussianMixture, PiecewiseLinear, TransferFunction, Widgets2D, bilinear
from warpvh.volume import Volume

VISIBILITY = ("transmittance", "contribution", "target")
SATISFACTION = ("data", "uniform")
MODULATION = ("none", "global", "per-gaussian")
WIDGET_GROUPS = ("wa", "wx", "wg", "wsx", "wsg")
GROUPS = ("a", "mu", "sigma", "k", *WIDGET_GROUPS)
#: Hard bounds of the parameters (the optimisers project onto them).
MU_BOUNDS = (0.0, 1.0)
SIGMA_MAX = 1.0
K_MAX = 64.0
#: Largest weight b_i: above it the weighted terms (E_S over ~1e8 samples) and their gradient can overflow float64.
MAX_WEIGHT = 1e300
#: Smallest widget widths (x, g / g_max): two cells of the node table, which resolves them (`widget_table_error`).
WIDGET_SIGMA_MIN = (2.0 / (WIDGET_TABLE[0] - 1), 2.0 / (WIDGET_TABLE[1] - 1))
#: Resolution of the importance table w(x) (linearly interpolated, as `table_lookup`).
IMPORTANCE_SIZE = 1024
#: Largest importance weight (and 1 / it the smallest non-zero one): weighted visibilities stay in float32.
IMPORTANCE_MAX = 1e30
#: The energy's error where the views' rays meet no important value: too narrow an importance, a camera that misses
#: the volume or too few rays (the message names all three; the CLI, their options).
NOTHING_SEEN = "no ray meets any important value from these views"
#: Value (and gradient) bins of the data histogram that E_S sums over.
SATISFACTION_BINS = 256
SATISFACTION_GRADIENT_BINS = 16
#: Gradient bins of E_S where 2D widgets are optimised (they may be narrow in g).
SATISFACTION_WIDGET_GRADIENT_BINS = 64
#: CUDA gradient replicas (a ray adds to replica ray % n).
CUDA_REPLICAS = 256
#: Relative widening of the Gaussian support when deciding which bricks the adjoint may skip.
SUPPORT_PAD = 1e-4
#: Nodes per thread of the chain rule from dE/dS at the table's nodes to the parameters.
NODE_CHUNK = 64
#: CUDA rows of the widgets' dE/dM accumulator (a ray adds to row ray % n).
CUDA_NODE2D_ROWS = 16
_F32_ALPHA_MAX = 1.0 - 2.0**-24


@dataclass(frozen=True)
class Parts:
    """Energy terms at one parameter vector (before weighting) and the weighted total."""

    total: float
    satisfaction: float
    visibility: float
    context: float


def fit_gaussians(opacity, n: int) -> GaussianMixture:
    """A mixture of ``n`` evenly spaced Gaussians fitted to any opacity curve by least squares (clipped to [0, 1])."""
    if not (isinstance(n, int | np.integer) and 1 <= n <= 256):
        raise ValueError(f"n must be an integer in [1, 256], got {n!r}")
    mu = (np.arange(n) + 0.5) / n
    sigma = np.full(n, 0.5 / n)
    x = np.linspace(0.0, 1.0, 1024)
    basis = GaussianMixture(np.ones(n), mu, sigma).terms(x)
    a = np.linalg.lstsq(basis, opacity(x), rcond=None)[0]
    return GaussianMixture(np.clip(a, 0.0, 1.0), mu, sigma)


def importance_table(volume: Volume, tf: TransferFunction, importance) -> np.ndarray:
    """The importance w(x) at ``IMPORTANCE_SIZE`` points x = i / (n - 1), float64.

    Args:
        importance: None (the TF's opacity A0(x), as the paper; for a TF with a 2D term its largest value over the
            gradient magnitude), an array of table values over x in [0, 1], or a sequence of ``(lo, hi[, weight])``
            intervals in data units (weight 1 by default): the nodes enclosing each interval get its weight, so
            every value in it has the full weight (and the table falls to 0 within one node spacing outside it).
    """
    x = np.linspace(0.0, 1.0, IMPORTANCE_SIZE)
    intervals = None  # the data range x in [0, 1] stands for, where importance is given as intervals
    if importance is None:
        w = tf.opacity_max_over_gradient(x)
    elif isinstance(importance, np.ndarray) and importance.ndim == 1 and importance.dtype.kind == "f":
        if importance.size < 2:
            raise ValueError("importance table needs at least 2 entries")
        w = np.interp(x, np.linspace(0.0, 1.0, importance.size), importance)
    else:
        vol = classified(volume, tf)
        lo_v, scale = vol.value_range[0], vol.value_scale
        intervals = (lo_v, lo_v + 1.0 / scale if scale > 0 else lo_v)
        w = np.zeros_like(x)
        try:
            rows = [tuple(float(v) for v in r) for r in importance]
        except (TypeError, ValueError):
            raise TypeError("importance must be None, a table over [0, 1] or (lo, hi[, weight]) intervals") from None
        for r in rows:
            if len(r) not in (2, 3) or not all(np.isfinite(r)):
                raise ValueError(f"importance intervals are (lo, hi[, weight]) finite numbers, got {r!r}")
            lo, hi, wt = (*r, 1.0) if len(r) == 2 else r
            if not hi > lo:
                raise ValueError(f"importance interval [{lo:g}, {hi:g}] is empty: need lo < hi")
            if wt < 0:
                raise ValueError(f"importance weight of [{lo:g}, {hi:g}] must be >= 0, got {wt:g}")
            xl, xh = (lo - lo_v) * scale, (hi - lo_v) * scale
            if xh < 0.0 or xl > 1.0:
                continue  # outside the TF's range
            # the nodes enclosing [xl, xh]: every value of the interval gets its full weight (a table of only the
            # nodes inside it gave less at its ends, and nothing to an interval narrower than a cell)
            m = IMPORTANCE_SIZE - 1
            i_lo, i_hi = int(np.clip(np.floor(xl * m), 0, m)), int(np.clip(np.ceil(xh * m), 0, m))
            w[i_lo : i_hi + 1] = np.maximum(w[i_lo : i_hi + 1], wt)
    w = np.asarray(w, dtype=np.float64)
    if not np.isfinite(w).all() or w.min() < 0:
        raise ValueError("importance must be finite and >= 0")
    positive = w[w > 0]
    if w.max() > IMPORTANCE_MAX or (positive.size and positive.min() < 1.0 / IMPORTANCE_MAX):
        raise ValueError(f"importance weights must be 0 or in [{1 / IMPORTANCE_MAX:g}, {IMPORTANCE_MAX:g}] (the "
                         "device holds them in float32, with the visibility they weigh)")  # fmt: skip
    if not w.max() > 0:
        where = (
            ""
            if intervals is None
            else f" (intervals are in data units; the TF covers [{intervals[0]:g}, {intervals[1]:g}])"
        )
        raise ValueError(f"importance is zero for every value in the TF's range: nothing to make visible{where}")
    return w


class Layout:
    """Where each parameter lives in the full vector ``[a (n), mu (n), sigma (n), k (0, 1 or n), wa, wx, wg, wsx,
    wsg (nw each)]``: the mixture, the modulation exponents and the 2D widgets (amplitude, centre in x and g / g_max,
    widths). ``n`` is 0 where the 1D opacity is fixed (a TF with widgets and a non-Gaussian opacity)."""

    def __init__(self, n: int, modulation: str, widgets: int = 0):
        self.n, self.nw = n, widgets
        self.modulation = modulation
        self.nk = {"none": 0, "global": 1, "per-gaussian": n}[modulation]
        self.size = 3 * n + self.nk + 5 * widgets

    def group(self, name: str) -> slice:
        n, nw = self.n, self.nw
        if name in WIDGET_GROUPS:
            start = 3 * n + self.nk + nw * WIDGET_GROUPS.index(name)
            return slice(start, start + nw)
        return {"a": slice(0, n), "mu": slice(n, 2 * n), "sigma": slice(2 * n, 3 * n),
                "k": slice(3 * n, 3 * n + self.nk)}[name]  # fmt: skip

    def names(self) -> list[str]:
        out = [f"{g}{i}" for g in ("a", "mu", "sigma") for i in range(self.n)]
        out += ["k"] if self.nk == 1 else [f"k{i}" for i in range(self.nk)]
        return out + [f"{g}{j}" for g in WIDGET_GROUPS for j in range(self.nw)]

    def widgets(self, theta: np.ndarray) -> Widgets2D:
        return Widgets2D(*(theta[self.group(g)] for g in WIDGET_GROUPS))

    def select(self, spec: str, arg: str) -> np.ndarray:
        """Indices named by ``"a"`` (a group), ``"a3"`` (one parameter) or ``"k"``; errors name the argument ``arg``."""
        if not isinstance(spec, str):
            raise TypeError(f"{arg}: parameters are named by strings (a group such as 'a' or one parameter such as "
                            f"'a2'), got {spec!r}")  # fmt: skip
        spec = spec.strip()
        if spec in GROUPS:
            sl = self.group(spec)
            if spec == "k" and self.nk == 0:
                raise ValueError(f"{arg}: parameter 'k' needs gradient modulation (global or per-gaussian)")
            if spec in WIDGET_GROUPS and self.nw == 0:
                raise ValueError(f"{arg}: parameter {spec!r} needs a TF with 2D widgets")
            return np.arange(sl.start, sl.stop)
        names = self.names()
        present = [g for g in GROUPS if self.group(g).stop > self.group(g).start]
        if spec not in names:
            raise ValueError(
                f"{arg}: unknown parameter {spec!r}: use a group ({', '.join(present)}) or a group and an index "
                f"(e.g. {present[0]}0)"
            )
        return np.array([names.index(spec)])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = np.zeros(self.size), np.ones(self.size)
        lo[self.group("mu")], hi[self.group("mu")] = MU_BOUNDS
        lo[self.group("sigma")], hi[self.group("sigma")] = SIGMA_MIN, SIGMA_MAX
        lo[self.group("k")], hi[self.group("k")] = 0.0, K_MAX
        lo[self.group("wsx")], hi[self.group("wsx")] = WIDGET_SIGMA_MIN[0], SIGMA_MAX
        lo[self.group("wsg")], hi[self.group("wsg")] = WIDGET_SIGMA_MIN[1], SIGMA_MAX
        return lo, hi


def model(theta: np.ndarray, lay: Layout, x: np.ndarray, gn: np.ndarray | None, jac: bool = False, table: int = 0,
          tf0: TransferFunction | None = None, widget_nodes: bool = False):  # fmt: skip
    """Opacity A(x, gn) of the parametric TF (float64) and, with ``jac``, dA/dtheta of shape x.shape + (size,).

    With ``table`` the 1D factor (the mixture, or ``tf0``'s fixed opacity where ``lay.n`` is 0) is interpolated from
    that many nodes and then clipped, and with ``widget_nodes`` the widgets from their `WIDGET_TABLE` nodes, as in
    the kernels (neither with ``jac``). ``tf0``, the user TF, gives its fixed 2D table (a factor of A) and the fixed
    1D opacity."""
    n = lay.n
    a, mu, sig = theta[:n], theta[n : 2 * n], theta[2 * n : 3 * n]
    xs = np.linspace(0.0, 1.0, table) if table else x  # where the Gaussians are evaluated
    z = (xs[..., None] - mu) / sig
    inside = np.abs(z) <= GAUSS_CUTOFF_SIGMAS
    g = np.where(inside, np.exp(-0.5 * z * z), 0.0)
    if n:
        s = (a * g).sum(axis=-1)
    else:  # fixed: as the kernels' node table (`TransferFunction.table`), or exactly
        s = tf0.table(table).astype(np.float64) if table else tf0.opacity(x)
    if table:
        s = np.interp(x, xs, s)
    clipped = s >= 1.0
    m, logg, kx, knots = np.ones_like(x), np.zeros_like(x), None, None
    if lay.nk:
        gq = np.clip(gn, 0.0, 1.0)
        if lay.nk == 1:
            kx = np.full_like(x, theta[3 * n])
        else:
            knots = _knots(theta, lay)
            kx = np.interp(x, knots[0], knots[1])
        with np.errstate(divide="ignore"):
            logg = np.where(gq > 0, np.log(np.where(gq > 0, gq, 1.0)), 0.0)
            m = np.where(kx == 0, 1.0, np.where(gq > 0, np.exp(kx * logg), 0.0))
    s1 = np.minimum(s, 1.0)
    if lay.nw:
        w = lay.widgets(theta)
        m_sum = bilinear(w.nodes(), x, gn) if widget_nodes else w.total(x, np.clip(gn, 0.0, 1.0))
        da_dm = np.where(m_sum < 1.0, s1 * m, 0.0)  # dA/dM: the 1D factor and the modulation
        m = m * np.minimum(m_sum, 1.0)
    elif tf0 is not None and tf0.opacity_2d is not None:
        m = m * bilinear(tf0.opacity_2d, x, gn)
    A = s1 * m
    if not jac:
        return A
    J = np.zeros((*x.shape, lay.size))
    keep = (~clipped)[..., None] * m[..., None]
    J[..., :n] = g * keep
    J[..., n : 2 * n] = a * g * z / sig * keep
    J[..., 2 * n : 3 * n] = a * g * z * z / sig * keep
    if lay.nk == 1:
        J[..., 3 * n] = A * logg
    elif lay.nk:
        dk = A * logg
        kxs, kys, order = knots
        i = np.clip(np.searchsorted(kxs, x, side="right") - 1, -1, n - 1)
        for idx in np.ndindex(x.shape):  # small grids only (E_S bins)
            ii = i[idx]
            if dk[idx] == 0:
                continue
            if ii < 0:
                J[(*idx, 3 * n + order[0])] += dk[idx]
            elif ii >= n - 1:
                J[(*idx, 3 * n + order[-1])] += dk[idx]
            else:
                h = kxs[ii + 1] - kxs[ii]
                i0, i1 = order[ii], order[ii + 1]
                if h < 1e-9:
                    J[(*idx, 3 * n + i1)] += dk[idx]
                    continue
                u = (x[idx] - kxs[ii]) / h
                slope = (kys[ii + 1] - kys[ii]) / h
                J[(*idx, 3 * n + i0)] += dk[idx] * (1 - u)
                J[(*idx, 3 * n + i1)] += dk[idx] * u
                J[(*idx, n + i0)] -= dk[idx] * slope * (1 - u)
                J[(*idx, n + i1)] -= dk[idx] * slope * u
    if lay.nw:  # d(sum_j a_j Gx_j Gg_j) / d(a, mx, mg, sx, sg)_j, times dA/dM
        gx, zx = Widgets2D.factors(x, w.mx, w.sx)
        gg, zg = Widgets2D.factors(np.clip(gn, 0.0, 1.0), w.mg, w.sg)
        base = gx * gg * da_dm[..., None]
        ab = base * w.a
        for name, d in zip(WIDGET_GROUPS, (base, ab * zx / w.sx, ab * zg / w.sg, ab * zx * zx / w.sx,
                                           ab * zg * zg / w.sg)):  # fmt: skip
            J[..., lay.group(name)] = d
    return A, J


def brick_x_ranges(brick_ranges: np.ndarray, vol: Volume) -> tuple[np.ndarray, np.ndarray]:
    """Each brick's [lo, hi] in x (float64, in [0, 1]) from its (min, max) data values, shape (..., 2): the kernels'
    float32 classification of those values, ``(v - lo) * scale``, exact for a plateau (a constant brick samples its
    value exactly), widened elsewhere by `warpvh.engine.MASK_ROUNDING` of the values' magnitude (as the forward mask):
    a trilinear sample can round past its corners' range by an ulp of the largest. int16 corners of -32768, -3024 and
    39 had sampled 39.002, so with x = v / 1023 a brick of values <= 39 met an importance rising from 40 (node 40 of
    its table), and over (0, 80) a Gaussian whose cut lay 1e-5 above x(39), where the mask (the bare float32 range, 1e-6
    of pad for the Gaussians, none for the importance) had skipped it."""
    f32 = np.float32
    rng = brick_ranges.astype(f32)
    lo_v, scale = vol.value_range[0], vol.value_scale
    x = np.clip((rng - f32(lo_v)) * f32(scale), f32(0.0), f32(1.0)).astype(np.float64)
    magnitude = np.abs(rng).max(axis=-1).astype(np.float64) + abs(lo_v)
    pad = np.where(rng[..., 0] < rng[..., 1], MASK_ROUNDING * (magnitude * scale + 1.0), 0.0)
    return np.clip(x[..., 0] - pad, 0.0, 1.0), np.clip(x[..., 1] + pad, 0.0, 1.0)


def _knots(theta: np.ndarray, lay: Layout):
    """K(x) knots (sorted centres, their K, the Gaussian of each knot) for per-Gaussian exponents."""
    n = lay.n
    mu, k = theta[n : 2 * n], theta[3 * n : 4 * n]
    order = np.argsort(mu, kind="stable")
    return mu[order], k[order], order


class VisibilityEnergy:
    """The energy of one optimisation problem, set up once on the device and evaluated many times.

    Args:
        volume: the volume.
        tf: the user's TF ``A0`` (its opacity must be a `GaussianMixture`, or pass ``gaussians`` to fit one, unless
            it has 2D widgets: then a non-Gaussian opacity stays fixed); its 2D table, if any, is a fixed factor of
            the optimised opacity, its 2D widgets are optimised (parameter groups wa, wx, wg, wsx, wsg: amplitude,
            centres in x and g / g_max, widths; widths at least two cells of `WIDGET_TABLE`).
        views: placed `View`s (marched together: an omni-directional set when several).
        width, height: rays per view.
        weights: (b1, b2, b3) of E_S, E_V, E_C (>= 0, not all 0).
        importance: see `importance_table` (not with "target").
        visibility: "transmittance" (paper eq. 10), "contribution" (VH mass) or "target" (KL divergence of the
            normalised VH from ``target``: two launches per gradient); default "target" when a target is given,
            else "transmittance".
        target: the target distribution over value bins (`warpvh.target.target_distribution`): "uniform" or
            non-negative weights, one per bin (normalised here).
        target_bins: the number of value bins of the target (default: the weights' length; 64 for "uniform").
        satisfaction: "data" (voxel-weighted, default) or "uniform".
        satisfaction_bins: value bins of E_S. Measured against the exact mean over the voxels on the head
            phantom (64^3, 12-bit): 256 bins (default) 0.2-0.6%, 4096 bins exact (one 12-bit value per bin), at
            ~10x the host cost (2 vs 0.2 ms per evaluation with 16 Gaussians on a 2-core CPU).
        modulation: "none", "global" (one k) or "per-gaussian" (K(x) linear between the centres, one K_i each).
        boxes: {parameter spec: (lo, hi)} for E_C (see `Layout.select`).
        freeze: parameter specs kept at their initial values.
        gaussians: fit this many Gaussians to a non-Gaussian TF as the starting point.
        settings: `MarchSettings`: step, early termination, ``skip_empty`` (skip the bricks that hold no important
            value and lie beyond every Gaussian's or widget's reach: the same energy and gradient, bit for bit on the
            CPU; off, the kernel is compiled without brick tests) and ``tf_eval`` (sampling is "array"). With "table"
            the mixture is looked up in ``table_size`` nodes and the gradient is the exact one of that table model
            (dE/dS at the nodes, then the chain rule to the parameters: pass 2 evaluates no Gaussian); "auto"
            takes the table at every theta where its error, measured on the device as `warpvh.engine.table_error`
            measures it, is below ``TABLE_RTOL`` of the peak (as the forward march decides), "analytic" never.
        rays: "camera" (views are placed cameras) or "spherical" / "cylindrical" (views are `radial_frame`s and
            ``width x height`` rays run over azimuth x polar angle or height, as `warpvh.radial_histogram`).
        device: Warp device (None: CUDA when present).
    """

    def __init__(
        self,
        volume: Volume,
        tf: TransferFunction,
        views: Sequence[View],
        width: int,
        height: int,
        *,
        weights: Sequence[float] = (1.0, 1.0, 1.0),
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
        settings: MarchSettings | None = None,
        rays: str = "camera",
        device=None,
    ):
        settings = resolve_settings(settings, {})
        if settings.jitter:
            raise ValueError("settings: jitter is not supported here (the adjoint samples every ray from its entry)")
        if visibility is None:
            visibility = "transmittance" if target is None else "target"
        _check_choice(visibility, VISIBILITY, "visibility")
        _check_choice(rays, tuple(RAYS), "rays")
        self.target = None
        if visibility == "target":
            if target is None:
                raise ValueError("visibility 'target' needs a target distribution (target='uniform' or bin weights)")
            if importance is not None:
                raise ValueError("importance is not used by visibility 'target' (the target weighs the bins)")
            self.target = target_distribution(target, target_bins)
        elif target is not None or target_bins is not None:
            raise ValueError(f"target is only used by visibility 'target', not {visibility!r}")
        _check_choice(satisfaction, SATISFACTION, "satisfaction")
        if not (isinstance(satisfaction_bins, int | np.integer) and 2 <= satisfaction_bins <= 1 << 16):
            raise ValueError(f"satisfaction_bins must be an integer in [2, 65536], got {satisfaction_bins!r}")
        self.satisfaction_bins = int(satisfaction_bins)
        _check_choice(modulation, MODULATION, "modulation")
        try:
            w = np.asarray(weights, dtype=np.float64).ravel()
        except (TypeError, ValueError):
            raise TypeError(f"weights must be three numbers b1, b2, b3, got {weights!r}") from None
        if w.size != 3 or not np.isfinite(w).all() or w.min() < 0 or not w.max() > 0:
            raise ValueError(f"weights must be three finite numbers b1, b2, b3 >= 0, not all 0, got {weights!r}")
        if w.max() > MAX_WEIGHT:  # the optimisers see only the weights' ratios
            raise ValueError(f"weights must be at most {MAX_WEIGHT:g} (the weighted terms would overflow float64); "
                             f"only their ratios matter, got {weights!r}")  # fmt: skip
        if not views:
            raise ValueError("views must hold at least one View")
        for name, v in (("width", width), ("height", height)):
            if not (is_int(v) and 1 <= v <= 1 << 15):
                raise ValueError(f"{name} (rays per view) must be an integer in [1, 32768], got {v!r}")
        if gaussians is not None and not (is_int(gaussians) and 1 <= gaussians <= 256):
            raise ValueError(f"gaussians must be an integer in [1, 256], got {gaussians!r}")
        self.volume, self.tf0, self.views = volume, tf, list(views)
        self.width, self.height = int(width), int(height)
        self.weights = tuple(float(v) for v in w)
        self.visibility, self.satisfaction, self.modulation = visibility, satisfaction, modulation
        self.settings, self.rays = settings, rays
        mix, widgets = tf.opacity, tf.widgets
        if gaussians is not None:
            mix = fit_gaussians(tf.opacity, gaussians)
        elif not isinstance(mix, GaussianMixture):
            if widgets is None:
                raise ValueError("tf: the opacity must be a Gaussian mixture (eq. 13); pass gaussians=N to fit one")
            mix = None  # the TF's 1D opacity stays as it is: only the widgets (and k) are optimised
        n = 0 if mix is None else mix.a.size
        if n == 0 and modulation == "per-gaussian":
            raise ValueError("modulation 'per-gaussian' needs a Gaussian mixture (this TF's 1D opacity is fixed)")
        self.layout = lay = Layout(n, modulation, widgets.n if widgets is not None else 0)
        k0 = tf.gradient_exponent
        k0 = float(k0) if isinstance(k0, int | float) else 0.0
        w = [] if widgets is None else [widgets.a, widgets.mx, widgets.mg, widgets.sx, widgets.sg]
        g = [] if mix is None else [mix.a, mix.mu, mix.sigma]
        theta = np.concatenate([*g, np.full(lay.nk, k0), *w])
        self.lower, self.upper = lay.bounds()
        self.theta0 = np.clip(theta, self.lower, self.upper)

        self.free = np.ones(lay.size, bool)
        if freeze is None:
            freeze = ()
        elif isinstance(freeze, str):
            freeze = (freeze,)
        elif not hasattr(freeze, "__iter__"):
            raise TypeError(f"freeze must be a parameter spec or a sequence of them, got {type(freeze).__name__}")
        for spec in freeze:
            self.free[lay.select(spec, "freeze")] = False
        if not self.free.any():
            raise ValueError("freeze: every parameter is frozen; nothing to optimise")
        self.box_lo, self.box_hi = np.full(lay.size, -np.inf), np.full(lay.size, np.inf)
        if boxes is not None and not isinstance(boxes, dict):
            raise TypeError(f"boxes must be a dict {{parameter spec: (lo, hi)}}, got {type(boxes).__name__}")
        for spec, rng in (boxes or {}).items():
            try:
                lo, hi = (float(v) for v in rng)
            except (TypeError, ValueError):
                raise ValueError(f"boxes: box {spec!r} must be (lo, hi), got {rng!r}") from None
            idx = lay.select(spec, "boxes")
            if not (lo <= hi) or hi < self.lower[idx].max() or lo > self.upper[idx].min():
                raise ValueError(
                    f"boxes: box {spec!r} = [{lo:g}, {hi:g}] is infeasible: need lo <= hi inside the parameter's "
                    f"bounds [{self.lower[idx].max():g}, {self.upper[idx].min():g}]"
                )
            self.box_lo[idx], self.box_hi[idx] = lo, hi

        self.importance = None if self.target is not None else importance_table(volume, tf, importance)
        self._setup_device(device)
        self._setup_satisfaction()
        self.evaluations = 0
        self.grad_evaluations = 0

    # --- set-up ------------------------------------------------------------------------------------------------

    def _setup_device(self, device):
        dev = self.device = resolve_device(device)
        volume, tf, lay = self.volume, self.tf0, self.layout
        vol = self.classified = classified(volume, tf)
        res = self.res = volume_resources(volume, dev)
        spacing = np.asarray(volume.spacing)
        self.unit = tf.unit_distance if tf.unit_distance is not None else float(spacing.min())
        self.ds = step_world(volume, self.settings)
        t2 = tf.opacity_2d
        needs_gmag = lay.nk or t2 is not None  # the kernels read g / g_max
        self.gmax = res.gradient_max if needs_gmag else 1.0
        n_rays = len(self.views) * self.width * self.height
        self.workers = cpu_workers(dev, n_rays)
        n_rep = CUDA_REPLICAS if dev.is_cuda else 1
        rows = n_rep if dev.is_cuda else self.workers
        p = self.params = mk.MarchParams()
        set_geometry(p, volume)
        p.value_lo, p.value_scale = vol.value_range[0], vol.value_scale
        p.gmag_scale = 1.0 / (self.gmax * res.gradient_scale)
        p.ds, p.inv_unit = self.ds, 1.0 / self.unit
        p.ert, p.max_steps = self.settings.early_termination, MAX_STEPS
        p.width, p.height = self.width, self.height
        p.n_rep = n_rep
        self._views = view_table(self.views, volume, dev, camera=self.rays == "camera")
        self._worker = worker_params(p, n_rays, self.workers, dev.is_cuda)
        n_max = max(8, 1 << (lay.n - 1).bit_length())
        kmode = {"none": ak.K_NONE, "global": ak.K_GLOBAL, "per-gaussian": ak.K_PER_GAUSSIAN}[lay.modulation]
        vmode = ak.VIS_TRANSMITTANCE if self.visibility == "transmittance" else ak.VIS_CONTRIBUTION
        target = self.target is not None
        self.flags = ak.AdjointFlags(vol_dtype=res.array.dtype, modulation=kmode, visibility=vmode, n_max=n_max,
                                     target=target, rays=RAYS[self.rays], tf_2d=t2 is not None,
                                     widgets=lay.nw > 0, skip=self.settings.skip_empty)  # fmt: skip
        self._kernels = {}
        nb = self.target.size if target else 0
        self._node_col = ak.COL_PARAMS + lay.size + nb
        fixed_1d = lay.n == 0  # the TF's own opacity, from the node table
        n_nodes = 0 if self.settings.tf_eval == "analytic" and not fixed_1d else self.settings.table_size
        self.n_cols = self._node_col + n_nodes
        self._vh_cols = slice(ak.COL_PARAMS + lay.size, self._node_col)
        self._nodes = wp.zeros(n_nodes, dtype=float, device=dev) if n_nodes else _dummy(dev, float)
        if fixed_1d:
            self._nodes.assign(tf.table(n_nodes))
        self._node_err = wp.zeros(2, dtype=float, device=dev)
        self._model = n_nodes > 0  # the opacity model of the last launch: the table (True) or analytic
        self._acc = wp.zeros((rows, self.n_cols), dtype=wp.float64, device=dev)
        self._sum = wp.zeros(self.n_cols, dtype=wp.float64, device=dev)
        # target: pass 1 reads a zero per-bin table (its energy column is unused), the gradient launch -dE/dV
        table = np.zeros(nb) if target else self.importance
        self._importance = wp.array(table.astype(np.float32), dtype=float, device=dev)
        self._ray_state = wp.zeros(n_rays, dtype=wp.vec2, device=dev) if target else _dummy(dev, wp.vec2)
        self._gmag = res.gradient_magnitude if needs_gmag else _dummy(dev, float, 3)
        self._tf2d = _dummy(dev, float, 2) if t2 is None else wp.array(tf.table_2d().astype(np.float32), device=dev)
        self._widget_key = None  # the widget parameters the node table in self._tf2d holds
        if lay.nw:  # the widgets' node table is refilled at every theta; dE/dM at its nodes, rows as self._acc
            n2 = WIDGET_TABLE[0] * WIDGET_TABLE[1]
            self._node2d = wp.zeros((CUDA_NODE2D_ROWS if dev.is_cuda else rows, n2), dtype=wp.float64, device=dev)
            self._node2d_sum = wp.zeros(n2, dtype=wp.float64, device=dev)
        else:
            self._node2d = _dummy(dev, wp.float64, 2)
        self._array = res.array
        self._norm_d = self._norm_rays = 1.0
        self._setup_bricks()
        if target:
            return
        # the normalisation: the energy terms of a transparent TF (one launch, no early termination can happen)
        zero = self.theta0.copy()
        zero[lay.group("a")] = zero[lay.group("wa")] = 0.0
        raw = self._launch(zero, want_grad=False)
        self._norm_d = raw[ak.COL_NORM] if raw[ak.COL_NORM] > 0 else 1.0
        self._norm_rays = raw[ak.COL_RAYS] if raw[ak.COL_RAYS] > 0 else 1.0
        if not raw[ak.COL_NORM] > 0:
            raise ValueError(f"{NOTHING_SEEN}: check the importance, the camera (or views) and the rays")

    def _setup_bricks(self):
        """The bricks' value ranges in x and where the importance is non-zero (fixed), for `_brick_mask`; with
        ``settings.skip_empty`` off the kernel tests no brick and reads a dummy mask."""
        dev = self.device
        if not self.settings.skip_empty:
            self._mask = _dummy(dev, wp.uint8, 3)
            return
        brick_lo, brick_hi = brick_x_ranges(self.res.brick_ranges, self.classified)
        self._brick_x = wp.array(np.stack([brick_lo, brick_hi], axis=-1).astype(np.float32), dtype=wp.vec2, device=dev)
        self._mask_key = None
        self._mask = wp.empty(brick_lo.shape, dtype=wp.uint8, device=dev)
        if self.target is not None:  # a sample outside every Gaussian's reach has alpha = 0: no VH mass, no derivative
            self._w_bricks = wp.zeros(brick_lo.shape, dtype=wp.uint8, device=dev)
            return
        m = IMPORTANCE_SIZE - 1
        cnt = np.concatenate([[0], np.cumsum(self.importance > 0)])
        i_lo = np.clip(np.floor(brick_lo * m).astype(np.int64), 0, m)
        i_hi = np.clip(np.ceil(brick_hi * m).astype(np.int64), 0, m)
        self._w_bricks = wp.array((cnt[i_hi + 1] - cnt[i_lo] > 0).astype(np.uint8), dtype=wp.uint8, device=dev)

    def _setup_satisfaction(self):
        """E_S's quadrature: one point per occupied (value[, gradient]) bin. "data": at the mean of the bin's
        voxels, weighted by their count, against the mean of ``A0`` over them, plus the constant spread of ``A0``
        within the bins, so E_S equals the voxel mean of eq. 9 exactly wherever the fitted TF is linear within
        a bin (``A0``'s own corners and steps cost nothing); "uniform": at the bin centres."""
        lay = self.layout
        nb = self.satisfaction_bins
        gb = SATISFACTION_GRADIENT_BINS if (lay.nk or self.tf0.uses_gradient) else 0
        if lay.nw:
            gb = SATISFACTION_WIDGET_GRADIENT_BINS
        self._s_offset = 0.0
        if self.satisfaction == "data":
            gmag = self.res.gradient_magnitude if gb else None  # gb > 0 whenever A0 depends on g
            gtop = self.res.gradient_max * self.res.gradient_scale if gb else 1.0  # the device's units
            h, xx, gg, a0, a0_sq = voxel_bins(self.classified, self.tf0, self.res.array, gmag, nb, gb, gtop)
        else:
            x = (np.arange(nb) + 0.5) / nb
            if gb:
                xx, gg = np.meshgrid(x, (np.arange(gb) + 0.5) / gb, indexing="ij")
            else:
                xx, gg = x, None
            h = np.ones(xx.shape)
            a0 = self.tf0.opacity_at(xx, gg if self.tf0.uses_gradient else None)
            a0_sq = None
        keep = h > 0
        self._sx = xx[keep]
        self._sg = gg[keep] if gg is not None else None
        self._sw = h[keep] / h.sum()
        self._sa0 = a0[keep]
        if a0_sq is not None:  # mean(A0^2) - sum_b w_b mean_b(A0)^2 >= 0
            self._s_offset = max(float(a0_sq) - float((self._sw * self._sa0**2).sum()), 0.0)

    # --- evaluation --------------------------------------------------------------------------------------------

    def _gauss(self, theta: np.ndarray) -> wp.array:
        n = self.layout.n
        a, mu, sig = theta[:n], theta[n : 2 * n], theta[2 * n : 3 * n]
        return wp.array(np.stack([a, mu, 1.0 / sig], axis=1).astype(np.float32), dtype=wp.vec3, device=self.device)

    def _fill_table(self, theta: np.ndarray, gauss: wp.array) -> bool | None:
        """Fill the node table at theta. Returns whether this evaluation uses it where that is settled, or None
        where the table's error, checked on the device (launched here, read by `_table_accurate`), decides."""
        mode = self.settings.tf_eval
        if self.layout.n == 0:
            return True  # the TF's fixed opacity, tabulated once
        if mode == "analytic":
            return False
        n_nodes, dev, n = self._nodes.shape[0], self.device, self.layout.n
        if mode == "auto" and np.any((theta[:n] > 0) & (theta[2 * n : 3 * n] < 2.0 / (n_nodes - 1))):
            return False  # narrower than two cells: unresolved, as `table_error` (no table to fill)
        wp.launch(ak.node_table_kernel, dim=n_nodes, inputs=[gauss], outputs=[self._nodes], device=dev)
        if mode == "table":
            return True
        self._node_err.zero_()
        wp.launch(ak.node_error_kernel, dim=7 * (n_nodes - 1), inputs=[gauss, self._nodes], outputs=[self._node_err],
                  device=dev)  # fmt: skip
        return None

    def _table_accurate(self) -> bool:
        """The device check of `_fill_table`: the table's error within ``TABLE_RTOL`` of its peak (sync point)."""
        err, peak = (float(v) for v in self._node_err.numpy())
        return not peak > 0 or err <= TABLE_RTOL * peak

    def uses_table(self, theta: np.ndarray) -> bool:
        """Whether the energy at theta looks the mixture up in the node table (see ``settings``)."""
        theta = np.asarray(theta, dtype=np.float64)
        settled = self._fill_table(theta, self._gauss(theta))
        return self._table_accurate() if settled is None else settled

    def _brick_mask(self, theta: np.ndarray, table: bool, gauss: wp.array) -> wp.array:
        """The bricks the adjoint marches: those with important values or within some Gaussian's (or, with
        widgets, some widget's) reach in x (its amplitude may grow from 0), made on the device when the centres or
        widths change; a dummy where ``settings.skip_empty`` is off (the kernel then tests no brick)."""
        if not self.flags.skip:
            return self._mask
        lay = self.layout
        n = lay.n
        if lay.nw:  # A = S M is 0 outside the widgets' reach in x (the node table spreads it by one cell)
            wa, wx, wsx = (theta[lay.group(g)] for g in ("wa", "wx", "wsx"))
            key = (np.concatenate([wx, wsx]).tobytes(), "widgets")
            pad = 1.0 / (WIDGET_TABLE[0] - 1)
        else:
            key = (theta[n : 3 * n].tobytes(), table)
            pad = 1.0 / (self.settings.table_size - 1) if table else 0.0  # a table spreads S by one cell
        if key != self._mask_key:
            if lay.nw:  # the widgets' x axis as (a, mu, 1 / sigma), the kernel's Gaussian layout
                gauss = wp.array(np.stack([wa, wx, 1.0 / wsx], axis=1).astype(np.float32), dtype=wp.vec3,
                                 device=self.device)  # fmt: skip
            wp.launch(ak.support_mask_kernel, dim=self._mask.shape,
                      inputs=[self._brick_x, self._w_bricks, gauss, GAUSS_CUTOFF_SIGMAS * (1.0 + SUPPORT_PAD), pad],
                      outputs=[self._mask], device=self.device)  # fmt: skip
            self._mask_key = key
        return self._mask

    def _launch(self, theta: np.ndarray, want_grad: bool, table: wp.array | None = None,
                passes: int | None = None, meanwhile: Callable[[], None] | None = None) -> np.ndarray:  # fmt: skip
        """Raw sums of the adjoint kernel at theta (float64, columns as `warpvh.kernels.adjoint`); ``table``
        replaces the importance table, ``passes`` the passes that ``want_grad`` implies; ``meanwhile`` runs on the
        host while the device marches.

        Under "auto" the march does not wait for the table's error check: it takes the model of the last launch
        and marches again with the other one in the rare case that the check (read with the results) disagrees.
        A PASS_2 launch takes the model of the PASS_1 launch before it."""
        lay, dev = self.layout, self.device
        n = lay.n
        gauss = self._gauss(theta)
        if lay.nk == n and lay.modulation == "per-gaussian":
            kx, ky, order = _knots(theta, lay)
            knots = [wp.array(kx.astype(np.float32), dtype=float, device=dev),
                     wp.array(ky.astype(np.float32), dtype=float, device=dev),
                     wp.array(order.astype(np.int32), dtype=int, device=dev)]  # fmt: skip
        else:
            knots = [_dummy(dev, float), _dummy(dev, float), _dummy(dev, int)]
        q = ak.AdjointParams()
        q.n_gauss = n
        q.passes = (ak.PASS_BOTH if want_grad else ak.PASS_1) if passes is None else passes
        q.node_col = self._node_col
        q.vh_col = self._vh_cols.start
        k_global = float(theta[3 * n]) if lay.nk == 1 else 0.0
        if q.passes == ak.PASS_2:  # the model and node table of the PASS_1 launch at this theta
            settled = self._model
        else:
            settled = self._fill_table(theta, gauss)
        importance = self._importance if table is None else table
        if lay.nw:
            widgets = lay.widgets(theta)
            key = theta[lay.group("wa").start : lay.group("wsg").stop].tobytes()
            if key != self._widget_key:  # the PASS_2 launch of a target gradient reuses pass 1's table
                self._tf2d.assign(widgets.nodes().astype(np.float32))
                self._widget_key = key

        def march(use_table: bool, host_work: Callable[[], None] | None) -> np.ndarray:
            kernel = self._kernel(use_table)
            mask = self._brick_mask(theta, use_table, gauss)
            self._acc.zero_()
            if lay.nw:
                self._node2d.zero_()
            inputs_tail = [self._array, self._gmag, mask, gauss, self._nodes, self._tf2d, importance, *knots,
                           self._ray_state]  # fmt: skip

            def run(wk: int):
                pw, count = self._worker[wk]
                pw.k_global = k_global
                wp.launch(kernel, dim=count, inputs=[self._views, pw, q, *inputs_tail],
                          outputs=[self._acc, self._node2d], device=dev)  # fmt: skip

            _run_workers(run, self.workers)
            self._sum.zero_()
            add_rows(self._acc, self._sum)
            if use_table and n and q.passes != ak.PASS_1:  # dE/dS at the nodes -> dE/d(a, mu, sigma)
                chunks = -(-self._nodes.shape[0] // NODE_CHUNK)
                wp.launch(ak.node_grad_kernel, dim=(n, chunks),
                          inputs=[gauss, self._nodes, self._node_col, NODE_CHUNK], outputs=[self._sum],
                          device=dev)  # fmt: skip
            if lay.nw and q.passes != ak.PASS_1:
                self._node2d_sum.zero_()
                add_rows(self._node2d, self._node2d_sum)
            if host_work is not None:
                host_work()
            widget_grad = lay.nw and q.passes != ak.PASS_1
            raw, d_nodes = read_back(self._sum, self._node2d_sum if widget_grad else None)  # sync point
            raw = raw.copy()  # (the CPU's is a view of the device array)
            if widget_grad:  # dE/dM at the nodes -> dE/d(widgets)
                d_nodes = d_nodes.reshape(WIDGET_TABLE)
                for name, d in zip(WIDGET_GROUPS, widget_chain_rule(widgets, d_nodes)):
                    sl = lay.group(name)
                    raw[ak.COL_PARAMS + sl.start : ak.COL_PARAMS + sl.stop] += d
            return raw

        self._model = self._model if settled is None else settled
        raw = march(self._model, meanwhile)
        if settled is None and self._table_accurate() != self._model:
            self._model = not self._model
            raw = march(self._model, None)
        return raw

    def _kernel(self, table: bool):
        """The adjoint kernel of this problem, analytic or with the node table (loaded on first use, before any
        worker thread launches it)."""
        if table not in self._kernels:
            kernel = self._kernels[table] = ak.adjoint_kernel(replace(self.flags, table=table))
            wp.load_module(kernel.module, device=self.device)
        return self._kernels[table]

    def vh(self, theta: np.ndarray) -> np.ndarray:
        """The raw VH over the target's bins at theta (float64, summed over the views; one launch, pass 1 only)."""
        if self.target is None:
            raise ValueError("vh needs visibility 'target' (the per-bin VH is computed for the target term only)")
        return self._launch(np.asarray(theta, dtype=np.float64), False)[self._vh_cols].copy()

    def visibility_term(self, theta: np.ndarray, grad: bool = True,
                        meanwhile: Callable[[], None] | None = None) -> tuple[float, np.ndarray | None]:  # fmt: skip
        """E_V and its gradient (full layout) at theta; ``meanwhile`` runs on the host during the first march."""
        if self.target is not None:
            return self._target_term(theta, grad, meanwhile)
        raw = self._launch(theta, grad, meanwhile=meanwhile)
        norm = self._norm_d if self.visibility == "transmittance" else self._norm_rays
        g = raw[ak.COL_PARAMS : ak.COL_PARAMS + self.layout.size] / norm if grad else None
        return float(raw[ak.COL_ENERGY] / norm), g

    def _target_term(self, theta: np.ndarray, grad: bool, meanwhile: Callable[[], None] | None = None):
        """KL(q || p) from pass 1's VH; its gradient by pass 2 alone with the per-bin weights w = -dKL/dV."""
        raw = self._launch(theta, False, meanwhile=meanwhile)
        e, g_vh = kl_divergence(raw[self._vh_cols], self.target, TARGET_EPS, grad)
        if not grad:
            return e, None
        scale = float(np.abs(g_vh).max())  # the kernel sees weights in [-1, 1] (float32 range), scaled back here
        if not scale > 0:
            return e, np.zeros(self.layout.size)
        table = wp.array((-g_vh / scale).astype(np.float32), dtype=float, device=self.device)
        raw = self._launch(theta, True, table, ak.PASS_2)  # pass 2 alone, from the ray state pass 1 left
        return e, raw[ak.COL_PARAMS : ak.COL_PARAMS + self.layout.size] * scale

    def _quadrature_model(self, theta: np.ndarray, jac: bool = False):
        """`model` (and with ``jac`` its Jacobian) at E_S's quadrature points, the user TF's 2D table included."""
        return model(theta, self.layout, self._sx, self._sg, jac=jac, tf0=self.tf0)

    def satisfaction_term(self, theta: np.ndarray, grad: bool = True):
        """E_S and its gradient (host, float64)."""
        A, J = self._quadrature_model(theta, jac=True) if grad else (self._quadrature_model(theta), None)
        r = A - self._sa0
        e = float((self._sw * r * r).sum()) + self._s_offset
        return e, (2.0 * (self._sw * r) @ J if grad else None)

    def important_opacity(self, theta: np.ndarray) -> float | None:
        """Mean of ``w(x) A(x; theta)`` over E_S's quadrature (the voxels with "data"; None with "target"), the
        opacity the important values keep. Against its value at ``theta0`` it shows a TF that the transmittance
        form of E_V (which rewards any transparency in front of a sample, its own included) has made
        transparent everywhere."""
        if self.importance is None:
            return None
        w = np.interp(self._sx, np.linspace(0.0, 1.0, self.importance.size), self.importance)
        return float((self._sw * w * self._quadrature_model(np.asarray(theta, np.float64))).sum())

    def context_term(self, theta: np.ndarray, grad: bool = True):
        """E_C and its gradient."""
        below = np.where(theta < self.box_lo, self.box_lo - theta, 0.0)
        above = np.where(theta > self.box_hi, theta - self.box_hi, 0.0)
        return float((below**2).sum() + (above**2).sum()), (2.0 * (above - below) if grad else None)

    def __call__(self, theta: np.ndarray, grad: bool = True) -> tuple[float, np.ndarray | None, Parts]:
        """E, dE/dtheta (full layout, frozen entries zeroed; None without ``grad``) and the parts."""
        theta = np.asarray(theta, dtype=np.float64)
        b1, b2, b3 = self.weights
        host = {}

        def host_terms():  # E_S and E_C, on the host while the device marches E_V
            host["s"] = self.satisfaction_term(theta, grad) if b1 else (0.0, None)
            host["c"] = self.context_term(theta, grad)

        if b2:
            ev, gv = self.visibility_term(theta, grad, meanwhile=host_terms)
        else:
            host_terms()
            ev, gv = 0.0, None
        (es, gs), (ec, gc) = host["s"], host["c"]
        total = b1 * es + b2 * ev + b3 * ec
        self.evaluations += 1
        g = None
        if grad:
            self.grad_evaluations += 1
            g = np.zeros(self.layout.size)
            for b, gi in ((b1, gs), (b2, gv), (b3, gc)):
                if b and gi is not None:
                    g += b * gi
            g[~self.free] = 0.0
        return total, g, Parts(total, es, ev, ec)

    # --- results -------------------------------------------------------------------------------------------------

    def to_tf(self, theta: np.ndarray, name: str | None = None) -> TransferFunction:
        """The TF of theta (colour, unit distance and value range of the user's TF)."""
        lay = self.layout
        n = lay.n
        th = np.clip(np.asarray(theta, np.float64), self.lower, self.upper)
        mix = GaussianMixture(th[:n], th[n : 2 * n], th[2 * n : 3 * n]) if n else self.tf0.opacity
        k = None
        if lay.nk == 1:
            k = float(th[3 * n])
        elif lay.nk:
            kx, ky, _ = _knots(th, lay)
            k = PiecewiseLinear(kx, ky, name="gradient_exponent", hi=K_MAX)
        t2 = lay.widgets(th) if lay.nw else self.tf0.opacity_2d
        return replace(self.tf0, opacity=mix, gradient_exponent=k, opacity_2d=t2,
                       name=name or f"{self.tf0.name}-optimized", _digest=[])  # fmt: skip

    def describe(self) -> dict:
        d = {"weights": list(self.weights), "visibility": self.visibility, "satisfaction": self.satisfaction,
             "satisfaction_bins": self.satisfaction_bins,
             "modulation": self.modulation, "gaussians": self.layout.n, "widgets_2d": self.layout.nw,
             "parameters": self.layout.size,
             "free": int(self.free.sum()), "views": len(self.views), "rays": [self.width, self.height],
             "ray_kind": self.rays, "step": self.settings.step, "tf_eval": self.settings.tf_eval,
             "table_size": self.settings.table_size, "early_termination": self.settings.early_termination,
             "skip_empty": self.settings.skip_empty, "steps_capped": steps_capped(self.volume, self.settings),
             "device": str(self.device)}  # fmt: skip
        if self.target is not None:
            d["target"] = {"bins": int(self.target.size), "eps": TARGET_EPS, "q": self.target.tolist()}
        return d


def widget_chain_rule(w: Widgets2D, d_nodes: np.ndarray) -> tuple[np.ndarray, ...]:
    """dE/d(a, mx, mg, sx, sg) of the widgets from dE/d(node sums) on the `WIDGET_TABLE` grid (float64): the node
    sums are separable, ``sum_j a_j Gx_j(x_i) Gg_j(g_k)``, so each is two small matrix products."""
    gx, zx = Widgets2D.factors(np.linspace(0.0, 1.0, d_nodes.shape[0]), w.mx, w.sx)
    gg, zg = Widgets2D.factors(np.linspace(0.0, 1.0, d_nodes.shape[1]), w.mg, w.sg)
    p0, p1, p2 = (d_nodes @ (gg * f) for f in (1.0, zg / w.sg, zg * zg / w.sg))  # (nx, nw) each
    d_a = (gx * p0).sum(axis=0)
    return (d_a, w.a * (gx * zx / w.sx * p0).sum(axis=0), w.a * (gx * p1).sum(axis=0),
            w.a * (gx * zx * zx / w.sx * p0).sum(axis=0), w.a * (gx * p2).sum(axis=0))  # fmt: skip


#: Largest span of an integer volume's stored values for which `voxel_bins` looks A0's 1D part up per stored value.
VALUE_LUT_MAX = 1 << 20


def voxel_bins(vol: Volume, tf0: TransferFunction, values: wp.array, gmag: wp.array | None, nb: int, gb: int,
               gmax: float):  # fmt: skip
    """Per value bin (x value x gradient bin with ``gb``): the voxel count, the mean x (and g / g_max, clipped to
    1) of its voxels and the mean of ``A0`` over them (nan where empty), and the mean of ``A0^2`` over all voxels.
    In float64 on the device (`warpvh.histogram.voxel_pass`; arguments as there). ``gmag`` and ``gb`` > 0 are
    needed where A0 depends on the gradient."""
    dev = values.device
    k, o, t2 = tf0.gradient_exponent, tf0.opacity, tf0.opacity_2d
    mod = vk.K_NONE if k is None else vk.K_PIECEWISE if isinstance(k, PiecewiseLinear) else vk.K_GLOBAL
    two_d = vk.TWO_D_NONE if t2 is None else vk.TWO_D_WIDGETS if isinstance(t2, Widgets2D) else vk.TWO_D_TABLE
    flags = vk.VoxelFlags(vol_dtype=values.dtype, a0=True, two_d=two_d, modulation=mod, gradient_bins=gb > 0,
                          opacity=vk.A1_PIECEWISE if isinstance(o, PiecewiseLinear) else vk.A1_GAUSSIANS)  # fmt: skip
    if flags.needs_gmag and (gmag is None or not gb):
        raise ValueError("voxel_bins: A0 depends on the gradient magnitude: gb > 0 and gmag are needed")

    f64 = wp.float64

    def arr(a):  # float64 rows on the device, or a dummy where the variant reads none
        return _dummy(dev, f64, 2) if a is None else wp.array(np.asarray(a, np.float64), dtype=f64, device=dev)

    data = vol.data
    lut, v0 = None, 0
    if data.dtype.kind in "iu":
        v0, v1 = (int(v) for v in vol.data_range)  # the stored values span (found when the volume was made)
        if v1 - v0 < VALUE_LUT_MAX:  # the same float64 numbers as per voxel, once per stored value
            x = vol.normalized(np.arange(v0, v1 + 1))
            lut = np.stack([o(x), k(x) if mod == vk.K_PIECEWISE else np.zeros_like(x)], axis=1)
            flags = replace(flags, opacity=vk.A1_LUT)
    cut = GAUSS_CUTOFF_SIGMAS

    def padded(rows):  # to a power of two (>= 4) of a = 0 rows: few kernel variants, each loop unrolled
        return np.concatenate([rows, np.zeros((max(4, 1 << (len(rows) - 1).bit_length()) - len(rows), rows.shape[1]))])

    gauss = widgets = None
    if flags.opacity == vk.A1_GAUSSIANS:
        gauss = padded(np.stack([o.a, o.mu, 1.0 / o.sigma, cut * o.sigma], axis=1))
    if two_d == vk.TWO_D_WIDGETS:
        widgets = padded(np.stack([t2.a, t2.mx, t2.mg, 1.0 / t2.sx, 1.0 / t2.sg, cut * t2.sx, cut * t2.sg], axis=1))
    flags = replace(
        flags, n_gaussians=len(gauss) if gauss is not None else 0, n_widgets=len(widgets) if widgets is not None else 0
    )
    tf_inputs = [
        v0, arr(lut),
        arr(np.stack([o.xs, o.ys]) if flags.opacity == vk.A1_PIECEWISE else None),
        arr(np.stack([k.xs, k.ys]) if mod == vk.K_PIECEWISE and lut is None else None),
        float(k) if mod == vk.K_GLOBAL else 0.0,
        arr(t2 if two_d == vk.TWO_D_TABLE else None),
        arr(gauss), arr(widgets),
    ]  # fmt: skip
    sums = voxel_pass(flags, vol, values, gmag, nb, gb, gmax, tf_inputs)
    h, shape = sums[:, 0], ((nb, gb) if gb else (nb,))

    def mean(c):
        with np.errstate(invalid="ignore", divide="ignore"):
            return (sums[:, c] / h).reshape(shape)

    return h.reshape(shape), mean(1), mean(3) if gb else None, mean(2), float(sums[:, 4].sum()) / data.size


def _check_choice(value, choices, name):
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")


def _run_workers(fn, workers: int):
    """Run ``fn(w)`` for every worker (threads on the CPU: Warp's CPU launch releases the GIL)."""
    if workers == 1:
        fn(0)
        return
    run_threads(fn, workers)


def _dummy(dev, dtype, ndim: int = 1):
    from warpvh._resources import dummy

    return dummy(dev, dtype, ndim)


# ----------------------------------------------------------------------------------------------------------------
# float64 reference


@dataclass(frozen=True)
class ReferenceSamples:
    """The samples of `reference_energy` (float64, independent of theta): one entry per view and step, the rays
    still marching, their value x, clipped g / g_max (None where the energy reads no gradient), segment length in
    unit distances and Jacobian weight (1 for camera rays)."""

    steps: list  # [(view index, ray indices, x, gn, rr, jw)]
    rays: int  # rays per view


def reference_samples(energy: VisibilityEnergy) -> ReferenceSamples:
    """Every ray sample of the views of ``energy`` (float64, no early termination), as the kernels place them."""
    from warpvh.reference import _trilinear, gradient, view_rays

    lay = energy.layout
    volume = energy.volume
    vol = energy.classified
    data = volume.data.astype(np.float64)
    gmag = np.linalg.norm(gradient(volume), axis=-1) if lay.nk or energy.tf0.opacity_2d is not None else None
    spacing = np.asarray(volume.spacing, np.float64)
    origin = np.asarray(volume.origin, np.float64)
    lo_b, hi_b = volume.box
    steps = []
    for iv, view in enumerate(energy.views):
        o, d, t0, t1, jac = view_rays(view, energy.rays, energy.width, energy.height, lo_b, hi_b)
        length = t1 - t0
        hit = length > 0
        n = np.where(hit, np.ceil(np.where(hit, length, 0) / energy.ds), 0).astype(np.int64)
        for k in range(int(n.max()) if n.size else 0):
            r = np.nonzero(k < n)[0]
            ta = t0[r] + k * energy.ds
            seg = np.minimum(energy.ds, t1[r] - ta)
            tm = ta + 0.5 * seg
            f = (o[r] + tm[:, None] * d[r] - origin) / spacing
            x = np.clip((_trilinear(data, f) - vol.value_range[0]) * vol.value_scale, 0.0, 1.0)
            gn = np.clip(_trilinear(gmag, f) / energy.gmax, 0.0, 1.0) if gmag is not None else None
            jw = np.ones(r.size)
            if energy.rays != "camera":
                rho = 1.0 - tm / view.half_width  # r / R
                jw = jac[r] * rho * rho if energy.rays == "spherical" else rho
            steps.append((iv, r, x, gn, seg / energy.unit, jw))
    return ReferenceSamples(steps, energy.width * energy.height)


def reference_energy(energy: VisibilityEnergy, theta: np.ndarray, samples: ReferenceSamples | None = None) -> Parts:
    """An independent float64 NumPy evaluation of the energy of ``energy`` at theta (no early termination).

    Samples, trilinear values, gradient magnitudes, the importance table, value bins, radial rays and their
    Jacobian follow the kernels' conventions; nothing is shared with them. Slow: for tiny scenes in tests.
    ``samples``: `reference_samples` of ``energy`` (made here if not given; reuse them across thetas).
    """
    theta = np.asarray(theta, dtype=np.float64)
    samples = reference_samples(energy) if samples is None else samples
    lay = energy.layout
    table_x = np.linspace(0.0, 1.0, IMPORTANCE_SIZE)
    table = energy.settings.table_size if energy.uses_table(theta) else 0
    target = energy.visibility == "target"
    nb = energy.target.size if target else 0
    vh = np.zeros(nb)
    e_raw = 0.0
    T = np.ones((len(energy.views), samples.rays))
    for iv, r, x, gn, rr, jw in samples.steps:
        a = np.clip(model(theta, lay, x, gn, table=table, tf0=energy.tf0, widget_nodes=True), 0.0, _F32_ALPHA_MAX)
        lt = rr * np.log1p(-a)
        Tr = T[iv, r]
        if target:
            b = np.minimum((x * nb).astype(np.int64), nb - 1)
            np.add.at(vh, b, jw * Tr * -np.expm1(lt))
        else:
            w = np.interp(x, table_x, energy.importance) * jw
            if energy.visibility == "transmittance":
                e_raw -= float((w * rr * Tr).sum())
            else:
                e_raw -= float((w * Tr * -np.expm1(lt)).sum())
        T[iv, r] = Tr * np.exp(lt)
    if target:  # KL(q || p), p = (V / S + eps) / (1 + nb eps), V / S = 0 for S = 0
        q, eps, total = energy.target, TARGET_EPS, vh.sum()
        pn = (vh / total if total > 0 else np.zeros(nb)) + eps
        pn /= 1.0 + nb * eps
        ev = float(sum(qb * np.log(qb / pb) for qb, pb in zip(q, pn) if qb > 0))
    else:
        ev = e_raw / (energy._norm_d if energy.visibility == "transmittance" else energy._norm_rays)
    es, _ = energy.satisfaction_term(theta, grad=False)
    ec, _ = energy.context_term(theta, grad=False)
    b1, b2, b3 = energy.weights
    return Parts(b1 * es + b2 * ev + b3 * ec, es, ev, ec)
