"""Seeded synthetic volumes with known structure, for tests, demos and benchmarks.

Every generator has the signature ``fn(size=64, *, seed=0, dtype="float32") -> numpy.ndarray`` and returns an
array of shape ``(nz, ny, nx)`` indexed ``[z, y, x]``; ``size`` is an int (cube) or ``(nx, ny, nz)``. Voxel
centres sit at normalised positions ``linspace(-1, 1, n)`` along each axis, so all lengths below are in units
of the box half-width. Edges are partial-volume ramps one voxel wide, so trilinear interpolation is meaningful.
A size whose generation would not fit in this machine's memory is refused before anything is allocated, and a
grid too coarse for a scene's structure (one value everywhere) warns.

Values are built in [0, 1] (``dtype="float32"``); ``"uint16"`` gives ``round(value * 4095)``, ``"uint8"``
gives ``round(value * 255)`` and ``"int16"`` gives ``round(value * 4095) - 1024``. The head phantom is
designed in 12-bit CT units, so its float values are ``ct / 4095``.

``STRUCTURE[name]`` documents each scene's geometry and values (``"seeded"`` says whether ``seed`` changes the
output), and ``suggested_tf(name)`` gives Gaussian opacity peaks ``(value, opacity, sigma)`` for a good view.
"""

from __future__ import annotations

import math
import sys
import warnings
from collections.abc import Callable

import numpy as np

from ._common import (
    CT_MAX,
    DTYPES,
    Grid,
    Size,
    check_dtype,
    check_memory,
    check_seed,
    check_size,
    coverage_,
    make_grid,
    paint_,
    radial_layers,
    radius,
    to_dtype,
)

__all__ = [
    "DTYPES",
    "SCENES",
    "STRUCTURE",
    "constant",
    "eccentric_blob",
    "grid_coordinates",
    "head_phantom",
    "make",
    "nested_hemispheres",
    "nested_shells",
    "slab",
    "suggested_tf",
    "thin_shell",
    "vortex",
]

Core = Callable[[Grid, np.random.Generator], np.ndarray]


def _generate(core: Core, size: Size, seed: int, dtype: object, volumes: float) -> np.ndarray:
    """Validate the public arguments, run ``core`` on the grid and convert to ``dtype``.

    ``volumes``: the most float32 arrays of the grid's size that ``core`` and the conversion hold at once (measured
    with tracemalloc, rounded up), for the memory check. A scene that comes out as one value everywhere (a grid
    too coarse for its structure) warns.
    """
    dims = check_size(size)
    seed = check_seed(seed)
    dtype = check_dtype(dtype)
    name = core.__name__.lstrip("_")
    check_memory(dims, volumes, name)
    out = to_dtype(core(make_grid(dims), np.random.default_rng(seed)), dtype)
    if core is not _constant:
        lo, hi = out.min(), out.max()
        if lo == hi:
            nx, ny, nz = dims
            warnings.warn(
                f"{name} at {nx}x{ny}x{nz} ({dtype}) is {lo.item()} everywhere: the grid is too coarse for the "
                "scene's structure; use a larger size",
                stacklevel=_caller_level(),
            )
    return out


def _caller_level() -> int:
    """The ``stacklevel`` of a warning from `_generate` that names the first caller outside this module."""
    frame, level = sys._getframe(1), 1
    while frame is not None and frame.f_code.co_filename == __file__:
        frame, level = frame.f_back, level + 1
    return level


