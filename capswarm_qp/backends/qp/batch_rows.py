"""Which swarms of a batch may have distance rows this step: :class:`RowScreen`.

Formulation document: ``formulations/dual_newton.md`` (section "In a batch"). The batched
qp step (:mod:`.batch`) solves the swarms without distance rows together and hands the
others to their own backend, whose step builder then finds their rows exactly
(:class:`~capswarm_qp.geometry.distance.DistanceModel`). The screen applies the same
tests to every unit pair, unit-objective and unit-obstacle pair of the batch at once: a
surface gap below the detection range, and a row that can bind under the speed limits
(its approach limit U* below the speed the pair can close at; otherwise the single step
prunes it), with the bound of the ideal plant (-gamma (d - d_safe), or the braking
barrier under rate limits, ``formulations/plants.md``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ...settings import ControllerSettings
from ...step.limits.distance import DistanceLimit
from ...step.plant_model import PlantModel, invert_staircase

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ...scenario.record import Scenario
    from ...step.batch import BatchBuilder

#: Margin of the tests [m, m/s]: the screen keeps a superset of the swarms with rows.
ROW_MARGIN = 1e-9


class RowScreen:
    """The distance-row screen of a batch (see the module docstring).

    Args:
        scenarios: The B scenarios.
        settings: Their controller settings.
        builder: The batch's step builder (objectives, cylinders, candidate pairs).
        dt: The closed loop's time step [s].
        rows: Whether the qp options ask for distance rows (False: no swarm has any).

    Raises:
        ScenarioError: distance-row settings with which the rows cannot hold.
    """

    def __init__(self, scenarios: Sequence[Scenario], settings: Sequence[ControllerSettings],
                 builder: BatchBuilder, dt: float, rows: bool) -> None:
        B, n = builder.B, builder.n
        self.builder, self.dt, self.rows = builder, float(dt), rows
        self.detection, self.radius = np.zeros(B), np.zeros((B, n))
        self.objective_radius, self.d_safe, self.gamma = np.zeros(B), np.zeros(B), np.zeros(B)
        first = scenarios[0]
        plant = PlantModel("single_integrator", self.dt, first.max_acceleration,
                           first.max_speed)
        #: the rows' braking barrier (rate limits on the ideal plant) and each unit's
        #: speed lost per braking step a_max dt [m/s] (inf: none)
        self.braking = plant.braking(builder.rate_limited)
        self.step_loss = (builder.rate_radius if self.braking else np.full((B, n), np.inf))
        if not rows:
            return
        share = np.zeros(B)
        for b, (sc, st) in enumerate(zip(scenarios, settings, strict=True)):
            own = PlantModel("single_integrator", self.dt, sc.max_acceleration, sc.max_speed)
            limit = DistanceLimit.create(sc, st, True, own)
            assert limit is not None
            model = limit.model
            self.detection[b], self.radius[b] = model.detection, model.radius
            self.objective_radius[b] = model.objective_radius
            self.d_safe[b], self.gamma[b] = model.d_safe, model.gamma
            share[b] = model.brake_share
        if self.braking:  # each row counts on brake_share of its units' braking
            self.step_loss = self.step_loss * share[:, None]

    def near(self, positions: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Swarms that may have distance rows at ``positions`` ``(B, n, 3)`` [m] ``(B,)``:
        a unit pair, unit-objective or unit-obstacle gap below the detection range whose
        row can bind under the speed limits (the test of
        :meth:`~capswarm_qp.geometry.distance.DistanceModel.rows`, with the bound of the
        ideal plant, either the paper's -gamma (d - d_safe) or the braking barrier under
        rate limits; with a margin of :data:`ROW_MARGIN`: a superset of the swarms the
        single step gives rows, which its own step builder then finds exactly)."""
        bd = self.builder
        near = np.zeros(bd.B, dtype=bool)
        if not self.rows:
            return near
        r, vmax = self.radius, bd.max_speed
        if bd.n > 1:
            p0, p1 = bd.pairs[:, 0], bd.pairs[:, 1]
            diff = positions[:, p0] - positions[:, p1]
            gap = np.sqrt(np.einsum("bpa,bpa->bp", diff, diff)) - r[:, p0] - r[:, p1]
            near |= self._binds(gap, vmax[:, p0] + vmax[:, p1],
                                self.step_loss[:, p0] + self.step_loss[:, p1])
        diff = positions[:, None, :, :] - bd.objectives[:, :, None, :]
        gap = (np.sqrt(np.einsum("bmna,bmna->bmn", diff, diff)) - r[:, None, :]
               - self.objective_radius[:, None, None])
        near |= self._binds(gap.reshape(bd.B, -1),
                            np.broadcast_to(vmax[:, None, :], gap.shape).reshape(bd.B, -1),
                            np.broadcast_to(self.step_loss[:, None, :],
                                            gap.shape).reshape(bd.B, -1))
        geometry = bd.surface_geometry(positions)  # cylinders and the work area's planes
        if geometry is not None:
            d = geometry[0]  # (B, n, c + w)
            gap = d - r[:, :, None]
            near |= self._binds(gap.reshape(bd.B, -1),
                                np.broadcast_to(vmax[:, :, None], gap.shape).reshape(bd.B, -1),
                                np.broadcast_to(self.step_loss[:, :, None],
                                                gap.shape).reshape(bd.B, -1))
        return near

    def _binds(self, gap: NDArray[np.float64], reach: NDArray[np.float64],
               q: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Per swarm, whether a pair with surface gap ``gap`` ``(B, k)`` [m] may have a
        row: gap below the detection range and the row's approach limit U* below the
        speed ``reach`` ``(B, k)`` the pair can close at (``q``: the speed the pair's
        command loses per braking step [m/s])."""
        inside = gap < (self.detection + ROW_MARGIN)[:, None]
        if not inside.any():
            return np.zeros(gap.shape[0], dtype=bool)
        g = gap - self.d_safe[:, None]
        gamma = self.gamma[:, None]
        if self.braking:
            G = g / self.dt
            with np.errstate(invalid="ignore"):
                limit = np.where(G <= 0.0, G, invert_staircase(G, q))
            limit = np.where(g < 0.0, gamma * g, limit)
        else:
            limit = gamma * g
        return np.asarray((inside & (limit < reach + ROW_MARGIN)).any(axis=1), dtype=bool)
