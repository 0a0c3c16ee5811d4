"""Desired coverage of one objective: :class:`DesiredProfile` (piecewise linear in time)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True, eq=False)
class DesiredProfile:
    """Desired coverage of one objective: piecewise linear in time, held at both ends.

    Attributes:
        times: Strictly increasing breakpoints [s], shape ``(b,)`` (``b >= 1``).
        values: Desired coverage at each breakpoint, shape ``(b,)``.
    """

    times: NDArray[np.float64]
    values: NDArray[np.float64]

    @staticmethod
    def constant_value(value: float) -> DesiredProfile:
        return DesiredProfile(np.array([0.0]), np.array([float(value)]))

    @property
    def constant(self) -> bool:
        return bool(self.values.size == 1 or np.all(self.values == self.values[0]))

    def value(self, time: float) -> float:
        """Vd at ``time`` [s]."""
        return float(np.interp(time, self.times, self.values))

    def rate(self, time: float) -> float:
        """dVd/dt [1/s]: the slope of the segment containing ``time`` (0 outside the
        ramps)."""
        if self.times.size < 2:
            return 0.0
        i = int(np.searchsorted(self.times, time, side="right")) - 1
        if i < 0 or i >= self.times.size - 1:
            return 0.0
        return float((self.values[i + 1] - self.values[i]) / (self.times[i + 1] - self.times[i]))

    def to_document(self) -> Any:
        """The schema's form: a number for a constant from t = 0, else ``[t, v]`` pairs."""
        if self.times.size == 1 and self.times[0] == 0.0:
            return float(self.values[0])
        return [[float(t), float(v)] for t, v in zip(self.times, self.values, strict=True)]

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, DesiredProfile):
            return NotImplemented
        return bool(np.array_equal(self.times, other.times)
                    and np.array_equal(self.values, other.values))

    __hash__ = None  # type: ignore[assignment]