def grid_coordinates(size: Size = 64) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Normalised voxel-centre coordinates used by every scene.

    Args:
        size: Int (cube) or ``(nx, ny, nz)``.

    Returns:
        ``(z, y, x)`` float32 arrays of shapes ``(nz, 1, 1)``, ``(1, ny, 1)``, ``(1, 1, nx)`` (as ``np.ogrid``),
        each holding ``linspace(-1, 1, n)``.
    """
    g = make_grid(check_size(size))
    return g.z, g.y, g.x


# --- nested_shells (paper fig. 5) -------------------------------------------------------------------------

_SHELL_LAYERS = ((0.2, 0.375, 0.25), (0.375, 0.55, 0.45), (0.55, 0.725, 0.65), (0.725, 0.9, 0.85))


def _nested_shells(g: Grid, rng: np.random.Generator) -> np.ndarray:
    return radial_layers(radius(g), _SHELL_LAYERS, g.h)


def nested_shells(size: Size = 64, *, seed: int = 0, dtype: str = "float32") -> np.ndarray:
    """Four concentric spherical layers, brighter outwards, with an empty core and empty outside (fig. 5).

    Layers ``(inner_radius, outer_radius, value)`` are in ``STRUCTURE["nested_shells"]["layers"]``. Interpolation
    between the outer layer and the empty outside creates thin skins of every lower value. ``seed`` is unused.

    Args:
        size: Int (cube) or ``(nx, ny, nz)``; at least 2 per axis.
        seed: Accepted for a uniform signature; the scene is deterministic.
        dtype: One of ``"float32"``, ``"uint16"``, ``"uint8"``, ``"int16"``.

    Returns:
        Array of shape ``(nz, ny, nx)`` and ``dtype``.
    """
    return _generate(_nested_shells, size, seed, dtype, 4.5)


# --- nested_hemispheres (paper fig. 7) --------------------------------------------------------------------

_HEMI_LAYERS = ((0.15, 0.4, 0.9), (0.4, 0.65, 0.6), (0.65, 0.9, 0.3))  # blue, yellow, red
_HEMI_CUT_Z = 0.0


def _nested_hemispheres(g: Grid, rng: np.random.Generator) -> np.ndarray:
    out = radial_layers(radius(g), _HEMI_LAYERS, g.h)
    out *= coverage_(g.z - np.float32(_HEMI_CUT_Z), g.h)  # keep z > cut
    return out


def nested_hemispheres(size: Size = 64, *, seed: int = 0, dtype: str = "float32") -> np.ndarray:
    """Three nested hemispherical shells, open towards -z (fig. 7).

    The shells of ``nested_shells``-like layers are kept only where ``z > 0``. Seen from +z the outer red
    shell (low value) occludes the yellow and blue ones; seen from -z all three are visible in the open bowl.
    ``seed`` is unused.

    Args:
        size: Int (cube) or ``(nx, ny, nz)``; at least 2 per axis.
        seed: Accepted for a uniform signature; the scene is deterministic.
        dtype: One of ``"float32"``, ``"uint16"``, ``"uint8"``, ``"int16"``.

    Returns:
        Array of shape ``(nz, ny, nx)`` and ``dtype``.
    """
    return _generate(_nested_hemispheres, size, seed, dtype, 4.5)


# --- head_phantom (paper figs. 1a, 12) --------------------------------------------------------------------

_HEAD_CT = {"air": 24, "fat": 930, "brain": 1030, "skin": 1070, "muscle": 1100, "vessel": 1450, "bone": 2300}
_HEAD_AXES = (0.78, 0.92, 0.88)  # ellipsoid semi-axes (x, y, z)
_HEAD_RHO_TO_DIST = 0.85  # approximate distance per unit of ellipsoidal radius rho
_HEAD_LAYERS = (("skin", 1.0), ("fat", 0.955), ("muscle", 0.91), ("bone", 0.85), ("brain", 0.74))  # outer rho
_HEAD_SCALP_RHO = 0.88  # scalp vessels run inside the muscle layer
_HEAD_NOISE_CT = 6.0
_HEAD_N_VESSELS = (2, 2)  # (brain, scalp)
_HEAD_VESSEL_RADIUS = (0.03, 0.045)
_HEAD_N_OUTLIERS = (8, 8)  # (high, zero)
_HEAD_OUTLIER_MIN_CT = 3000


def _brain_vessel(g: Grid, rng: np.random.Generator) -> np.ndarray:
    """Coverage of a wobbly tube running along z (in-plane distance approximates the tube distance)."""
    cx, cy = (float(v) for v in rng.uniform(-0.3, 0.3, 2) * _HEAD_AXES[:2])
    amp = rng.uniform(0.05, 0.12, 2)
    freq = rng.uniform(1.5, 3.0, 2)
    phase = rng.uniform(0.0, 2.0 * math.pi, 2)
    r_v = float(rng.uniform(*_HEAD_VESSEL_RADIUS))
    px = cx + np.float32(amp[0]) * np.sin(np.float32(freq[0]) * g.z + np.float32(phase[0]))
    py = cy + np.float32(amp[1]) * np.sin(np.float32(freq[1]) * g.z + np.float32(phase[1]))
    d = np.square(g.x - px) + np.square(g.y - py)
    np.sqrt(d, out=d)
    return coverage_(np.subtract(r_v, d, out=d), g.h)


def _scalp_vessel(g: Grid, rng: np.random.Generator, rho: np.ndarray, phi: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Coverage of a tube winding around the skull at ``rho = _HEAD_SCALP_RHO`` between two heights."""
    phi0 = float(rng.uniform(-math.pi, math.pi))
    amp, freq, phase = (float(v) for v in (rng.uniform(0.1, 0.3), rng.uniform(1.5, 3.0), rng.uniform(0, 2 * math.pi)))
    z_lo, z_hi = float(rng.uniform(-0.7, -0.2)), float(rng.uniform(0.2, 0.7))
    r_v = float(rng.uniform(*_HEAD_VESSEL_RADIUS))
    dphi = phi - (phi0 + amp * np.sin(freq * g.z + phase) + math.pi)
    np.mod(dphi, 2.0 * math.pi, out=dphi)
    dphi -= math.pi
    np.abs(dphi, out=dphi)
    dphi *= s  # tangential distance
    d_rad = rho - _HEAD_SCALP_RHO
    d_rad *= _HEAD_RHO_TO_DIST
    d = np.hypot(dphi, d_rad, out=dphi)
    m = coverage_(np.subtract(r_v, d, out=d), g.h)
    m *= coverage_(np.minimum(g.z - z_lo, z_hi - g.z), g.h)
    return m


