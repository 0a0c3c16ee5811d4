"""The semismooth dual Newton method for a batch of swarms (one set of kernels).

Formulation document: ``formulations/dual_newton.md`` (sections "The method" and "In a
batch"). :func:`~capswarm_qp.backends.qp.dual_newton.solve_dual_newton` is the batch of
one of :func:`solve_dual_newton_batch`.

Each swarm b of the batch solves its own strict or weighted step

    min |x - u|^2 + (weighted: (J x - task)^T R^-1 (J x - task) / 2 ...)
    s.t. J x = task (strict),  x_i in B_i (n R_i)

through its m-dimensional dual: x(lam) = Proj(u - J^T lam / 2), gradient
J x(lam) - task - R lam, generalised Hessian -(1/2) J D J^T - R (module
:mod:`.newton`). R is ``diag(reg)`` of the weighted formulation (``weight``,
``weighted_rows``) or, for the pinv law's nearest command (``metric_weight`` w), the
scale-free ``J J^T / (2 w)``: the penalty w dist(x, {J x = task})^2 on the affine set's
Euclidean distance, so that H = (1/2) J (D + I / w) J^T never turns singular.

All swarms still iterating take their Newton step together: the Hessians ``(B, m, m)``
are assembled with batched products and solved by one batched LAPACK call; the line
search runs on the swarms that overshoot; a swarm that has converged (or stopped) leaves
the working set. Every swarm gets exactly the arithmetic it gets alone.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ...balls import CIRCLE, INSIDE, VelocitySets, flat_sets, project, subsets
from .line import SEARCH_TOLERANCE, dot, line_search

#: A Newton direction d is taken as an ascent direction of the concave dual where
#: g . d >= ASCENT |g|^2 / trace(H): an exact solve of a positive definite H gives
#: g . H^-1 g >= |g|^2 / lambda_max >= |g|^2 / trace(H) [-].
ASCENT = 1e-3


@dataclass
class BatchDualNewton:
    """Answer of :func:`solve_dual_newton_batch`, per swarm.

    Attributes:
        x: Velocities ``(B, n, 3)`` [m/s] (inside every set by construction).
        lam: Final multipliers ``(B, m)``.
        iterations: Newton steps taken ``(B,)``.
        converged: |grad|_inf <= tol max(1, |task|_inf) ``(B,)``.
        infeasible: The test for an unattainable task fired (strict swarms, and rows
            beside ``weighted_rows``) ``(B,)``.
        residual: |J x - task| [1/s] ``(B,)``.
    """

    x: NDArray[np.float64]
    lam: NDArray[np.float64]
    iterations: NDArray[np.intp]
    converged: NDArray[np.bool_]
    infeasible: NDArray[np.bool_]
    residual: NDArray[np.float64]


@dataclass
class _Point:
    """The dual gradient and the primal point at some multipliers, per swarm of the
    working set: g ``(k, m)``, x ``(k, n, 3)``, and what the generalised Jacobian of the
    projection needs: with rate limits its scale ``kk`` ``(k, n)``, directions ``a``,
    ``b`` ``(k, n, 3)`` and ``case`` ``(k, n)`` (:func:`~capswarm_qp.backends.balls.
    project`); without, only y = u - J^T lam / 2 and |y| (D = c (I - y y^T / |y|^2) on
    the clipped units, c = r / |y|), the rest derived when a Hessian is formed."""

    g: NDArray[np.float64]
    x: NDArray[np.float64]
    kk: NDArray[np.float64]
    a: NDArray[np.float64] | None = None
    b: NDArray[np.float64] | None = None
    case: NDArray[np.int8] | None = None
    y: NDArray[np.float64] | None = None
    ny: NDArray[np.float64] | None = None

    def take(self, index: NDArray[np.intp]) -> _Point:
        # (take along the first axis: the fancy index's values at a third of its cost)
        values: Any = (None if v is None else v.take(index, 0) for v in self._values())
        return _Point(*values)

    def put(self, index: NDArray[np.intp], other: _Point) -> None:
        for mine, theirs in zip(self._values(), other._values(), strict=True):
            if mine is not None and theirs is not None:
                mine[index] = theirs

    def _values(self) -> tuple[NDArray | None, ...]:
        return (self.g, self.x, self.kk, self.a, self.b, self.case, self.y, self.ny)


class _Batch:
    """The data of the swarms still iterating (compact copies once some have left) and
    the dual gradient of any of them."""

    def __init__(self, J: NDArray[np.float64], task: NDArray[np.float64],
                 u: NDArray[np.float64], sets: VelocitySets,
                 reg: NDArray[np.float64] | None, R: NDArray[np.float64] | None) -> None:
        self.J, self.task, self.u, self.sets = J, task, u, sets
        self.JT = np.swapaxes(J, -1, -2)
        self.B, self.m = J.shape[0], J.shape[1]
        self.n = u.shape[1]
        self.J3 = J.reshape(self.B, self.m, self.n, 3)
        self.reg, self.R = reg, R
        self.flat = flat_sets(sets)

    def take(self, index: NDArray[np.intp]) -> _Batch:
        """The swarms ``index`` (compact copies)."""
        return _Batch(self.J.take(index, 0), self.task.take(index, 0),
                      self.u.take(index, 0), subsets(self.sets, index), self.reg,
                      None if self.R is None else self.R.take(index, 0))

    def point(self, lam: NDArray[np.float64], rows: NDArray[np.intp] | None = None
              ) -> _Point:
        """Gradient and primal point at ``lam`` ``(k, m)`` for every swarm (or the
        swarms ``rows`` only)."""
        if rows is None:
            J, JT, u, task, flat = self.J, self.JT, self.u, self.task, self.flat
            R = self.R
        else:
            # (take: the values of the fancy index at a third of its cost; the same layouts
            # for the C-contiguous arrays the callers pass)
            J, u, task = self.J.take(rows, 0), self.u.take(rows, 0), self.task.take(rows, 0)
            JT = np.swapaxes(J, -1, -2)
            flat = flat_sets(subsets(self.sets, rows))
            R = None if self.R is None else self.R.take(rows, 0)
        k, n = J.shape[0], self.n
        # (the caller holds np.errstate(over="ignore", invalid="ignore"))
        y = u - 0.5 * (JT @ lam[..., None])[..., 0].reshape(k, n, 3)
        if flat.rate_limited:
            proj = project(y.reshape(-1, 3), flat, jacobian=True)
            x = proj.x.reshape(k, n, 3)
            p = _Point(np.empty(0), x, proj.k.reshape(k, n), proj.a.reshape(k, n, 3),
                       proj.b.reshape(k, n, 3), proj.case.reshape(k, n))
        else:  # the speed balls alone: the radial clip
            ny = np.sqrt(np.einsum("bna,bna->bn", y, y))
            r = flat.radius.reshape(k, n)
            c = r / np.maximum(ny, r)
            x = y * c[..., None]
            p = _Point(np.empty(0), x, c, y=y, ny=ny)
        g = (J @ x.reshape(k, 3 * n, 1))[..., 0] - task
        if R is not None:
            g -= (R @ lam[..., None])[..., 0]
        elif self.reg is not None:
            g -= self.reg * lam
        p.g = g
        return p

    def hessian(self, p: _Point, ridge: float) -> NDArray[np.float64]:
        """(1/2) J D J^T + R (+ the ridge where units are not inside) ``(k, m, m)``."""
        J, J3, m = self.J, self.J3, self.m
        M = (J * np.repeat(p.kk, 3, axis=1)[:, None, :]) @ self.JT
        if p.case is not None:
            assert p.a is not None and p.b is not None
            outside = p.case != INSIDE
            a = p.a
        else:  # the radial clip: a = y / |y| on the clipped units
            assert p.y is not None and p.ny is not None
            outside = p.ny > self.sets.radius
            a = np.divide(p.y, p.ny[..., None], out=np.zeros_like(p.y),
                          where=outside[..., None])
        clipped = outside.any(axis=1)
        if clipped.any():
            Wa = np.einsum("bmka,bka->bmk", J3, a)
            M -= (Wa * p.kk[:, None, :]) @ np.swapaxes(Wa, -1, -2)
        if p.case is not None and p.b is not None and (p.case == CIRCLE).any():
            Wb = np.einsum("bmka,bka->bmk", J3, p.b)
            M -= (Wb * p.kk[:, None, :]) @ np.swapaxes(Wb, -1, -2)
        H = 0.5 * M
        diag = np.einsum("bii->bi", H)  # a view: writes go to H
        extra = np.where(clipped, ridge * np.maximum(np.trace(H, axis1=1, axis2=2)
                                                     / max(m, 1), 1e-300), 0.0)
        if self.R is not None:
            H += self.R
            diag += extra[:, None]
        else:
            diag += (0.0 if self.reg is None else self.reg) + extra[:, None]
        return H


def _newton_direction(H: NDArray[np.float64], g: NDArray[np.float64]
                      ) -> NDArray[np.float64]:
    """Solve H d = g per swarm (least squares for a singular one)."""
    try:
        d: NDArray[np.float64] = np.asarray(np.linalg.solve(H, g[..., None])[..., 0], dtype=float)
        return d
    except np.linalg.LinAlgError:
        pass
    d = np.empty_like(g)
    for i in range(g.shape[0]):  # only after LAPACK refused the stack (never seen)
        try:
            d[i] = np.linalg.solve(H[i], g[i])
        except np.linalg.LinAlgError:
            d[i] = np.linalg.lstsq(H[i], g[i], rcond=None)[0]
    return d


def _ascent(H: NDArray[np.float64], g: NDArray[np.float64], d: NDArray[np.float64],
            ridge: float) -> NDArray[np.float64]:
    """``d``, except for the swarms where it is not an ascent direction (``ASCENT``):
    H numerically singular along g, e.g. the strict dual of rows J cannot meet together
    with no unit clipped (parallel rows: J J^T singular, no ridge). Their step is the
    ridged one, (H + ridge trace(H)/m I) d = g, which follows g's component in the null
    space of H with a step of 1 / (ridge trace/m) and so runs into the unattainable-task
    test within a few Newton steps (before: 60 steps of 31-evaluation line searches on a
    slope of 1e-34); the gradient itself where even that is not one."""
    m = H.shape[-1]
    tr = np.trace(H, axis1=1, axis2=2)
    flat = ~(dot(g, d) * tr >= ASCENT * dot(g, g))  # (a NaN is flat)
    if not flat.any():
        return d
    i = np.flatnonzero(flat)
    mu = ridge * np.maximum(tr[i] / max(m, 1), 1e-300)
    Hr = H[i] + mu[:, None, None] * np.eye(m)
    dr = _newton_direction(Hr, g[i])
    good = dot(g[i], dr) * np.trace(Hr, axis1=1, axis2=2) >= ASCENT * dot(g[i], g[i])
    d = d.copy()
    d[i] = np.where(good[:, None], dr, g[i])
    return d


def solve_dual_newton_batch(
    J: NDArray[np.float64],
    task: NDArray[np.float64],
    u: NDArray[np.float64],
    sets: VelocitySets,
    lam0: NDArray[np.float64] | None = None,
    weight: float | None = None,
    tol: float = 1e-12,
    max_iter: int | NDArray[np.intp] = 60,
    ridge: float = 1e-12,
    weighted_rows: int | None = None,
    metric_weight: float | None = None,
    deadline: float | None = None,
    penalised: NDArray[np.bool_] | None = None,
    search_tolerance: float = SEARCH_TOLERANCE,
) -> BatchDualNewton:
    """Semismooth Newton on the dual of B strict or weighted steps at once.

    Args:
        J: Task Jacobians ``(B, m, 3n)``.
        task: Tasks ``(B, m)`` [1/s].
        u: Points to project ``(B, n, 3)`` [m/s].
        sets: The velocity sets with a leading batch axis (radius ``(B, n)``, center
            ``(B, n, 3)`` and rate ``(B, n)`` or None).
        lam0: Warm start of the multipliers ``(B, m)``, or None (zeros).
        weight: w of the weighted formulation (R = I / (2 w) on the first
            ``weighted_rows`` rows, default all); None for the strict dual.
        tol: Stop when |grad|_inf <= tol * max(1, |task|_inf), per swarm.
        max_iter: Newton step cap, for all swarms or per swarm ``(B,)``.
        ridge: Relative ridge added to J D J^T (times its trace / m) where units are not
            inside their sets.
        weighted_rows: See ``weight``.
        metric_weight: w of the scale-free penalty w dist(x, {J x = task})^2 (R = J J^T /
            (2 w)); excludes ``weight``.
        penalised: With ``metric_weight``: the swarms ``(B,)`` that get the penalty; the
            others solve the strict dual (R = 0) in the same iteration, each with its own
            arithmetic (None: all penalised).
        search_tolerance: The line search ends at |phi'(s)| <= this times phi'(0)
            (:func:`.line.line_search`).
        deadline: ``time.perf_counter()`` value after which no swarm takes a further
            Newton step (their answers are then not converged).
    """
    B, m = J.shape[0], J.shape[1]
    u = np.asarray(u, dtype=float).reshape(B, -1, 3)
    if weight is not None and metric_weight is not None:
        raise ValueError("weight and metric_weight exclude each other")
    reg: NDArray[np.float64] | None = None
    R: NDArray[np.float64] | None = None
    if weight is not None:
        reg = np.zeros(m)
        reg[: m if weighted_rows is None else weighted_rows] = 1.0 / (2.0 * weight)
    if penalised is not None and metric_weight is None:
        raise ValueError("penalised needs metric_weight")
    strict = np.full(B, weight is None and metric_weight is None)
    if metric_weight is not None:
        R = (J @ np.swapaxes(J, -1, -2)) / (2.0 * metric_weight)
        if penalised is not None:
            strict = ~np.asarray(penalised, dtype=bool)
            R = np.where(strict[:, None, None], 0.0, R)
    cap = np.broadcast_to(np.asarray(max_iter, dtype=np.intp), (B,))
    with np.errstate(over="ignore", invalid="ignore"):
        # the runaway test only where the dual can be unbounded: the strict dual, or hard
        # rows beside weighted ones (a penalised dual is strongly concave: its
        # multipliers may legitimately grow to w times the gap)
        return _solve(_Batch(J, task, u, sets, reg, R), lam0, tol, cap, ridge,
                      strict | (weighted_rows is not None), strict, deadline,
                      search_tolerance)


def _solve(work: _Batch, lam0: NDArray[np.float64] | None, tol: float,
           max_iter: NDArray[np.intp], ridge: float, watch: NDArray[np.bool_],
           strict: NDArray[np.bool_], deadline: float | None,
           search_tolerance: float) -> BatchDualNewton:
    """The Newton iteration of :func:`solve_dual_newton_batch` (see there)."""
    J, task, u = work.J, work.task, work.u
    B, m = work.B, work.m
    lam = (np.zeros((B, m)) if lam0 is None or lam0.shape != (B, m)
           else np.asarray(lam0, dtype=float).copy())
    scale = tol * np.maximum(1.0, np.abs(task).max(axis=1, initial=0.0))
    x = np.empty((B, u.shape[1], 3))
    g = np.empty((B, m))
    iterations = np.zeros(B, dtype=np.intp)
    infeasible = np.zeros(B, dtype=bool)
    # |lam| and |grad| after each accepted step, per swarm of the working set
    horizon = int(max_iter.max(initial=0)) if watch.any() else 0
    hist_l = np.zeros((B, horizon))
    hist_g = np.zeros((B, horizon))
    ids = np.arange(B)  # the working set; work, lam_w, point, scale_w follow it
    lam_w, scale_w = lam, scale
    point = work.point(lam_w)
    it = 0

    def leave(go: NDArray[np.bool_]) -> None:
        """Write back the swarms that stop (``~go``) and compact the working set."""
        nonlocal ids, work, lam_w, scale_w, point, hist_l, hist_g
        done = np.flatnonzero(~go)
        gone = ids[done]
        lam[gone], x[gone], g[gone] = lam_w[done], point.x[done], point.g[done]
        iterations[gone] = it
        keep = np.flatnonzero(go)
        ids, work, point = ids.take(keep), work.take(keep), point.take(keep)
        lam_w, scale_w = lam_w.take(keep, 0), scale_w.take(keep)
        hist_l, hist_g = hist_l.take(keep, 0), hist_g.take(keep, 0)

    while True:
        go = (np.abs(point.g).max(axis=1, initial=0.0) > scale_w) & (max_iter[ids] > it)
        if not go.all():
            leave(go)
        if ids.size == 0 or (deadline is not None and time.perf_counter() > deadline):
            break
        H = work.hessian(point, ridge)
        d = _ascent(H, point.g, _newton_direction(H, point.g), ridge)
        s, p1 = line_search(work, lam_w, d, point.g, scale_w, search_tolerance)
        lam_new = lam_w + s[:, None] * d
        it += 1
        # finite and bounded (a NaN fails both comparisons: max propagates it)
        ok = (np.abs(lam_new).max(axis=1) < 1e15) & (np.abs(p1.g).max(axis=1) < np.inf)
        if not ok.all():
            # the multipliers ran away: for the strict dual the signature of an
            # unattainable task (the dual is unbounded); those keep their last iterate
            infeasible[ids[~ok]] = strict[ids[~ok]]
            leave(ok)
            lam_new, p1 = lam_new[ok], p1.take(np.flatnonzero(ok))
        if lam_w is lam:  # never write into the caller's warm start or the answer
            lam_w = lam_w.copy()
        lam_w[:], point = lam_new, p1
        if horizon and ids.size:
            # an unattainable task: the multipliers grow without the residual falling
            l1 = hist_l[:, it - 1] = np.sqrt(np.einsum("bm,bm->b", lam_w, lam_w))
            r1 = hist_g[:, it - 1] = np.sqrt(np.einsum("bm,bm->b", point.g, point.g))
            if it >= 6:
                l0, r0 = hist_l[:, it - 6], hist_g[:, it - 6]
                stuck = ((l1 > 4.0 * np.maximum(l0, 1e-300)) & (r1 > 0.5 * r0)
                         & watch[ids])
                if stuck.any():
                    infeasible[ids[stuck]] = True
                    leave(~stuck)
    lam[ids], x[ids], g[ids] = lam_w, point.x, point.g
    iterations[ids] = it
    r = (J @ x.reshape(B, -1, 1))[..., 0] - task
    return BatchDualNewton(x=x, lam=lam, iterations=iterations,
                           converged=np.abs(g).max(axis=1, initial=0.0) <= scale,
                           infeasible=infeasible, residual=np.linalg.norm(r, axis=1))
