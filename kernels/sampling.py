"""Sampling of volumes stored as `wp.array3d` ([z, y, x], any scalar dtype) or `wp.Texture3D`.

Positions are continuous voxel indices ``f = (x, y, z)``: voxel centre ``[k, j, i]`` is at ``f = (i, j, k)``.
"""

from typing import Any

import warp as wp


@wp.func
def clamp_index(f: wp.vec3, vol: Any) -> wp.vec3:
    """Clamp a continuous index to the hull of the voxel centres."""
    return wp.vec3(
        wp.clamp(f[0], 0.0, float(vol.shape[2] - 1)),
        wp.clamp(f[1], 0.0, float(vol.shape[1] - 1)),
        wp.clamp(f[2], 0.0, float(vol.shape[0] - 1)),
    )


@wp.func
def cell_of(f: wp.vec3, vol: Any) -> wp.vec3i:
    """Lower corner (i, j, k) of the trilinear cell holding the (clamped) index f."""
    return wp.vec3i(
        wp.min(int(f[0]), vol.shape[2] - 2),
        wp.min(int(f[1]), vol.shape[1] - 2),
        wp.min(int(f[2]), vol.shape[0] - 2),
    )


@wp.func
def trilinear(vol: Any, f: wp.vec3) -> float:
    """Trilinear interpolation of a scalar array3d at index f (clamped), in float32."""
    g = clamp_index(f, vol)
    c = cell_of(g, vol)
    i = c[0]
    j = c[1]
    k = c[2]
    tx = g[0] - float(i)
    ty = g[1] - float(j)
    tz = g[2] - float(k)
    c00 = wp.lerp(float(vol[k, j, i]), float(vol[k, j, i + 1]), tx)
    c10 = wp.lerp(float(vol[k, j + 1, i]), float(vol[k, j + 1, i + 1]), tx)
    c01 = wp.lerp(float(vol[k + 1, j, i]), float(vol[k + 1, j, i + 1]), tx)
    c11 = wp.lerp(float(vol[k + 1, j + 1, i]), float(vol[k + 1, j + 1, i + 1]), tx)
    return wp.lerp(wp.lerp(c00, c10, ty), wp.lerp(c01, c11, ty), tz)


@wp.func
def trilinear_vector(vol: Any, f: wp.vec3):
    """Trilinear interpolation of a vector-valued array3d (vec2, vec3) at index f (clamped)."""
    g = clamp_index(f, vol)
    c = cell_of(g, vol)
    i = c[0]
    j = c[1]
    k = c[2]
    tx = g[0] - float(i)
    ty = g[1] - float(j)
    tz = g[2] - float(k)
    c00 = wp.lerp(vol[k, j, i], vol[k, j, i + 1], tx)
    c10 = wp.lerp(vol[k, j + 1, i], vol[k, j + 1, i + 1], tx)
    c01 = wp.lerp(vol[k + 1, j, i], vol[k + 1, j, i + 1], tx)
    c11 = wp.lerp(vol[k + 1, j + 1, i], vol[k + 1, j + 1, i + 1], tx)
    return wp.lerp(wp.lerp(c00, c10, ty), wp.lerp(c01, c11, ty), tz)


@wp.func
def nearest(vol: Any, f: wp.vec3) -> float:
    """Value of the voxel nearest to index f (clamped)."""
    g = clamp_index(f, vol)
    return float(vol[int(g[2] + 0.5), int(g[1] + 0.5), int(g[0] + 0.5)])


@wp.func
def texture_value(tex: wp.Texture3D, f: wp.vec3, scale: float) -> float:
    """Hardware-filtered value at index f; ``scale`` undoes the texture's integer normalisation."""
    return wp.texture_sample(tex, wp.vec3(f[0] + 0.5, f[1] + 0.5, f[2] + 0.5), dtype=float) * scale