def _head_phantom(g: Grid, rng: np.random.Generator) -> np.ndarray:
    ax, ay, az = _HEAD_AXES
    xs, ys, zs = g.x / ax, g.y / ay, g.z / az
    rho = radius(Grid(xs, ys, zs, g.spacing))
    w = g.h / _HEAD_RHO_TO_DIST  # edge width in rho units
    out = np.full(g.shape, _HEAD_CT["air"], dtype=np.float32)
    phi = np.arctan2(ys, xs)  # (1, ny, nx)
    s = np.hypot(g.x, g.y)
    brain = None
    for name, rho_out in _HEAD_LAYERS:
        if name == "bone":  # scalp vessels lie in the muscle, under the skin and over the skull
            for _ in range(_HEAD_N_VESSELS[1]):
                paint_(out, _scalp_vessel(g, rng, rho, phi, s), _HEAD_CT["vessel"])
        m = coverage_(np.subtract(rho_out, rho, dtype=np.float32), w)
        paint_(out, m, _HEAD_CT[name])
        brain = m
    del rho, m
    for _ in range(_HEAD_N_VESSELS[0]):  # brain vessels, clipped to the brain
        v = _brain_vessel(g, rng)
        v *= brain
        paint_(out, v, _HEAD_CT["vessel"])
    del brain
    noise = rng.standard_normal(g.shape, dtype=np.float32)
    noise *= _HEAD_NOISE_CT
    out += noise
    del noise
    # Outliers inside the head: a few bright (metal-like, up to 4095) and a few zero voxels.
    n_hi, n_lo = _HEAD_N_OUTLIERS
    pos = rng.uniform(-0.5, 0.5, (n_hi + n_lo, 3)) * _HEAD_AXES  # inside the ellipsoid, (x, y, z)
    idx = np.rint((pos + 1.0) * 0.5 * (np.array(g.shape[::-1]) - 1)).astype(np.intp)
    hi = rng.uniform(_HEAD_OUTLIER_MIN_CT, CT_MAX, n_hi)
    hi[0] = CT_MAX
    out[idx[:n_hi, 2], idx[:n_hi, 1], idx[:n_hi, 0]] = hi
    out[idx[n_hi:, 2], idx[n_hi:, 1], idx[n_hi:, 0]] = 0.0
    out[idx[0, 2], idx[0, 1], idx[0, 0]] = CT_MAX  # last: outliers that share its voxel do not hide the maximum
    np.clip(out, 0.0, CT_MAX, out=out)
    out *= 1.0 / CT_MAX
    return out


