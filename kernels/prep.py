"""Per-volume device resources: gradients, brick value ranges, and the reduction of replicated bins."""

from typing import Any

import warp as wp

#: Edge of an empty-space-skipping brick, in cells: a compile-time constant of the march kernels, whose brick index
#: per sample is then a shift (as a launch parameter it had cost three integer divisions a sample: 49 of the 493 SASS
#: instructions of the skipping 1D VH's sample loop).
BRICK = wp.constant(8)


@wp.func
def central_difference(vol: Any, k: int, j: int, i: int, axis: int) -> float:
    """Derivative along one axis in data units per voxel: central inside, one-sided at the border."""
    n = vol.shape[2 - axis]
    c = wp.vec3i(i, j, k)
    lo = c
    hi = c
    lo[axis] = wp.max(c[axis] - 1, 0)
    hi[axis] = wp.min(c[axis] + 1, n - 1)
    return (float(vol[hi[2], hi[1], hi[0]]) - float(vol[lo[2], lo[1], lo[0]])) / float(hi[axis] - lo[axis])


@wp.kernel(enable_backward=False)
def gradient_kernel(
    vol: wp.array3d(dtype=Any),
    inv_spacing: wp.vec3,
    store_grad: int,
    store_gmag: int,
    out_grad: wp.array3d(dtype=wp.vec3),
    out_gmag: wp.array3d(dtype=float),
):
    """One thread: the world-space gradient (data units per world unit) and its length at voxel [k, j, i], each
    stored where asked for (the other output may be a placeholder): one kernel, so the lengths are the same bits
    whichever are stored."""
    k, j, i = wp.tid()
    g = wp.vec3(
        central_difference(vol, k, j, i, 0) * inv_spacing[0],
        central_difference(vol, k, j, i, 1) * inv_spacing[1],
        central_difference(vol, k, j, i, 2) * inv_spacing[2],
    )
    if store_grad != 0:
        out_grad[k, j, i] = g
    if store_gmag != 0:
        m = wp.max(wp.abs(g[0]), wp.max(wp.abs(g[1]), wp.abs(g[2])))  # its squares over- or underflow far sooner
        out_gmag[k, j, i] = wp.where(m > 0.0, m * wp.length(g / m), 0.0)


@wp.kernel(enable_backward=False)
def value_gradient_kernel(
    vol: wp.array3d(dtype=Any), gmag: wp.array3d(dtype=float), out_pair: wp.array3d(dtype=wp.vec2)
):
    """One thread: (value in data units, gradient magnitude) of voxel [k, j, i]."""
    k, j, i = wp.tid()
    out_pair[k, j, i] = wp.vec2(float(vol[k, j, i]), gmag[k, j, i])


@wp.kernel(enable_backward=False)
def brick_range_kernel(vol: wp.array3d(dtype=Any), brick: int, out_range: wp.array4d(dtype=float)):
    """One thread: min and max over the voxels that trilinear samples in brick [bk, bj, bi] can touch."""
    bk, bj, bi = wp.tid()
    lo = float(3.4e38)
    hi = float(-3.4e38)
    for k in range(bk * brick, wp.min((bk + 1) * brick + 1, vol.shape[0])):
        for j in range(bj * brick, wp.min((bj + 1) * brick + 1, vol.shape[1])):
            for i in range(bi * brick, wp.min((bi + 1) * brick + 1, vol.shape[2])):
                v = float(vol[k, j, i])
                lo = wp.min(lo, v)
                hi = wp.max(hi, v)
    out_range[bk, bj, bi, 0] = lo
    out_range[bk, bj, bi, 1] = hi


@wp.kernel(enable_backward=False)
def sum_replicas_kernel(reps: wp.array2d(dtype=Any), scale: wp.float64, chunk: int, out: wp.array(dtype=wp.float64)):
    """Thread (b, c): the float64 sum of bin b over replicas [c chunk, (c + 1) chunk), times scale, added onto out[b]
    (by an atomic add: one chunk of all rows keeps the row order)."""
    b, c = wp.tid()
    s = wp.float64(0.0)
    for r in range(c * chunk, wp.min((c + 1) * chunk, reps.shape[0])):
        s += wp.float64(reps[r, b])
    wp.atomic_add(out, b, s * scale)
