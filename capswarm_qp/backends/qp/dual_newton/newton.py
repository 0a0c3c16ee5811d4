"""Exact speed-cone projection by a semismooth Newton method on the m-dimensional dual.

Formulation document: ``formulations/dual_newton.md``; the adapter that puts it in the
solver chain is :mod:`capswarm_qp.backends.qp.solvers.dual_newton_`.

Strict stage 2 (no distance rows):  min |x - u|^2  s.t.  J x = task,  |x_i| <= r_i.
For a multiplier lam in R^m the minimiser of the Lagrangian is, unit by unit,

    x(lam) = Proj_balls(y),   y = u - J^T lam / 2,

the dual g(lam) is concave with gradient J x(lam) - task and generalised Hessian
-(1/2) J D J^T, D block-diagonal: I for a unit inside its ball, (r/|y|)(I - y y^T/|y|^2)
for a clipped one. Newton steps need only m x m systems:

    J D J^T = J diag(c) J^T - W diag(c) W^T,   c_i = min(1, r_i/|y_i|),
    W = [J_i y_i/|y_i|] over the clipped units,

O(n m^2) per iteration; nothing 3n x 3n or n x n is formed. The weighted formulation,
min |x - u|^2 + w |J x - task|^2, has the regularised dual with gradient
J x - lam/(2w) - task and Hessian -(1/2) J D J^T - I/(2w): always solvable.

Line search: on the directional derivative phi'(s) = grad(lam + s d) . d, which is
monotone (g is concave), not Armijo on g (which stalls by round-off once the gradient
is ~1e-9). A small relative ridge keeps J D J^T invertible when many units are clipped.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ...balls import CIRCLE, INSIDE, VelocitySets, project


@dataclass
class DualNewtonResult:
    """Answer of :func:`solve_dual_newton`.

    Attributes:
        x: Velocities ``(n, 3)`` [m/s] (inside every ball by construction).
        lam: Final multipliers ``(m,)``.
        iterations: Newton steps taken.
        converged: Whether |grad|_inf <= tol.
        infeasible: The test for an unattainable task fired (strict only).
        residual: |J x - task| [1/s].
    """

    x: NDArray[np.float64]
    lam: NDArray[np.float64]
    iterations: int
    converged: bool
    infeasible: bool
    residual: float


def _primal(J: NDArray[np.float64], u3: NDArray[np.float64], r: NDArray[np.float64],
            lam: NDArray[np.float64]) -> tuple[NDArray, NDArray, NDArray]:
    y = u3 - 0.5 * (J.T @ lam).reshape(-1, 3)
    ny = np.sqrt(np.einsum("na,na->n", y, y))
    c = r / np.maximum(ny, r)  # 1 inside, r/|y| when clipped
    return y * c[:, None], y, ny


def _hessian_sets(J: NDArray[np.float64], J3: NDArray[np.float64], proj: Any
                  ) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """J D J^T for D = k (I - a a^T - b b^T) per unit (balls.py): J diag(k) J^T minus the
    rank-one terms of the units on a sphere or on the circle; and the non-inside units."""
    k = proj.k
    M = (J * np.repeat(k, 3)[None, :]) @ J.T
    active = np.flatnonzero(proj.case != INSIDE)
    if active.size:
        Wa = np.einsum("mka,ka->mk", J3[:, active, :], proj.a[active])
        M -= (Wa * k[active]) @ Wa.T
        circle = np.flatnonzero(proj.case == CIRCLE)
        if circle.size:
            Wb = np.einsum("mka,ka->mk", J3[:, circle, :], proj.b[circle])
            M -= (Wb * k[circle]) @ Wb.T
    return M, active


def solve_dual_newton(
    J: NDArray[np.float64],
    task: NDArray[np.float64],
    u: NDArray[np.float64],
    r: NDArray[np.float64],
    lam0: NDArray[np.float64] | None = None,
    weight: float | None = None,
    tol: float = 1e-12,
    max_iter: int = 60,
    ridge: float = 1e-12,
    weighted_rows: int | None = None,
    sets: VelocitySets | None = None,
    deadline: float | None = None,
) -> DualNewtonResult:
    """Semismooth Newton on the dual of the strict (``weight=None``) or weighted step.

    Args:
        J: Task Jacobian ``(m, 3n)``.
        task: Task ``(m,)`` [1/s].
        u: Secondary velocity ``(n, 3)`` [m/s].
        r: Speed limits ``(n,)`` [m/s].
        lam0: Warm start of the multipliers (e.g. the previous control step's).
        weight: w of the weighted formulation; None for the strict one.
        tol: Stop when |grad|_inf <= tol * max(1, |task|_inf).
        max_iter: Newton step cap.
        ridge: Relative ridge added to J D J^T (times its trace / m) when units are clipped.
        weighted_rows: With ``weight``, only the first this many rows carry the weight (the
            task rows); the others are hard equalities (active distance rows). Default: all.
        sets: The velocity sets when they are more than the speed balls of ``r`` (rate
            limits: the intersection with the rate balls, projected in closed form by
            :func:`capswarm_qp.backends.balls.project`).
        deadline: ``time.perf_counter()`` value after which no further Newton step is
            taken (the answer is then not converged).
    """
    m = J.shape[0]
    u3 = np.asarray(u, dtype=float).reshape(-1, 3)
    lam = np.zeros(m) if lam0 is None or lam0.shape != (m,) else lam0.astype(float).copy()
    scale = tol * max(1.0, float(np.abs(task).max(initial=0.0)))
    reg = np.zeros(m)
    if weight is not None:
        reg[: m if weighted_rows is None else weighted_rows] = 1.0 / (2.0 * weight)
    J3 = J.reshape(m, -1, 3)
    rate = sets is not None and sets.rate_limited

    def grad_at(l: NDArray[np.float64]) -> tuple[NDArray, NDArray, Any]:
        aux: Any
        with np.errstate(over="ignore", invalid="ignore"):
            if rate:
                assert sets is not None
                proj = project(u3 - 0.5 * (J.T @ l).reshape(-1, 3), sets, jacobian=True)
                x, aux = proj.x, proj
            else:
                x, y, ny = _primal(J, u3, r, l)
                aux = (y, ny)
            g = J @ x.reshape(-1) - task - reg * l
        return g, x, aux

    g, x, aux = grad_at(lam)
    history: list[tuple[float, float]] = []
    infeasible = False
    it = 0
    while it < max_iter:
        gnorm = float(np.abs(g).max(initial=0.0))
        if gnorm <= scale or (deadline is not None and time.perf_counter() > deadline):
            break
        # generalised Hessian (negated): (1/2) J D J^T + reg I
        if rate:
            M, clipped = _hessian_sets(J, J3, aux)
        else:
            y, ny = aux
            c = r / np.maximum(ny, r)
            M = (J * np.repeat(c, 3)[None, :]) @ J.T
            clipped = np.flatnonzero(ny > r)
            if clipped.size:
                yhat = y[clipped] / ny[clipped, None]
                W = np.einsum("mka,ka->mk", J3[:, clipped, :], yhat)
                M -= (W * c[clipped]) @ W.T
        H = 0.5 * M
        # the ridge only where J D J^T can turn singular (clipped units); with none clipped
        # the step is exactly eq. 9's
        H[np.diag_indices(m)] += reg + (ridge * max(float(np.trace(H)) / max(m, 1), 1e-300)
                                        if clipped.size else 0.0)
        try:
            d = np.linalg.solve(H, g)
        except np.linalg.LinAlgError:
            d = np.linalg.lstsq(H, g, rcond=None)[0]
        # line search on phi'(s) = grad(lam + s d) . d  (decreasing in s, phi'(0) > 0)
        g1, x1, aux1 = grad_at(lam + d)
        s = 1.0
        slope0 = float(g @ d)
        if float(g1 @ d) < -1e-9 * abs(slope0):  # the full step overshoots (not round-off)
            lo, hi, dlo, dhi = 0.0, 1.0, slope0, float(g1 @ d)
            for _ in range(30):
                s = hi - dhi * (hi - lo) / (dhi - dlo) if dhi != dlo else 0.5 * (lo + hi)
                if not (lo < s < hi):
                    s = 0.5 * (lo + hi)
                gs, xs, auxs = grad_at(lam + s * d)
                ds = float(gs @ d)
                if abs(ds) <= 1e-3 * abs(slope0):
                    break
                if ds > 0:
                    lo, dlo = s, ds
                else:
                    hi, dhi = s, ds
            g1, x1, aux1 = gs, xs, auxs
        lam_new = lam + s * d
        it += 1
        if not (np.all(np.isfinite(lam_new)) and np.all(np.isfinite(g1))
                and float(np.abs(lam_new).max()) < 1e15):
            # the multipliers ran away: for the strict dual this is the signature of an
            # unattainable task (the dual is unbounded); keep the last finite iterate
            infeasible = weight is None
            break
        lam = lam_new
        g, x, aux = g1, x1, aux1
        if weight is None or weighted_rows is not None:
            # an unattainable task: the multipliers grow without the residual falling
            history.append((float(np.linalg.norm(lam)), float(np.linalg.norm(g))))
            if len(history) >= 6:
                (l0, r0), (l1, r1) = history[-6], history[-1]
                if l1 > 4.0 * max(l0, 1e-300) and r1 > 0.5 * r0:
                    infeasible = True
                    break
    gnorm = float(np.abs(g).max(initial=0.0))
    res = float(np.linalg.norm(J @ x.reshape(-1) - task))
    return DualNewtonResult(x=x, lam=lam, iterations=it, converged=gnorm <= scale,
                            infeasible=infeasible, residual=res)
