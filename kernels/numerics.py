"""Stable scalar helpers shared by the kernels (Warp has no expm1/log1p)."""

import warp as wp

#: Largest float32 below 1: opacities are clamped to it so that log1p(-a) stays finite.
ALPHA_MAX = wp.constant(1.0 - 2.0**-24)


@wp.func
def log1p_stable(x: float) -> float:
    """log(1 + x), accurate for small |x| (Goldberg's trick); x >= -1."""
    u = 1.0 + x
    if u == 1.0:
        return x
    return wp.log(u) * x / (u - 1.0)


@wp.func
def expm1_stable(x: float) -> float:
    """exp(x) - 1, accurate for small |x| (Kahan's trick); -1 when exp underflows."""
    u = wp.exp(x)
    if u == 1.0:
        return x
    um1 = u - 1.0
    if um1 == -1.0:
        return -1.0
    return um1 * x / wp.log(u)


#: Gaussians of a mixture TF are exactly zero beyond this many sigmas (so empty space can be skipped).
GAUSS_CUTOFF_SIGMAS = 6.0
GAUSS_CUTOFF = wp.constant(GAUSS_CUTOFF_SIGMAS)
#: Below this |x| the series of expm1 is used (9 terms: relative error < 3e-10).
EXPM1_SERIES = wp.constant(0.5)
#: Fixed-point scale of deterministic histograms (int64 sums are exact and order-independent).
FIXED_SCALE = wp.constant(wp.float64(4294967296.0))


@wp.func
def segment_opacity(lt: float) -> wp.vec2:
    """(alpha, transparency) = (-expm1(lt), exp(lt)) of a segment's log-transparency lt <= 0, one exp at most."""
    if lt > -EXPM1_SERIES:
        x = lt  # Horner form of x (1 + x/2 (1 + x/3 (... (1 + x/9)))), by reciprocals (no divisions)
        s = 1.0 + x * 0.11111111
        s = 1.0 + x * 0.125 * s
        s = 1.0 + x * 0.14285715 * s
        s = 1.0 + x * 0.16666667 * s
        s = 1.0 + x * 0.2 * s
        s = 1.0 + x * 0.25 * s
        s = 1.0 + x * 0.33333334 * s
        s = 1.0 + x * 0.5 * s
        em1 = x * s
        return wp.vec2(-em1, 1.0 + em1)
    tr = wp.exp(lt)
    return wp.vec2(1.0 - tr, tr)


@wp.func
def accumulate(hist: wp.array2d(dtype=float), rep: int, b: int, v: float):
    wp.atomic_add(hist, rep, b, v)


@wp.func
def accumulate(hist: wp.array2d(dtype=wp.float64), rep: int, b: int, v: float):  # noqa: F811 (overload)
    wp.atomic_add(hist, rep, b, wp.float64(v))


@wp.func
def accumulate(hist: wp.array2d(dtype=wp.int64), rep: int, b: int, v: float):  # noqa: F811 (overload)
    wp.atomic_add(hist, rep, b, wp.int64(wp.float64(v) * FIXED_SCALE + wp.float64(0.5)))


@wp.func
def log_transparency(a: float) -> float:
    """log(1 - a) of an opacity a given per unit distance, clamped to [0, ALPHA_MAX]."""
    return log1p_stable(-wp.clamp(a, 0.0, ALPHA_MAX))


@wp.func
def value_bin(x: float, nbins: int) -> int:
    """Bin of a classification value x in [0, 1]: min(floor(x * n), n - 1)."""
    return wp.clamp(int(x * float(nbins)), 0, nbins - 1)