def head_phantom(size: Size = 64, *, seed: int = 0, dtype: str = "float32") -> np.ndarray:
    """CT-like head: air, skin, fat, muscle, skull bone, brain, contrast vessels and outliers (fig. 1a).

    Nested ellipsoids (semi-axes ``STRUCTURE["head_phantom"]["semi_axes"]``) in ellipsoidal radius ``rho``:
    skin to 1.0, fat to 0.955, muscle to 0.91, bone to 0.85, brain to 0.74. Tissues have 12-bit CT values
    (``"ct_values"``; float values are ``ct / 4095``). The seed places two wobbly vessels through the brain and
    two winding through the muscle layer, draws Gaussian noise (sigma 6 CT units) and places 8 bright outliers
    (3000..4095, one exactly 4095) and 8 zero voxels inside the head (outliers that fall on one voxel share it:
    the 4095 one always stays, so the maximum is 4095 at every size).

    Args:
        size: Int (cube) or ``(nx, ny, nz)``; at least 2 per axis.
        seed: Controls vessel paths, noise and outlier locations.
        dtype: One of ``"float32"``, ``"uint16"`` (12-bit CT values), ``"uint8"``, ``"int16"`` (about HU).

    Returns:
        Array of shape ``(nz, ny, nx)`` and ``dtype``.
    """
    return _generate(_head_phantom, size, seed, dtype, 5.5)


# --- vortex (paper figs. 1b, 14) --------------------------------------------------------------------------

_VORTEX_N_TUBES = 6
_VORTEX_CENTRE_BOX = 0.35
_VORTEX_CORE_RADIUS = (0.2, 0.35)
_VORTEX_STRENGTH = (1.0, 2.0)
_VORTEX_MODULATION = 0.3
_VORTEX_WAVENUMBER = math.pi


def _vortex(g: Grid, rng: np.random.Generator) -> np.ndarray:
    total = np.zeros(g.shape, dtype=np.float32)
    for _ in range(_VORTEX_N_TUBES):
        p = [float(v) for v in rng.uniform(-_VORTEX_CENTRE_BOX, _VORTEX_CENTRE_BOX, 3)]
        t = rng.standard_normal(3)
        tx, ty, tz = (float(v) for v in t / np.linalg.norm(t))
        rc = float(rng.uniform(*_VORTEX_CORE_RADIUS))
        strength = float(rng.uniform(*_VORTEX_STRENGTH))
        phase = float(rng.uniform(0.0, 2.0 * math.pi))
        dx, dy, dz = g.x - p[0], g.y - p[1], g.z - p[2]
        axial = (tx * dx + ty * dy) + tz * dz
        d2 = (np.square(dx) + np.square(dy)) + np.square(dz)
        d2 -= np.square(axial)
        d2 *= -1.0 / (rc * rc)
        core = np.exp(d2, out=d2)  # Lamb-Oseen vorticity profile
        axial *= _VORTEX_WAVENUMBER
        axial += phase
        mod = np.sin(axial, out=axial)  # strength varies along the tube (stretching)
        mod *= _VORTEX_MODULATION
        mod += 1.0 - _VORTEX_MODULATION
        core *= mod
        core *= strength
        total += core
    np.negative(total, out=total)
    np.exp(total, out=total)
    return np.subtract(1.0, total, out=total)


def vortex(size: Size = 64, *, seed: int = 0, dtype: str = "float32") -> np.ndarray:
    """Smooth vorticity-magnitude-like field of a few Lamb-Oseen vortex tubes (figs. 1b, 14).

    The seed draws 6 straight tubes (axis point in ``[-0.35, 0.35]^3``, random direction, core radius
    0.2..0.35, strength 1..2, strength modulated by ``0.7 + 0.3 sin(pi s + phase)`` along the axis). The value
    is ``1 - exp(-sum_i strength_i exp(-d_i^2 / rc_i^2))``: smooth, in [0, 1), with no strong occluder.

    Args:
        size: Int (cube) or ``(nx, ny, nz)``; at least 2 per axis.
        seed: Controls tube placement, orientation, radius and strength.
        dtype: One of ``"float32"``, ``"uint16"``, ``"uint8"``, ``"int16"``.

    Returns:
        Array of shape ``(nz, ny, nx)`` and ``dtype``.
    """
    return _generate(_vortex, size, seed, dtype, 6.5)


