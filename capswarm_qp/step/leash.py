"""The leash: a pull back toward the objectives for a unit beyond a radius of all of them
(issue 23, a swarm that settles where it can see). Shared by the single and the batched
step.

Formulation document: ``formulations/secondary_fields.md`` ("The leash").

With D_i = min_j |p_i - o_j| the distance of unit i to its nearest objective, R the leash
radius and L = :data:`RAMP`,

    l_i = -v_max,i S((D_i - R) / L) (p_i - o_j*) / D_i        [m/s]

(j* the nearest objective, S the smoothstep on [0, 1]) is minus the gradient of the C^2
potential v_max,i L Psi((D_i - R) / L), Psi' = S, whose minimum, 0, is the ball union
D_i <= R: inside it the leash is exactly zero, so a unit that the task does not need
comes to rest where it is, and beyond it the pull reaches the unit's speed limit within L.
It enters the secondary velocity like the other fields: the pinv law projects it into the
task's null space (a unit held back hands the task's work to the others), the qp backend
tracks it within its rows.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..geometry.neighbours import nearest_distance
from ..settings import ControllerSettings

#: Length over which the pull ramps from zero to the speed limit [m].
RAMP = 1.0
#: The smooth law's default radius beyond the farthest start [m].
STABLE_LEASH_MARGIN = 1.0


def leash_radius(controller: ControllerSettings, starts: NDArray[np.float64],
                 objectives: NDArray[np.float64]) -> float | None:
    """The radius R in force [m]: ``leash``, else under the smooth law the largest
    distance of a start ``(n, 3)`` to its nearest objective ``(m, 3)`` (the figure the
    run's outcome calls ``start_farthest``) plus :data:`STABLE_LEASH_MARGIN`; None (off)
    under the paper's law or without objectives."""
    if controller.leash is not None:
        return float(controller.leash)
    if controller.law != "smooth" or len(objectives) == 0 or len(starts) == 0:
        return None
    return float(nearest_distance(starts, objectives).max()) + STABLE_LEASH_MARGIN


def leash(diff: NDArray[np.float64], dist: NDArray[np.float64],
          radius: float | NDArray[np.float64], max_speed: NDArray[np.float64]
          ) -> NDArray[np.float64] | None:
    """The leash ``(..., n, 3)`` [m/s] (module docstring), None where no unit is beyond
    the radius (most steps).

    Args:
        diff: ``p_i - o_j`` ``(..., m, n, 3)`` [m].
        dist: ``|p_i - o_j|`` ``(..., m, n)`` [m].
        radius: R [m] (per swarm of a batch ``(B, 1)``).
        max_speed: The units' speed limits ``(..., n)`` [m/s].
    """
    if dist.shape[-2] == 0:
        return None
    D = dist.min(axis=-2)  # (..., n)
    x = (D - np.asarray(radius)) / RAMP
    if not np.any(x > 0.0):
        return None
    near = np.argmin(dist, axis=-2)
    x = np.clip(x, 0.0, 1.0)
    d = np.take_along_axis(diff, near[..., None, :, None], axis=-3)[..., 0, :, :]
    size = -max_speed * x * x * (3.0 - 2.0 * x) / np.maximum(D, 1e-12)
    out: NDArray[np.float64] = d * size[..., None]
    return out
