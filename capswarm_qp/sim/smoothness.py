"""Smoothness of a velocity history: sign changes, acceleration and jerk.

Formulation document: ``formulations/smooth_commands.md`` (section "Measuring chatter").

For velocities v_k ``(T, n, 3)`` sampled every dt:

- sign changes: the fraction of (k >= 1, unit, axis) entries with v_k v_{k-1} < 0, among
  the entries where both |v_k| and |v_{k-1}| exceed ``tiny`` (1e-9 m/s: smaller values
  count as zero and are left out, so that a unit at rest does not count);
- acceleration a_k = |v_k - v_{k-1}| / dt per unit (norm over the axes) [m/s^2];
- jerk j_k = |v_k - 2 v_{k-1} + v_{k-2}| / dt^2 per unit [m/s^3];

each summarised by its 99th percentile and maximum over every (k, unit).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

#: Velocity components below this are treated as zero by the sign-change count [m/s].
TINY = 1e-9


@dataclass(frozen=True)
class Smoothness:
    """Figures of a velocity history (see the module docstring).

    Attributes:
        sign_changes: Fraction of velocity components that change sign between two
            consecutive samples [-].
        accel_p99 / accel_max: Acceleration [m/s^2].
        jerk_p99 / jerk_max: Jerk [m/s^3].
    """

    sign_changes: float
    accel_p99: float
    accel_max: float
    jerk_p99: float
    jerk_max: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def smoothness(velocities: NDArray[np.float64], dt: float, tiny: float = TINY) -> Smoothness:
    """The smoothness figures of ``velocities`` ``(T, n, 3)`` [m/s] sampled every ``dt`` [s]
    (zeros where the history is too short)."""
    v = np.asarray(velocities, dtype=float)
    if v.ndim != 3 or v.shape[0] < 2:
        return Smoothness(0.0, 0.0, 0.0, 0.0, 0.0)
    prev, cur = v[:-1], v[1:]
    both = (np.abs(prev) > tiny) & (np.abs(cur) > tiny)
    flips = both & (prev * cur < 0.0)
    counted = int(both.sum())
    sign = float(flips.sum()) / counted if counted else 0.0
    dv = cur - prev
    acc = np.sqrt(np.einsum("kna,kna->kn", dv, dv)) / dt
    if v.shape[0] >= 3:
        d2 = v[2:] - 2.0 * v[1:-1] + v[:-2]
        jerk = np.sqrt(np.einsum("kna,kna->kn", d2, d2)) / dt**2
    else:
        jerk = np.zeros(1)
    return Smoothness(sign, float(np.percentile(acc, 99)), float(acc.max()),
                      float(np.percentile(jerk, 99)), float(jerk.max()))
