"""The smooth law's shaping of the secondary velocity, shared by the single and the
batched step (issue 23): after eq. 9's secondary velocity u is formed from the fields,

1. the sidestep (:mod:`.sidestep`) turns a unit whose way is blocked by an avoidance push
   against its task to the right;
2. the leash (:mod:`.leash`) pulls a unit beyond its radius back;
3. the sight priority (:mod:`.sight_priority`) replaces u by the task's nearest command in
   a metric that weighs the units that escape a shadow.

Formulation document: ``formulations/secondary_fields.md`` ("Settling where it can see").
Every quantity broadcasts over leading batch axes: the single step passes ``(n, 3)``
arrays and scalar gains, the batch ``(B, n, 3)`` arrays and per-swarm gains; a swarm in
which a term has nothing to do is left unchanged bit for bit, so a batch gives each
swarm's single step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .leash import leash
from .sidestep import sidestep
from .sight_priority import prioritised, sight_weights

Gain = float | NDArray[np.float64]


@dataclass(frozen=True)
class Shaping:
    """The gains of the three terms (module docstring).

    Attributes:
        K: The task gain [1/s] (a batch's ``(B, 1)``).
        K_N: The shadow field's gain [m/s] (a batch's ``(B, 1, 1)``).
        K_R: The repulsion's gain [m/s] (a batch's ``(B, 1, 1)``).
        max_speed: Speed limits ``(..., n)`` [m/s].
        sidestep: kappa [-] (a batch's ``(B, 1)``); 0: off.
        leash: The leash radius [m] (a batch's ``(B, 1)``, inf where off); None: off.
        priority: The sight priority gamma [-] (one per batch); 0: off.
        rcond: The priority's cut of small eigenvalues [-].
    """

    K: Gain
    K_N: Gain
    K_R: Gain
    max_speed: NDArray[np.float64]
    sidestep: Gain
    leash: Gain | None
    priority: float
    rcond: float

    def apply(self, u_avoid: NDArray[np.float64], u: NDArray[np.float64],
              J: NDArray[np.float64], task: NDArray[np.float64], f: NDArray[np.float64],
              diff: NDArray[np.float64], dist: NDArray[np.float64],
              v_sight: NDArray[np.float64] | None, v_pairs: NDArray[np.float64] | None
              ) -> tuple[NDArray[np.float64], NDArray[np.bool_] | None]:
        """u ``(..., n, 3)`` [m/s] with the three terms, and the mask ``(..., n)`` of the
        units the priority weighed (None: none).

        Args:
            u_avoid: The avoidance velocity ``(..., n, 3)`` [m/s].
            u: Eq. 9's secondary velocity ``(..., n, 3)`` [m/s].
            J: The coverage Jacobian ``(..., m, n, 3)`` [1/m].
            task: ``(..., m)`` [1/s].
            f: The capability ``(..., m, n)``; ``diff`` ``(..., m, n, 3)`` and ``dist``
                ``(..., m, n)`` [m] the units' offsets and distances to the objectives.
            v_sight: The shadow field ``(..., n, 3)`` (the law multiplies it by K_N);
                None: no shadows.
            v_pairs: The units' repulsion of one another ``(..., n, 3)`` (times K_R).
        """
        if np.any(np.asarray(self.sidestep) > 0.0):
            u = u + sidestep(u_avoid, J, task, f, self.K, self.sidestep)
        if self.leash is not None:
            pull = leash(diff, dist, self.leash, self.max_speed)
            if pull is not None:
                u = u + pull
        if self.priority > 0.0 and v_sight is not None:
            return self._prioritised(J, task, u, v_sight, v_pairs)
        return u, None

    def _prioritised(self, J: NDArray[np.float64], task: NDArray[np.float64],
                     u: NDArray[np.float64], v_sight: NDArray[np.float64],
                     v_pairs: NDArray[np.float64] | None
                     ) -> tuple[NDArray[np.float64], NDArray[np.bool_] | None]:
        """The sight priority, in the swarms where a unit is weighed only."""
        weights = sight_weights(self.K_N * v_sight, self.max_speed, self.priority,
                                None if v_pairs is None else self.K_R * v_pairs)
        if weights is None:
            return u, None
        weighed = weights > 1.0
        m, n = J.shape[-3], J.shape[-2]
        # swarm by swarm (a single step is a batch of one): only a swarm in which a unit
        # escapes is weighed (sight_weights asked it of the whole batch; a pair push
        # alone weighs nobody)
        escapes: NDArray[np.bool_] = np.asarray(
            np.asarray(self.K_N * v_sight).reshape(-1, 3 * n).any(axis=1))
        weighed = (weighed.reshape(-1, n) & escapes[:, None]).reshape(weighed.shape)
        swarms = np.flatnonzero(escapes)
        if swarms.size == 0:
            return u, None
        lead = u.shape[:-2]
        flat_u = u.reshape(-1, n, 3)
        out = flat_u.copy()
        out[swarms] = prioritised(J.reshape(-1, m, 3 * n)[swarms], task.reshape(-1, m)[swarms],
                                  flat_u[swarms], weights.reshape(-1, n)[swarms], self.rcond)
        return out.reshape(lead + (n, 3)), weighed
