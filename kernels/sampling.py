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


# cell_lerp(vol, i, j, k, t): trilinear blend of the cell with lower corner [k, j, i] at fractions t, its 8 corner
# loads from one base address plus the array's strides. Warp's own indexing redoes the negative-index wrap and a
# 64-bit stride product per corner, and the march is bound by instruction issue. One overload per stored dtype.
_CELL = """
const char* p = (const char*)vol.data + (wp::int64)k * vol.strides[0] + (wp::int64)j * vol.strides[1]
    + (wp::int64)i * vol.strides[2];
const wp::int64 sx = vol.strides[2], sy = vol.strides[1], sz = vol.strides[0];
typedef decltype(vol.data) P;
#define AT(o) CONVERT(*(const P)(p + (o)))
auto c00 = wp::lerp(AT(0), AT(sx), t[0]);
auto c10 = wp::lerp(AT(sy), AT(sy + sx), t[0]);
auto c01 = wp::lerp(AT(sz), AT(sz + sx), t[0]);
auto c11 = wp::lerp(AT(sz + sy), AT(sz + sy + sx), t[0]);
#undef AT
return wp::lerp(wp::lerp(c00, c10, t[1]), wp::lerp(c01, c11, t[1]), t[2]);
"""
_CELL_SCALAR = _CELL.replace("CONVERT", "static_cast<float>")
_CELL_VECTOR = _CELL.replace("CONVERT", "")


@wp.func_native(_CELL_SCALAR)
def cell_lerp(vol: wp.array3d(dtype=wp.float32), i: int, j: int, k: int, t: wp.vec3) -> float: ...


@wp.func_native(_CELL_SCALAR)
def cell_lerp(vol: wp.array3d(dtype=wp.uint8), i: int, j: int, k: int, t: wp.vec3) -> float: ...  # noqa: F811


@wp.func_native(_CELL_SCALAR)
def cell_lerp(vol: wp.array3d(dtype=wp.uint16), i: int, j: int, k: int, t: wp.vec3) -> float: ...  # noqa: F811


@wp.func_native(_CELL_SCALAR)
def cell_lerp(vol: wp.array3d(dtype=wp.int16), i: int, j: int, k: int, t: wp.vec3) -> float: ...  # noqa: F811


@wp.func_native(_CELL_VECTOR)
def cell_lerp(vol: wp.array3d(dtype=wp.vec2), i: int, j: int, k: int, t: wp.vec3) -> wp.vec2: ...  # noqa: F811


@wp.func_native(_CELL_VECTOR)
def cell_lerp(vol: wp.array3d(dtype=wp.vec3), i: int, j: int, k: int, t: wp.vec3) -> wp.vec3: ...  # noqa: F811


# lerp_at(table, i, u): lerp(table[i], table[i + 1], u) for 0 <= i < len(table) - 1 (no index wrap: the caller
# clamps i). One overload per table dtype.
_LERP = """typedef decltype(table.data) P;
const char* p = (const char*)table.data + (wp::int64)i * table.strides[0];
return wp::lerp(*(const P)p, *(const P)(p + table.strides[0]), u);"""


@wp.func_native(_LERP)
def lerp_at(table: wp.array(dtype=float), i: int, u: float) -> float: ...


@wp.func_native(_LERP)
def lerp_at(table: wp.array(dtype=wp.vec2), i: int, u: float) -> wp.vec2: ...  # noqa: F811


@wp.func
def trilinear(vol: Any, f: wp.vec3):
    """Trilinear interpolation of an array3d at index f (clamped): float32 for scalar dtypes, vec2/vec3 for those."""
    g = clamp_index(f, vol)
    c = cell_of(g, vol)
    return cell_lerp(vol, c[0], c[1], c[2], g - wp.vec3(float(c[0]), float(c[1]), float(c[2])))


@wp.func
def nearest(vol: Any, f: wp.vec3) -> float:
    """Value of the voxel nearest to index f (clamped)."""
    g = clamp_index(f, vol)
    return float(vol[int(g[2] + 0.5), int(g[1] + 0.5), int(g[0] + 0.5)])


@wp.func
def texture_value(tex: wp.Texture3D, f: wp.vec3, scale: float) -> float:
    """Hardware-filtered value at index f; ``scale`` undoes the texture's integer normalisation."""
    return wp.texture_sample(tex, wp.vec3(f[0] + 0.5, f[1] + 0.5, f[2] + 0.5), dtype=float) * scale
