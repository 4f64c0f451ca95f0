"""Transfer functions over the classification value x in [0, 1] (and gradient magnitude).

A `TransferFunction` maps a sample to opacity per unit distance and colour:

    A(x, g) = clip(opacity(x), 0, 1) * M(x, g) * (g / g_max) ** k(x)

with ``opacity`` a `PiecewiseLinear` or `GaussianMixture`, ``M`` an optional 2D term over (x, g / g_max) and ``k``
the gradient-modulation exponent, global or piecewise linear in x (section 4.5 of the paper). ``M`` is a table
(bilinear, values in [0, 1]) or `Widgets2D`, 2D Gaussian widgets whose sum is clipped to 1; the kernels look
widgets up in a table of ``WIDGET_TABLE`` nodes (see `TransferFunction.table_2d`). ``x`` is the data value
mapped to [0, 1] by the value range (the TF's own ``value_range`` in data units if it has one, else the volume's).
"""

from __future__ import annotations

import hashlib
import json
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from warpvh._checks import is_real
from warpvh.kernels.numerics import GAUSS_CUTOFF_SIGMAS

#: Smallest Gaussian width accepted (delta-like peaks narrower than this are not representable in float32).
SIGMA_MIN = 1e-6
#: Default resolution of tabulated TFs (8192: the optimiser's narrow late Gaussians, sigma ~0.006, stay within the
#: table tolerance); its error is reported by the benchmarks.
TABLE_SIZE = 8192
#: Largest |x| of a piecewise-linear point and largest |mu| or sigma of a Gaussian: the kernels evaluate them in
#: float32, where points +-3e38 apart had made the slope's denominator infinite (the analytic VH came out empty) and
#: a mu beyond float32 infinite (its Gaussian zero everywhere).
COORD_MAX = float(np.finfo(np.float32).max) / 4
#: A value range (a TF's, or a float32 volume's) with fewer float32 values across it than this (a window narrow for
#: its distance from 0, e.g. [1000, 1000.01] or 1e6 + [0, 1)) warns: the kernels classify and interpolate in
#: float32; 16 values per bin of a 256-bin histogram.
FLOAT32_MIN_LEVELS = 4096
#: Entries of the colour table that renders look the colour up in (unless evaluated analytically, see
#: `warpvh.MarchSettings.tf_eval`).
COLOR_TABLE_SIZE = 1024
#: Nodes (x, g / g_max) of the table that the kernels look 2D widgets up in; a widget narrower than two cells
#: (sigma_x < 2 / 511, sigma_g < 2 / 255) is unresolved (see `widget_table_error`).
WIDGET_TABLE = (512, 256)


def float32_range_problem(lo: float, hi: float) -> str | None:
    """Why the kernels' float32 classification, x = (v - lo) / (hi - lo), cannot hold the range [lo, hi]; or None."""
    with np.errstate(over="ignore"):
        lo32, hi32, width = np.float32(lo), np.float32(hi), np.float32(hi - lo)
        scale = np.float32(1.0 / (hi - lo)) if hi > lo else np.float32(0.0)
    if not (np.isfinite(lo32) and np.isfinite(hi32)):
        return "lies beyond float32 (+-3.4e38)"
    if not np.isfinite(width):
        return "is wider than float32 holds (3.4e38)"
    if hi > lo and not (hi32 > lo32 and np.isfinite(scale)):
        return "is too narrow for float32 to resolve"
    return None


def float32_levels(lo: float, hi: float) -> float:
    """How many float32 values lie in [lo, hi] (about: the width over the spacing of float32 at its larger end)."""
    return (hi - lo) / float(np.spacing(np.float32(max(abs(lo), abs(hi)))))


def read_only(arr) -> np.ndarray:
    """A read-only view (the array itself if it is one): TFs and volumes are immutable, since results are cached
    by their digest, made once."""
    arr = np.asarray(arr)
    if not arr.flags.writeable:
        return arr
    view = arr.view()
    view.flags.writeable = False
    return view


def _frozen_copy(arr) -> np.ndarray:
    """A read-only float64 copy: a TF's arrays never share memory with the caller's (a TF made from an array that
    the caller then changed in place had changed with it, under its old digest: the caches returned stale results)."""
    if isinstance(arr, np.ndarray) and arr.dtype == np.float64 and arr.flags.owndata and not arr.flags.writeable:
        return arr  # one of ours (a TF remade by `dataclasses.replace` keeps its arrays)
    out = np.array(arr, dtype=np.float64, copy=True)
    out.flags.writeable = False
    return out


