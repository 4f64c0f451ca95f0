"""Shared helpers for the synthetic scenes: argument checks, the sampling grid, partial-volume edges, dtypes.

Axis order is defined once here: arrays are indexed ``[z, y, x]`` (C order, shape ``(nz, ny, nx)``) while
sizes are given as ``(nx, ny, nz)``. Voxel centres sit at normalised positions ``linspace(-1, 1, n)`` along
each axis, so a scene looks the same at any size.
"""

from __future__ import annotations

import numbers
import os
from dataclasses import dataclass

import numpy as np

DTYPES = ("float32", "uint16", "uint8", "int16")
"""Output dtypes accepted by every generator."""

CT_MAX = 4095
"""Largest 12-bit CT value; ``uint16`` output is ``round(value * CT_MAX)``."""

HU_OFFSET = 1024
"""``int16`` output is ``round(value * CT_MAX) - HU_OFFSET`` (Hounsfield-like)."""

U8_MAX = 255
"""``uint8`` output is ``round(value * U8_MAX)``."""

Size = int | tuple[int, int, int]


@dataclass(frozen=True)
class Grid:
    """Normalised voxel-centre coordinates as broadcastable float32 arrays.

    Attributes:
        x: Shape ``(1, 1, nx)``, float32, values ``linspace(-1, 1, nx)``.
        y: Shape ``(1, ny, 1)``, float32.
        z: Shape ``(nz, 1, 1)``, float32.
        spacing: Voxel spacing ``(hx, hy, hz)`` in normalised units, ``2 / (n - 1)``.
    """

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    spacing: tuple[float, float, float]

    @property
    def shape(self) -> tuple[int, int, int]:
        """Array shape ``(nz, ny, nx)``."""
        return (self.z.shape[0], self.y.shape[1], self.x.shape[2])

    @property
    def h(self) -> float:
        """Coarsest voxel spacing, used as the width of partial-volume edges."""
        return max(self.spacing)


def _is_int(value: object) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def check_size(size: Size) -> tuple[int, int, int]:
    """Validate ``size`` and return it as ``(nx, ny, nz)``.

    Raises:
        TypeError: If ``size`` is not an int or a sequence of ints.
        ValueError: If the sequence does not have 3 entries or any entry is below 2.
    """
    if _is_int(size):
        dims = (int(size),) * 3
    elif isinstance(size, (tuple, list)):
        if len(size) != 3:
            raise ValueError(f"size must be an int or a tuple (nx, ny, nz), got {size!r}")
        if not all(_is_int(s) for s in size):
            raise TypeError(f"size must hold ints, got {size!r}")
        dims = tuple(int(s) for s in size)
    else:
        raise TypeError(f"size must be an int or a tuple (nx, ny, nz), got {type(size).__name__}")
    if min(dims) < 2:
        raise ValueError(f"size must be >= 2 along every axis, got {size!r}")
    return dims


