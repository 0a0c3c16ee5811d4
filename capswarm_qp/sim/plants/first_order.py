"""A velocity loop with a lag: v' = (u - v) / tau per unit, integrated exactly."""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import numpy as np
from numpy.typing import NDArray

from .base import Plant, register_plant

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ...scenario.record import Scenario


@register_plant
class FirstOrder(Plant):
    """Exact discretisation for a command held over the step (``formulations/plants.md``):

        v+ = u + (v - u) beta,   p+ = p + dt u + (v - u) tau (1 - beta),
        beta = exp(-dt / tau)  (tau per unit, ``[dynamics] tau`` or ``[[units]] tau``).
    """

    name: ClassVar[str] = "first_order"
    model_kind: ClassVar[str] = "first_order"

    def __init__(self, scenario: Scenario, dt: float) -> None:
        super().__init__(scenario, dt)
        self.tau = scenario.tau.astype(float)
        self.beta = np.exp(-self.dt / self.tau)

    def step(self, command: NDArray[np.float64]) -> None:
        u = np.asarray(command, dtype=float)
        lag = self.velocities - u
        self.positions = (self.positions + self.dt * u
                          + lag * (self.tau * (1.0 - self.beta))[:, None])
        self.velocities = u + lag * self.beta[:, None]
