"""Sight priority: a blind unit that serves an objective escapes first, the others take
over its share of the task (issue 23). Shared by the single and the batched step.

Formulation document: ``formulations/secondary_fields.md`` ("Sight priority").

The pinv law projects the secondary velocity u into the task's null space in the
Euclidean metric. A unit whose column of J is much larger than the others' (it serves
where f is steep, they sit where it is flat) then keeps almost none of its sight escape:
to hold J qdot = task while it moves, the others would have to move by the ratio of the
columns, and the nearest such command barely moves it. Weighting each unit's motion by

    W_i = 1 + gamma max(b_i, c_i)^2,   b_i = min(1, |e_i| / (F v_max,i)),
                                       c_i = min(1, |r_i| / (F_r v_max,i))       [-]

(e_i the unit's sight escape, r_i the other units' repulsion of it [m/s], gamma the
``shadows.priority``, F = :data:`FULL`, F_r = :data:`PAIR_FULL`) makes a blind unit's
motion costly for the task, and that of a unit that another pushes away, so the nearest
command in that metric,

    x_W = argmin sum_i W_i |x_i - u_i|^2  s.t.  J x = task
        = u + W^-1 J^T (J W^-1 J^T)^+ (task - J u),

leaves it its escape and asks the free units for the task (a unit that another pushes
away is not asked to take over more of it: on ``example_4.toml``, with two of four units
blind, the other two took it all and met at 0.078 m, centre to centre, under the pinv
law). The backends receive x_W as the
secondary velocity: J^+ task + N x_W = x_W (x_W lies on the task's affine set, or on its
least-squares set when J is rank-deficient), so the pinv law returns x_W itself, and the
qp backend's nearest command to it, whenever no limit binds. With no unit blind to what it
serves (b = 0, most steps) the step is unchanged bit for bit. b_i is a continuous function
of the position (the escape's smoothstep ramp), so W fades to 1 as the unit comes into
sight; F makes the weight full while the escape is still small: a unit that the null space
had held still near the edge of a shadow escapes at 5-6 % of its limit (measured on
``random_scenario(8, 3, 6, seed=2)``), where b = |e| / v_max would give W = 1.3 only.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

#: The escape speed, as a fraction of the speed limit, from which the weight is full [-].
FULL = 0.05
#: The push of the other units, as a fraction of the speed limit, from which the weight
#: is full [-] (at FULL, pushes that switch on at the repulsion's range made the weights
#: switch, 6 % command sign changes on random_scenario(8, 3, 6, seed=2); at 1, two units
#: there pressed together by the task took over too much of it and unit 5 stayed blind).
PAIR_FULL = 0.2


def sight_weights(escape: NDArray[np.float64], max_speed: NDArray[np.float64],
                  gamma: float, pairs: NDArray[np.float64] | None = None
                  ) -> NDArray[np.float64] | None:
    """W ``(..., n)`` (module docstring) from the sight escapes ``(..., n, 3)`` [m/s],
    the speed limits ``(..., n)`` [m/s] and the units' repulsion of one another
    ``pairs`` ``(..., n, 3)`` [m/s]; None when no unit escapes (or gamma is 0)."""
    if gamma <= 0.0 or not escape.any():
        return None
    speed = np.sqrt(np.einsum("...na,...na->...n", escape, escape))
    b = np.minimum(speed / (FULL * max_speed), 1.0)
    busy = b * b
    if pairs is not None:
        push = np.sqrt(np.einsum("...na,...na->...n", pairs, pairs))
        c = np.minimum(push / (PAIR_FULL * max_speed), 1.0)
        busy = np.maximum(busy, c * c)
    out: NDArray[np.float64] = 1.0 + gamma * busy
    return out


def prioritised(J: NDArray[np.float64], task: NDArray[np.float64], u: NDArray[np.float64],
                weights: NDArray[np.float64], rcond: float) -> NDArray[np.float64]:
    """x_W ``(..., n, 3)`` [m/s] (module docstring).

    Args:
        J: The task Jacobian, flat unit-major ``(..., m, 3n)`` [1/m].
        task: ``(..., m)`` [1/s].
        u: The secondary velocity ``(..., n, 3)`` [m/s].
        weights: W ``(..., n)`` [-], every W_i >= 1.
        rcond: Eigenvalues of J W^-1 J^T below ``rcond`` times the largest are cut.
    """
    if J.shape[-2] == 0:
        return u
    inv = np.repeat(1.0 / weights, 3, axis=-1)  # (..., 3n)
    flat = u.reshape(u.shape[:-2] + (-1,))
    JW = J * inv[..., None, :]
    G = JW @ np.swapaxes(J, -1, -2)  # (..., m, m)
    r = task - (J @ flat[..., None])[..., 0]
    lam = (np.linalg.pinv(G, rcond=rcond, hermitian=True) @ r[..., None])[..., 0]
    x = flat + (np.swapaxes(JW, -1, -2) @ lam[..., None])[..., 0]
    return x.reshape(u.shape)
