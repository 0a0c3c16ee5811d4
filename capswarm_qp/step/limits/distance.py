"""Distance rows n . (qdot_i - qdot_j) >= -gamma (d - d_safe) for every close pair
(first-order barriers; ``formulations/qp.md``, section "Distance constraints")."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import numpy as np
from numpy.typing import NDArray

from ...errors import ScenarioError
from ...geometry.distance import DistanceModel, DistanceRows
from ..plant_model import PlantModel
from .base import Limit, register_limit

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ...scenario.record import Scenario
    from ...settings import ControllerSettings
    from ..context import StepContext


#: How far inside the rate balls' reach a row must lie to be left out as implied [m/s]
IMPLIED_MARGIN = 1e-9


@dataclass(frozen=True)
class Braking:
    """What the braking barrier of one step needs (``formulations/plants.md``).

    Attributes:
        plant: The controller's model of the dynamics.
        velocity: The plant's velocities ``(n, 3)`` [m/s].
        rate_limited: Whether commands are rate limited.
        gamma: The barrier rate inside d_safe [1/s].
        share: The share of each unit's braking a_max dt that one row counts on
            (``safety.brake_share``).
    """

    plant: PlantModel
    velocity: NDArray[np.float64]
    rate_limited: bool
    gamma: float
    share: float

    def __call__(self, i: NDArray[np.intp], j: NDArray[np.intp],
                 normal: NDArray[np.float64], gap: NDArray[np.float64]
                 ) -> NDArray[np.float64]:
        """The rows' bounds -U* for gaps d - d_safe ``gap`` [m] (pairs brake together:
        q_i + q_j)."""
        plant, dt = self.plant, self.plant.dt
        has_j = j >= 0
        jj = np.maximum(j, 0)
        rel = self.velocity[i] - np.where(has_j[:, None], self.velocity[jj], 0.0)
        v_app = -np.einsum("ka,ka->k", normal, rel)
        limited = self.rate_limited or plant.kind == "double_integrator"
        a = plant.max_acceleration
        q_unit = self.share * a * dt if limited else np.full(a.shape, np.inf)
        q = q_unit[i] + np.where(has_j, q_unit[jj], 0.0)
        beta = None
        if plant.kind == "first_order":
            assert plant.tau is not None
            b_unit = np.exp(-dt / plant.tau)
            beta = np.maximum(b_unit[i], np.where(has_j, b_unit[jj], 0.0))  # the slower
        return -plant.approach_limit(gap, v_app, q, beta, self.gamma)


@register_limit
class DistanceLimit(Limit):
    """Rows from the geometry of unit, objective and obstacle pairs inside
    ``safety.detection``."""

    name: ClassVar[str] = "distance"
    target: ClassVar[str] = "rows"

    def __init__(self, model: DistanceModel) -> None:
        self.model = model
        #: centre distance below which obstacle distances must be exact [m]
        self.obstacle_range = model.within

    @classmethod
    def create(cls, scenario: Scenario, settings: ControllerSettings,
               distance_rows: bool, plant: PlantModel) -> DistanceLimit | None:
        if not distance_rows:
            return None
        safety = scenario.safety
        rate_limited = settings.rate_limited
        detection, problems = plant.barrier_setup(safety, rate_limited)
        if problems:
            key, message = problems[0]
            raise ScenarioError(scenario.source, key, message)
        return cls(DistanceModel(scenario.radius, scenario.max_speed, scenario.obstacles,
                                 safety, detection))

    def compute(self, ctx: StepContext) -> DistanceRows:
        cov = ctx.coverage
        plant, rate_limited = ctx.plant, ctx.settings.rate_limited
        braking = None
        if plant is not None and plant.braking(rate_limited):
            velocity = ctx.velocity if ctx.velocity is not None else np.zeros_like(
                ctx.positions)
            braking = Braking(plant, velocity, rate_limited, self.model.gamma,
                              self.model.brake_share)
        rows = self.model.rows(ctx.positions, cov.dist, cov.diff, ctx.obstacle_geometry,
                               braking)
        if plant is not None and rows.count:
            ball = plant.velocity_ball(ctx.reference, ctx.velocity, rate_limited)
            if ball is not None:
                # the previous command (or the plant's velocity) is always reachable:
                # no row is ever relaxed below it
                rows.floor = rows.values(ball[0])
        return rows


def implied_rows_left_out(rows: DistanceRows, radius: NDArray[np.float64]) -> DistanceRows:
    """``rows`` without those that every command of the rate balls meets: within the
    balls |x_i - c_i| <= s_i (radii ``radius`` ``(n,)`` [m/s]), n . (x_i - x_j) >= floor
    - s_i - s_j, so a row with bound <= floor - s_i - s_j - :data:`IMPLIED_MARGIN` cannot
    bind and a program that holds the balls has the same answer without it (as the speed
    cones' prune in :meth:`~capswarm_qp.geometry.distance.DistanceModel.rows`). The
    problem keeps every row: a fallback whose command leaves the balls needs them all."""
    has_j = rows.j >= 0
    reach = radius[rows.i] + np.where(has_j, radius[np.maximum(rows.j, 0)], 0.0)
    keep = rows.bound > rows.floors - reach - IMPLIED_MARGIN
    if keep.all():
        return rows
    return DistanceRows(rows.i[keep], rows.j[keep], rows.kind[keep], rows.other[keep],
                        rows.normal[keep], rows.gap[keep], rows.bound[keep],
                        rows.floors[keep])
