"""Energy and exact gradient of the visibility term E_V by a hand-written adjoint march.

One thread marches one ray twice and stores nothing per sample:

- pass 1 (front to back, as the march kernel does) gives the ray's energy, its total log-transparency
  ``L = sum_j lt_j`` and the index where it stopped (early termination);
- pass 2 (back to front, recomputing every sample) carries the suffix sum of the energy *relative to the
  transmittance*, ``R_j = sum_{k>j} q_k / T_{j+1}``, with the recursion ``R_{j-1} = q_j / T_j + exp(lt_j) R_j``,
  and ``T_{j+1} = exp(L - sum_{k>j} lt_k)``. Neither divides by ``1 - alpha`` nor by ``T`` and no difference
  of two large sums is taken outside log space, so opaque samples (alpha -> 1, T -> 0) stay accurate.

With segment log-transparency ``lt_j = r_j log(1 - a_j)`` (``r_j = seg_j / unit``) and ``T_k = exp(sum_{j<k} lt_j)``:

- visibility ``VIS_TRANSMITTANCE`` (paper eq. 10): ``E_ray = -sum_k w_k r_k T_k`` and ``dE/dlt_j = -T_{j+1} R_j``;
- visibility ``VIS_CONTRIBUTION`` (the VH): ``E_ray = -sum_k w_k T_k alpha_k`` and
  ``dE/dlt_j = T_{j+1} (w_j - R_j)``.

``w`` is the importance, a table over x in [0, 1] (linearly interpolated), or with ``AdjointFlags.target`` one
weight per value bin (``w = table[bin(x)]``, nb = the table's length); the target flag also writes the raw VH
``V_b = sum T_k alpha_k`` over the samples of bin b in pass 1 (the exact samples pass 2 recomputes): the energy
of `warpvh.energy` calls pass 1 alone for V (which also stores each ray's ``L`` and stopping index, 8 bytes a
ray), then pass 2 alone from the stored state with ``w_b = -dE/dV_b`` for the gradient.
Radial rays (``AdjointFlags.rays``, as the march kernel's) multiply each sample's ``w`` by the Jacobian
``sin(phi) r^2 / R^2`` or ``r / R``. ``dlt/da = -r / (1 - a)`` for ``a < ALPHA_MAX`` (0 where the
forward clamps), and the opacity model is ``a = min(sum_i a_i G_i(x), 1) * (g / g_max)^k`` (times the user TF's
fixed 2D table ``M(x, g / g_max)`` with ``AdjointFlags.tf_2d``) with each Gaussian
zero beyond ``GAUSS_CUTOFF`` sigmas, so its parameter derivatives are 0 where the sum is clipped.

With ``AdjointFlags.table`` the mixture S(x) is looked up in a node table (``S_k`` at x = k / (n - 1), linear in
between, as the march kernel's opacity table) in both passes; pass 2 then evaluates no Gaussian but adds dE/dS
onto the two nodes of each sample (``node_col`` onwards), and `node_grad_kernel` applies the chain rule
``dE/dtheta = sum_k dE/dS_k dS_k/dtheta``: the exact gradient of the table model.

With ``AdjointFlags.widgets`` the 2D table holds the optimised widgets' sum at its nodes (looked up bilinearly,
then clipped to 1, in both passes); pass 2 adds ``dE/dM = dE/da * S (g / g_max)^k`` (0 where the lookup clips) onto
the four nodes of each sample's cell in ``node2d_acc`` (one row per CPU worker, or ray % rows on CUDA), and
`warpvh.energy` applies the chain rule to the widget parameters on the host.

With ``AdjointFlags.skip`` both passes jump over the bricks that ``bricks`` marks 0 (`warpvh.energy` marks those with
no important value beyond every Gaussian's or widget's reach: their samples have w = 0, alpha = 0 and no parameter
derivative, so skipping them changes no sum); without it the kernel carries no brick test.

Outputs (float64, one row per CPU worker or CUDA replica) are laid out as
``[E_raw, D_raw, rays, dE/da (n), dE/dmu (n), dE/dsigma (n), dE/dk (0, 1 or n), dE/d(widgets) (5 nw, left 0 here),
V (nb, target only, from ``AdjointParams.vh_col``), dE/dS (nodes, table only)]`` with
``D_raw = sum w r`` over the marched samples (minus the energy of a transparent TF) and ``rays`` the rays that
met some importance.
"""

