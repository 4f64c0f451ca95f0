"""Stable scalar helpers shared by the kernels (Warp has no expm1/log1p)."""

import warp as wp

#: Largest float32 below 1: opacities are clamped to it so that log1p(-a) stays finite.
ALPHA_MAX = wp.constant(1.0 - 2.0**-24)


#: Gaussians of a mixture TF are exactly zero beyond this many sigmas (so empty space can be skipped).
GAUSS_CUTOFF_SIGMAS = 6.0
GAUSS_CUTOFF = wp.constant(GAUSS_CUTOFF_SIGMAS)
#: Below this |x| the series of expm1 is used (8 terms: truncation < 1.1e-8, 1e-7 relative in float32).
EXPM1_SERIES = wp.constant(0.5)
#: Fixed-point scale of deterministic histograms (int64 sums are exact and order-independent).
FIXED_SCALE = wp.constant(wp.float64(4294967296.0))


@wp.func
def segment_opacity(lt: float) -> wp.vec2:
    """(alpha, transparency) = (-expm1(lt), exp(lt)) of a segment's log-transparency lt <= 0, one exp at most."""
    if lt > -EXPM1_SERIES:
        x = lt  # x + x^2/2! + ... + x^8/8!, Horner form: one FMA a term
        s = 0.000198412701 + x * 2.48015876e-05
        s = 0.00138888892 + x * s
        s = 0.00833333377 + x * s
        s = 0.0416666679 + x * s
        s = 0.166666672 + x * s
        s = 0.5 + x * s
        em1 = x * (1.0 + x * s)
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


#: Below this opacity log(1 - a) is summed as a series (11 terms: truncation < 2e-8, 1.3e-7 relative in float32),
#: above it 1 - a is exact enough for the log (3.4e-7 relative at most, against float64).
LOG1P_SERIES = wp.constant(0.25)


@wp.func
def log_transparency(a: float) -> float:
    """log(1 - a) of an opacity a given per unit distance, clamped to [0, ALPHA_MAX]: a series for small a (where
    log(1 - a) would cancel), the log above; no division (Goldberg's log1p trick cost the march a log and a divide
    per sample)."""
    a = wp.clamp(a, 0.0, ALPHA_MAX)
    if a < LOG1P_SERIES:  # -a (1 + a/2 + a^2/3 + ... + a^10/11), Horner form
        s = float(0.09090909)
        s = 0.1 + a * s
        s = 0.11111111 + a * s
        s = 0.125 + a * s
        s = 0.14285715 + a * s
        s = 0.16666667 + a * s
        s = 0.2 + a * s
        s = 0.25 + a * s
        s = 0.33333334 + a * s
        s = 0.5 + a * s
        return -a * (1.0 + a * s)
    return wp.log(1.0 - a)


@wp.func
def step_log_transparency(at: wp.vec2) -> float:
    """log(1 - alpha) of a step's (alpha, transparency): the series for small alpha, else the log of the
    transparency (accurate where alpha is near 1, unlike 1 - alpha)."""
    if at[0] < LOG1P_SERIES:
        return log_transparency(at[0])
    return wp.log(at[1])


#: Relative rounding margin of `value_bin`: 1 + 2^-22, four float32 roundings (2^-24 each). The kernels' x = (v - lo)
#: * (1 / (hi - lo)) and x * n round three times (the reciprocal, then two products), so x * n may come out up to 3
#: roundings below the edge m it lies on: every voxel of an integer value on an edge had gone to the bin below (uint8
#: over (0, 100) with 100 bins: 22 of the 101 values; gradient edges alike). Samples less than 2^-22 (relative) below an
#: edge go above it instead: float32 noise either way, where float32 cannot resolve the bins (16-bit data over its
#: full range with 4096 bins: 71 of the 65536 values one bin up, 7 before).
BIN_MARGIN = wp.constant(1.0 + 2.0**-22)


@wp.func
def value_bin(x: float, nbins: int) -> int:
    """Bin of a classification value x in [0, 1]: min(floor(x * n), n - 1), with x * n given `BIN_MARGIN` (values
    on an edge, rounded below it, keep their bin)."""
    return wp.clamp(int(x * float(nbins) * BIN_MARGIN), 0, nbins - 1)
