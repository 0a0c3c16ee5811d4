"""Per-unit speed limits |qdot_i| <= vmax_i (the balls of the paper's speed correction)."""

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
class SpeedLimit(Limit):
    """The ball of radius ``max_speed[i]`` [m/s] around zero, for every unit."""

    name: ClassVar[str] = "speed"
    target: ClassVar[str] = "max_speed"

    def __init__(self, max_speed: NDArray[np.float64]) -> None:
        self.max_speed = max_speed

    @classmethod
    def create(cls, scenario: Scenario, settings: ControllerSettings,
               distance_rows: bool, plant: PlantModel) -> SpeedLimit:
        return cls(scenario.max_speed)

    def compute(self, ctx: StepContext) -> NDArray[np.float64]:
        return self.max_speed
