"""The dual Newton method's line search (:func:`line_search`) and its model of
phi'(s) = grad(lam + s d) . d for one pattern of cases (:class:`LineModel`).

Formulation document: ``formulations/dual_newton.md`` (section "Line search, ridge,
warm start").

Along the search line every unit's point to project is affine in s,
y_i(s) = y_i(0) - (s/2) V_i with V = J^T d, and while no unit's projection changes case
(inside, on the speed sphere, on the rate sphere, on the circle where they meet), phi' is
a sum of closed-form terms, one per unit:

    inside:   V . y(0) - s |V|^2 / 2
    a sphere: V . o + kappa (A - s B / 2) / sqrt(C - s A + s^2 B / 4)

with w(s) = P (y(s) - o') the vector whose direction the projection keeps (o' = 0 and
P = I on the speed sphere, o' = c on the rate sphere, P = I - e e^T on the circle),
A = P V . w(0), B = |P V|^2, C = |w(0)|^2, kappa the sphere's (or the circle's) radius
and o its centre (0, c, h e); plus the task and regularisation terms
-d . task - d . R lam - s d . R d. Each sphere term falls from +kappa |PV| to
-kappa |PV| around the point where the line passes nearest its centre: a sharp step
when it passes close, which is where the secant search needed up to 30 evaluations. The
model's root is found on a grid (two levels of 32 cells and a secant in the last cell,
a fixed number of array operations whatever its sharpness) and is then evaluated
exactly; it is the root of phi' itself when the cases along the way are those of the
point the model was built from.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ...balls import CIRCLE, INSIDE, RATE, SPEED, VelocitySets, circle, subsets

if TYPE_CHECKING:  # the Newton iteration's types (batch.py imports this module)
    from .batch import _Batch, _Point

#: Grid cells per level, levels and final Newton steps of the model's root search.
CELLS, LEVELS, NEWTON = 32, 2, 2


class LineModel:
    """phi'(s) of the swarms of a line search for any pattern of cases: per unit and
    case the constants of the module docstring, in a table ``(6, 4, k, n)`` (A, B, C,
    kappa, V . o, the linear slope; by case)."""

    def __init__(self, y0: NDArray[np.float64], V: NDArray[np.float64],
                 sets: VelocitySets, const: NDArray[np.float64],
                 lin: NDArray[np.float64]) -> None:
        """``y0``, ``V`` ``(k, n, 3)``: the line's start and direction (y(s) = y0 - s V /
        2); ``sets`` with a leading axis k; ``const`` and ``lin`` ``(k,)``: phi'(s) gains
        const - s lin (task and regularisation)."""
        k, n = y0.shape[0], y0.shape[1]
        self.const, self.lin = const, lin
        self._units = np.arange(n)
        T = np.zeros((6, 4, k, n))
        A, B, C, kappa, vo, L = T
        C[INSIDE] = 1.0  # (unused: kappa = 0 there)

        def dot(p: NDArray[np.float64], q: NDArray[np.float64]) -> NDArray[np.float64]:
            out: NDArray[np.float64] = np.einsum("kna,kna->kn", p, q)
            return out

        vv, vy, yy = dot(V, V), dot(V, y0), dot(y0, y0)
        vo[INSIDE], L[INSIDE] = vy, 0.5 * vv
        A[SPEED], B[SPEED], C[SPEED], kappa[SPEED] = vy, vv, yy, sets.radius
        if sets.center is not None and sets.rate is not None:
            c = sets.center
            vc, yc, cc = dot(V, c), dot(y0, c), dot(c, c)
            # w(0) = y0 - c: A = V . w, C = |w|^2
            A[RATE], B[RATE], C[RATE] = vy - vc, vv, yy - 2.0 * yc + cc
            kappa[RATE], vo[RATE] = sets.rate, vc
            e, h, rho = circle(sets)
            ve, ye = dot(V, e), dot(y0, e)
            # P = I - e e^T: P V . P y0, |P V|^2, |P y0|^2
            A[CIRCLE], B[CIRCLE], C[CIRCLE] = vy - ve * ye, vv - ve * ve, yy - ye * ye
            kappa[CIRCLE], vo[CIRCLE] = rho.reshape(k, n), h.reshape(k, n) * ve
        self.table = T

    def root(self, pos: NDArray[np.intp], case: NDArray[np.int8],
             lo: NDArray[np.float64], hi: NDArray[np.float64]
             ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """The root in (lo, hi) of the model of the swarms ``pos`` with the cases
        ``case`` ``(p, n)``, and where it has one (the model falls through zero in the
        bracket)."""
        p = pos.size
        sel = self.table[:, case, pos[:, None], self._units]  # (6, p, n)
        A, B, C, kappa, vo, L = sel
        base = self.const[pos] + np.einsum("pn->p", vo)
        slope = self.lin[pos] + np.einsum("pn->p", L)
        hB, qB = 0.5 * B, 0.25 * B
        # the grid's arrays unit-major (n, p, cells): short reductions over the units
        # are then sums of contiguous blocks
        A3, C3, kappa3, hB3, qB3 = (v.T[..., None] for v in (A, C, kappa, hB, qB))
        frac = np.arange(CELLS + 1) / CELLS
        rows = np.arange(p)
        a, b = lo, hi
        fa = fb = has = np.zeros(p)
        for level in range(LEVELS):
            t = a[:, None] + (b - a)[:, None] * frac  # (p, CELLS + 1)
            Q = C3 - t * (A3 - t * qB3)
            np.maximum(Q, 1e-300, out=Q)
            np.sqrt(Q, out=Q)
            N = A3 - t * hB3
            N *= kappa3
            N /= Q
            F = np.einsum("npg->pg", N)
            F += base[:, None] - t * slope[:, None]
            if level == 0:
                has = (F[:, 0] > 0.0) & (F[:, -1] < 0.0)
            # the first grid point where the decreasing model is <= 0 (1 .. CELLS)
            j = np.maximum(np.argmax(F <= 0.0, axis=1), 1)
            a, b = t[rows, j - 1], t[rows, j]
            fa, fb = F[rows, j - 1], F[rows, j]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(fa != fb, a - fa * (b - a) / (fb - fa), 0.5 * (a + b))
            # Newton steps on the model in its last cell (its derivative in closed form:
            # each sphere term falls by kappa (B C - A^2) / (2 Q^(3/2)))
            fall = 0.5 * kappa * np.maximum(B * C - A * A, 0.0)
            for _ in range(NEWTON):
                ss = s[:, None]
                rq = 1.0 / np.sqrt(np.maximum(C - ss * (A - ss * qB), 1e-300))
                F1 = base - s * slope + np.einsum("pn,pn->p", kappa * (A - ss * hB), rq)
                dF = -slope - np.einsum("pn,pn->p", fall, rq * rq * rq)
                step = s - F1 / dF
                s = np.where((a <= step) & (step <= b), step, s)
        return s, np.asarray(has, dtype=bool)


def dot(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.einsum("bm,bm->b", a, b)


#: The line search ends where |phi'(s)| <= SEARCH_TOLERANCE phi'(0) (a strong Wolfe
#: curvature condition; 1e-3 before: 0.1 needs ~35 % fewer evaluations in the batch
#: benchmark for the same Newton steps, 5.05 -> 5.07 per control step for the slowest
#: swarm of 256) [-].
SEARCH_TOLERANCE = 0.1


def _line_model(batch: _Batch, over: NDArray[np.intp], lam: NDArray[np.float64],
                d: NDArray[np.float64]) -> LineModel:
    """The model of phi' along lam + s d for the swarms ``over`` (:mod:`.line`)."""
    k, n = over.size, batch.n
    JT, dd, lo = batch.JT[over], d[over], lam[over]
    V = (JT @ dd[..., None])[..., 0].reshape(k, n, 3)
    y0 = batch.u[over] - 0.5 * (JT @ lo[..., None])[..., 0].reshape(k, n, 3)
    const = -dot(dd, batch.task[over])
    if batch.R is not None:
        R = batch.R[over]
        const -= dot(dd, (R @ lo[..., None])[..., 0])
        lin = dot(dd, (R @ dd[..., None])[..., 0])
    elif batch.reg is not None:
        const -= dot(dd, batch.reg * lo)
        lin = dot(dd, batch.reg * dd)
    else:
        lin = np.zeros(k)
    return LineModel(y0, V, subsets(batch.sets, over), const, lin)


