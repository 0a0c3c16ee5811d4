"""Checks of values handed to the API (positions, times, counts): an
:class:`~capswarm_qp.errors.OptionError` naming the argument, never a TypeError from deep
inside numpy or a silent conversion (a complex, boolean or text array, a NaN time).

Integer arrays and read-only arrays are valid positions: they are copied into a fresh
float64 array (exact for integers below 2^53), so the caller's array is neither written to
nor aliased by a step problem.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import OptionError


def describe(value: Any) -> str:
    """A short description of ``value`` for a message (type, and the value if short)."""
    if isinstance(value, np.ndarray):
        return f"an array of dtype {value.dtype} and shape {value.shape}"
    text = repr(value)
    text = text if len(text) <= 40 else text[:37] + "..."
    return f"{type(value).__name__} {text}"


def real_number(value: Any, name: str, *, finite: bool = True) -> float:
    """``value`` as a float: a real number (not a bool), finite unless ``finite=False``.

    Raises:
        OptionError: anything else, naming ``name``.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise OptionError(f"{name} must be a real number, got {describe(value)}")
    try:
        number = float(value)
    except OverflowError:
        raise OptionError(f"{name} must be a finite number, got an integer of "
                          f"{len(str(value))} digits") from None
    if finite and not math.isfinite(number):
        raise OptionError(f"{name} must be a finite number, got {number!r}")
    return number


def count(value: Any, name: str, minimum: int = 0) -> int:
    """``value`` as an int >= ``minimum`` (Python or numpy integers, not bools).

    Raises:
        OptionError: anything else, naming ``name``.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise OptionError(f"{name} must be an integer, got {describe(value)}")
    if int(value) < minimum:
        raise OptionError(f"{name} must be an integer >= {minimum}, got {int(value)}")
    return int(value)


def real_array(value: Any, shape: tuple[int, ...], name: str) -> NDArray[np.float64]:
    """A fresh float64 copy of ``value``, which must be real numbers (integer or float
    dtype, or nested sequences of them) of exactly ``shape``, all finite.

    Raises:
        OptionError: wrong shape, a non-real dtype (bool, complex, text, objects) or
            non-finite entries, naming ``name``.
    """
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError) as exc:  # ragged nested lists
        raise OptionError(f"{name} must be an array of shape {shape}, got "
                          f"{describe(value)} ({exc})") from None
    if arr.dtype.kind not in "iuf":
        raise OptionError(f"{name} must hold real numbers (integer or float dtype), got "
                          f"dtype {arr.dtype}")
    if arr.shape != shape:
        raise OptionError(f"{name} must have shape {shape}, got {arr.shape}")
    out = np.array(arr, dtype=np.float64, copy=True)
    if not np.all(np.isfinite(out)):
        raise OptionError(f"{name} must be finite (got NaN or infinite coordinates)")
    return out