def _plain(v) -> float:
    """A float for the JSON form, -0.0 as 0.0: equal TFs have one digest."""
    return float(v) + 0.0


class _ByValue:
    """Equality and hash by value (the JSON form, `to_dict`): the dataclass defaults compared NumPy arrays with ``==``
    (``tf == tf2`` raised "truth value of an array is ambiguous") and could not hash them."""

    def _key(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    def __eq__(self, other) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return self is other or self._key() == other._key()

    def __hash__(self) -> int:
        return hash((type(self).__name__, self._key()))


def _points(xs, ys, name: str, lo: float = 0.0, hi: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    xs = np.asarray(xs, dtype=np.float64).ravel()
    ys = np.asarray(ys, dtype=np.float64)
    if xs.size < 1 or ys.shape[0] != xs.size:
        raise ValueError(f"{name}: need matching, non-empty x and value lists, got {xs.size} and {ys.shape[0]}")
    if not (np.isfinite(xs).all() and np.isfinite(ys).all()):
        raise ValueError(f"{name}: points must be finite")
    if np.any(np.diff(xs) < 0):
        raise ValueError(f"{name}: x positions must be non-decreasing")
    if ys.min() < lo or ys.max() > hi:
        raise ValueError(f"{name}: values must lie in [{lo}, {hi}], got [{ys.min()}, {ys.max()}]")
    return xs, ys


@dataclass(frozen=True, eq=False)
class PiecewiseLinear(_ByValue):
    """Piecewise-linear function of x through ``(xs[i], ys[i])``, constant beyond the ends.

    Equal x positions make a step; at the step's x the function takes the last point's value (as ``np.interp``).
    """

    xs: np.ndarray
    ys: np.ndarray

    def __init__(self, xs: Sequence[float], ys: Sequence[float], name: str = "opacity", hi: float = 1.0):
        xs, ys = _points(xs, ys, name, hi=hi)
        if np.abs(xs).max() > COORD_MAX:
            raise ValueError(f"{name}: x positions must lie within +-{COORD_MAX:.3g} (the kernels' float32), got "
                             f"[{xs.min():g}, {xs.max():g}]")  # fmt: skip
        object.__setattr__(self, "xs", _frozen_copy(xs))
        object.__setattr__(self, "ys", _frozen_copy(ys))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return np.interp(np.asarray(x, dtype=np.float64), self.xs, self.ys)

    def interval_max(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Maximum over each interval [lo, hi] (arrays of the same shape)."""
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        out = np.maximum(self(lo), self(hi))
        inside = (self.xs[None, :] >= lo.ravel()[:, None]) & (self.xs[None, :] <= hi.ravel()[:, None])
        knot_max = np.where(inside, self.ys[None, :], 0.0).max(axis=1)
        return np.maximum(out, knot_max.reshape(lo.shape))

    def features(self) -> np.ndarray:
        """(n, 2) float64 x intervals of finite width on which the function is non-zero (peaks, boxes): runs of
        segments carrying some value, ended where it touches 0. A steep ramp up to a plateau is part of the plateau's
        run (samples that skip the ramp still see the plateau); runs reaching past an end are not features."""
        xs = np.concatenate([[-np.inf], self.xs, [np.inf]])  # constant beyond the ends
        ys = np.concatenate([self.ys[:1], self.ys, self.ys[-1:]])
        runs, start, end_y = [], None, 0.0
        for i in np.nonzero(np.diff(xs) > 0)[0]:  # segments (xs[i], xs[i + 1]) of positive width, steps between
            if start is not None and not (end_y > 0.0 and ys[i] > 0.0):  # the run ends at xs[i]
                runs.append((start, xs[i]))
                start = None
            if start is None and max(ys[i], ys[i + 1]) > 0.0:
                start = xs[i]
            end_y = ys[i + 1]
        return np.array([r for r in runs if np.isfinite(r[0])], dtype=np.float64).reshape(-1, 2)

    def to_dict(self) -> dict:
        return {"type": "piecewise", "points": [[_plain(x), _plain(y)] for x, y in zip(self.xs, self.ys)]}


def _cut_gaussian(x: np.ndarray, mu: float, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Where x is within ``GAUSS_CUTOFF_SIGMAS`` sigmas of mu (a mask over x), and ``exp(-z^2 / 2)`` there."""
    z = (x - mu) / sigma
    inside = np.abs(z) <= GAUSS_CUTOFF_SIGMAS
    zi = z[inside]
    return inside, np.exp(-0.5 * zi * zi)


@dataclass(frozen=True, eq=False)
class GaussianMixture(_ByValue):
    """Sum of Gaussians ``a_i exp(-(x - mu_i)^2 / (2 sigma_i^2))`` (eq. 13), clipped to [0, 1].

    Each term is exactly zero beyond ``GAUSS_CUTOFF_SIGMAS`` sigmas.
    """

    a: np.ndarray
    mu: np.ndarray
    sigma: np.ndarray

    def __init__(self, a: Sequence[float], mu: Sequence[float], sigma: Sequence[float]):
        a, mu, sigma = (np.asarray(v, dtype=np.float64).ravel() for v in (a, mu, sigma))
        if not (a.size == mu.size == sigma.size) or a.size == 0:
            raise ValueError(
                f"gaussians: a, mu, sigma must be non-empty and of equal length, got {a.size}, {mu.size}, {sigma.size}"
            )
        if not (np.isfinite(a).all() and np.isfinite(mu).all() and np.isfinite(sigma).all()):
            raise ValueError("gaussians: parameters must be finite")
        if a.min() < 0.0 or a.max() > 1.0:
            raise ValueError(f"gaussians: amplitudes must lie in [0, 1], got [{a.min()}, {a.max()}]")
        if sigma.min() < SIGMA_MIN:
            raise ValueError(f"gaussians: sigma must be >= {SIGMA_MIN}, got {sigma.min()}")
        if max(np.abs(mu).max(), sigma.max()) > COORD_MAX:
            raise ValueError(f"gaussians: |mu| and sigma must be <= {COORD_MAX:.3g} (the kernels' float32), got "
                             f"mu in [{mu.min():g}, {mu.max():g}], sigma up to {sigma.max():g}")  # fmt: skip
        object.__setattr__(self, "a", _frozen_copy(a))
        object.__setattr__(self, "mu", _frozen_copy(mu))
        object.__setattr__(self, "sigma", _frozen_copy(sigma))

    def terms(self, x: np.ndarray) -> np.ndarray:
        """Per-Gaussian values, shape ``x.shape + (n,)``."""
        z = (np.asarray(x, dtype=np.float64)[..., None] - self.mu) / self.sigma
        return np.where(np.abs(z) <= GAUSS_CUTOFF_SIGMAS, self.a * np.exp(-0.5 * z * z), 0.0)

    def total(self, x: np.ndarray) -> np.ndarray:
        """The sum before the clip, each term evaluated only inside its cut (per-voxel use: a narrow Gaussian
        costs one pass over x, not an exp per value)."""
        x = np.asarray(x, dtype=np.float64)
        out = np.zeros(x.shape)
        for a, mu, sigma in zip(self.a, self.mu, self.sigma):
            if a > 0.0:
                inside, g = _cut_gaussian(x, mu, sigma)
                out[inside] += a * g
        return out

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return np.clip(self.total(x), 0.0, 1.0)

    def interval_max(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Upper bound of the mixture over each interval [lo, hi] (sum of per-term maxima)."""
        lo, hi = np.asarray(lo, np.float64)[..., None], np.asarray(hi, np.float64)[..., None]
        nearest = np.clip(self.mu, lo, hi)
        z = np.abs(nearest - self.mu) / self.sigma
        peak = np.where(z <= GAUSS_CUTOFF_SIGMAS, self.a * np.exp(-0.5 * z * z), 0.0)
        return np.minimum(peak.sum(axis=-1), 1.0)

    def features(self) -> np.ndarray:
        """(n, 2) float64 x intervals mu -+ sigma of the Gaussians of non-zero amplitude whose cut reaches [0, 1]."""
        live = (self.a > 0.0) & (np.abs(np.clip(self.mu, 0.0, 1.0) - self.mu) <= GAUSS_CUTOFF_SIGMAS * self.sigma)
        return np.stack([self.mu[live] - self.sigma[live], self.mu[live] + self.sigma[live]], axis=1)

    def to_dict(self) -> dict:
        return {
            "type": "gaussians",
            "gaussians": [[_plain(a), _plain(m), _plain(s)] for a, m, s in zip(self.a, self.mu, self.sigma)],
        }


@dataclass(frozen=True, eq=False)
class Widgets2D(_ByValue):
    """2D Gaussian widgets over (x, gn), gn = g / g_max: ``M = min(sum_j a_j G(x; mx_j, sx_j) G(gn; mg_j, sg_j), 1)``,
    each factor exactly zero beyond ``GAUSS_CUTOFF_SIGMAS`` sigmas (a separable cut)."""

    a: np.ndarray
    mx: np.ndarray
    mg: np.ndarray
    sx: np.ndarray
    sg: np.ndarray

    def __init__(self, a, mx, mg, sx, sg):
        vals = [np.asarray(v, dtype=np.float64).ravel() for v in (a, mx, mg, sx, sg)]
        if len({v.size for v in vals}) != 1 or vals[0].size == 0:
            raise ValueError(f"widgets: a, mx, mg, sx, sg must be non-empty and of equal length, got "
                             f"{[v.size for v in vals]}")  # fmt: skip
        if not all(np.isfinite(v).all() for v in vals):
            raise ValueError("widgets: parameters must be finite")
        a, mx, mg, sx, sg = vals
        if a.min() < 0.0 or a.max() > 1.0:
            raise ValueError(f"widgets: amplitudes must lie in [0, 1], got [{a.min()}, {a.max()}]")
        if min(sx.min(), sg.min()) < SIGMA_MIN:
            raise ValueError(f"widgets: widths must be >= {SIGMA_MIN}, got {min(sx.min(), sg.min())}")
        for name, v in zip(("a", "mx", "mg", "sx", "sg"), vals):
            object.__setattr__(self, name, _frozen_copy(v))

    @property
    def n(self) -> int:
        return self.a.size

    @staticmethod
    def factors(x: np.ndarray, mu: np.ndarray, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-widget ``G`` and ``z = (x - mu) / sigma`` along one axis, shape ``x.shape + (n,)``."""
        z = (np.asarray(x, dtype=np.float64)[..., None] - mu) / sigma
        return np.where(np.abs(z) <= GAUSS_CUTOFF_SIGMAS, np.exp(-0.5 * z * z), 0.0), z

    def total(self, x: np.ndarray, g: np.ndarray) -> np.ndarray:
        """The sum before the clip (x and g broadcast), each widget evaluated only where its x factor is non-zero
        (per-voxel use: a widget narrow in x costs one pass over x, not an exp per voxel)."""
        x, g = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(g, dtype=np.float64))
        out = np.zeros(x.shape)
        for a, mx, mg, sx, sg in zip(self.a, self.mx, self.mg, self.sx, self.sg):
            if a > 0.0:
                inside, gx = _cut_gaussian(x, mx, sx)
                out[inside] += a * gx * self.factors(g[inside], mg, sg)[0][..., 0]
        return out

    def __call__(self, x: np.ndarray, g: np.ndarray) -> np.ndarray:
        return np.minimum(self.total(x, g), 1.0)

    def nodes(self, shape: tuple[int, int] = WIDGET_TABLE) -> np.ndarray:
        """The sum at the nodes x = i / (nx - 1), gn = j / (ng - 1), before the clip: the kernels interpolate and
        then clip (as the 1D opacity table), so where widgets overlap above 1 the kink is exact."""
        gx, _ = self.factors(np.linspace(0.0, 1.0, shape[0]), self.mx, self.sx)
        gg, _ = self.factors(np.linspace(0.0, 1.0, shape[1]), self.mg, self.sg)
        return (gx * self.a) @ gg.T

    def unresolved(self, shape: tuple[int, int] = WIDGET_TABLE) -> bool:
        """Whether a widget of non-zero amplitude is narrower than two cells of a node table of ``shape``."""
        return bool(np.any((self.a > 0) & ((self.sx < 2.0 / (shape[0] - 1)) | (self.sg < 2.0 / (shape[1] - 1)))))

    def to_dict(self) -> list:
        return [[_plain(v) for v in row] for row in zip(self.a, self.mx, self.mg, self.sx, self.sg)]


def widget_table_error(w: Widgets2D, shape: tuple[int, int] = WIDGET_TABLE) -> float:
    """Largest |bilinear lookup of `Widgets2D.nodes` - M| at the centre of every cell, where a smooth M's
    interpolation error peaks (inf where a widget of non-zero amplitude is narrower than two cells along an axis)."""
    if w.unresolved(shape):
        return np.inf
    hx, hg = 1.0 / (shape[0] - 1), 1.0 / (shape[1] - 1)
    x = (np.arange(shape[0] - 1) + 0.5) * hx
    g = (np.arange(shape[1] - 1) + 0.5) * hg
    xx, gg = np.meshgrid(x, g, indexing="ij")
    return float(np.abs(np.minimum(bilinear(w.nodes(shape), xx, gg), 1.0) - w(xx, gg)).max())


@dataclass(frozen=True, eq=False)
class ColorMap(_ByValue):
    """Piecewise-linear RGB colour over x; ``rgb`` has shape (n, 3) in [0, 1]."""

    xs: np.ndarray
    rgb: np.ndarray

    def __init__(self, xs: Sequence[float], rgb: Sequence[Sequence[float]]):
        rgb = np.asarray(rgb, dtype=np.float64)
        if rgb.ndim != 2 or rgb.shape[1] != 3:
            raise ValueError(f"color: rgb must have shape (n, 3), got {rgb.shape}")
        xs, rgb = _points(xs, rgb, "color")
        object.__setattr__(self, "xs", _frozen_copy(xs))
        object.__setattr__(self, "rgb", _frozen_copy(rgb))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        return np.stack([np.interp(x, self.xs, self.rgb[:, c]) for c in range(3)], axis=-1)

    def to_dict(self) -> dict:
        return {"points": [[_plain(x), *map(_plain, c)] for x, c in zip(self.xs, self.rgb)]}


WHITE = ColorMap([0.0, 1.0], [[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]])


@dataclass(frozen=True, eq=False)
class TransferFunction:
    """Opacity (per ``unit_distance``), colour and optional 2D / gradient-modulation terms.

    Args:
        opacity: `PiecewiseLinear` or `GaussianMixture` over x in [0, 1].
        color: `ColorMap` (default white).
        gradient_exponent: None (no modulation), a float ``k`` >= 0, or a `PiecewiseLinear` ``K(x)``
            (created with ``hi`` large enough for the exponents).
        opacity_2d: optional table of shape (nx, ng) in [0, 1] over x and g / g_max, or `Widgets2D`, multiplying the
            opacity.
        unit_distance: world distance the opacity refers to; None means the volume's smallest spacing.
        value_range: data values ``(lo, hi)`` that x = 0 and 1 stand for; None means the volume's.
        name: label.

    TFs are equal (and hash alike) where their `digest`s are: the same JSON form, names included.
    """

    opacity: PiecewiseLinear | GaussianMixture
    color: ColorMap = WHITE
    gradient_exponent: float | PiecewiseLinear | None = None
    opacity_2d: np.ndarray | Widgets2D | None = None
    unit_distance: float | None = None
    value_range: tuple[float, float] | None = None
    name: str = "tf"
    _digest: list = field(default_factory=list, compare=False, repr=False)

    def __post_init__(self):
        # a digest of its own: `dataclasses.replace` passes the list on, so the new TF had kept the old TF's digest and
        # every cache keyed by it (tables, brick masks, table errors) returned the old TF's results
        object.__setattr__(self, "_digest", [])
        if not isinstance(self.name, str):
            raise TypeError(f"name must be a string, got {type(self.name).__name__}")
        if not isinstance(self.opacity, PiecewiseLinear | GaussianMixture):
            raise TypeError(f"opacity must be PiecewiseLinear or GaussianMixture, got {type(self.opacity).__name__}")
        if not isinstance(self.color, ColorMap):
            raise TypeError(f"color must be a ColorMap, got {type(self.color).__name__}")
        k = self.gradient_exponent
        if k is not None and not isinstance(k, PiecewiseLinear):
            # NumPy numbers are numbers (np.float32(2) had been refused), booleans are not (True had been k = 1)
            if not is_real(k) or not np.isfinite(k) or k < 0:
                raise ValueError(f"gradient_exponent must be a finite number >= 0 or a PiecewiseLinear, got {k!r}")
            object.__setattr__(self, "gradient_exponent", _plain(k))
        if self.opacity_2d is not None and not isinstance(self.opacity_2d, Widgets2D):
            t = np.asarray(self.opacity_2d, dtype=np.float64)
            if t.ndim != 2 or min(t.shape) < 2 or not np.isfinite(t).all() or t.min() < 0 or t.max() > 1:
                raise ValueError("opacity_2d must be a finite 2D table of shape (>=2, >=2) with values in [0, 1]")
            object.__setattr__(self, "opacity_2d", _frozen_copy(t))
        u = self.unit_distance
        if u is not None:
            if not (is_real(u) and np.isfinite(u) and u > 0):
                raise ValueError(f"unit_distance must be a positive number, got {u!r}")
            object.__setattr__(self, "unit_distance", _plain(u))  # np.float32 had crashed the digest's json.dumps
        if self.value_range is not None:
            lo, hi = (float(v) for v in self.value_range)
            if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
                raise ValueError(f"value_range must be finite with lo < hi, got {self.value_range!r}")
            if problem := float32_range_problem(lo, hi):
                raise ValueError(f"value_range [{lo:g}, {hi:g}] {problem}")
            levels = float32_levels(lo, hi)
            if levels < FLOAT32_MIN_LEVELS:
                warnings.warn(f"value_range [{lo:.9g}, {hi:.9g}] holds only ~{levels:.0f} float32 values, in which "
                              f"the kernels classify and interpolate: x is resolved to ~1 / {levels:.0f} (subtract "
                              "an offset from the data and the range)", stacklevel=3)  # fmt: skip
            object.__setattr__(self, "value_range", (_plain(lo), _plain(hi)))

    @property
    def uses_gradient(self) -> bool:
        """Whether evaluating the opacity needs the gradient magnitude."""
        return self.gradient_exponent is not None or self.opacity_2d is not None

    def opacity_max_over_gradient(self, x: np.ndarray, n: int = 257) -> np.ndarray:
        """The largest opacity over g / g_max at each x (sampled at n points in [0, 1]): the 1D opacity where the
        TF has no 2D term."""
        x = np.asarray(x, dtype=np.float64)
        if self.opacity_2d is None:
            return self.opacity(x)
        xx, gg = np.meshgrid(x, np.linspace(0.0, 1.0, n), indexing="ij")
        return self.opacity_at(xx, gg).max(axis=1)

    def opacity_at(self, x: np.ndarray, g_norm: np.ndarray | None = None) -> np.ndarray:
        """Reference (float64) opacity per unit distance at x; ``g_norm`` = g / g_max in [0, 1]."""
        a = self.opacity(x)
        if not self.uses_gradient:
            return a
        if g_norm is None:
            raise ValueError("g_norm is required: this TF depends on the gradient magnitude")
        g = np.clip(np.asarray(g_norm, dtype=np.float64), 0.0, 1.0)
        if isinstance(self.opacity_2d, Widgets2D):
            a = a * self.opacity_2d(x, g)
        elif self.opacity_2d is not None:
            a = a * bilinear(self.opacity_2d, x, g)
        k = self.gradient_exponent
        if k is not None:
            kx = k(x) if isinstance(k, PiecewiseLinear) else float(k)
            with np.errstate(divide="ignore"):
                a = a * np.where(kx == 0, 1.0, np.power(g, kx))
        return a

    def table(self, n: int = TABLE_SIZE) -> np.ndarray:
        """Opacity sampled at n points x = i / (n - 1), float32, before a Gaussian mixture's clip to 1: a lookup
        interpolates and then clips (``min(lerp, 1)``), so where overlapping Gaussians pass 1 the kink is exact
        instead of an O(cell) error."""
        x = np.linspace(0.0, 1.0, n)
        o = self.opacity
        return (o.total(x) if isinstance(o, GaussianMixture) else o(x)).astype(np.float32)

    def features(self) -> np.ndarray:
        """(n, 2) float64 x intervals of the opacity's features (`PiecewiseLinear.features`,
        `GaussianMixture.features`) and of the 2D widgets of non-zero amplitude along x (mx -+ sx): where samples must
        land for a feature to be seen (see `warpvh.engine.undersampling`)."""
        w = self.widgets
        along_x = np.stack([w.mx - w.sx, w.mx + w.sx], axis=1)[w.a > 0.0] if w is not None else np.zeros((0, 2))
        return np.concatenate([self.opacity.features(), along_x])

    @property
    def widgets(self) -> Widgets2D | None:
        return self.opacity_2d if isinstance(self.opacity_2d, Widgets2D) else None

    def table_2d(self) -> np.ndarray | None:
        """The 2D term as the kernels' table (looked up bilinearly, then clipped to 1): the table itself, or the
        widgets' `Widgets2D.nodes`."""
        t = self.opacity_2d
        if not isinstance(t, Widgets2D):
            return t
        if t.unresolved():
            warnings.warn(f"2D widgets narrower than two cells of the {WIDGET_TABLE[0]} x {WIDGET_TABLE[1]} table "
                          "(sigma_x < 2 / 511 or sigma_g < 2 / 255) are not resolved by it", stacklevel=2)  # fmt: skip
        return t.nodes()

    def color_table(self, n: int = COLOR_TABLE_SIZE) -> np.ndarray:
        """RGB sampled at n points x = i / (n - 1), float32, shape (n, 3)."""
        return self.color(np.linspace(0.0, 1.0, n)).astype(np.float32)

    def to_dict(self) -> dict:
        """Our JSON representation (see `warpvh.tf_io`)."""
        out = {
            "format": "warpvh-tf",
            "version": 1,
            "name": self.name,
            "opacity": self.opacity.to_dict(),
            "color": self.color.to_dict(),
        }
        k = self.gradient_exponent
        if isinstance(k, PiecewiseLinear):
            out["gradient_modulation"] = {"points": k.to_dict()["points"]}
        elif k is not None:
            out["gradient_modulation"] = {"k": _plain(k)}
        if isinstance(self.opacity_2d, Widgets2D):
            out["widgets_2d"] = self.opacity_2d.to_dict()
        elif self.opacity_2d is not None:
            out["opacity_2d"] = (self.opacity_2d + 0.0).tolist()
        if self.unit_distance is not None:
            out["unit_distance"] = _plain(self.unit_distance)
        if self.value_range is not None:
            out["value_range"] = [_plain(v) for v in self.value_range]
        return out

    @property
    def digest(self) -> str:
        """SHA-256 of the JSON representation."""
        if not self._digest:
            self._digest.append(hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest())
        return self._digest[0]

    def __eq__(self, other) -> bool:
        if not isinstance(other, TransferFunction):
            return NotImplemented
        return self is other or self.digest == other.digest

    def __hash__(self) -> int:
        return hash(self.digest)


def bilinear(table: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear lookup of ``table[i, j]`` sampled at x = i / (n - 1), y = j / (m - 1), clamped."""
    n, m = table.shape
    u = np.clip(np.asarray(x, np.float64), 0, 1) * (n - 1)
    v = np.clip(np.asarray(y, np.float64), 0, 1) * (m - 1)
    i = np.minimum(u.astype(np.int64), n - 2)
    j = np.minimum(v.astype(np.int64), m - 2)
    fu, fv = u - i, v - j
    return (
        table[i, j] * (1 - fu) * (1 - fv)
        + table[i + 1, j] * fu * (1 - fv)
        + table[i, j + 1] * (1 - fu) * fv
        + table[i + 1, j + 1] * fu * fv
    )


def gaussians(peaks: Sequence[Sequence[float]], **kwargs) -> TransferFunction:
    """A TF from ``[(a, mu, sigma), ...]`` peaks (convenience)."""
    p = np.asarray(peaks, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"gaussians: peaks must be (a, mu, sigma) triples, got shape {p.shape}")
    return TransferFunction(GaussianMixture(p[:, 0], p[:, 1], p[:, 2]), **kwargs)


def piecewise(points: Sequence[Sequence[float]], **kwargs) -> TransferFunction:
    """A TF from ``[(x, a), ...]`` opacity points (convenience)."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"piecewise: points must be (x, a) pairs, got shape {p.shape}")
    return TransferFunction(PiecewiseLinear(p[:, 0], p[:, 1]), **kwargs)
