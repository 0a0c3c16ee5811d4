"""A velocity loop with a lag: v' = (u - v) / tau per unit, integrated exactly."""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import numpy as np
from numpy.typing import NDArray

from .base import Plant, register_plant

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ...scenario.record import Scenario


def lag_step(p: NDArray[np.float64], v: NDArray[np.float64], u: NDArray[np.float64],
             dt: float, tau: float | NDArray[np.float64], beta: float | NDArray[np.float64]
             ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """One exact step of v' = (u - v) / tau under ``u`` held over ``dt`` [s]: positions
    ``p`` [m] and velocities ``v`` [m/s] (shape of ``u``) to p+, v+ (:class:`FirstOrder`);
    ``tau`` and ``beta = exp(-dt / tau)`` broadcast against them."""
    lag = v - u
    return p + dt * u + lag * (tau * (1.0 - beta)), u + lag * beta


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
        self.positions, self.velocities = lag_step(
            self.positions, self.velocities, np.asarray(command, dtype=float), self.dt,
            self.tau[:, None], self.beta[:, None])
