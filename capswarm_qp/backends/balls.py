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
    """Project velocities ``y`` ``(n, 3)`` [m/s] onto the sets (closed form)."""
    r = sets.radius
    ny = _norm(y)
    k = r / np.maximum(ny, r)  # 1 inside the speed ball
    x = y * k[:, None]
    n = y.shape[0]
    case = np.where(ny > r, SPEED, INSIDE).astype(np.int8)
    a = np.zeros((n, 3)) if jacobian else np.empty((0, 3))
    b = np.zeros((n, 3)) if jacobian else np.empty((0, 3))
    if jacobian:
        on = case == SPEED
        a[on] = y[on] / ny[on, None]
    if not sets.rate_limited:
        return Projection(x, case, k, a, b)
    assert sets.center is not None and sets.rate is not None
    c, s = sets.center, sets.rate
    nc = _norm(c)
    meet = nc <= r + s  # the two balls share a point
    outside = (_norm(x - c) > s) & meet
    if not outside.any():
        return Projection(x, case, k, a, b)
    # the projection onto the rate ball, where the speed-ball projection leaves it
    idx = np.flatnonzero(outside)
    yi, ci, si, ri = y[idx], c[idx], s[idx], r[idx]
    w = yi - ci
    nw = _norm(w)
    kw = si / np.maximum(nw, si)
    p2 = ci + w * kw[:, None]
    in_speed = _norm(p2) <= ri * (1.0 + 1e-12)
    inside_rate = nw <= si  # y itself inside the rate ball (then outside the speed ball)
    rate_case = in_speed & ~inside_rate
    j = idx[rate_case]
    x[j] = p2[rate_case]
    case[j] = RATE
    k[j] = kw[rate_case]
    if jacobian:
        a[j] = w[rate_case] / nw[rate_case, None]
        b[j] = 0.0
    # the circle where both spheres meet
    circ = ~rate_case
    if circ.any():
        ii = idx[circ]
        yc, cc, sc_, rc = y[ii], c[ii], s[ii], r[ii]
        ncc = nc[ii]
        e = cc / np.maximum(ncc, 1e-300)[:, None]
        h = (rc * rc - sc_ * sc_ + ncc * ncc) / (2.0 * np.maximum(ncc, 1e-300))
        rho = np.sqrt(np.maximum(rc * rc - h * h, 0.0))
        perp = yc - np.einsum("na,na->n", yc, e)[:, None] * e
        npp = _norm(perp)
        t = perp / np.maximum(npp, 1e-300)[:, None]
        on_axis = npp <= 1e-15
        if on_axis.any():  # y on the axis: any direction perpendicular to e
            ea = e[on_axis]
            fallback = np.cross(ea, np.where(np.abs(ea[:, :1]) < 0.9, [[1.0, 0.0, 0.0]],
                                             [[0.0, 1.0, 0.0]]))
            t[on_axis] = fallback / _norm(fallback)[:, None]
        x[ii] = h[:, None] * e + rho[:, None] * t
        case[ii] = CIRCLE
        k[ii] = rho / np.maximum(npp, 1e-300)
        if jacobian:
            a[ii] = e
            b[ii] = t
    return Projection(x, case, k, a, b)
