"""Sampling of volumes stored as `wp.array3d` ([z, y, x], any scalar dtype) or `wp.Texture3D`.

Positions are continuous voxel indices ``f = (x, y, z)``: voxel centre ``[k, j, i]`` is at ``f = (i, j, k)``.
"""

from typing import Any

import warp as wp

from . import variant_cache


@wp.func
def clamp_index(f: wp.vec3, vol: Any) -> wp.vec3:
    """Clamp a continuous index to the hull of the voxel centres."""
    return wp.vec3(
        wp.clamp(f[0], 0.0, float(vol.shape[2] - 1)),
        wp.clamp(f[1], 0.0, float(vol.shape[1] - 1)),
        wp.clamp(f[2], 0.0, float(vol.shape[0] - 1)),
    )


# cell_lerp(vol, i, j, k, t): trilinear blend of the cell with lower corner [k, j, i] at fractions t. The volumes are
# contiguous C-order arrays (`Volume` and the gradient kernels make them so), so the 8 corners are read from one
# element pointer: x neighbours at immediate offsets, the y/z rows one unsigned step each, only k * plane in 64 bits
# (one wide multiply-add). The march is bound by instruction issue and loads; Warp's own indexing costs a 64-bit
# stride product and a negative-index wrap per corner.
# AT(p) loads one element; a vec2 as one 8-byte load (Warp's vec2 is only 4-byte aligned, so it would take two).
# LERP is a + (b - a) t: exact on a plateau (Warp's lerp, a (1 - t) + b t, can give a constant cell a value an ulp
# below it, and a plateau on a bin edge then leaves its bin), and one add and one fused multiply-add.
# One overload per stored dtype.
_CELL = """
typedef decltype(vol.data) P;
AT_DEF
auto LERP = [](auto a, auto b, float t) { return a + (b - a) * t; };
const unsigned nx = vol.shape[2], plane = vol.shape[1] * nx;
const P q = vol.data + ((wp::uint64)(unsigned)k * plane + ((unsigned)j * nx + (unsigned)i));
const P qy = q + nx, qz = q + plane, qzy = qz + nx;
auto c00 = LERP(AT(q), AT(q + 1), t[0]);
auto c10 = LERP(AT(qy), AT(qy + 1), t[0]);
auto c01 = LERP(AT(qz), AT(qz + 1), t[0]);
auto c11 = LERP(AT(qzy), AT(qzy + 1), t[0]);
return LERP(LERP(c00, c10, t[1]), LERP(c01, c11, t[1]), t[2]);
"""
_AT_SCALAR = "auto AT = [](P p) { return static_cast<float>(*p); };"
_AT_VEC2 = """struct alignas(8) F2 { float x, y; };
auto AT = [](P p) { const F2 v = *reinterpret_cast<const F2*>(p); return wp::vec2(v.x, v.y); };"""
_AT_VEC3 = "auto AT = [](P p) { return *p; };"
_CELL_SCALAR = _CELL.replace("AT_DEF", _AT_SCALAR)


@wp.func_native(_CELL_SCALAR)
def cell_lerp(vol: wp.array3d(dtype=wp.float32), i: int, j: int, k: int, t: wp.vec3) -> float: ...


@wp.func_native(_CELL_SCALAR)
def cell_lerp(vol: wp.array3d(dtype=wp.uint8), i: int, j: int, k: int, t: wp.vec3) -> float: ...  # noqa: F811


@wp.func_native(_CELL_SCALAR)
def cell_lerp(vol: wp.array3d(dtype=wp.uint16), i: int, j: int, k: int, t: wp.vec3) -> float: ...  # noqa: F811


@wp.func_native(_CELL_SCALAR)
def cell_lerp(vol: wp.array3d(dtype=wp.int16), i: int, j: int, k: int, t: wp.vec3) -> float: ...  # noqa: F811


@wp.func_native(_CELL.replace("AT_DEF", _AT_VEC2))
def cell_lerp(vol: wp.array3d(dtype=wp.vec2), i: int, j: int, k: int, t: wp.vec3) -> wp.vec2: ...  # noqa: F811


@wp.func_native(_CELL.replace("AT_DEF", _AT_VEC3))
def cell_lerp(vol: wp.array3d(dtype=wp.vec3), i: int, j: int, k: int, t: wp.vec3) -> wp.vec3: ...  # noqa: F811


# lerp_at(table, i, u): lerp(table[i], table[i + 1], u) for 0 <= i < len(table) - 1 of a contiguous table (no index
# wrap: the caller clamps i). One overload per table dtype.
_LERP = "return wp::lerp(table.data[i], table.data[i + 1], u);"
_LERP_VEC2 = f"""typedef decltype(table.data) P;
{_AT_VEC2}
return wp::lerp(AT(table.data + i), AT(table.data + i + 1), u);"""