def _cases(batch: _Batch, p: _Point, rows: NDArray[np.intp]) -> NDArray[np.int8]:
    """The projection's case of every unit at the point ``p`` of the swarms ``rows``."""
    if p.case is not None:
        return p.case
    assert p.ny is not None
    return np.where(p.ny > batch.sets.radius[rows], SPEED, INSIDE).astype(np.int8)


def line_search(batch: _Batch, lam: NDArray[np.float64], d: NDArray[np.float64],
                 g: NDArray[np.float64], scale: NDArray[np.float64]
                 ) -> tuple[NDArray[np.float64], _Point]:
    """Step sizes s and the points at lam + s d: the full step unless it overshoots the
    root of phi'(s) = grad(lam + s d) . d (decreasing, phi'(0) > 0) without converging
    (|grad|_inf > ``scale`` there); then a safeguarded search for that root until
    |phi'(s)| <= SEARCH_TOLERANCE phi'(0) (at most 30 evaluations). The first trial is
    the secant between the ends (regula falsi; the Illinois rule halves the slope of an
    end kept twice in a row, so that the bracket shrinks from both sides), the later
    ones the root of the closed-form model of phi' for the cases of the last point
    evaluated (:class:`.line.LineModel`) where it has one in the bracket; bisection
    where a trial leaves the bracket."""
    p1 = batch.point(lam + d)
    s = np.ones(lam.shape[0])
    slope0 = dot(g, d)
    slope1 = dot(p1.g, d)
    over = np.flatnonzero((slope1 < -1e-9 * np.abs(slope0))
                          & (np.abs(p1.g).max(axis=1, initial=0.0) > scale))
    if over.size == 0:
        return s, p1
    lo, hi = np.zeros(over.size), np.ones(over.size)
    dlo, dhi = slope0[over].copy(), slope1[over].copy()
    live = np.arange(over.size)  # positions in ``over`` still searching
    side = np.zeros(over.size, dtype=np.int8)  # the end moved last: +1 lo, -1 hi
    model: LineModel | None = None  # built for the searches a first secant does not end
    case = np.zeros((over.size, batch.n), dtype=np.int8)  # of the last point evaluated
    for trial in range(30):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(dhi[live] != dlo[live],
                         hi[live] - dhi[live] * (hi[live] - lo[live]) / (dhi[live] - dlo[live]),
                         0.5 * (lo[live] + hi[live]))
        if trial:
            # the root of phi' for the cases of the last point, where it is in the bracket
            if model is None:
                model = _line_model(batch, over, lam, d)
            root, has = model.root(live, case[live], lo[live], hi[live])
            t = np.where(has, root, t)
        bad = ~((lo[live] < t) & (t < hi[live]))
        t = np.where(bad, 0.5 * (lo[live] + hi[live]), t)
        rows = over[live]
        ps = batch.point(lam[rows] + t[:, None] * d[rows], rows)
        s[rows] = t
        p1.put(rows, ps)
        case[live] = _cases(batch, ps, rows)
        ds = dot(ps.g, d[rows])
        done = np.abs(ds) <= SEARCH_TOLERANCE * np.abs(slope0[rows])
        up = ~done & (ds > 0)
        down = ~done & ~(ds > 0)
        lu, ld = live[up], live[down]
        dhi[lu[side[lu] == 1]] *= 0.5  # hi kept a second time (Illinois)
        dlo[ld[side[ld] == -1]] *= 0.5  # lo kept a second time
        lo[lu], dlo[lu], side[lu] = t[up], ds[up], 1
        hi[ld], dhi[ld], side[ld] = t[down], ds[down], -1
        live = live[~done]
        if live.size == 0:
            break
    return s, p1
