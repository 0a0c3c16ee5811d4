"""The work area's last guard on a command (``formulations/secondary_fields.md``, "The
work area").

The repulsion field v_c and, in the qp backend, the distance rows keep the units off
the ground, the ceiling and the fence like off any obstacle surface. The pinv law's
null-space projection can remove a field where the task points through a plane, so every
command passes this guard last: its component along a plane's inward normal n is raised
to at least

    n . qdot_i >= -AREA_ETA g_i / dt                                    [m/s]

with g_i the gap (body gap for the ground, centre gap for the ceiling and fence): one step
closes at most that share of the gap, so no body crosses a plane on the ideal plant.

With rate limits or a plant that is not the ideal single integrator (:class:`AreaBraking`)
the floor is the braking barrier of the distance rows instead (``formulations/plants.md``),
for a unit and a fixed plane:

    n . qdot_i >= -U*(g_i)                                               [m/s]

U* the largest approach speed from which the unit still stops before the plane when its
command changes by at most q = brake_share a_max dt per step from the next step on (a
first-order plant's lag counted from its measured velocity), and -gamma g_i (a push out
at gamma |g_i|, or harder where a lagging plant still carries it on) when it is already
past the plane. U*(g) dt <= g, so no step crosses the plane on the ideal plant either;
and U* shrinks along a braking approach by q per step, so the guard slows a unit down at
the rate it can follow instead of lifting a command by metres per second once the gap is
gone (on crazyflow, ``random_scenario(8, 3, 3, seed=2)`` with sight priority: 29.7 m/s^2
under the one-step floor).

When the floor takes a command past its speed limit, the tangential rest is shortened;
with rate limits, its offset from the previous command across the raised normals is
shortened into the rate ball too (a unit that slides along the ground while the floor
lifts it). A floor more than a_max dt from the previous command along n (a plant far off
the controller's model, or a period much shorter than the last) is still raised to: the
plane comes first.
Leading batch axes broadcast.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .plant_model import PlantModel

#: Share of the gap to a work-area plane that one step may close [-].
AREA_ETA = 0.5


@dataclass(frozen=True)
class AreaBraking:
    """What the braking floor of the guard needs (module docstring).

    Attributes:
        plant: The controller's model of the dynamics (its dt is the step's; a batch's
            ``max_acceleration`` ``(B, n)``).
        rate_limited: Whether the commands are rate limited.
        share: The share of a_max dt one step counts on (``safety.brake_share``) [-]; a
            batch's ``(B, 1)``.
        gamma: The push out of a unit already past a plane (``safety.gamma``) [1/s]; a
            batch's ``(B, 1, 1)``.
    """

    plant: PlantModel
    rate_limited: bool
    share: float | NDArray[np.float64]
    gamma: float | NDArray[np.float64]

    @property
    def active(self) -> bool:
        """Whether the floor is the braking barrier (else the one-step floor)."""
        return self.plant.braking(self.rate_limited)

    def floor(self, gap: NDArray[np.float64], velocity: NDArray[np.float64],
              normals: NDArray[np.float64]) -> NDArray[np.float64]:
        """-U* ``(..., n, w)`` [m/s] for the gaps ``(..., n, w)`` [m], the plant's
        velocities ``(..., n, 3)`` [m/s] and the inward normals ``(w, 3)``."""
        plant = self.plant
        v_app = -(velocity @ normals.T)
        limited = self.rate_limited or plant.kind == "double_integrator"
        q_unit = (self.share * plant.max_acceleration * plant.dt if limited
                  else np.full(plant.max_acceleration.shape, np.inf))
        q = np.broadcast_to(q_unit[..., None], gap.shape)
        beta = None
        if plant.kind == "first_order":
            assert plant.tau is not None
            beta = np.broadcast_to(np.exp(-plant.dt / plant.tau)[..., None], gap.shape)
        # past a plane (g < 0) push out at gamma |g|, or harder where the plant's lag
        # still carries the unit on (U* at g = 0 for its approach speed)
        limit = plant.approach_limit(np.maximum(gap, 0.0), v_app, q, beta, self.gamma)
        limit = np.where(gap < 0.0, np.minimum(self.gamma * gap, limit), limit)
        out: NDArray[np.float64] = -limit
        return out


def keep_in_area(positions: NDArray[np.float64], qdot: NDArray[np.float64],
                 normals: NDArray[np.float64], offsets: NDArray[np.float64],
                 body: NDArray[np.bool_], radius: NDArray[np.float64],
                 max_speed: NDArray[np.float64], dt: float,
                 braking: AreaBraking | None = None,
                 velocity: NDArray[np.float64] | None = None,
                 rate: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
                 ) -> NDArray[np.float64]:
    """The guarded command (module docstring).

    Args:
        positions: Unit centres ``(..., n, 3)`` [m].
        qdot: Commands ``(..., n, 3)`` [m/s].
        normals: Inward plane normals ``(w, 3)``; ``offsets`` ``(..., 1, w)`` or
            ``(w,)`` [m]: the allowed side is n . p >= h.
        body: Which planes bound the body (the ground) ``(w,)``.
        radius: Body radii ``(..., n)`` [m]; ``max_speed`` the speed limits ``(..., n)``.
        dt: Time step [s].
        braking: The braking floor's model (None, or not :attr:`AreaBraking.active`:
            the one-step floor).
        velocity: The plant's velocities ``(..., n, 3)`` [m/s] for the braking floor
            (None: zero, the units at rest).
        rate: The rate balls ``(reference (..., n, 3), radius (..., n))`` [m/s] (None: no
            rate limit): a raised command keeps its raised normal components and its
            offset from the reference across them is shortened into the ball.

    Returns:
        The commands ``(..., n, 3)`` [m/s]; ``qdot`` itself when no plane is near.
    """
    gap = positions @ normals.T - offsets  # (..., n, w)
    gap = gap - np.where(body, radius[..., None], 0.0)
    if braking is not None and braking.active:
        floor = braking.floor(gap, np.zeros_like(qdot) if velocity is None else velocity,
                              normals)
    else:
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
        out = np.where(over[..., None], _shortened(held, out - held, max_speed), out)
    if rate is not None:
        out = _into_rate_ball(out, raised, floor, normals, rate[0], rate[1])
    result: NDArray[np.float64] = out
    return result


def _into_rate_ball(out: NDArray[np.float64], raised: NDArray[np.bool_],
                    floor: NDArray[np.float64], normals: NDArray[np.float64],
                    reference: NDArray[np.float64], radius: NDArray[np.float64]
                    ) -> NDArray[np.float64]:
    """``out`` with the offset d = out - c from the rate ball's centre c shortened across
    the raised normals (where |d| > s): the normal part d_n = (floor - n . c) n stays, the
    rest is scaled to sqrt(s^2 - |d_n|^2). Only a floor more than s from the reference
    along n (the plant far off its model) leaves the ball."""
    d = out - reference
    excess = np.einsum("...na,...na->...n", d, d) > radius**2 * (1.0 + 1e-12)
    moved = raised.any(axis=-1) & excess
    if not moved.any():
        return out
    d_n = np.where(raised, floor - reference @ normals.T, 0.0) @ normals
    inside: NDArray[np.float64] = np.where(
        moved[..., None], reference + _shortened(d_n, d - d_n, radius), out)
    return inside


def _shortened(held: NDArray[np.float64], rest: NDArray[np.float64],
               radius: NDArray[np.float64]) -> NDArray[np.float64]:
    """held + s rest ``(..., n, 3)``, s <= 1 the largest with |held + s rest| <= radius
    for ``rest`` orthogonal to ``held`` (s = 0 where |held| >= radius): the raised normal
    part kept, the rest shortened into the ball."""
    room = np.sqrt(np.maximum(radius**2 - np.einsum("...na,...na->...n", held, held), 0.0))
    norm = np.sqrt(np.einsum("...na,...na->...n", rest, rest))
    scale = np.where(norm > room, room / np.maximum(norm, 1e-300), 1.0)
    out: NDArray[np.float64] = held + rest * scale[..., None]
    return out
