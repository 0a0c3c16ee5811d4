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
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

#: Case codes of :class:`Projection`.
INSIDE, SPEED, RATE, CIRCLE = 0, 1, 2, 3


@dataclass(frozen=True)
class VelocitySets:
    """The velocity sets of one step (treat as immutable: the projection caches the
    circle geometry of the rate-limited sets on the instance, and :func:`subsets` and
    :func:`flat_sets` hand slices or views of it to the sets they make).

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


try:  # np.einsum without its argument handling (the same kernel: the same bits)
    from numpy._core.multiarray import c_einsum as _einsum
except ImportError:  # pragma: no cover - other numpy layouts
    _einsum = np.einsum


def _norm(v: NDArray[np.float64]) -> NDArray[np.float64]:
    out: NDArray[np.float64] = np.sqrt(_einsum("na,na->n", v, v))
    return out


class _Circles(NamedTuple):
    """The static geometry of rate-limited sets, per unit (leading shape ``...`` of the
    sets), in C-contiguous arrays that are gathered for the units outside their rate ball.

    Attributes:
        center: c ``(..., 3)`` [m/s] (the sets' own array when C-contiguous).
        axis: e = c / |c| ``(..., 3)``.
        reach: s where the two balls meet, +inf where they do not (a unit outside its
            rate ball by more than +inf is never projected onto it) ``(...)`` [m/s].
        scalars: s, r (1 + 1e-12), the circle's offset h along e and its radius rho
            ``(4, ...)`` [m/s].
    """

    center: NDArray[np.float64]
    axis: NDArray[np.float64]
    reach: NDArray[np.float64]
    scalars: NDArray[np.float64]

    def take(self, index: NDArray[np.intp]) -> _Circles:
        return _Circles(self.center.take(index, 0), self.axis.take(index, 0),
                        self.reach.take(index, 0), self.scalars.take(index, 1))

    def flat(self) -> _Circles:
        return _Circles(self.center.reshape(-1, 3), self.axis.reshape(-1, 3),
                        self.reach.reshape(-1), self.scalars.reshape(4, -1))


def _circles(sets: VelocitySets) -> _Circles:
    """Per unit: whether the two balls meet, and the circle where their spheres meet
    (axis e = c / |c|, offset h along it, radius rho); computed once per set object (a
    Newton solve projects onto the same sets dozens of times) and handed on by
    :func:`subsets` and :func:`flat_sets`. Evaluated on the flat list of units whatever
    the leading shape (the same arithmetic per unit)."""
    cached: _Circles | None = sets.__dict__.get("_circles")
    if cached is not None:
        return cached
    assert sets.center is not None and sets.rate is not None
    shape = sets.radius.shape
    r, s = sets.radius.reshape(-1), sets.rate.reshape(-1)
    c = np.ascontiguousarray(sets.center.reshape(-1, 3))
    nc = _norm(c)
    scalars = np.empty((4, r.shape[0]))
    with np.errstate(over="ignore", invalid="ignore"):  # |c| ~ 0: never on a circle
        ncc = np.maximum(nc, 1e-300)
        e = c / ncc[:, None]
        scalars[0] = s
        np.multiply(r, 1.0 + 1e-12, out=scalars[1])
        h = scalars[2]
        np.divide(r * r - s * s + nc * nc, 2.0 * ncc, out=h)
        np.sqrt(np.maximum(r * r - h * h, 0.0), out=scalars[3])
    reach = np.where(nc <= r + s, s, np.inf)  # the two balls share a point
    out = _Circles(c.reshape(*shape, 3), e.reshape(*shape, 3), reach.reshape(shape),
                   scalars.reshape(4, *shape))
    object.__setattr__(sets, "_circles", out)  # a cache, not a field: frozen stays true
    return out


def circle(sets: VelocitySets) -> tuple[NDArray[np.bool_], NDArray[np.float64],
                                        NDArray[np.float64], NDArray[np.float64]]:
    """The circle where the two spheres of rate-limited sets meet, per unit (the leading
    shape of the sets; the geometry cached like :func:`project`'s): whether the two
    balls meet, the axis e = c / |c| ``(..., 3)``, the offset h along e and the radius
    rho ``(...)`` [m/s] (meaningful where the balls meet and |c| > 0)."""
    assert sets.rate is not None
    circles = _circles(sets)
    shape = sets.radius.shape
    nc = _norm(circles.center.reshape(-1, 3)).reshape(shape)
    return nc <= sets.radius + sets.rate, circles.axis, circles.scalars[2], circles.scalars[3]


def project(y: NDArray[np.float64], sets: VelocitySets, jacobian: bool = False
            ) -> Projection:
    """Project velocities ``y`` ``(n, 3)`` [m/s] onto the sets (closed form).

    The speed-ball projection is evaluated for every unit; the rate-ball and circle cases
    only for the units outside their rate ball (gathered with one index), so that a call
    costs a few dozen array operations whatever the number of units: the hot kernel of
    the speed corrections and of the dual Newton method. The same bits whatever the
    memory layout of ``y`` and of the sets (the sums of squares run in the order of C
    layout)."""
    y = np.ascontiguousarray(y)
    r = sets.radius
    ny = _norm(y)
    k = r / np.maximum(ny, r)  # 1 inside the speed ball
    x = y * k[:, None]
    speed = ny > r
    case = speed.astype(np.int8)  # SPEED where outside the speed ball, else INSIDE
    if jacobian:
        n = y.shape[0]
        a = np.divide(y, ny[:, None], out=np.zeros((n, 3)), where=speed[:, None])
        b = np.zeros((n, 3))
    else:
        a = b = np.empty((0, 3))
    if sets.center is None or sets.rate is None:
        return Projection(x, case, k, a, b)
    circles = _circles(sets)
    idx = (_norm(x - circles.center) > circles.reach).nonzero()[0]
    if idx.size == 0:
        return Projection(x, case, k, a, b)
    # the projection onto the rate ball, where the speed-ball projection leaves it (no
    # division by zero: a unit outside with w = 0 lies outside the speed ball, s > 0)
    c, (s, r12, h, rho), yo = circles.center.take(idx, 0), circles.scalars.take(idx, 1), \
        y.take(idx, 0)
    w = yo - c
    nw = _norm(w)
    kw = s / np.maximum(nw, s)
    p2 = c + w * kw[:, None]
    # on the rate sphere inside the speed ball, y itself outside the rate ball
    rate = (_norm(p2) <= r12) > (nw <= s)
    x[idx], case[idx], k[idx] = p2, RATE, kw  # every outside unit, then the circle ones
    if np.count_nonzero(rate) == idx.size:
        if jacobian:
            a[idx] = w / nw[:, None]
        return Projection(x, case, k, a, b)
    with np.errstate(divide="ignore", invalid="ignore"):
        if jacobian:  # (w = 0 on a circle unit with y = c)
            a[idx] = w / nw[:, None]
        # the circle where both spheres meet
        j = (~rate).nonzero()[0]
        ic, yc = idx.take(j), yo.take(j, 0)
        e = circles.axis.take(ic, 0)
        perp = yc - _einsum("na,na->n", yc, e)[:, None] * e
        npp = _norm(perp)
        t = perp / np.maximum(npp, 1e-300)[:, None]
        on_axis = npp <= 1e-15
        if np.count_nonzero(on_axis):  # y on the axis: any direction perpendicular to e
            ea = e[on_axis]
            fallback = np.cross(ea, np.where(np.abs(ea[:, :1]) < 0.9, [[1.0, 0.0, 0.0]],
                                             [[0.0, 1.0, 0.0]]))
            t[on_axis] = fallback / _norm(fallback)[:, None]
        rhoc = rho.take(j)
        x[ic] = h.take(j)[:, None] * e + rhoc[:, None] * t
        case[ic] = CIRCLE
        k[ic] = rhoc / np.maximum(npp, 1e-300)
        if jacobian:
            a[ic], b[ic] = e, t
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
    """The sets of the swarms ``index`` (integers) of a batch (leading axis), with the
    circle geometry sliced from the cache of ``sets`` if it holds one."""
    if index.dtype == np.bool_:
        index = index.nonzero()[0]
    c, s = sets.center, sets.rate
    out = VelocitySets(sets.radius.take(index, 0), None if c is None else c.take(index, 0),
                       None if s is None else s.take(index, 0))
    cached: _Circles | None = sets.__dict__.get("_circles")
    if cached is not None:
        object.__setattr__(out, "_circles", cached.take(index))
    return out


def flat_sets(sets: VelocitySets) -> VelocitySets:
    """The sets of a batch ``(B, n)`` as one list of units ``(B n,)`` (views). With rate
    limits the circle geometry is computed on ``sets`` (once) and shared as a view, so
    that :func:`subsets` of ``sets`` hand it on too."""
    out = VelocitySets(sets.radius.reshape(-1),
                       None if sets.center is None else sets.center.reshape(-1, 3),
                       None if sets.rate is None else sets.rate.reshape(-1))
    if sets.rate_limited:
        object.__setattr__(out, "_circles", _circles(sets).flat())
    return out
