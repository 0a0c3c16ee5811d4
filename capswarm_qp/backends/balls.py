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

import numba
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


#: The compiler of this package's kernels (numba): cached on disk, so a process loads the
#: machine code compiled by an earlier one; numpy's semantics for division by zero.
jit = numba.njit(cache=True, error_model="numpy", nogil=True)

F64 = NDArray[np.float64]


@jit
def project_units(y: F64, r: F64, c: F64, s: F64, rate_limited: bool, x: F64, kk: F64,
                  a: F64, bb: F64, case: NDArray[np.int8]) -> None:
    """x = Proj(y) per unit ``(n, 3)`` into ``x`` and D's data into ``kk``, ``a``, ``bb``,
    ``case`` (compiled; :func:`project` is the array interface, the dual Newton kernel
    calls it per swarm). The cases in order: the speed ball; where its answer leaves the
    rate ball (by more than ``s`` where the balls meet, else never), the rate ball; where
    that leaves the speed ball or y is inside the rate ball, the circle."""
    for i in range(y.shape[0]):
        y0, y1, y2 = y[i, 0], y[i, 1], y[i, 2]
        ny = np.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
        ri = r[i]
        k = ri / (ny if ny > ri else ri)
        x0, x1, x2 = y0 * k, y1 * k, y2 * k
        cs = INSIDE
        a0 = a1 = a2 = b0 = b1 = b2 = 0.0
        if ny > ri:
            cs = SPEED
            a0, a1, a2 = y0 / ny, y1 / ny, y2 / ny
        if rate_limited:
            c0, c1, c2, si = c[i, 0], c[i, 1], c[i, 2], s[i]
            nc = np.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
            reach = si if nc <= ri + si else np.inf  # the two balls share a point
            d0, d1, d2 = x0 - c0, x1 - c1, x2 - c2
            if np.sqrt(d0 * d0 + d1 * d1 + d2 * d2) > reach:
                w0, w1, w2 = y0 - c0, y1 - c1, y2 - c2
                nw = np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
                kw = si / (nw if nw > si else si)
                p0, p1, p2 = c0 + w0 * kw, c1 + w1 * kw, c2 + w2 * kw
                x0, x1, x2, k, cs = p0, p1, p2, kw, RATE
                a0, a1, a2 = w0 / nw, w1 / nw, w2 / nw
                if not (np.sqrt(p0 * p0 + p1 * p1 + p2 * p2) <= ri * (1.0 + 1e-12)
                        and not nw <= si):
                    # the circle: x = h e + rho t, t the unit part of y normal to e
                    ncc = nc if nc > 1e-300 else 1e-300
                    e0, e1, e2 = c0 / ncc, c1 / ncc, c2 / ncc
                    h = (ri * ri - si * si + nc * nc) / (2.0 * ncc)
                    rho2 = ri * ri - h * h
                    rho = np.sqrt(rho2 if rho2 > 0.0 else 0.0)
                    ye = y0 * e0 + y1 * e1 + y2 * e2
                    t0, t1, t2 = y0 - ye * e0, y1 - ye * e1, y2 - ye * e2
                    npp = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
                    if npp <= 1e-15:  # y on the axis: any direction normal to e
                        if abs(e0) < 0.9:  # e x (1, 0, 0)
                            t0, t1, t2 = 0.0, e2, -e1
                        else:  # e x (0, 1, 0)
                            t0, t1, t2 = -e2, 0.0, e0
                        nt = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
                    else:
                        nt = npp
                    t0, t1, t2 = t0 / nt, t1 / nt, t2 / nt
                    x0, x1, x2 = h * e0 + rho * t0, h * e1 + rho * t1, h * e2 + rho * t2
                    k = rho / (npp if npp > 1e-300 else 1e-300)
                    cs = CIRCLE
                    a0, a1, a2, b0, b1, b2 = e0, e1, e2, t0, t1, t2
        x[i, 0], x[i, 1], x[i, 2], kk[i], case[i] = x0, x1, x2, k, cs
        a[i, 0], a[i, 1], a[i, 2] = a0, a1, a2
        bb[i, 0], bb[i, 1], bb[i, 2] = b0, b1, b2



def project(y: NDArray[np.float64], sets: VelocitySets, jacobian: bool = False
            ) -> Projection:
    """Project velocities ``y`` ``(n, 3)`` [m/s] onto the sets (closed form, unit by unit
    in compiled code: :func:`project_units`, the one implementation the dual Newton
    kernel uses too). The same bits whatever the memory layout of ``y`` and of the sets.
    ``jacobian`` is accepted for the callers' clarity: k, a and b are always filled."""
    del jacobian  # (they cost a few flops per unit)
    y = _arg(y)
    n = y.shape[0]
    x, a, b = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    k, case = np.empty(n), np.empty(n, dtype=np.int8)
    rate_limited = sets.center is not None and sets.rate is not None
    c = _arg(sets.center) if sets.center is not None and rate_limited else np.zeros((1, 3))
    s = _arg(sets.rate) if sets.rate is not None and rate_limited else np.zeros(1)
    project_units(y, _arg(sets.radius), c, s, rate_limited, x, k, a, b, case)
    return Projection(x, case, k, a, b)


def _arg(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """C-contiguous, writeable float64: the one signature compiled (numba compiles a
    variant per layout and read-only flag, seconds each on first use)."""
    return np.require(v, np.float64, ("C", "W"))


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
