"""The dual Newton method's line search (:func:`line_search`) and its model of
phi'(s) = grad(lam + s d) . d for one pattern of cases (:class:`LineModel`).

Formulation document: ``formulations/dual_newton.md`` (section "Line search, ridge,
warm start").

Along the search line every unit's point to project is affine in s,
y_i(s) = y_i(0) - (s/2) V_i with V = J^T d, and while no unit's projection changes case
(inside, on the speed sphere, on the rate sphere, on the circle where they meet), phi' is
a sum of closed-form terms, one per unit:

    inside:   V . y(0) - s |V|^2 / 2
    a sphere: V . o - kappa (B / 2) (s - S) / sqrt(Q + (B / 4) (s - S)^2)

with w(s) = P (y(s) - o') the vector whose direction the projection keeps (o' = 0 and
P = I on the speed sphere, o' = c on the rate sphere, P = I - e e^T on the circle),
B = |P V|^2, S = 2 (P V . w(0)) / B the s where the line passes nearest the centre and
Q = |w(0) x P V|^2 / B the squared distance there (from the cross product: no
cancellation however far the line starts), kappa the sphere's (or the circle's) radius
and o its centre (0, c, h e); plus the task and regularisation terms
-d . task - d . R lam - s d . R d. Each sphere term falls from +kappa |PV| to
-kappa |PV| within an s-width 2 sqrt(Q / B) around S: a near step when the line is long
(|V| large: the penalised programs' multipliers) or passes close, which is where the
secant search needed up to 30 evaluations. The model's root is found on a grid of 32
cells per level, refined until the cell is within four widths of the sharpest term
(two to eight levels), then a secant and two Newton steps in the last cell, and is then
evaluated exactly; it is the root of phi' itself when the cases along the way are those
of the point the model was built from.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ...balls import CIRCLE, INSIDE, RATE, SPEED, VelocitySets, circle, subsets

if TYPE_CHECKING:  # the Newton iteration's types (batch.py imports this module)
    from .batch import _Batch, _Point

#: Trials of a search that use the model's root (from the second on): one model root
#: costs about what two evaluations do; a search along a non-ascent direction (from a
#: near-singular Hessian, cold unattainable qp tasks) bisects 30 times and had paid a
#: root at each trial (the qp backend's cylinder tests ran 2.7x slower).
MODEL_TRIALS = 3
#: Grid cells per level, the least and most levels, and the final Newton steps of the
#: model's root search.
CELLS, LEVELS, MAX_LEVELS, NEWTON = 32, 2, 8, 2


def _dot3(p: NDArray[np.float64], q: NDArray[np.float64]) -> NDArray[np.float64]:
    out: NDArray[np.float64] = np.einsum("kna,kna->kn", p, q)
    return out


class LineModel:
    """phi'(s) of the swarms of a line search for any pattern of cases: per unit and
    case the constants of the module docstring, in a table ``(6, 4, k, n)`` (S, Q, B,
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
        T[1] = 1.0  # Q (unused where kappa = 0)
        vv = _dot3(V, V)
        T[4, INSIDE], T[5, INSIDE] = _dot3(V, y0), 0.5 * vv
        self._sphere(T, SPEED, y0, V, vv, sets.radius)
        if sets.center is not None and sets.rate is not None:
            c = sets.center
            self._sphere(T, RATE, y0 - c, V, vv, sets.rate)
            T[4, RATE] = _dot3(V, c)
            meet, e, h, rho = circle(sets)
            ve = _dot3(V, e)
            pv = V - ve[..., None] * e
            wc = y0 - _dot3(y0, e)[..., None] * e
            self._sphere(T, CIRCLE, wc, pv, _dot3(pv, pv), rho)
            # (the circle exists only where the balls meet with |c| > 0: elsewhere h may
            # be infinite and the case never occurs)
            T[4, CIRCLE] = np.where(meet & np.isfinite(h), h, 0.0) * ve
        self.table = T

    @staticmethod
    def _sphere(T: NDArray[np.float64], case: int, w0: NDArray[np.float64],
                pv: NDArray[np.float64], B: NDArray[np.float64],
                kappa: NDArray[np.float64]) -> None:
        """The sphere term of ``case``: w(s) = w0 - (s/2) pv, radius kappa."""
        flat = B > 0.0
        safe = np.where(flat, B, 1.0)
        cross = np.cross(w0, pv)
        T[0, case] = np.where(flat, 2.0 * _dot3(pv, w0) / safe, 0.0)
        T[1, case] = np.where(flat, _dot3(cross, cross) / safe, 1.0)
        T[2, case], T[3, case] = B, kappa

    def root(self, pos: NDArray[np.intp], case: NDArray[np.int8],
             lo: NDArray[np.float64], hi: NDArray[np.float64]
             ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """The root in (lo, hi) of the model of the swarms ``pos`` with the cases
        ``case`` ``(p, n)``, and where it has one (the model falls through zero in the
        bracket)."""
        p = pos.size
        S, Q, B, kappa, vo, L = self.table[:, case, pos[:, None], self._units]  # (6, p, n)
        base = self.const[pos] + np.einsum("pn->p", vo)
        slope = self.lin[pos] + np.einsum("pn->p", L)
        qB, amp = 0.25 * B, 0.5 * kappa * B
        # the sharpest sphere term's width 2 sqrt(Q / B): the grid is refined to it
        with np.errstate(divide="ignore"):
            width = np.where(kappa * B > 0.0, 2.0 * np.sqrt(Q / np.where(B > 0, B, 1.0)),
                             np.inf).min(axis=1, initial=np.inf)
        # the grid's arrays unit-major (n, p, cells): short reductions over the units
        # are then sums of contiguous blocks
        S3, Q3, qB3, amp3 = (v.T[..., None] for v in (S, Q, qB, amp))
        frac = np.arange(CELLS + 1) / CELLS
        rows = np.arange(p)
        a, b = lo, hi
        fa = fb = has = np.zeros(p)
        refine = np.ones(p, dtype=bool)  # (each swarm's levels are its own)
        for level in range(MAX_LEVELS):
            t = a[:, None] + (b - a)[:, None] * frac  # (p, CELLS + 1)
            t[:, -1] = b  # (a + (b - a) can miss b by an ulp)
            x = t - S3
            D = x * x
            D *= qB3
            D += Q3
            np.sqrt(D, out=D)
            x *= amp3
            x /= D
            F = base[:, None] - t * slope[:, None] - np.einsum("npg->pg", x)
            if level == 0:
                has = (F[:, 0] > 0.0) & (F[:, -1] < 0.0)
            # the first grid point where the decreasing model is <= 0 (1 .. CELLS)
            j = np.maximum(np.argmax(F <= 0.0, axis=1), 1)
            a = np.where(refine, t[rows, j - 1], a)
            b = np.where(refine, t[rows, j], b)
            fa = np.where(refine, F[rows, j - 1], fa)
            fb = np.where(refine, F[rows, j], fb)
            if level + 1 >= LEVELS:
                refine &= has & (b - a > 4.0 * width)
                if not refine.any():
                    break
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(fa != fb, a - fa * (b - a) / (fb - fa), 0.5 * (a + b))
            s = np.where((a <= s) & (s <= b), s, 0.5 * (a + b))
            # Newton steps on the model in its last cell (a sphere term's derivative is
            # -kappa (B / 2) Q / (Q + (B / 4) (s - S)^2)^(3/2))
            for _ in range(NEWTON):
                x2 = s[:, None] - S
                rq = 1.0 / np.sqrt(Q + qB * x2 * x2)
                F1 = base - s * slope - np.einsum("pn,pn->p", amp * x2, rq)
                dF = -slope - np.einsum("pn,pn->p", amp * Q, rq * rq * rq)
                step = s - F1 / dF
                s = np.where((a <= step) & (step <= b), step, s)
        return s, np.asarray(has, dtype=bool)


def dot(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.einsum("bm,bm->b", a, b)


#: The line search ends where |phi'(s)| <= ``tolerance`` phi'(0) (a strong Wolfe
#: curvature condition without a sufficient-increase test: the dual never fell in
#: 11,383 searches, checked in review); the default, for the qp backend's solver [-].
SEARCH_TOLERANCE = 1e-3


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
                g: NDArray[np.float64], scale: NDArray[np.float64],
                tolerance: float = SEARCH_TOLERANCE) -> tuple[NDArray[np.float64], _Point]:
    """Step sizes s and the points at lam + s d: the full step unless it overshoots the
    root of phi'(s) = grad(lam + s d) . d (decreasing, phi'(0) > 0) without converging
    (|grad|_inf > ``scale`` there); then a safeguarded search for that root until
    |phi'(s)| <= ``tolerance`` phi'(0) (at most 30 evaluations). The first trial is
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
    slot = np.zeros(over.size, dtype=np.intp)  # position in the model of ``over``'s rows
    case = np.zeros((over.size, batch.n), dtype=np.int8)  # of the last point evaluated
    for trial in range(30):
        l, h, fl, fh = lo[live], hi[live], dlo[live], dhi[live]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(fh != fl, h - fh * (h - l) / (fh - fl), 0.5 * (l + h))
            if 1 <= trial <= MODEL_TRIALS:
                # the root of phi' for the cases of the last point, where it is in the
                # bracket (a few times: a search that needs more, e.g. along a direction
                # that is not an ascent one, is left to the secant and bisection)
                if model is None:
                    model = _line_model(batch, over[live], lam, d)
                    slot[live] = np.arange(live.size)
                root, has = model.root(slot[live], case[live], l, h)
                t = np.where(has, root, t)
        t = np.where((l < t) & (t < h), t, 0.5 * (l + h))
        rows = over[live]
        ps = batch.point(lam[rows] + t[:, None] * d[rows], rows)
        s[rows] = t
        p1.put(rows, ps)
        case[live] = _cases(batch, ps, rows)
        ds = dot(ps.g, d[rows])
        done = np.abs(ds) <= tolerance * np.abs(slope0[rows])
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
