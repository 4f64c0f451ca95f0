"""Seeded synthetic volumes with known structure (pure NumPy), for tests, demos and benchmarks.

Arrays are indexed ``[z, y, x]`` with shape ``(nz, ny, nx)``; ``size`` is an int or ``(nx, ny, nz)``. See
:mod:`.scenes` for the conventions and ``STRUCTURE`` for each scene's documented geometry and values.
"""

from __future__ import annotations

from .scenes import (
    DTYPES,
    SCENES,
    STRUCTURE,
    constant,
    eccentric_blob,
    grid_coordinates,
    head_phantom,
    make,
    nested_hemispheres,
    nested_shells,
    slab,
    suggested_tf,
    thin_shell,
    vortex,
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