# --- eccentric_blob ---------------------------------------------------------------------------------------

_BLOB_CENTRE = (0.5, 0.5, 0.5)  # (x, y, z): 0.75 of the box along each axis
_BLOB_SIGMA = 0.15
_BLOB_PEAK = 0.9
_BLOB_FLOOR = 1e-6


def _eccentric_blob(g: Grid, rng: np.random.Generator) -> np.ndarray:
    k = -0.5 / (_BLOB_SIGMA * _BLOB_SIGMA)
    cx, cy, cz = _BLOB_CENTRE
    ex = np.exp(k * np.square(g.x - cx)) * _BLOB_PEAK
    out = ex * np.exp(k * np.square(g.y - cy))  # separable Gaussian: one 3D product
    out = out * np.exp(k * np.square(g.z - cz))
    out[out < _BLOB_FLOOR] = 0.0  # no denormals far from the blob
    return out


def eccentric_blob(size: Size = 64, *, seed: int = 0, dtype: str = "float32") -> np.ndarray:
    """One Gaussian blob far off-centre: the case where a radial histogram about the centre fails.

    Value ``0.9 exp(-|p - c|^2 / (2 * 0.15^2))`` with centre ``c = (0.5, 0.5, 0.5)`` (x, y, z), i.e. at 0.75 of
    the box along each axis; values below 1e-6 are set to 0. ``seed`` is unused.

    Args:
        size: Int (cube) or ``(nx, ny, nz)``; at least 2 per axis.
        seed: Accepted for a uniform signature; the scene is deterministic.
        dtype: One of ``"float32"``, ``"uint16"``, ``"uint8"``, ``"int16"``.

    Returns:
        Array of shape ``(nz, ny, nx)`` and ``dtype``.
    """
    return _generate(_eccentric_blob, size, seed, dtype, 2)


# --- thin_shell -------------------------------------------------------------------------------------------

_THIN_RADIUS = 0.7
_THIN_THICKNESS_VOXELS = 2.0
_THIN_SHELL_VALUE = 0.9
_THIN_INTERIOR_VALUE = 0.3


def _thin_shell(g: Grid, rng: np.random.Generator) -> np.ndarray:
    half = 0.5 * _THIN_THICKNESS_VOXELS * g.h
    layers = (
        (0.0, _THIN_RADIUS - half, _THIN_INTERIOR_VALUE),
        (_THIN_RADIUS - half, _THIN_RADIUS + half, _THIN_SHELL_VALUE),
    )
    return radial_layers(radius(g), layers, g.h)


def thin_shell(size: Size = 64, *, seed: int = 0, dtype: str = "float32") -> np.ndarray:
    """A thin bright spherical shell (2 voxels thick, 1 voxel edges) around a soft interior.

    Shell of value 0.9 centred on radius 0.7, thickness ``2 * h`` (``h`` the coarsest voxel spacing, so the shell
    stays 2 voxels thick at every size), enclosing a ball of value 0.3; zero outside. ``seed`` is unused.

    Args:
        size: Int (cube) or ``(nx, ny, nz)``; at least 2 per axis.
        seed: Accepted for a uniform signature; the scene is deterministic.
        dtype: One of ``"float32"``, ``"uint16"``, ``"uint8"``, ``"int16"``.

    Returns:
        Array of shape ``(nz, ny, nx)`` and ``dtype``.
    """
    return _generate(_thin_shell, size, seed, dtype, 4.5)


# --- slab -------------------------------------------------------------------------------------------------

_SLAB_X_RANGE = (-0.25, 0.5)
_SLAB_VALUE = 0.6


def _slab(g: Grid, rng: np.random.Generator) -> np.ndarray:
    x0, x1 = _SLAB_X_RANGE
    hx = g.spacing[0]
    prof = coverage_(x1 - g.x, hx) - coverage_(x0 - g.x, hx)
    prof *= _SLAB_VALUE
    return np.ascontiguousarray(np.broadcast_to(prof, g.shape))


