"""Per-unit velocity sets: the speed ball, optionally intersected with the rate ball.

Formulation document: ``formulations/smooth_commands.md`` (section "Rate limits").

Each unit's command x_i must lie in B_i = {|x| <= r_i} (the speed limit, eq. III.B.3) and,
with rate limits, in R_i = {|x - c_i| <= s_i} (c_i the previous command, s_i = a_max dt).
The Euclidean projection onto B_i or B_i n R_i has a closed form, evaluated unit by unit
in compiled code (``capswarm_qp/backends/compiled.py``, :func:`project_units`):

- y in both: x = y;
- the projection onto one ball lies in the other: it is the answer (sphere case);
- otherwise x lies on the circle where the two spheres meet:
  x = h e + rho y_perp / |y_perp|, e = c / |c|, h = (r^2 - s^2 + |c|^2) / (2 |c|),
  rho = sqrt(r^2 - h^2), y_perp = y - (y . e) e.

The generalised Jacobian dx/dy, used by the dual Newton method, is D = k (I - a a^T - b b^T)
per unit: k = 1, a = b = 0 inside; k = r / |y| (or s / |y - c|), a = the unit radial
direction, b = 0 on a sphere; k = rho / |y_perp|, a = e, b = y_perp / |y_perp| on the
circle. When the two balls do not meet (a previous command outside the speed ball) the
rate ball is dropped for that unit (recorded by the caller).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..jit import arg
from ..step.velocity_sets import VelocitySets
from .compiled import CIRCLE, INSIDE, RATE, SPEED, project_units

__all__ = ["CIRCLE", "INSIDE", "RATE", "SPEED", "Projection", "VelocitySets", "flat_sets",
           "outside", "project", "project_units", "subsets"]


@dataclass(frozen=True)
class Projection:
    """The projection of y onto the sets and its generalised Jacobian, per unit.

    Attributes:
        x: The projection ``(n, 3)`` [m/s].
        case: INSIDE, SPEED, RATE or CIRCLE ``(n,)``.
        k: Scale of D ``(n,)`` (1 inside).
        a, b: The directions removed from D ``(n, 3)`` (zero rows where none).
    """

    x: NDArray[np.float64]
    case: NDArray[np.int8]
    k: NDArray[np.float64]
    a: NDArray[np.float64]
    b: NDArray[np.float64]


def project(y: NDArray[np.float64], sets: VelocitySets, jacobian: bool = False
            ) -> Projection:
    """Project velocities ``y`` ``(n, 3)`` [m/s] onto the sets (closed form, unit by unit
    in compiled code: :func:`project_units`, the one implementation the dual Newton
    kernel uses too). The same bits whatever the memory layout of ``y`` and of the sets.
    ``jacobian`` is accepted for the callers' clarity: k, a and b are always filled."""
    del jacobian  # (they cost a few flops per unit)
    y = arg(y)
    n = y.shape[0]
    rate_limited = sets.center is not None and sets.rate is not None
    _check_shapes(y, sets, rate_limited)
    x, a, b = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    k, case = np.empty(n), np.empty(n, dtype=np.int8)
    c = arg(sets.center) if sets.center is not None and rate_limited else np.zeros((1, 3))
    s = arg(sets.rate) if sets.rate is not None and rate_limited else np.zeros(1)
    project_units(y, arg(sets.radius), c, s, rate_limited, x, k, a, b, case)
    return Projection(x, case, k, a, b)


def _check_shapes(y: NDArray[np.float64], sets: VelocitySets, rate_limited: bool) -> None:
    """:func:`project_units` indexes without bounds checks: sets shorter than ``y`` (a
    radius of shape (1,), say) would be read past their end (the numpy closed form had
    broadcast such a radius; a scalar one reached numba as a 0-d array, a TypingError)."""
    n = y.shape[0]
    c, s = sets.center, sets.rate
    if (y.shape == (n, 3) and getattr(sets.radius, "shape", None) == (n,)
            and (c is None or s is None or (c.shape == (n, 3) and s.shape == (n,)))):
        return
    want = {"y": (y.shape, (n, 3)), "sets.radius": (np.shape(sets.radius), (n,))}
    if rate_limited and c is not None and s is not None:
        want["sets.center"] = (c.shape, (n, 3))
        want["sets.rate"] = (s.shape, (n,))
    for key, (got, shape) in want.items():
        if got != shape:
            raise ValueError(f"{key}: shape {got}, expected {shape} (n = {n} units)")


def outside(q3: NDArray[np.float64], sets: VelocitySets, tolerance: float
            ) -> NDArray[np.bool_]:
    """Units ``(..., n, 3)`` beyond their speed or rate ball by more than ``tolerance``
    (relative); sets of the same leading shape."""
    over = np.sqrt(np.einsum("...na,...na->...n", q3, q3)) > sets.radius * (1.0 + tolerance)
    if sets.center is not None and sets.rate is not None:
        w = q3 - sets.center
        over |= np.sqrt(np.einsum("...na,...na->...n", w, w)) > sets.rate * (1.0 + tolerance)
    return over


def subsets(sets: VelocitySets, index: NDArray[np.intp]) -> VelocitySets:
    """The sets of the swarms ``index`` (integers or a mask) of a batch (leading axis)."""
    if index.dtype == np.bool_:
        index = index.nonzero()[0]
    c, s = sets.center, sets.rate
    return VelocitySets(sets.radius.take(index, 0), None if c is None else c.take(index, 0),
                        None if s is None else s.take(index, 0))


def flat_sets(sets: VelocitySets) -> VelocitySets:
    """The sets of a batch ``(B, n)`` as one list of units ``(B n,)`` (views)."""
    return VelocitySets(sets.radius.reshape(-1),
                        None if sets.center is None else sets.center.reshape(-1, 3),
                        None if sets.rate is None else sets.rate.reshape(-1))
