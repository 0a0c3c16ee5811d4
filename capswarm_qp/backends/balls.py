"""Per-unit velocity sets: the speed ball, optionally intersected with the rate ball.

Formulation document: ``formulations/smooth_commands.md`` (section "Rate limits").

Each unit's command x_i must lie in B_i = {|x| <= r_i} (the speed limit, eq. III.B.3) and,
with rate limits, in R_i = {|x - c_i| <= s_i} (c_i the previous command, s_i = a_max dt).
The Euclidean projection onto B_i or B_i n R_i has a closed form, vectorised over units:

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

#: Case codes of :class:`Projection`.
INSIDE, SPEED, RATE, CIRCLE = 0, 1, 2, 3


@dataclass(frozen=True)
class VelocitySets:
    """The velocity sets of one step.

    Attributes:
        radius: Speed limits r ``(n,)`` [m/s].
        center: Rate-ball centres c (the previous command) ``(n, 3)`` [m/s], or None.
        rate: Rate-ball radii s = a_max dt ``(n,)`` [m/s], or None.
    """

    radius: NDArray[np.float64]
    center: NDArray[np.float64] | None = None
    rate: NDArray[np.float64] | None = None

    @property
    def rate_limited(self) -> bool:
        return self.center is not None and self.rate is not None

    def excess(self, x: NDArray[np.float64]) -> float:
        """Largest relative excess over the sets, max(|x|/r, |x - c|/s) - 1 [-]."""
        speed = np.sqrt(np.einsum("na,na->n", x, x))
        out = float((speed / self.radius).max(initial=0.0)) - 1.0
        if self.center is not None and self.rate is not None:
            w = x - self.center
            out = max(out, float((np.sqrt(np.einsum("na,na->n", w, w))
                                  / np.maximum(self.rate, 1e-300)).max(initial=0.0)) - 1.0)
        return out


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


def _norm(v: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.sqrt(np.einsum("na,na->n", v, v))


def project(y: NDArray[np.float64], sets: VelocitySets, jacobian: bool = False
            ) -> Projection:
    """Project velocities ``y`` ``(n, 3)`` [m/s] onto the sets (closed form).

    Every case is evaluated for every unit and the right one selected (no index sets):
    a few dozen array operations whatever the number of units, the hot kernel of the
    speed corrections and of the dual Newton method."""
    r = sets.radius
    ny = _norm(y)
    k = r / np.maximum(ny, r)  # 1 inside the speed ball
    x = y * k[:, None]
    speed = ny > r
    case = np.where(speed, SPEED, INSIDE).astype(np.int8)
    n = y.shape[0]
    if jacobian:
        a = np.divide(y, ny[:, None], out=np.zeros((n, 3)), where=speed[:, None])
        b = np.zeros((n, 3))
    else:
        a = b = np.empty((0, 3))
    if not sets.rate_limited:
        return Projection(x, case, k, a, b)
    assert sets.center is not None and sets.rate is not None
    c, s = sets.center, sets.rate
    nc = _norm(c)
    meet = nc <= r + s  # the two balls share a point
    outside = (_norm(x - c) > s) & meet
    if not outside.any():
        return Projection(x, case, k, a, b)
    with np.errstate(divide="ignore", invalid="ignore"):
        # the projection onto the rate ball, where the speed-ball projection leaves it
        w = y - c
        nw = _norm(w)
        kw = s / np.maximum(nw, s)
        p2 = c + w * kw[:, None]
        in_speed = _norm(p2) <= r * (1.0 + 1e-12)
        inside_rate = nw <= s  # y itself inside the rate ball (then outside the speed ball)
        rate_case = outside & in_speed & ~inside_rate
        circ = outside & ~rate_case
        x = np.where(rate_case[:, None], p2, x)
        case[rate_case] = RATE
        k = np.where(rate_case, kw, k)
        if jacobian:
            a = np.where(rate_case[:, None], w / nw[:, None], a)
        if circ.any():  # the circle where both spheres meet
            ncc = np.maximum(nc, 1e-300)
            e = c / ncc[:, None]
            h = (r * r - s * s + nc * nc) / (2.0 * ncc)
            rho = np.sqrt(np.maximum(r * r - h * h, 0.0))
            perp = y - np.einsum("na,na->n", y, e)[:, None] * e
            npp = _norm(perp)
            t = perp / np.maximum(npp, 1e-300)[:, None]
            on_axis = circ & (npp <= 1e-15)
            if on_axis.any():  # y on the axis: any direction perpendicular to e
                ea = e[on_axis]
                fallback = np.cross(ea, np.where(np.abs(ea[:, :1]) < 0.9, [[1.0, 0.0, 0.0]],
                                                 [[0.0, 1.0, 0.0]]))
                t[on_axis] = fallback / _norm(fallback)[:, None]
            x = np.where(circ[:, None], h[:, None] * e + rho[:, None] * t, x)
            case[circ] = CIRCLE
            k = np.where(circ, rho / np.maximum(npp, 1e-300), k)
            if jacobian:
                a = np.where(circ[:, None], e, a)
                b = np.where(circ[:, None], t, b)
    return Projection(x, case, k, a, b)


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
    """The sets of the swarms ``index`` of a batch (leading axis)."""
    return VelocitySets(sets.radius[index],
                        None if sets.center is None else sets.center[index],
                        None if sets.rate is None else sets.rate[index])


def flat_sets(sets: VelocitySets) -> VelocitySets:
    """The sets of a batch ``(B, n)`` as one list of units ``(B n,)`` (views)."""
    return VelocitySets(sets.radius.reshape(-1),
                        None if sets.center is None else sets.center.reshape(-1, 3),
                        None if sets.rate is None else sets.rate.reshape(-1))
