"""The sidestep: a push to the right of the task's pull wherever an avoidance push opposes
it (issue 23, liveness). Shared by the single and the batched step.

Formulation document: ``formulations/secondary_fields.md`` ("The sidestep").

Two units flying head-on, or a unit whose straight way to its objective runs through
another objective or a post, stop where the repulsion balances the task: the pinv law
projects the task's direction out of the secondary term, and what is left points back
along the line. As the Crazyflie firmware's collision avoidance does (a sidestep to the
right when the way ahead is blocked), each unit i adds

    t_i = sum_r task_r J_ri                             [1/(m s)]  (its task pull)
    o_i = max(0, -u_avoid,i . t_i / |t_i|)              [m/s]      (avoidance against it)
    s_i = kappa o_i S(e_i / (K E)) (t_i x z) / |t_i|     [m/s]

with kappa the ``sidestep`` gain, S the smoothstep on [0, 1], z the vertical, and e_i the
task error the unit works on: the rows' |task_r| weighted by the unit's own capability
f_ri / sum_r f_ri (E = :data:`URGENT` of coverage; a settled swarm, e_i ~ 0, gets no
sidestep). (t x z) is horizontal and to the right of the pull, so two units head-on both
turn right and pass each other; its length |t_h| / |t| fades it for a vertical pull. The
term needs no memory: it is zero when nothing opposes the task or the task is met.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

#: Task error (of coverage, per row) from which the sidestep acts in full [-].
URGENT = 0.005


def sidestep(u_avoid: NDArray[np.float64], J: NDArray[np.float64],
             task: NDArray[np.float64], f: NDArray[np.float64],
             K: float | NDArray[np.float64], gain: float | NDArray[np.float64]
             ) -> NDArray[np.float64]:
    """The sidestep ``s`` ``(..., n, 3)`` [m/s] (module docstring).

    Args:
        u_avoid: The avoidance velocity ``(..., n, 3)`` [m/s].
        J: The coverage Jacobian ``(..., P, n, 3)`` [1/m].
        task: ``K (Vd - V) + dVd/dt`` ``(..., P)`` [1/s].
        f: Each unit's capability at each row ``(..., P, n)``.
        K: The task gain [1/s] (per swarm of a batch ``(B, 1)``).
        gain: kappa [-] (per swarm ``(B, 1)``).
    """
    if not u_avoid.any():  # nothing opposes anything (most steps): exactly zero
        return np.zeros_like(u_avoid)
    pull = np.einsum("...p,...pna->...na", task, J)
    norm = np.sqrt(np.einsum("...na,...na->...n", pull, pull))
    unit = np.divide(pull, norm[..., None], out=np.zeros_like(pull),
                     where=norm[..., None] > 0.0)
    against = np.maximum(-np.einsum("...na,...na->...n", u_avoid, unit), 0.0)
    total = f.sum(axis=-2)
    error = np.divide(np.einsum("...p,...pn->...n", np.abs(task), f), total,
                      out=np.zeros_like(total), where=total > 0.0)
    x = np.clip(error / (np.asarray(K) * URGENT), 0.0, 1.0)
    size = np.asarray(gain) * against * x * x * (3.0 - 2.0 * x)
    out = np.zeros_like(pull)
    out[..., 0] = size * unit[..., 1]
    out[..., 1] = -size * unit[..., 0]
    return out