def slab(size: Size = 64, *, seed: int = 0, dtype: str = "float32") -> np.ndarray:
    """A homogeneous slab of value 0.6 for ``-0.25 < x < 0.5``, zero elsewhere (closed-form tests).

    Each voxel holds ``0.6`` times the fraction of its x-extent ``[x - hx/2, x + hx/2]`` inside the slab, so
    ``sum(values along x) * hx == 0.6 * 0.75`` exactly and voxels farther than ``hx/2`` inside hold exactly 0.6.
    The x range is asymmetric so that axis flips show. ``seed`` is unused.

    Args:
        size: Int (cube) or ``(nx, ny, nz)``; at least 2 per axis.
        seed: Accepted for a uniform signature; the scene is deterministic.
        dtype: One of ``"float32"``, ``"uint16"``, ``"uint8"``, ``"int16"``.

    Returns:
        Array of shape ``(nz, ny, nx)`` and ``dtype``.
    """
    return _generate(_slab, size, seed, dtype, 2)


# --- constant ---------------------------------------------------------------------------------------------

_CONSTANT_VALUE = 0.5


def _constant(g: Grid, rng: np.random.Generator) -> np.ndarray:
    return np.full(g.shape, _CONSTANT_VALUE, dtype=np.float32)


def constant(size: Size = 64, *, seed: int = 0, dtype: str = "float32") -> np.ndarray:
    """Every voxel holds 0.5 (``uint16``: 2048). ``seed`` is unused.

    Args:
        size: Int (cube) or ``(nx, ny, nz)``; at least 2 per axis.
        seed: Accepted for a uniform signature; the scene is deterministic.
        dtype: One of ``"float32"``, ``"uint16"``, ``"uint8"``, ``"int16"``.

    Returns:
        Array of shape ``(nz, ny, nx)`` and ``dtype``.
    """
    return _generate(_constant, size, seed, dtype, 2)


# --- registry ---------------------------------------------------------------------------------------------

SCENES: dict[str, Callable[..., np.ndarray]] = {
    "nested_shells": nested_shells,
    "nested_hemispheres": nested_hemispheres,
    "head_phantom": head_phantom,
    "vortex": vortex,
    "eccentric_blob": eccentric_blob,
    "thin_shell": thin_shell,
    "slab": slab,
    "constant": constant,
}
"""Scene name -> generator ``fn(size=64, *, seed=0, dtype="float32")``."""

STRUCTURE: dict[str, dict] = {
    "nested_shells": {
        "seeded": False,
        "layers": _SHELL_LAYERS,  # (inner_radius, outer_radius, value), inner to outer
        "background": 0.0,
    },
    "nested_hemispheres": {
        "seeded": False,
        "layers": _HEMI_LAYERS,  # (inner_radius, outer_radius, value): blue, yellow, red
        "colours": ("blue", "yellow", "red"),
        "cut_axis": "z",  # array axis 0
        "cut_position": _HEMI_CUT_Z,
        "kept_side": "+",  # voxels with z > cut_position; open towards -z
        "background": 0.0,
    },
    "head_phantom": {
        "seeded": True,
        "ct_values": dict(_HEAD_CT),
        "tissues": {k: v / CT_MAX for k, v in _HEAD_CT.items()},  # float values in [0, 1]
        "semi_axes": _HEAD_AXES,  # (x, y, z) of the skin ellipsoid
        "layers": _HEAD_LAYERS,  # (tissue, outer ellipsoidal radius rho), outer to inner
        "noise_sigma_ct": _HEAD_NOISE_CT,
        "n_vessels": {"brain": _HEAD_N_VESSELS[0], "scalp": _HEAD_N_VESSELS[1]},
        "vessel_radius": _HEAD_VESSEL_RADIUS,
        "n_outliers": {"high": _HEAD_N_OUTLIERS[0], "zero": _HEAD_N_OUTLIERS[1]},
        "outlier_range_ct": (_HEAD_OUTLIER_MIN_CT, CT_MAX),
    },
    "vortex": {
        "seeded": True,
        "n_tubes": _VORTEX_N_TUBES,
        "core_radius": _VORTEX_CORE_RADIUS,
        "strength": _VORTEX_STRENGTH,
        "value_range": (0.0, 1.0),
    },
    "eccentric_blob": {
        "seeded": False,
        "centre": _BLOB_CENTRE,  # (x, y, z) in normalised coordinates
        "sigma": _BLOB_SIGMA,
        "peak": _BLOB_PEAK,
    },
    "thin_shell": {
        "seeded": False,
        "radius": _THIN_RADIUS,
        "thickness_voxels": _THIN_THICKNESS_VOXELS,
        "shell_value": _THIN_SHELL_VALUE,
        "interior_value": _THIN_INTERIOR_VALUE,
        "background": 0.0,
    },
    "slab": {
        "seeded": False,
        "x_range": _SLAB_X_RANGE,
        "value": _SLAB_VALUE,
        "background": 0.0,
    },
    "constant": {
        "seeded": False,
        "value": _CONSTANT_VALUE,
    },
}
"""Scene name -> documented structure; lengths in units of the box half-width, values in [0, 1]."""

