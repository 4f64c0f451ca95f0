"""Type checks of the API's validation: numbers are Python or NumPy numbers, never booleans (``True`` is an int to
Python, and had been taken as 1 ray, 1 view or k = 1)."""

from __future__ import annotations

import os
import sys
import threading
import warnings

import numpy as np

_PACKAGE = os.path.dirname(os.path.abspath(__file__)) + os.sep
_THREAD = threading.local()


def is_int(v) -> bool:
    """A Python or NumPy integer, not a bool."""
    return isinstance(v, int | np.integer) and not isinstance(v, bool | np.bool_)


def is_real(v) -> bool:
    """A Python or NumPy real number (integers included), not a bool."""
    return isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool | np.bool_)


def warn(message: str, category: type[Warning] = UserWarning) -> None:
    """`warnings.warn` naming the first caller outside warpvh's package (a fixed stacklevel named warpvh's own code
    where a call came through more of its frames: `multi_device`'s warm-up), silent in a `quiet_thread`."""
    if getattr(_THREAD, "quiet", False):
        return
    frame, level = sys._getframe(1), 2
    while frame is not None and frame.f_code.co_filename.startswith(_PACKAGE):
        frame, level = frame.f_back, level + 1
    warnings.warn(message, category, stacklevel=level)


def quiet_thread() -> None:
    """Silence `warn` in this thread: a host thread of `multi_device`, whose warm-up in the caller's thread has raised
    what its march would (each thread had repeated the warnings, named by a line of `run_threads`)."""
    _THREAD.quiet = True
