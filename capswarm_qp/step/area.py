"""The work area's last guard on a command (``formulations/secondary_fields.md``, "The
work area").

The repulsion field v_c and, in the qp backend, the distance rows keep the units off
the ground, the ceiling and the fence like off any obstacle surface. The pinv law's
null-space projection can remove a field where the task points through a plane, so every
command passes this guard last: its component along a plane's inward normal n is raised
to at least

    n . qdot_i >= -AREA_ETA g_i / dt                                    [m/s]

with g_i the gap (body gap for the ground, centre gap for the ceiling and fence): one step
closes at most that share of the gap, so no body crosses a plane on the ideal plant. When
that takes a command past its speed limit, the tangential rest is shortened. Leading
batch axes broadcast.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

#: Share of the gap to a work-area plane that one step may close [-].
AREA_ETA = 0.5


def keep_in_area(positions: NDArray[np.float64], qdot: NDArray[np.float64],
                 normals: NDArray[np.float64], offsets: NDArray[np.float64],
                 body: NDArray[np.bool_], radius: NDArray[np.float64],
                 max_speed: NDArray[np.float64], dt: float) -> NDArray[np.float64]:
    """The guarded command (module docstring).

    Args:
        positions: Unit centres ``(..., n, 3)`` [m].
        qdot: Commands ``(..., n, 3)`` [m/s].
        normals: Inward plane normals ``(w, 3)``; ``offsets`` ``(..., 1, w)`` or
            ``(w,)`` [m]: the allowed side is n . p >= h.
        body: Which planes bound the body (the ground) ``(w,)``.
        radius: Body radii ``(..., n)`` [m]; ``max_speed`` the speed limits ``(..., n)``.
        dt: Time step [s].

    Returns:
        The commands ``(..., n, 3)`` [m/s]; ``qdot`` itself when no plane is near.
    """
    gap = positions @ normals.T - offsets  # (..., n, w)
    gap = gap - np.where(body, radius[..., None], 0.0)
    floor = -AREA_ETA * gap / dt
    along = qdot @ normals.T
    lift = np.maximum(floor - along, 0.0)
    raised = lift > 0.0
    if not raised.any():
        return qdot
    out = qdot + lift @ normals
    speed = np.sqrt(np.einsum("...na,...na->...n", out, out))
    over = raised.any(axis=-1) & (speed > max_speed)
    if over.any():
        held = np.where(raised, floor, 0.0) @ normals  # the raised normal components
        rest = out - held
        room = np.sqrt(np.maximum(max_speed**2 - np.einsum("...na,...na->...n", held, held),
                                  0.0))
        norm = np.sqrt(np.einsum("...na,...na->...n", rest, rest))
        scale = np.where(norm > room, room / np.maximum(norm, 1e-300), 1.0)
        out = np.where(over[..., None], held + rest * scale[..., None], out)
    result: NDArray[np.float64] = out
    return result
