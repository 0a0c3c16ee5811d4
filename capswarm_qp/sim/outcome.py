"""Where a run leaves every unit: :class:`Outcome` and :func:`outcome`.

A controller is judged by where every unit ends as much as by V (issue 23): at rest,
inside the work area, seeing every objective it serves. These figures are computed from
the recorded positions and commands alone, so they hold whatever backend, law or plant
produced the run.

- **moving**: units whose last command (and, on a real plant, last plant velocity)
  exceeds ``rest_speed`` (default 0.02 m/s).
- **blind**: (unit, task row) pairs where the unit holds at least ``share`` (default 1 %)
  of the row's final coverage but its segment to the objective is blocked by an
  (unwidened) obstacle. Every unit counts, however far it is. The shares are those of
  the coverage the controller worked with (occlusion-aware under the smooth law).
- **farthest**: the largest distance of a unit to its nearest objective at the end,
  against the largest at the start [m].
- **below ground / outside the fence**: the deepest excursion of a body (centre minus
  radius) below the work area's ground, and of a centre beyond its fence or ceiling,
  over every sample [m] (0 when none).
- **flown**: the path length of each unit [m].
- **deadlocks**: standstills with the task unmet, of the whole swarm or of a pair held at
  d_safe, and livelocks, units moving for 5 s or more while the task makes no progress
  (:mod:`capswarm_qp.sim.liveness`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..geometry.neighbours import nearest_distance
from ..geometry.shadows import line_of_sight
from ..scenario.record import Scenario
from ..settings import ControllerSettings
from ..step.occlusion import coverage_in_force
from .liveness import Deadlock, deadlocks
from .result import Result

#: Speed under which a unit counts as at rest [m/s] (issue 23's acceptance).
REST_SPEED = 0.02
#: Share of a task row's coverage from which a unit counts as serving it [-].
SERVING_SHARE = 0.01


@dataclass
class Outcome:
    """Where a run left its units (module docstring).

    Attributes:
        final_speed: Each unit's last commanded speed ``(n,)`` [m/s] (the larger of the
            command and the plant's velocity on a real plant).
        moving: Indices of the units above ``rest_speed`` at the end.
        blind: ``(unit, task row)`` pairs ``(b, 2)`` of serving units that do not see
            the row's objective at the end.
        serving_share: ``share`` used for ``blind`` [-].
        final_farthest: Largest distance of a unit to its nearest objective at the end [m].
        start_farthest: The same at the start [m].
        below_ground: Deepest body excursion below the ground over the run [m] (>= 0).
        outside_fence: Farthest centre excursion beyond the fence or ceiling [m] (>= 0).
        flown: Path length of each unit ``(n,)`` [m].
        deadlocks: Every standstill with the task unmet, and every livelock, in order
            (:func:`~capswarm_qp.sim.liveness.deadlocks`).
    """

    final_speed: NDArray[np.float64]
    moving: NDArray[np.intp]
    blind: NDArray[np.intp]
    serving_share: float
    final_farthest: float
    start_farthest: float
    below_ground: float
    outside_fence: float
    flown: NDArray[np.float64]
    deadlocks: list[Deadlock]

    @property
    def settled(self) -> bool:
        """Every unit at rest, none blind to what it serves, none below ground or out."""
        return (self.moving.size == 0 and self.blind.shape[0] == 0
                and self.below_ground == 0.0 and self.outside_fence == 0.0)


def run_settings(result: Result, scenario: Scenario) -> ControllerSettings:
    """The controller settings a run used: the scenario's, with the run's options that
    are controller settings (``result.meta["options"]``) applied."""
    options = result.meta.get("options") or {}
    names = set(scenario.controller.as_dict())
    over = {k: v for k, v in options.items() if k in names}
    return scenario.controller.updated(**over) if over else scenario.controller


def outcome(result: Result, scenario: Scenario, rest_speed: float = REST_SPEED,
            share: float = SERVING_SHARE) -> Outcome:
    """The :class:`Outcome` of ``result``, a run of ``scenario``. A unit's share of a
    task row is taken from the coverage the controller worked with (occlusion-aware
    under the smooth law: a unit that does not see an objective holds none of it)."""
    settings = run_settings(result, scenario)
    pos = result.positions
    speed = (np.linalg.norm(result.velocities[-1], axis=1) if result.n_steps
             else np.zeros(scenario.n_units))
    pv = result.plant_velocities
    if pv is not None:
        speed = np.maximum(speed, np.linalg.norm(pv[-1], axis=1))
    model = scenario.capability_model
    objectives = scenario.objective_positions
    f = coverage_in_force(scenario, pos[-1], settings).f  # (P, n)
    total = f.sum(axis=1, keepdims=True)
    serving = (f >= share * np.maximum(total, 1e-300)) & (f > 0.0)  # (P, n)
    los = line_of_sight(pos[-1], objectives, scenario.obstacles)[:, model.pair_objective]
    blind = np.argwhere(serving.T & ~los).astype(np.intp)  # (b, 2): unit, row
    work = scenario.work_area
    radius = scenario.radius
    below = work.ground - (pos[..., 2] - radius[None, :])
    outside = work.excursion(pos)
    step = np.diff(pos, axis=0)
    return Outcome(
        final_speed=speed,
        moving=np.flatnonzero(speed > rest_speed).astype(np.intp),
        blind=blind, serving_share=float(share),
        final_farthest=float(nearest_distance(pos[-1], objectives).max()),
        start_farthest=float(nearest_distance(pos[0], objectives).max()),
        below_ground=float(max(0.0, below.max())) if below.size else 0.0,
        outside_fence=float(max(0.0, outside.max())) if outside.size else 0.0,
        flown=np.sqrt(np.einsum("kna,kna->kn", step, step)).sum(axis=0),
        deadlocks=deadlocks(result, radius, scenario.safety.d_safe, rest_speed),
    )