from dataclasses import dataclass

import warp as wp

from . import variant_cache
from .march import (
    RAYS_CAMERA,
    RAYS_CYLINDRICAL,
    RAYS_SPHERICAL,
    SKIP_MARGIN,
    MarchParams,
    ViewParams,
    bilerp_at,
    brick_of,
    brick_span,
    camera_ray,
    gaussian_mixture,
    gaussian_sum,
    modulation_factor,
    radial_ray,
    radial_weight,
    table2d_lookup,
    table_cell,
    table_lookup,
)
from .numerics import ALPHA_MAX, GAUSS_CUTOFF, log_transparency, segment_opacity, value_bin
from .sampling import trilinear

#: A log-transparency below which T is 0 in float32 (exp(-104) < 2^-149): a sample's lt is clamped to it, and pass 2
#: starts where the ray's sum first falls below it. Sums of lt ~ -1e7 (opacity near 1 over r ~ 1e5 unit distances)
#: had made exp(L - Lsuf) wrong by factors of e in float32.
LT_DEAD = wp.constant(-104.0)
VIS_TRANSMITTANCE, VIS_CONTRIBUTION = 0, 1
K_NONE, K_GLOBAL, K_PER_GAUSSIAN = 0, 1, 2
#: `AdjointParams.passes`: pass 1 (energy), both passes (energy and gradient), pass 2 from the stored ray state.
PASS_1, PASS_BOTH, PASS_2 = 0, 1, 2
#: Output columns before the parameter derivatives.
COL_ENERGY, COL_NORM, COL_RAYS, COL_PARAMS = 0, 1, 2, 3
#: Knots of K(x) closer than this are a step (no derivative with respect to their positions).
KNOT_EPS = wp.constant(1e-9)


@dataclass(frozen=True)
class AdjointFlags:
    """Compile-time switches of the adjoint kernel."""

    vol_dtype: type = wp.float32
    modulation: int = K_NONE
    visibility: int = VIS_TRANSMITTANCE
    n_max: int = 8  # accumulator length: the number of Gaussians rounded up to a power of two
    target: bool = False  # binned importance (one weight per value bin) and the raw per-bin VH (contribution only)
    rays: int = RAYS_CAMERA  # camera rays, or radial rays (views are `radial_frame`s) with Jacobian weights
    table: bool = False  # the mixture S(x) from a node table; pass 2 then splats dE/dS onto the nodes
    tf_2d: bool = False  # the user TF's fixed 2D table over (x, g / g_max) multiplies the opacity
    widgets: bool = False  # with tf_2d: the table holds optimised 2D widgets; pass 2 splats dE/dM onto its nodes
    skip: bool = True  # skip the bricks the mask marks 0 (no important value, no opacity in reach); else no brick test


@wp.struct
class AdjointParams:
    n_gauss: int
    passes: int  # PASS_1 (energy), PASS_BOTH or PASS_2 (target kernels only: after a PASS_1 launch)
    node_col: int  # table kernels: the output column of dE/dS at the first node
    vh_col: int  # target kernels: the output column of the first VH bin (after every parameter derivative)


@wp.func
def knot_interval(kx: wp.array(dtype=float), x: float) -> int:
    """Index i of the knot interval [kx[i], kx[i+1]] holding x: -1 before the first knot, n-1 after the last."""
    n = kx.shape[0]
    if x < kx[0]:
        return -1
    for i in range(n - 1):
        if x < kx[i + 1]:
            return i
    return n - 1


@wp.func
def knot_value(kx: wp.array(dtype=float), ky: wp.array(dtype=float), x: float, i: int) -> float:
    """K(x): linear between knots, constant beyond the ends (as `PiecewiseLinear`)."""
    n = kx.shape[0]
    if i < 0:
        return ky[0]
    if i >= n - 1:
        return ky[n - 1]
    h = kx[i + 1] - kx[i]
    if h < KNOT_EPS:
        return ky[i + 1]
    return wp.lerp(ky[i], ky[i + 1], (x - kx[i]) / h)


