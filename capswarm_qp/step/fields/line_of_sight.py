"""Line-of-sight (shadow) escape v_LOS (eq. 8), from every shape's shadow model."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, ClassVar

import numpy as np
from numpy.typing import NDArray

from ...geometry.shadows import ShadowField
from ...settings import shadow_blend
from .base import SecondaryField, register_field

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ...scenario.record import Scenario
    from ...settings import ControllerSettings
    from ..context import StepContext


@register_field
class LineOfSight(SecondaryField):
    """alpha_E^3 toward the nearest shadow edge for every unit inside a widened shadow
    [rad^3]; records the ``in_shadow`` mask ``(n, m, c)`` in the step context."""

    name: ClassVar[str] = "line_of_sight"
    avoidance: ClassVar[bool] = False
    order: ClassVar[int] = 40

    def __init__(self, shadows: ShadowField) -> None:
        self.shadows = shadows

    @classmethod
    def create(cls, scenario: Scenario, settings: ControllerSettings) -> LineOfSight | None:
        if not (scenario.shadows.enabled and scenario.obstacles.count):
            return None
        shadows = dataclasses.replace(scenario.shadows,
                                      blend=shadow_blend(scenario.shadows, settings))
        return cls(ShadowField(scenario.objective_positions, scenario.obstacles, shadows))

    def value(self, ctx: StepContext) -> NDArray[np.float64]:
        v, in_shadow = self.shadows.field(ctx.positions)
        ctx.outputs["in_shadow"] = in_shadow
        return v
