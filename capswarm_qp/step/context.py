"""What the secondary fields and limits of one step share: :class:`StepContext`.

Each shared evaluation (coverage, obstacle distances, neighbour pairs) is computed at most
once per step, whichever term asks for it first, in the way mink's tasks and limits share
one configuration.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ..geometry.neighbours import neighbour_pairs
from ..model.coverage import CoverageEval
from .plant_model import PlantModel

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ..scenario.record import Scenario
    from ..settings import ControllerSettings


#: Fraction of the one-step restoring velocity (rho - d) / (c dt) a repulsion field may
#: reach. The paper's field meets the linear cap with a slope of at most 2 (1 + delta/d)
#: times the cap's (``formulations/smooth_commands.md``), so 0.45 keeps the loop gain of a
#: pressed pair, 2 eta (1 + delta/d), below 1 for delta/d < 0.11: no sign alternation.
ONE_STEP_ETA = 0.45

_NO_DIFF = np.zeros((0, 3))
_NO_DIST = np.zeros(0)


class StepContext:
    """The state of one step and its shared evaluations.

    Attributes:
        positions: Unit positions ``(n, 3)`` [m].
        time: Time [s].
        scenario: The scenario.
        settings: The controller settings in force.
        coverage: V, J and the unit-objective geometry at ``positions`` (occluded when
            the coverage is occlusion-aware).
        capability: Each unit's capability at each task row before occlusion ``(P, n)``.
        reference: The previous command ``(n, 3)`` [m/s] (None at a start without one).
        dt: The loop's time step [s].
        gain: The repulsion gain K_R [m^3/s]; ``one_step``: whether the repulsion fields
            are capped so that they cannot overshoot in one step (the smooth law).
        velocity: The plant's velocities ``(n, 3)`` [m/s] (None: unknown, the ideal plant).
        plant: The controller's model of the units' dynamics.
        outputs: Auxiliary arrays that terms record for the step problem (e.g. the
            line-of-sight field's ``in_shadow`` mask), by name.
    """

    def __init__(self, positions: NDArray[np.float64], time: float, scenario: Scenario,
                 settings: ControllerSettings, coverage: CoverageEval,
                 reference: NDArray[np.float64] | None = None, dt: float = 0.01,
                 gain: float = 0.0, one_step: bool = False,
                 velocity: NDArray[np.float64] | None = None,
                 plant: PlantModel | None = None, obstacle_within: float | None = None,
                 capability: NDArray[np.float64] | None = None) -> None:
        self.positions = positions
        self.reference = reference
        self.dt = dt
        self.gain = gain
        self.one_step = one_step
        self.velocity = velocity
        self.plant = plant
        self.obstacle_within = obstacle_within
        self.time = time
        self.scenario = scenario
        self.settings = settings
        self.coverage = coverage
        #: each unit's capability at each task row before occlusion ``(P, n)`` (with
        #: occlusion-aware coverage ``coverage.f`` is vis * f; None: ``coverage.f``)
        self.capability: NDArray[np.float64] | None = capability
        self.outputs: dict[str, Any] = {}
        self._obstacle_geometry: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self._pairs: dict[float, tuple[NDArray[np.intp], NDArray[np.float64],
                                       NDArray[np.float64]]] = {}

    def repulsion_slope(self, movers: float) -> float | None:
        """The one-step cap of a repulsion field [1/m^3]: eta / (c H K_R) with c =
        ``movers`` (2 for a unit pair, 1 against a fixed body), eta = ``ONE_STEP_ETA`` and
        H the plant's response horizon (dt, or the plant's own, e.g. dt + 2 tau for the
        crazyflow quadrotors: :attr:`~capswarm_qp.step.plant_model.PlantModel.
        response_horizon`); None under the paper's law."""
        if not self.one_step or self.gain <= 0.0:
            return None
        horizon = self.dt if self.plant is None else self.plant.response_horizon
        return ONE_STEP_ETA / (movers * horizon * self.gain)

    @property
    def obstacle_geometry(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """Signed surface distance ``(n, c + w)`` [m] and outward normals ``(n, c + w, 3)``
        of every (unit, obstacle) pair (exact below ``obstacle_within``), the work
        area's w planes after the c obstacles (:class:`~capswarm_qp.geometry.workspace.
        Workspace`); None without either."""
        if self._obstacle_geometry is None:
            sc = self.scenario
            parts = []
            if sc.obstacles.count:
                parts.append(sc.obstacles.surface_distance(self.positions,
                                                           self.obstacle_within))
            if sc.work_area.count:
                parts.append(sc.work_area.surface_distance(self.positions))
            if len(parts) == 1:
                self._obstacle_geometry = parts[0]
            elif parts:
                self._obstacle_geometry = (
                    np.concatenate([p[0] for p in parts], axis=-1),
                    np.concatenate([p[1] for p in parts], axis=-2))
        return self._obstacle_geometry

    def unit_pairs(self, radius: float
                   ) -> tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.float64]]:
        """Unit pairs ``(p, 2)`` closer than ``radius`` [m], ``p_i - p_j`` ``(p, 3)`` [m]
        and their centre distances ``(p,)`` [m]."""
        if radius not in self._pairs:
            pairs = neighbour_pairs(self.positions, radius)
            if pairs.shape[0]:
                diff = self.positions[pairs[:, 0]] - self.positions[pairs[:, 1]]
                self._pairs[radius] = (pairs, diff, np.sqrt(np.einsum("pa,pa->p", diff, diff)))
            else:
                self._pairs[radius] = (pairs, _NO_DIFF, _NO_DIST)
        return self._pairs[radius]
