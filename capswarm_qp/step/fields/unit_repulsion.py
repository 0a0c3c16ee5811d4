"""Unit-unit repulsion v_r (eq. 7): pairs from a KD-tree within ``controller.rho``."""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import numpy as np
from numpy.typing import NDArray

from .base import SecondaryField, register_field
from .repulsion import pair_repulsion

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ...scenario.record import Scenario
    from ...settings import ControllerSettings
    from ..context import StepContext


@register_field
class UnitRepulsion(SecondaryField):
    """(1/d - 1/rho)^2 away from every other unit closer than rho [1/m^2]."""

    name: ClassVar[str] = "unit_repulsion"
    avoidance: ClassVar[bool] = True
    order: ClassVar[int] = 10

    def __init__(self, rho: float) -> None:
        self.rho = rho

    @classmethod
    def create(cls, scenario: Scenario, settings: ControllerSettings) -> UnitRepulsion:
        return cls(settings.rho)

    def value(self, ctx: StepContext) -> NDArray[np.float64]:
        pairs, diff, d = ctx.unit_pairs(self.rho)
        return pair_repulsion(ctx.positions.shape[0], pairs, diff, d, self.rho,
                              ctx.repulsion_slope(2.0))
