"""Rate limits: |qdot_i(k) - qdot_i(k-1)| <= a_max,i dt for every unit.

Formulation document: ``formulations/smooth_commands.md`` (section "Rate limits"). A
command that changes by at most ``max_acceleration * dt`` per step can be flown by a plant
whose acceleration is limited to ``max_acceleration``. The limit acts when the step has a
reference (the previous command): the controller keeps it between steps and
``simulate`` seeds it with the plant's initial velocity.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import numpy as np
from numpy.typing import NDArray

from .base import Limit, register_limit

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ...scenario.record import Scenario
    from ...settings import ControllerSettings
    from ..context import StepContext
    from ..plant_model import PlantModel


@register_limit
class RateLimit(Limit):
    """The ball of radius ``max_acceleration[i] * dt`` around the previous command."""

    name: ClassVar[str] = "rate"
    target: ClassVar[str] = "rate"

    def __init__(self, max_acceleration: NDArray[np.float64]) -> None:
        self.max_acceleration = max_acceleration

    @classmethod
    def create(cls, scenario: Scenario, settings: ControllerSettings,
               distance_rows: bool, plant: PlantModel) -> RateLimit:
        return cls(scenario.max_acceleration)

    def compute(self, ctx: StepContext
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """The rate ball of the step: around the previous command with the rate limit;
        for an acceleration-limited plant always around its velocity (its reach)."""
        assert ctx.plant is not None
        return ctx.plant.velocity_ball(ctx.reference, ctx.velocity,
                                       ctx.settings.rate_limited)
