"""Desired coverage of one task row: :class:`DesiredProfile` (piecewise linear in time)
and :func:`read_profile` (its document form: a number or ``[time, value]`` pairs)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..document import DocumentReader


@dataclass(frozen=True, eq=False)
class DesiredProfile:
    """Desired coverage of one task row (an objective, or an (objective, modality)
    pair): piecewise linear in time, held at both ends.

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


def read_profile(r: DocumentReader, value: Any, full: str) -> DesiredProfile:
    """A desired value of the schema at key path ``full``: a number >= 0 or an array of
    ``[time, value]`` pairs with strictly increasing times.

    Raises:
        ScenarioError: naming ``full`` (or the offending pair).
    """
    if isinstance(value, list):
        if not value:
            raise r.fail(full, "expected a number or an array of [time, value] pairs, got []")
        times, values = [], []
        for b, pair in enumerate(value):
            if not isinstance(pair, list) or len(pair) != 2:
                raise r.fail(f"{full}[{b}]", f"expected a [time, value] pair, got {pair!r}")
            times.append(r.check_number(pair[0], f"{full}[{b}][0]", minimum=0.0))
            values.append(r.check_number(pair[1], f"{full}[{b}][1]", minimum=0.0))
        if np.any(np.diff(times) <= 0):
            raise r.fail(full, "times must be strictly increasing")
        return DesiredProfile(np.array(times), np.array(values))
    return DesiredProfile.constant_value(r.check_number(value, full, minimum=0.0))
