"""The pinv law's nearest-command correction (``speed_correction = "nearest"``, the
smooth law's default): the command within the velocity sets nearest eq. 9's that keeps
what eq. 9 delivers, for every swarm of a batch at once.

Formulation document: ``formulations/pinv.md`` (section "The nearest command").

    min |x - qdot^d|^2   s.t.  J x = J qdot^d,  x_i in B_i (n R_i)              (strict)
    min |x - qdot^d|^2 + w dist(x, {J x = J qdot^d})^2  s.t.  x_i in B_i (n R_i) (penalised)

both by the semismooth Newton method on the m-dimensional dual
(:func:`~capswarm_qp.backends.qp.dual_newton.batch.solve_dual_newton_batch`; the
penalty in its scale-free form R = J J^T / (2 w)). The strict program is the qp
backend's without distance rows; the penalised one gives the command within the sets
nearest the affine set where the two do not meet (the task is not deliverable within the
limits: the ramp-up from rest under rate limits).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..settings import ControllerSettings
from .balls import VelocitySets, outside, subsets
from .row_space import RowSpace

#: Newton step cap of the nearest-command correction's exact projection (it converges in
#: a handful of steps, one or two from the previous step's multipliers).
NEAREST_STRICT_ITER = 20
#: w of the penalised command given where the task's affine set misses the sets: the
#: command within the sets nearest the affine set (to about 1/w relative), ties broken
#: toward eq. 9's. Larger w sends the multipliers toward w times the gap, where the
#: dual is nearly flat and the line search needs many more evaluations [-].
NEAREST_WEIGHT = 1e4
#: Newton step cap of the penalised command.
NEAREST_MAX_ITER = 60
#: The line search's tolerance of the nearest-command correction (``search_tolerance``
#: of the dual Newton method; its default 1e-3 stays for the qp backend): in the batch
#: benchmark 0.1 needs about a third fewer evaluations for the same Newton steps (the
#: slowest of 256 swarms 5.05 -> 5.07 per control step) [-].
NEAREST_SEARCH = 0.1
#: A penalised command within this relative task residual of the affine set is polished
#: by the exact projection (the task may be attainable again) [-].
POLISH = 1e-3


@dataclass
class WarmStart:
    """What the nearest-command correction of a step hands to the next one, per swarm:
    its multipliers ``lam`` ``(B, m)`` (zero where no correction ran) and ``penalised``
    ``(B,)``, whether its command was the penalised one (the task's affine set missed
    the sets: the next step then tries the penalised program first)."""

    lam: NDArray[np.float64]
    penalised: NDArray[np.bool_]

    def take(self, index: NDArray[np.intp]) -> WarmStart:
        return WarmStart(self.lam[index], self.penalised[index])


def nearest_correction(
    qdot: NDArray[np.float64], sets: VelocitySets, row_space: RowSpace,
    settings: ControllerSettings, n: int, warm: WarmStart | None,
) -> tuple[NDArray[np.intp], NDArray[np.bool_], NDArray[np.bool_], WarmStart]:
    """The nearest-command correction of every swarm of a batch, in place on ``qdot``
    ``(B, 3n)`` (the module docstring): only the swarms with a unit beyond its sets by
    more than ``speed_tolerance`` are solved, all together. Returns Newton steps,
    convergence, which swarms were solved and the next step's warm start.

    The affine set kept is {J x = J qdot^d} (the loop's), which is {J x = task} wherever
    J has full row rank and the task's attainable part where it has not (eq. 9's
    truncated pseudoinverse). A swarm whose previous command was exact starts with the
    exact projection (from the previous multipliers) and falls back to the penalised
    program when the strict dual is unbounded or its cap is reached; one whose previous
    command was penalised starts with the penalised program and polishes with the exact
    projection when its answer (nearly) meets the affine set. ``converged`` is False
    where the command is the penalised one (the task cannot be kept inside the sets)."""
    B, m = qdot.shape[0], row_space.J.shape[1]
    iterations = np.zeros(B, dtype=np.intp)
    converged = np.ones(B, dtype=bool)
    solved = np.zeros(B, dtype=bool)
    nxt = WarmStart(np.zeros((B, m)), np.zeros(B, dtype=bool))
    q3 = qdot.reshape(B, n, 3)
    over = np.flatnonzero(outside(q3, sets, settings.speed_tolerance).any(axis=1))
    if over.size == 0:
        return iterations, converged, solved, nxt
    J = row_space.J[over]
    x0 = q3[over]
    target = (J @ qdot[over][..., None])[..., 0]
    sub = subsets(sets, over)
    lam0 = np.zeros((over.size, m)) if warm is None else warm.lam[over]
    first_pen = (np.zeros(over.size, dtype=bool) if warm is None
                 else warm.penalised[over])
    lam = lam0.copy()
    x = x0.copy()
    its = np.zeros(over.size, dtype=np.intp)
    exact = np.zeros(over.size, dtype=bool)

    # the qp package imports this module (its last fallback is this law): import late
    from .qp.dual_newton.batch import solve_dual_newton_batch

    def run(idx: NDArray[np.intp], start: NDArray[np.float64],
            pen: NDArray[np.bool_]) -> Any:
        """The exact projection (``~pen``) and the penalised program (``pen``) of the
        swarms ``idx``, in one Newton iteration (each swarm its own arithmetic)."""
        res = solve_dual_newton_batch(
            J[idx], target[idx], x0[idx], subsets(sub, idx), lam0=start,
            metric_weight=NEAREST_WEIGHT, penalised=pen, search_tolerance=NEAREST_SEARCH,
            max_iter=np.where(pen, NEAREST_MAX_ITER, NEAREST_STRICT_ITER))
        its[idx] += res.iterations
        # a penalised answer is always taken; an exact one only where it converged
        take = pen | res.converged
        lam[idx[take]], x[idx[take]] = res.lam[take], res.x[take]
        exact[idx[~pen & res.converged]] = True
        return res

    # the exact projection first where the previous command was exact, the penalised
    # program first where it was penalised ...
    res = run(np.arange(over.size), lam0, first_pen)
    # ... then the penalised program where the exact projection failed, and the exact
    # projection where the penalised answer (nearly) meets the affine set
    scale = POLISH * np.maximum(1.0, np.abs(target).max(axis=1))
    miss = ~first_pen & ~exact
    close = first_pen & (res.residual <= scale)
    again = np.flatnonzero(miss | close)
    if again.size:
        start = np.where(miss[again][:, None], 0.0, lam[again])
        run(again, start, miss[again])
    qdot[over] = x.reshape(over.size, 3 * n)
    iterations[over] = its
    converged[over] = exact
    solved[over] = True
    nxt.lam[over] = lam
    nxt.penalised[over] = ~exact
    return iterations, converged, solved, nxt
