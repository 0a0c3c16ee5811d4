"""Distance rows n . (qdot_i - qdot_j) >= -gamma (d - d_safe) for every close pair
(first-order barriers; ``formulations/qp.md``, section "Distance constraints")."""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

from ...geometry.distance import DistanceModel, DistanceRows
from .base import Limit, register_limit

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ...scenario.record import Scenario
    from ...settings import ControllerSettings
    from ..context import StepContext


@register_limit
class DistanceLimit(Limit):
    """Rows from the geometry of unit, objective and obstacle pairs inside
    ``safety.detection``."""

    name: ClassVar[str] = "distance"
    target: ClassVar[str] = "rows"

    def __init__(self, model: DistanceModel) -> None:
        self.model = model

    @classmethod
    def create(cls, scenario: Scenario, settings: ControllerSettings,
               distance_rows: bool) -> DistanceLimit | None:
        if not distance_rows:
            return None
        return cls(DistanceModel(scenario.radius, scenario.max_speed, scenario.obstacles,
                                 scenario.safety))

    def compute(self, ctx: StepContext) -> DistanceRows:
        cov = ctx.coverage
        return self.model.rows(ctx.positions, cov.dist, cov.diff, ctx.obstacle_geometry)
