"""Passes over every voxel in float64: the data histograms, and the value (x gradient) bins of E_S's quadrature
against the user's TF.

`voxel_bins_kernel(flags)` (cached per `VoxelFlags`) counts the voxels per bin, or with ``a0`` also sums x, g and
the TF's opacity ``A0``. It compiles only the terms of ``A0`` a TF has, evaluated as
`warpvh.tf.TransferFunction.opacity_at` does: the 1D opacity (looked up per stored value of an integer volume,
else a piecewise-linear curve or a Gaussian mixture clipped to [0, 1]), times the 2D term (a bilinear table or
widgets clipped to 1), times the gradient modulation ``g^k`` (``k`` global or ``K(x)``).
"""

from dataclasses import dataclass

import warp as wp

from . import variant_cache

A1_LUT, A1_PIECEWISE, A1_GAUSSIANS = 0, 1, 2
TWO_D_NONE, TWO_D_TABLE, TWO_D_WIDGETS = 0, 1, 2
K_NONE, K_GLOBAL, K_PIECEWISE = 0, 1, 2
#: Columns per bin with ``a0``: voxel count, sums of x, A0, g / g_max and A0^2 (else the count alone).
A0_COLUMNS = 5


@dataclass(frozen=True)
class VoxelFlags:
    """Compile-time switches of the voxel-bin kernel."""

    vol_dtype: type = wp.float32
    a0: bool = False  # the A0 columns; without them the TF terms below are ignored
    opacity: int = A1_LUT  # A1_LUT: the 1D opacity (and K(x)) per stored value, from ``lut``
    two_d: int = TWO_D_NONE
    modulation: int = K_NONE
    gradient_bins: bool = False
    n_gaussians: int = 0  # rows of ``gaussians`` / ``widgets`` (padded with a = 0 rows), compiled in: the loops
    n_widgets: int = 0  # over them unroll

    @property
    def needs_gmag(self) -> bool:
        return self.gradient_bins or (self.a0 and (self.two_d != TWO_D_NONE or self.modulation != K_NONE))

    @property
    def columns(self) -> int:
        return A0_COLUMNS if self.a0 else 1


@wp.func
def interp64(x: wp.float64, xs: wp.array(dtype=wp.float64), ys: wp.array(dtype=wp.float64)) -> wp.float64:
    """``np.interp(x, xs, ys)``: linear between the knots at or below and above x, constant beyond the ends."""
    n = xs.shape[0]
    if x < xs[0]:
        return ys[0]
    if x >= xs[n - 1]:
        return ys[n - 1]
    lo = int(0)
    hi = n - 1
    while hi - lo > 1:  # xs[lo] <= x < xs[hi]: no zero-width interval at the end
        mid = (lo + hi) // 2
        if xs[mid] <= x:
            lo = mid
        else:
            hi = mid
    return ys[lo] + (ys[hi] - ys[lo]) / (xs[hi] - xs[lo]) * (x - xs[lo])


@wp.func
def cut_gaussian64(x: wp.float64, mu: wp.float64, inv_sigma: wp.float64, reach: wp.float64) -> wp.float64:
    """``exp(-z^2 / 2)`` with z = (x - mu) / sigma, exactly 0 beyond ``reach`` (`GAUSS_CUTOFF_SIGMAS` sigmas)
    (the division is a product: 16 Gaussians a voxel are 16 float64 divisions otherwise)."""
    d = x - mu
    if wp.abs(d) <= reach:
        z = d * inv_sigma
        return wp.exp(wp.float64(-0.5) * z * z)
    return wp.float64(0.0)


@wp.func
def bilinear64(table: wp.array2d(dtype=wp.float64), x: wp.float64, y: wp.float64) -> wp.float64:
    """`warpvh.tf.bilinear`: ``table[i, j]`` at x = i / (n - 1), y = j / (m - 1), clamped."""
    one = wp.float64(1.0)
    u = wp.clamp(x, wp.float64(0.0), one) * wp.float64(table.shape[0] - 1)
    v = wp.clamp(y, wp.float64(0.0), one) * wp.float64(table.shape[1] - 1)
    i = wp.min(int(u), table.shape[0] - 2)
    j = wp.min(int(v), table.shape[1] - 2)
    fu = u - wp.float64(i)
    fv = v - wp.float64(j)
    return (table[i, j] * (one - fu) * (one - fv) + table[i + 1, j] * fu * (one - fv)
            + table[i, j + 1] * (one - fu) * fv + table[i + 1, j + 1] * fu * fv)  # fmt: skip


@wp.func
def exact_bin(d: wp.float64, width: wp.float64, n: int) -> int:
    """min(floor(d / width * n), n - 1), clamped to [0, n - 1], for width > 0, as ``floor(d * n / width)``: one
    rounding (d * n is exact for integer data), so a value on an edge gets its own bin. ``d * (1 / width) * n``
    rounds thrice and had put whole integer values on an edge in the bin below (uint8 over (0, 255) with 255 bins:
    24 of the 256 values)."""
    q = wp.clamp(d * wp.float64(n) / width, wp.float64(0.0), wp.float64(n))
    return wp.min(int(q), n - 1)


