"""Objective repulsion v_o (eq. 7): away from objective points closer than
``controller.objective_rho``, from the coverage's unit-objective geometry."""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import numpy as np
from numpy.typing import NDArray

from .base import SecondaryField, register_field
from .repulsion import point_repulsion

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ...scenario.record import Scenario
    from ...settings import ControllerSettings
    from ..context import StepContext


@register_field
class ObjectiveRepulsion(SecondaryField):
    """(1/d - 1/rho_o)^2 away from every objective point closer than rho_o [1/m^2]."""

    name: ClassVar[str] = "objective_repulsion"
    avoidance: ClassVar[bool] = True
    order: ClassVar[int] = 30

    def __init__(self, rho: float) -> None:
        self.rho = rho

    @classmethod
    def create(cls, scenario: Scenario, settings: ControllerSettings
               ) -> ObjectiveRepulsion:
        return cls(settings.objective_rho)

    def value(self, ctx: StepContext) -> NDArray[np.float64]:
        return point_repulsion(ctx.coverage.diff, ctx.coverage.dist, self.rho,
                               ctx.repulsion_slope(1.0))
