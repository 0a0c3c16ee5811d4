"""The compiler of the package's kernels: numba's njit, cached on disk where it can be."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numba


def jit(f: Callable[..., Any]) -> Any:
    """numba.njit with numpy's semantics for division by zero and the on-disk cache
    where numba finds a writable place for it (beside the module, else NUMBA_CACHE_DIR
    or the user's cache directory); without one, compiled per process: numba refuses
    ``cache=True`` at decoration time with a RuntimeError, which made ``import
    capswarm_qp`` fail on a read-only install whose HOME is not writable either."""
    try:
        return numba.njit(cache=True, error_model="numpy", nogil=True)(f)
    except RuntimeError:  # "cannot cache function ...: no locator available"
        return numba.njit(cache=False, error_model="numpy", nogil=True)(f)
