"""Warp kernels, one module per concern; `variant_cache` keeps the variants their factories specialise."""

import threading
from functools import cache, wraps

#: One kernel variant is made at a time (re-entrant: `march_kernel` makes `trilinear_fixed`'s functions).
_MAKING = threading.RLock()


def variant_cache(factory):
    """`functools.cache` for kernel factories, thread-safe: a miss is made under a lock. Warp parses a kernel's source
    when it is made, and CPython 3.11's ``ast.parse`` is not thread-safe (threads making march kernels at once had
    failed with "SystemError: AST constructor recursion depth mismatch"); and threads missing at once had each made
    a kernel of their own, one module to load each, for one variant."""
    made = cache(factory)

    @wraps(factory)
    def get(*args):
        with _MAKING:
            return made(*args)

    return get
