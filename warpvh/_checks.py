"""Type checks of the API's validation: numbers are Python or NumPy numbers, never booleans (``True`` is an int to
Python, and had been taken as 1 ray, 1 view or k = 1)."""

from __future__ import annotations

import numpy as np


def is_int(v) -> bool:
    """A Python or NumPy integer, not a bool."""
    return isinstance(v, int | np.integer) and not isinstance(v, bool | np.bool_)


def is_real(v) -> bool:
    """A Python or NumPy real number (integers included), not a bool."""
    return isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool | np.bool_)
