"""The compiler of the package's kernels (numba's njit, cached on disk where it can be)
and the form in which they take arrays."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray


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


def arg(a: NDArray[Any], dtype: Any = np.float64) -> NDArray[Any]:
    """``a`` as a kernel's one compiled signature takes it: C-contiguous, writeable and
    of ``dtype`` (numba compiles a variant per layout, read-only flag and type, seconds
    each on first use); ``a`` itself when it already is (no copy)."""
    if a.dtype == dtype and a.flags.c_contiguous and a.flags.writeable:
        return a
    return np.require(a, dtype, ("C", "W"))
