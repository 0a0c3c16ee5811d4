"""The line search's model of phi'(s) = grad(lam + s d) . d for one pattern of cases.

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

import numpy as np
from numpy.typing import NDArray

from ...balls import CIRCLE, INSIDE, RATE, SPEED, VelocitySets, circle

#: Grid cells per level, levels and final Newton steps of the model's root search.
CELLS, LEVELS, NEWTON = 32, 2, 2


class LineModel:
    """phi'(s) of the swarms of a line search for any pattern of cases: per unit and
    case the constants of the module docstring, stacked ``(4, k, n)``."""

    def __init__(self, y0: NDArray[np.float64], V: NDArray[np.float64],
                 sets: VelocitySets, const: NDArray[np.float64],
                 lin: NDArray[np.float64]) -> None:
        """``y0``, ``V`` ``(k, n, 3)``: the line's start and direction (y(s) = y0 - s V /
        2); ``sets`` with a leading axis k; ``const`` and ``lin`` ``(k,)``: phi'(s) gains
        const - s lin (task and regularisation)."""
        k, n = y0.shape[0], y0.shape[1]
        self.const, self.lin = const, lin
        A = np.zeros((4, k, n))
        B = np.zeros((4, k, n))
        C = np.ones((4, k, n))
        kappa = np.zeros((4, k, n))
        vo = np.zeros((4, k, n))
        L = np.zeros((4, k, n))
        vv = np.einsum("kna,kna->kn", V, V)
        vy = np.einsum("kna,kna->kn", V, y0)
        vo[INSIDE], L[INSIDE] = vy, 0.5 * vv
        A[SPEED], B[SPEED], C[SPEED] = vy, vv, np.einsum("kna,kna->kn", y0, y0)
        kappa[SPEED] = sets.radius
        if sets.center is not None and sets.rate is not None:
            c = sets.center
            w = y0 - c
            A[RATE], B[RATE], C[RATE] = (np.einsum("kna,kna->kn", V, w), vv,
                                         np.einsum("kna,kna->kn", w, w))
            kappa[RATE], vo[RATE] = sets.rate, np.einsum("kna,kna->kn", V, c)
            e, h, rho = circle(sets)
            ve = np.einsum("kna,kna->kn", V, e)
            pv = V - ve[..., None] * e
            wc = y0 - np.einsum("kna,kna->kn", y0, e)[..., None] * e
            A[CIRCLE], B[CIRCLE], C[CIRCLE] = (np.einsum("kna,kna->kn", pv, wc),
                                               np.einsum("kna,kna->kn", pv, pv),
                                               np.einsum("kna,kna->kn", wc, wc))
            kappa[CIRCLE], vo[CIRCLE] = rho.reshape(k, n), h.reshape(k, n) * ve
        self.stack = np.stack([A, B, C, kappa, vo, L])  # (6, 4, k, n)

    def root(self, pos: NDArray[np.intp], case: NDArray[np.int8],
             lo: NDArray[np.float64], hi: NDArray[np.float64]
             ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """The root in (lo, hi) of the model of the swarms ``pos`` with the cases
        ``case`` ``(p, n)``, and where it has one (the model falls through zero in the
        bracket)."""
        p = pos.size
        sel = np.take_along_axis(self.stack[:, :, pos], case[None, None].astype(np.intp),
                                 axis=1)[:, 0]  # (6, p, n)
        A, B, C, kappa, vo, L = (v[:, None, :] for v in sel)  # (p, 1, n) each
        const, lin = self.const[pos, None], self.lin[pos, None]
        frac = np.arange(CELLS + 1) / CELLS
        a, b = lo.copy(), hi.copy()
        fa = fb = np.zeros(p)
        for level in range(LEVELS):
            t = a[:, None] + (b - a)[:, None] * frac  # (p, CELLS + 1)
            tt = t[..., None]
            Q = np.maximum(C - tt * A + tt * tt * (0.25 * B), 1e-300)
            F = (const - t * lin
                 + (vo - tt * L + kappa * (A - tt * (0.5 * B)) / np.sqrt(Q)).sum(axis=2))
            if level == 0:
                has = (F[:, 0] > 0.0) & (F[:, -1] < 0.0)
            # the first grid point where the decreasing model is <= 0 (1 .. CELLS)
            j = np.clip(np.argmax(F <= 0.0, axis=1), 1, CELLS)
            rows = np.arange(p)
            a, b = t[rows, j - 1], t[rows, j]
            fa, fb = F[rows, j - 1], F[rows, j]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(fa != fb, a - fa * (b - a) / (fb - fa), 0.5 * (a + b))
            s = np.where((a <= s) & (s <= b), s, 0.5 * (a + b))
            # Newton steps on the model in its last cell (its derivative in closed form:
            # each sphere term falls by kappa (B C - A^2) / (2 Q^(3/2)))
            A2, B2, C2, k2, L2 = (v[:, 0, :] for v in (A, B, C, kappa, L))
            slope = lin[:, 0] + L2.sum(axis=1)
            curv = np.maximum(B2 * C2 - A2 * A2, 0.0)
            sums = const[:, 0] + vo[:, 0, :].sum(axis=1)
            for _ in range(NEWTON):
                ss = s[:, None]
                Q = np.maximum(C2 - ss * A2 + ss * ss * (0.25 * B2), 1e-300)
                rq = 1.0 / np.sqrt(Q)
                F = sums - s * slope + (k2 * (A2 - ss * (0.5 * B2)) * rq).sum(axis=1)
                dF = -slope - (0.5 * k2 * curv * rq * rq * rq).sum(axis=1)
                step = s - F / dF
                s = np.where((a <= step) & (step <= b), step, s)
        return s, has