def _memory_bytes() -> int:
    """This machine's physical memory in bytes (tests replace it)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 1 << 40


def check_memory(dims: tuple[int, int, int], volumes: float, what: str) -> None:
    """Refuse, before allocating, a grid whose generation needs more than this machine's memory.

    A scene holds up to ``volumes`` float32 arrays of the grid's size at once; past the physical memory numpy
    either fails on one allocation or, where each one fits on its own, the operating system kills the process
    without a message.

    Raises:
        ValueError: If ``volumes * 4 * nx * ny * nz`` bytes exceed the physical memory.
    """
    nx, ny, nz = dims
    need, have = volumes * 4 * nx * ny * nz, _memory_bytes()
    if need > have:
        raise ValueError(
            f"size {nx}x{ny}x{nz}: {what} needs about {need / 2**30:.3g} GiB of memory to generate, more than this "
            f"machine's {have / 2**30:.3g} GiB"
        )


def check_seed(seed: int) -> int:
    """Validate ``seed`` (a non-negative int).

    Raises:
        TypeError: If ``seed`` is not an int.
        ValueError: If ``seed`` is negative.
    """
    if not _is_int(seed):
        raise TypeError(f"seed must be an int, got {type(seed).__name__}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    return int(seed)


def check_dtype(dtype: object) -> str:
    """Validate ``dtype`` and return its canonical name, one of :data:`DTYPES`.

    Raises:
        ValueError: If ``dtype`` is not one of :data:`DTYPES`.
    """
    try:
        name = np.dtype(dtype).name
    except TypeError:
        name = None
    if name not in DTYPES:
        raise ValueError(f"dtype must be one of {DTYPES}, got {dtype!r}")
    return name


def make_grid(dims: tuple[int, int, int]) -> Grid:
    """Build the normalised grid for ``dims = (nx, ny, nz)``."""
    nx, ny, nz = dims
    x = np.linspace(-1.0, 1.0, nx, dtype=np.float32).reshape(1, 1, nx)
    y = np.linspace(-1.0, 1.0, ny, dtype=np.float32).reshape(1, ny, 1)
    z = np.linspace(-1.0, 1.0, nz, dtype=np.float32).reshape(nz, 1, 1)
    return Grid(x, y, z, (2.0 / (nx - 1), 2.0 / (ny - 1), 2.0 / (nz - 1)))


def coverage_(d: np.ndarray, width: float) -> np.ndarray:
    """Partial-volume coverage of a planar edge, computed in place.

    A voxel whose centre lies at signed distance ``d`` inside a boundary (positive inside) is covered by the
    fraction ``clip(0.5 + d / width, 0, 1)``: the exact box-filter coverage when ``width`` is the spacing.

    Args:
        d: Signed distance, float32 array of any shape; overwritten with the result.
        width: Edge width in the units of ``d``.

    Returns:
        ``d``, now holding coverage in [0, 1].
    """
    d *= 1.0 / width
    d += 0.5
    return np.clip(d, 0.0, 1.0, out=d)


def paint_(out: np.ndarray, mask: np.ndarray, value: float) -> None:
    """Composite ``value`` over ``out`` with coverage ``mask`` in place: ``out += mask * (value - out)``."""
    tmp = np.subtract(value, out, dtype=np.float32)
    tmp *= mask
    out += tmp


def radial_layers(r: np.ndarray, layers: tuple[tuple[float, float, float], ...], width: float) -> np.ndarray:
    """Sum of constant spherical layers with partial-volume edges.

    Args:
        r: Radius, float32 array of shape ``(nz, ny, nx)``.
        layers: ``(inner_radius, outer_radius, value)`` per layer; ``inner_radius <= 0`` means a solid ball.
        width: Edge width in the units of ``r``.

    Returns:
        Float32 array shaped like ``r``.
    """
    out = np.zeros_like(r)
    for r_in, r_out, value in layers:
        m = coverage_(np.subtract(r_out, r, dtype=np.float32), width)
        if r_in > 0.0:
            m -= coverage_(np.subtract(r_in, r, dtype=np.float32), width)
        m *= value
        out += m
    return out


def radius(grid: Grid, centre: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """Euclidean distance of every voxel centre from ``centre = (x, y, z)``, float32 ``(nz, ny, nx)``."""
    cx, cy, cz = (float(c) for c in centre)
    r = np.square(grid.x - cx) + np.square(grid.y - cy)
    r = r + np.square(grid.z - cz)
    return np.sqrt(r, out=r)


def to_dtype(field: np.ndarray, dtype: str) -> np.ndarray:
    """Convert a float32 field in [0, 1] to ``dtype`` (the field may be overwritten).

    Args:
        field: Float32 array, values nominally in [0, 1] (clipped here).
        dtype: One of :data:`DTYPES`.

    Returns:
        Array of ``dtype``: float32 in [0, 1], uint16 in 0..4095, uint8 in 0..255, or int16 in -1024..3071.
    """
    np.clip(field, 0.0, 1.0, out=field)
    if dtype == "float32":
        return field
    scale = U8_MAX if dtype == "uint8" else CT_MAX
    field *= scale
    np.rint(field, out=field)
    if dtype == "int16":
        field -= HU_OFFSET
    return field.astype(dtype)