@wp.func
def add_node_pair(out: wp.array2d(dtype=wp.float64), row: int, col: int, lo: float, hi: float):
    """dE/dS of a run of samples in one table cell onto its two nodes, columns col and col + 1."""
    wp.atomic_add(out, row, col, wp.float64(lo))
    wp.atomic_add(out, row, col + 1, wp.float64(hi))


@wp.func
def add_node_quad(out: wp.array2d(dtype=wp.float64), row: int, k: int, ng: int, d: wp.vec4):
    """dE/dM of a run of samples in one 2D table cell onto its four nodes (flat index k = i ng + j, then
    (i + 1, j), (i, j + 1), (i + 1, j + 1))."""
    wp.atomic_add(out, row, k, wp.float64(d[0]))
    wp.atomic_add(out, row, k + ng, wp.float64(d[1]))
    wp.atomic_add(out, row, k + 1, wp.float64(d[2]))
    wp.atomic_add(out, row, k + ng + 1, wp.float64(d[3]))


@variant_cache
def adjoint_kernel(flags: AdjointFlags):
    """The energy/adjoint kernel specialised for ``flags``. One thread marches one ray (both passes)."""
    NMAX = flags.n_max
    MOD = flags.modulation
    VIS = flags.visibility
    VEC = wp.types.vector(length=NMAX, dtype=float)
    BINNED = flags.target
    TABLE = flags.table
    TF2D = flags.tf_2d
    WIDGETS = flags.widgets
    GMAG = MOD != K_NONE or TF2D
    # per-thread parameter accumulators: the table kernel needs them only for K(x)'s knots (fewer registers)
    PARAM_VECS = not TABLE or flags.modulation == K_PER_GAUSSIAN
    RAYS = flags.rays
    SKIP = flags.skip
    SPHERICAL = int(RAYS == RAYS_SPHERICAL)
    if BINNED and VIS != VIS_CONTRIBUTION:
        raise ValueError("AdjointFlags: target needs visibility=VIS_CONTRIBUTION")
    if WIDGETS and not TF2D:
        raise ValueError("AdjointFlags: widgets needs tf_2d (their node table)")
    if RAYS not in (RAYS_CAMERA, RAYS_SPHERICAL, RAYS_CYLINDRICAL):
        raise ValueError(f"AdjointFlags: unknown rays {RAYS!r}")

    def adjoint(
        views: wp.array(dtype=ViewParams),
        p: MarchParams,
        q: AdjointParams,
        vol: wp.array3d(dtype=flags.vol_dtype),
        gmag: wp.array3d(dtype=float),
        bricks: wp.array3d(dtype=wp.uint8),
        gauss: wp.array(dtype=wp.vec3),
        s_table: wp.array(dtype=float),
        tf2d: wp.array2d(dtype=float),
        importance: wp.array(dtype=float),
        knot_x: wp.array(dtype=float),
        knot_y: wp.array(dtype=float),
        knot_gauss: wp.array(dtype=int),
        ray_state: wp.array(dtype=wp.vec2),
        out_acc: wp.array2d(dtype=wp.float64),
        node2d_acc: wp.array2d(dtype=wp.float64),
    ):
        tid = wp.tid()
        ray = tid + p.ray_offset
        view = views[ray // (p.width * p.height)]
        if wp.static(RAYS == RAYS_CAMERA):
            o, d, t, jac = camera_ray(view, p, ray)
        else:
            o, d, t, jac = radial_ray(view, p, ray, SPHERICAL)
        length = t[1] - t[0]
        if not (length > 0.0):
            return
        n = int(wp.min(wp.ceil(length / p.ds), float(p.max_steps)))  # in float: a tiny step overflows an int
        ds = wp.where(n == p.max_steps, length / float(n), p.ds)
        f0 = wp.cw_mul(o - p.origin, p.inv_spacing)
        df = wp.cw_mul(d, p.inv_spacing)
        ng = q.n_gauss
        row = p.rep_base + tid % p.n_rep
        if wp.static(BINNED):
            nb = importance.shape[0]
            vh_col = q.vh_col
            run_bin = int(-1)  # the VH bin of the current run of samples and its sum
            run_val = float(0.0)

        # ---- pass 1: front to back, energy, total log-transparency, stopping index
        T = float(1.0)
        L = float(0.0)
        e = float(0.0)
        norm = float(0.0)
        n_end = n
        n_live = n  # samples up to the one where L falls below LT_DEAD (T = 0 beyond) and L there
        L_live = float(0.0)
        i = int(0)
        if wp.static(BINNED):
            if q.passes == PASS_2:  # L and the stopping index from the PASS_1 launch: skip pass 1
                st = ray_state[ray]
                L = st[0]
                n_end = int(st[1])
                i = n
        while i < n:
            ta = t[0] + float(i) * ds
            seg = wp.min(ds, t[1] - ta)
            f = f0 + df * (ta + 0.5 * seg)
            if wp.static(SKIP):
                cb = brick_of(f, p, bricks)
                if bricks[cb[2], cb[1], cb[0]] == wp.uint8(0):
                    tb = brick_span(o, d, cb, p)
                    # as the march kernel: SKIP_MARGIN short of the exit (the round-to-nearest jump, floor(s + 0.5),
                    # had skipped a sample on the exit face untested, one that float32 put inside the next brick)
                    i = wp.max(i + 1, int(wp.ceil((tb[1] - t[0]) / ds - 0.5 - SKIP_MARGIN)))
                    continue
            x = wp.clamp((trilinear(vol, f) - p.value_lo) * p.value_scale, 0.0, 1.0)
            r = seg * p.inv_unit
            xb = int(0)
            if wp.static(BINNED):
                xb = value_bin(x, nb)
                w = importance[xb]
            else:
                w = table_lookup(importance, x)
            jw = float(1.0)
            if wp.static(RAYS != RAYS_CAMERA):
                jw = radial_weight(jac, ta + 0.5 * seg, view.half_width, SPHERICAL)
                w = w * jw
            if wp.static(TABLE):
                a = wp.min(table_lookup(s_table, x), 1.0)
            else:
                a = gaussian_mixture(gauss, x)
            if wp.static(GMAG):
                gn = wp.clamp(trilinear(gmag, f) * p.gmag_scale, 0.0, 1.0)
                if wp.static(MOD != K_NONE):
                    kk = p.k_global
                    if wp.static(MOD == K_PER_GAUSSIAN):
                        kk = knot_value(knot_x, knot_y, x, knot_interval(knot_x, x))
                    a = a * modulation_factor(gn, kk)
                if wp.static(TF2D):
                    a = a * table2d_lookup(tf2d, x, gn)
            i += 1
            norm += w * r
            if wp.static(VIS == VIS_TRANSMITTANCE):
                e -= w * r * T
            if a <= 0.0:
                continue
            lt = wp.max(log_transparency(a) * r, LT_DEAD)  # below it alpha is 1 and T 0 in float32 anyway
            at = segment_opacity(lt)
            if wp.static(VIS == VIS_CONTRIBUTION):
                e -= w * T * at[0]
            if wp.static(BINNED):  # runs of samples in one bin are summed before one atomic add
                if xb != run_bin:
                    if run_bin >= 0:
                        wp.atomic_add(out_acc, row, vh_col + run_bin, wp.float64(run_val))
                    run_bin = xb
                    run_val = float(0.0)
                run_val += T * at[0] * jw
            T = T * at[1]
            L += lt
            if L < LT_DEAD and n_live == n:  # T is 0 from here: pass 2 starts here, where L is still small
                n_live = i
                L_live = L
            if T < p.ert:
                n_end = i
                break

        if wp.static(BINNED):
            if run_bin >= 0:
                wp.atomic_add(out_acc, row, vh_col + run_bin, wp.float64(run_val))
            if q.passes == PASS_1:
                ray_state[ray] = wp.vec2(L, float(n_end)) if n_live >= n_end else wp.vec2(L_live, float(n_live))
        wp.atomic_add(out_acc, row, 0, wp.float64(e))
        wp.atomic_add(out_acc, row, 1, wp.float64(norm))
        if norm > 0.0:
            wp.atomic_add(out_acc, row, 2, wp.float64(1.0))
        if q.passes == PASS_1:
            return

        # ---- pass 2: back to front, R = sum_{k>j} q_k / T_{j+1}, Lsuf = sum_{k>j} lt_k
        if wp.static(PARAM_VECS):
            g_a = VEC()
            g_mu = VEC()
            g_sig = VEC()
            g_k = VEC()
        g_kg = float(0.0)
        R = float(0.0)
        lsuf = float(0.0)
        if wp.static(TABLE):  # the node pair of the current run of samples and its two sums of dE/dS
            n_nodes = s_table.shape[0]
            run_node = int(-1)
            run_lo = float(0.0)
            run_hi = float(0.0)
        if wp.static(WIDGETS):  # the 2D cell of the current run of samples and its four sums of dE/dM
            n_gx = tf2d.shape[0]
            n_gg = tf2d.shape[1]
            row2 = row % node2d_acc.shape[0]
            run_cell = int(-1)
            run_quad = wp.vec4()
        if n_live < n_end:  # the dead tail (T = 0) adds nothing; |L| stays small, so exp(L - lsuf) stays accurate
            n_end = n_live
            L = L_live
        i = n_end - 1
        while i >= 0:
            ta = t[0] + float(i) * ds
            seg = wp.min(ds, t[1] - ta)
            f = f0 + df * (ta + 0.5 * seg)
            if wp.static(SKIP):
                cb = brick_of(f, p, bricks)
                if bricks[cb[2], cb[1], cb[0]] == wp.uint8(0):
                    tb = brick_span(o, d, cb, p)
                    i = wp.min(i - 1, int(wp.ceil((tb[0] - t[0]) / ds - 0.5 + SKIP_MARGIN)) - 1)
                    continue
            i -= 1
            x = wp.clamp((trilinear(vol, f) - p.value_lo) * p.value_scale, 0.0, 1.0)
            r = seg * p.inv_unit
            if wp.static(BINNED):
                w = importance[value_bin(x, nb)]
            else:
                w = table_lookup(importance, x)
            if wp.static(RAYS != RAYS_CAMERA):
                w = w * radial_weight(jac, ta + 0.5 * seg, view.half_width, SPHERICAL)
            s = float(0.0)
            if wp.static(TABLE):
                s = wp.min(table_lookup(s_table, x), 1.0)
            else:
                ge = VEC()  # each Gaussian's exp(-z^2 / 2), evaluated once for the opacity and its derivatives
                for gi in range(ng):
                    gg = gauss[gi]
                    z = (x - gg[1]) * gg[2]
                    if wp.abs(z) <= GAUSS_CUTOFF:
                        ge[gi] = wp.exp(-0.5 * z * z)
                        s += gg[0] * ge[gi]
                s = wp.min(s, 1.0)
            m = float(1.0)
            logg = float(0.0)
            kk = float(0.0)
            ki = int(0)
            if wp.static(GMAG):
                gn = wp.clamp(trilinear(gmag, f) * p.gmag_scale, 0.0, 1.0)
                if wp.static(MOD != K_NONE):
                    kk = p.k_global
                    if wp.static(MOD == K_PER_GAUSSIAN):
                        ki = knot_interval(knot_x, x)
                        kk = knot_value(knot_x, knot_y, x, ki)
                    m = modulation_factor(gn, kk)
                    if gn > 0.0:
                        logg = wp.log(gn)
                if wp.static(TF2D and not WIDGETS):
                    m = m * table2d_lookup(tf2d, x, gn)  # a fixed factor: dA/dS = m, dA/dk = A log(g)
            if wp.static(WIDGETS):  # M = min(bilinear of the nodes, 1): dA/dM = s * (g / g_max)^k where not clipped
                ci, cu = table_cell(n_gx, x)
                cj, cv = table_cell(n_gg, gn)
                m_sum = bilerp_at(tf2d, ci, cu, cj, cv)  # `table2d_lookup` before its clip
                da_dm = wp.where(m_sum < 1.0, s * m, 0.0)
                m = m * wp.min(m_sum, 1.0)
            a = s * m
            lt = float(0.0)
            tr = float(1.0)
            alpha = float(0.0)
            if a > 0.0:
                lt = wp.max(log_transparency(a) * r, LT_DEAD)
                at = segment_opacity(lt)
                alpha = at[0]
                tr = at[1]
            t_next = wp.exp(L - lsuf)  # T_{j+1}
            if wp.static(VIS == VIS_TRANSMITTANCE):
                de_dlt = -t_next * R
            else:
                de_dlt = t_next * (w - R)
            if a < ALPHA_MAX and lt > LT_DEAD and de_dlt != 0.0:
                gj = -de_dlt * r / (1.0 - a)  # dE/da at this sample
                if wp.static(TABLE):  # dE/dS_k: the lookup's weights (none where the lookup clips)
                    if s < 1.0:
                        node, frac = table_cell(n_nodes, x)
                        if node != run_node:
                            if run_node >= 0:
                                add_node_pair(out_acc, row, q.node_col + run_node, run_lo, run_hi)
                            run_node = node
                            run_lo = float(0.0)
                            run_hi = float(0.0)
                        run_lo += gj * m * (1.0 - frac)
                        run_hi += gj * m * frac
                elif s < 1.0:
                    gm = gj * m
                    for gi in range(ng):
                        if ge[gi] > 0.0:
                            gg = gauss[gi]
                            z = (x - gg[1]) * gg[2]
                            gz = gm * ge[gi]
                            g_a[gi] += gz
                            g_mu[gi] += gz * gg[0] * z * gg[2]
                            g_sig[gi] += gz * gg[0] * z * z * gg[2]
                if wp.static(WIDGETS):
                    if da_dm != 0.0:
                        cell = ci * n_gg + cj
                        if cell != run_cell:
                            if run_cell >= 0:
                                add_node_quad(node2d_acc, row2, run_cell, n_gg, run_quad)
                            run_cell = cell
                            run_quad = wp.vec4()
                        gw = gj * da_dm
                        run_quad += wp.vec4(
                            gw * (1.0 - cu) * (1.0 - cv), gw * cu * (1.0 - cv), gw * (1.0 - cu) * cv, gw * cu * cv
                        )
                if wp.static(MOD != K_NONE):
                    gkk = gj * a * logg  # dE/dK(x)
                    if wp.static(MOD == K_GLOBAL):
                        g_kg += gkk
                    else:
                        nk = knot_x.shape[0]
                        if ki < 0:
                            g_k[knot_gauss[0]] += gkk
                        elif ki >= nk - 1:
                            g_k[knot_gauss[nk - 1]] += gkk
                        else:
                            h = knot_x[ki + 1] - knot_x[ki]
                            i0 = knot_gauss[ki]
                            i1 = knot_gauss[ki + 1]
                            if h < KNOT_EPS:
                                g_k[i1] += gkk
                            else:
                                u = (x - knot_x[ki]) / h
                                g_k[i0] += gkk * (1.0 - u)
                                g_k[i1] += gkk * u
                                slope = (knot_y[ki + 1] - knot_y[ki]) / h
                                g_mu[i0] -= gkk * slope * (1.0 - u)
                                g_mu[i1] -= gkk * slope * u
            # step back: R_{j-1} = q_j / T_j + exp(lt_j) R_j
            if wp.static(VIS == VIS_TRANSMITTANCE):
                R = w * r + tr * R
            else:
                R = w * alpha + tr * R
            lsuf += lt

        if wp.static(TABLE):
            if run_node >= 0:
                add_node_pair(out_acc, row, q.node_col + run_node, run_lo, run_hi)
        if wp.static(WIDGETS):
            if run_cell >= 0:
                add_node_quad(node2d_acc, row2, run_cell, n_gg, run_quad)
        if wp.static(PARAM_VECS):
            for gi in range(ng):
                wp.atomic_add(out_acc, row, 3 + gi, wp.float64(g_a[gi]))
                wp.atomic_add(out_acc, row, 3 + ng + gi, wp.float64(g_mu[gi]))
                wp.atomic_add(out_acc, row, 3 + 2 * ng + gi, wp.float64(g_sig[gi]))
                if wp.static(MOD == K_PER_GAUSSIAN):
                    wp.atomic_add(out_acc, row, 3 + 3 * ng + gi, wp.float64(g_k[gi]))
        if wp.static(MOD == K_GLOBAL):
            wp.atomic_add(out_acc, row, 3 + 3 * ng, wp.float64(g_kg))

    return wp.kernel(enable_backward=False, module="unique", grid_stride=False)(adjoint)  # lean launch: a ray a thread


@wp.kernel(enable_backward=False)
def node_table_kernel(gauss: wp.array(dtype=wp.vec3), nodes: wp.array(dtype=float)):
    """One thread: the mixture's sum S at node k (x = k / (n - 1)), not clipped (lookups clip after interpolating,
    as the march kernel's opacity table)."""
    k = wp.tid()
    nodes[k] = gaussian_sum(gauss, float(k) / float(nodes.shape[0] - 1))


@wp.kernel(enable_backward=False)
def node_grad_kernel(
    gauss: wp.array(dtype=wp.vec3),
    nodes: wp.array(dtype=float),
    node_col: int,
    chunk: int,
    acc: wp.array(dtype=wp.float64),
):
    """Thread (i, c): the chain rule dE/dtheta_i = sum_k dE/dS_k dS_k/dtheta_i over nodes [c chunk, (c+1) chunk) of
    Gaussian i, added onto acc's columns of (a_i, mu_i, sigma_i); dE/dS_k is read from acc at node_col + k (pass 2
    adds none where a lookup is clipped)."""
    gi, c = wp.tid()
    n_nodes = nodes.shape[0]
    ng = gauss.shape[0]
    gg = gauss[gi]
    d_a = wp.float64(0.0)
    d_mu = wp.float64(0.0)
    d_sig = wp.float64(0.0)
    for k in range(c * chunk, wp.min((c + 1) * chunk, n_nodes)):
        z = (float(k) / float(n_nodes - 1) - gg[1]) * gg[2]  # the node's x, as `node_table_kernel`
        g = acc[node_col + k]
        if wp.abs(z) <= GAUSS_CUTOFF and g != wp.float64(0.0):
            e = wp.float64(wp.exp(-0.5 * z * z))
            d_a += g * e
            d_mu += g * e * wp.float64(gg[0] * z * gg[2])
            d_sig += g * e * wp.float64(gg[0] * z * z * gg[2])
    wp.atomic_add(acc, 3 + gi, d_a)
    wp.atomic_add(acc, 3 + ng + gi, d_mu)
    wp.atomic_add(acc, 3 + 2 * ng + gi, d_sig)


@wp.kernel(enable_backward=False)
def node_error_kernel(gauss: wp.array(dtype=wp.vec3), nodes: wp.array(dtype=float), out: wp.array(dtype=float)):
    """Thread (cell, j): |table lookup - mixture| at x = (cell + j / 8) h, j = 1..7, max-reduced into out[0], and the
    largest value seen into out[1]: the device twin of `warpvh.engine.table_error` for the node table."""
    tid = wp.tid()
    cell = tid // 7
    u = float(tid % 7 + 1) / 8.0
    x = (float(cell) + u) / float(nodes.shape[0] - 1)
    exact = gaussian_mixture(gauss, x)
    wp.atomic_max(out, 0, wp.abs(wp.min(wp.lerp(nodes[cell], nodes[cell + 1], u), 1.0) - exact))
    wp.atomic_max(out, 1, wp.max(exact, wp.min(nodes[cell], 1.0)))


@wp.kernel(enable_backward=False)
def support_mask_kernel(
    brick_x: wp.array3d(dtype=wp.vec2),
    important: wp.array3d(dtype=wp.uint8),
    gauss: wp.array(dtype=wp.vec3),
    reach_sigmas: float,
    pad: float,
    mask: wp.array3d(dtype=wp.uint8),
):
    """One thread per brick: 1 where it holds important values or where its value range [lo, hi] meets some
    Gaussian's support [mu - r, mu + r], r = reach_sigmas sigma + pad (+1e-6 for float32 rounding)."""
    k, j, i = wp.tid()
    m = important[k, j, i]
    x = brick_x[k, j, i]
    for gi in range(gauss.shape[0]):
        if m == wp.uint8(0):
            gg = gauss[gi]
            r = reach_sigmas / gg[2] + pad + 1e-6
            if x[0] <= gg[1] + r and x[1] >= gg[1] - r:
                m = wp.uint8(1)
    mask[k, j, i] = m
