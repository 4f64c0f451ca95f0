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


@wp.func
def log_transparency(a: float) -> float:
    """log(1 - a) of an opacity a given per unit distance, clamped to [0, ALPHA_MAX]."""
    return log1p_stable(-wp.clamp(a, 0.0, ALPHA_MAX))


@wp.func
def value_bin(x: float, nbins: int) -> int:
    """Bin of a classification value x in [0, 1]: min(floor(x * n), n - 1)."""
    return wp.clamp(int(x * float(nbins)), 0, nbins - 1)