_T = STRUCTURE["head_phantom"]["tissues"]
_SUGGESTED_TF: dict[str, tuple[tuple[float, float, float], ...]] = {
    "nested_shells": ((0.25, 0.8, 0.02), (0.45, 0.5, 0.02), (0.65, 0.3, 0.02), (0.85, 0.1, 0.02)),
    "nested_hemispheres": ((0.3, 0.3, 0.03), (0.6, 0.6, 0.03), (0.9, 0.9, 0.03)),
    "head_phantom": (
        (round(_T["skin"], 4), 0.05, 0.004),
        (round(_T["muscle"], 4), 0.05, 0.004),
        (round(_T["vessel"], 4), 0.6, 0.02),
        (round(_T["bone"], 4), 0.8, 0.06),
    ),
    "vortex": ((0.2, 0.05, 0.04), (0.4, 0.15, 0.04), (0.6, 0.4, 0.04), (0.8, 0.8, 0.04)),
    "eccentric_blob": ((0.5, 0.3, 0.05), (0.8, 0.8, 0.05)),
    "thin_shell": ((0.3, 0.05, 0.03), (0.9, 0.9, 0.03)),
    "slab": ((0.6, 0.5, 0.05),),
    "constant": ((0.5, 0.1, 0.05),),
}
del _T


def _check_name(name: str) -> str:
    if name not in SCENES:
        raise ValueError(f"name must be one of {sorted(SCENES)}, got {name!r}")
    return name


def suggested_tf(name: str) -> list[tuple[float, float, float]]:
    """Gaussian opacity peaks for a good default view of a scene.

    Args:
        name: A key of :data:`SCENES`.

    Returns:
        List of ``(value, opacity, sigma)`` with ``value`` and ``sigma`` in [0, 1] data units.

    Raises:
        ValueError: If ``name`` is not a known scene.
    """
    return list(_SUGGESTED_TF[_check_name(name)])


def make(name: str, size: Size = 64, *, seed: int = 0, dtype: str = "float32") -> np.ndarray:
    """Generate the scene ``name``; see :data:`SCENES` and the generator docstrings.

    Args:
        name: A key of :data:`SCENES`.
        size: Int (cube) or ``(nx, ny, nz)``; at least 2 per axis.
        seed: Seed of ``numpy.random.default_rng`` for seeded scenes (``STRUCTURE[name]["seeded"]``).
        dtype: One of ``"float32"``, ``"uint16"``, ``"uint8"``, ``"int16"``.

    Returns:
        Array of shape ``(nz, ny, nx)`` and ``dtype``.

    Raises:
        ValueError: If ``name`` or ``dtype`` is unknown, ``size`` is below 2 or too large to generate in this
            machine's memory, or ``seed`` is negative.
        TypeError: If ``size`` or ``seed`` is not an int (or, for ``size``, a tuple of 3 ints).

    Warns:
        UserWarning: If the scene comes out as one value everywhere (a grid too coarse for its structure, e.g.
            ``eccentric_blob`` at size 3).
    """
    return SCENES[_check_name(name)](size, seed=seed, dtype=dtype)
