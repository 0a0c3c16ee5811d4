"""Obstacle repulsion v_c (eq. 7): from the signed surface distance of every shape."""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import numpy as np
from numpy.typing import NDArray

from ...settings import obstacle_range
from .base import SecondaryField, register_field
from .repulsion import surface_repulsion

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ...scenario.record import Scenario
    from ...settings import ControllerSettings
    from ..context import StepContext


@register_field
class ObstacleRepulsion(SecondaryField):
    """(1/d - 1/rho_c)^2 along the outward normal of every obstacle and work-area plane
    closer than rho_c (``controller.obstacle_rho``, from the surface; the smooth law
    shortens it per unit to r_i + d_safe + ``obstacle_reach``) [1/m^2]."""

    name: ClassVar[str] = "obstacle_repulsion"
    avoidance: ClassVar[bool] = True
    order: ClassVar[int] = 20

    def __init__(self, rho: float | NDArray[np.float64]) -> None:
        #: the range [m]: a number, or per unit ``(n, 1)`` (:func:`~capswarm_qp.settings.
        #: obstacle_range`)
        self.rho = rho

    @classmethod
    def create(cls, scenario: Scenario, settings: ControllerSettings
               ) -> ObstacleRepulsion | None:
        acts = scenario.obstacles.count or scenario.work_area.count
        return cls(obstacle_range(settings, scenario.radius, scenario.safety.d_safe)) \
            if acts else None

    def value(self, ctx: StepContext) -> NDArray[np.float64]:
        geometry = ctx.obstacle_geometry
        assert geometry is not None  # created only with obstacles or planes
        return surface_repulsion(geometry[0], geometry[1], self.rho, ctx.repulsion_slope(1.0))