@wp.func_native(_LERP)
def lerp_at(table: wp.array(dtype=float), i: int, u: float) -> float: ...


@wp.func_native(_LERP_VEC2)
def lerp_at(table: wp.array(dtype=wp.vec2), i: int, u: float) -> wp.vec2: ...  # noqa: F811


class _Keyed:
    """``wp.func_native`` under a key of its own (``__qualname__``): one native function per shape, not one
    overwriting the next. Warp recognises a native stub by a decorator attribute named ``func_native``."""

    @staticmethod
    def func_native(snippet: str, key: str):
        def decorate(f):
            f.__qualname__ = key
            return wp.func_native(snippet)(f)

        return decorate


_DTYPE_NAMES = {wp.float32: "f32", wp.uint8: "u8", wp.uint16: "u16", wp.int16: "i16", wp.vec2: "v2", wp.vec3: "v3"}
_AT_OF = {wp.vec2: _AT_VEC2, wp.vec3: _AT_VEC3}


@variant_cache
def trilinear_fixed(dtype, shape: tuple[int, int, int]):
    """`trilinear` for contiguous arrays of one ``shape`` (nz, ny, nx), known at compile time: the cell clamps and
    the corner offsets become constants (immediate operands; one kernel variant per shape)."""
    nz, ny, nx = (int(v) for v in shape)
    if min(nz, ny, nx) < 2:
        raise ValueError(f"trilinear_fixed: every axis needs >= 2 voxels, got {shape}")
    shape_line = "const unsigned nx = vol.shape[2], plane = vol.shape[1] * nx;"
    assert shape_line in _CELL
    snippet = _CELL.replace("AT_DEF", _AT_OF.get(dtype, _AT_SCALAR))
    snippet = snippet.replace(shape_line, f"const unsigned nx = {nx}u, plane = {ny * nx}u;")
    tag = f"{_DTYPE_NAMES[dtype]}_{nz}_{ny}_{nx}"
    key = f"cell_lerp_{tag}"
    # Warp reads a native function's return type from its decorated source: one literal stub per return type
    if dtype is wp.vec2:

        @_Keyed.func_native(snippet, key)
        def cell(vol: wp.array3d(dtype=dtype), i: int, j: int, k: int, t: wp.vec3) -> wp.vec2: ...

    elif dtype is wp.vec3:

        @_Keyed.func_native(snippet, key)
        def cell(vol: wp.array3d(dtype=dtype), i: int, j: int, k: int, t: wp.vec3) -> wp.vec3: ...

    else:

        @_Keyed.func_native(snippet, key)
        def cell(vol: wp.array3d(dtype=dtype), i: int, j: int, k: int, t: wp.vec3) -> float: ...

    def sample(vol: wp.array3d(dtype=dtype), f: wp.vec3):
        i, u = cell_axis(f[0], nx)
        j, v = cell_axis(f[1], ny)
        k, w = cell_axis(f[2], nz)
        return cell(vol, i, j, k, wp.vec3(u, v, w))

    sample.__qualname__ = f"trilinear_{tag}"
    return wp.func(sample)


@wp.func
def cell_axis(f: float, n: int):
    """Lower corner c in [0, n - 2] of the cell of index f along an axis of n >= 2 voxels, and the fraction of f
    in it: the cell of f clamped to [0, n - 1], without the float clamp (f is a position in or near the box,
    |f| < 2^31)."""
    c = wp.clamp(int(f), 0, n - 2)
    return c, wp.clamp(f - float(c), 0.0, 1.0)


@wp.func
def trilinear(vol: Any, f: wp.vec3):
    """Trilinear interpolation of an array3d at index f (clamped): float32 for scalar dtypes, vec2/vec3 for those."""
    i, u = cell_axis(f[0], vol.shape[2])
    j, v = cell_axis(f[1], vol.shape[1])
    k, w = cell_axis(f[2], vol.shape[0])
    return cell_lerp(vol, i, j, k, wp.vec3(u, v, w))


@wp.func
def nearest(vol: Any, f: wp.vec3) -> float:
    """Value of the voxel nearest to index f (clamped)."""
    g = clamp_index(f, vol)
    return float(vol[int(g[2] + 0.5), int(g[1] + 0.5), int(g[0] + 0.5)])


@wp.func
def texture_value(tex: wp.Texture3D, f: wp.vec3) -> float:
    """Hardware-filtered sample at index f, in the texture's units (normalised for integer data)."""
    return wp.texture_sample(tex, wp.vec3(f[0] + 0.5, f[1] + 0.5, f[2] + 0.5), dtype=float)