@variant_cache
def voxel_bins_kernel(flags: VoxelFlags):
    """The voxel-bin kernel specialised for ``flags``."""
    A0 = flags.a0
    COLS = flags.columns
    A1 = flags.opacity
    TWO_D = flags.two_d
    MOD = flags.modulation
    GB = flags.gradient_bins
    GMAG = flags.needs_gmag
    NG = flags.n_gaussians
    NW = flags.n_widgets

    def voxel_bins(
        values: wp.array(dtype=flags.vol_dtype),
        gmag: wp.array(dtype=wp.float32),
        offset: int,
        value_lo: wp.float64,
        value_scale: wp.float64,
        value_width: wp.float64,
        gmax: wp.float64,
        nb: int,
        gb: int,
        lut_base: int,
        lut: wp.array2d(dtype=wp.float64),
        knots: wp.array2d(dtype=wp.float64),
        k_knots: wp.array2d(dtype=wp.float64),
        k_global: wp.float64,
        table: wp.array2d(dtype=wp.float64),
        gaussians: wp.array2d(dtype=wp.float64),
        widgets: wp.array2d(dtype=wp.float64),
        out_bins: wp.array2d(dtype=wp.float64),
    ):
        """One thread: voxel ``offset + tid`` of the raveled volume adds 1 (with ``a0``: (1, x, A0, g / g_max,
        A0^2)) to the columns of its bin in row ``tid % rows`` of out_bins. ``value_width`` = hi - lo of the value
        range (0: every voxel in bin 0), ``value_scale`` its inverse (0 for 0).

        ``lut[v - lut_base]`` = (A1, K) at stored value v; ``knots`` / ``k_knots``: (xs, ys) rows of the 1D
        opacity / K(x); ``gaussians``: (a, mu, 1 / sigma, reach) rows of a mixture; ``widgets``: (a, mx, mg,
        1 / sx, 1 / sg, reach_x, reach_g) rows (reach: `GAUSS_CUTOFF_SIGMAS` sigmas)."""
        tid = wp.tid()
        v = offset + tid
        zero = wp.float64(0.0)
        one = wp.float64(1.0)
        d = wp.float64(values[v]) - value_lo
        x = wp.clamp(d * value_scale, zero, one)
        gn = zero
        if wp.static(GMAG):
            gn = wp.clamp(wp.float64(gmag[v]) / gmax, zero, one)
        b = int(0)
        if value_width > zero:
            b = exact_bin(d, value_width, nb)
        if wp.static(GB):
            b = b * gb + exact_bin(wp.float64(gmag[v]), gmax, gb)
        r = tid % out_bins.shape[0]
        c = b * wp.static(COLS)
        wp.atomic_add(out_bins, r, c, one)
        if wp.static(A0):
            kx = k_global
            if wp.static(A1 == A1_LUT):
                row = int(values[v]) - lut_base
                a = lut[row, 0]
                if wp.static(MOD == K_PIECEWISE):
                    kx = lut[row, 1]
            else:
                if wp.static(A1 == A1_PIECEWISE):
                    a = interp64(x, knots[0], knots[1])
                else:
                    a = zero
                    for i in range(wp.static(NG)):
                        if gaussians[i, 0] > zero:
                            a += gaussians[i, 0] * cut_gaussian64(x, gaussians[i, 1], gaussians[i, 2], gaussians[i, 3])
                    a = wp.clamp(a, zero, one)
                if wp.static(MOD == K_PIECEWISE):
                    kx = interp64(x, k_knots[0], k_knots[1])
            if wp.static(TWO_D == TWO_D_TABLE):
                a = a * bilinear64(table, x, gn)
            if wp.static(TWO_D == TWO_D_WIDGETS):
                m = zero
                for i in range(wp.static(NW)):
                    if widgets[i, 0] > zero:
                        gx = cut_gaussian64(x, widgets[i, 1], widgets[i, 3], widgets[i, 5])
                        if gx > zero:
                            m += widgets[i, 0] * gx * cut_gaussian64(gn, widgets[i, 2], widgets[i, 4], widgets[i, 6])
                a = a * wp.min(m, one)
            if wp.static(MOD != K_NONE):
                if kx != zero:
                    a = a * wp.pow(gn, kx)
            wp.atomic_add(out_bins, r, c + 1, x)
            wp.atomic_add(out_bins, r, c + 2, a)
            wp.atomic_add(out_bins, r, c + 3, gn)
            wp.atomic_add(out_bins, r, c + 4, a * a)

    return wp.kernel(enable_backward=False, module="unique")(voxel_bins)
