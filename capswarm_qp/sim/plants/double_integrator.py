"""An acceleration-limited plant: it reaches the commanded velocity with |a| <= a_max."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from .base import Plant, register_plant


@register_plant
class DoubleIntegrator(Plant):
    """p'' = a with a constant over each step (exact discretisation):

        a = (u - v) / dt radially clipped to a_max (per unit ``max_acceleration``),
        p+ = p + v dt + a dt^2 / 2,   v+ = v + a dt.

    A command within a_max dt of the current velocity is reached in one step.
    """

    name: ClassVar[str] = "double_integrator"
    model_kind: ClassVar[str] = "double_integrator"

    def step(self, command: NDArray[np.float64]) -> None:
        dt = self.dt
        a = (np.asarray(command, dtype=float) - self.velocities) / dt
        norm = np.sqrt(np.einsum("na,na->n", a, a))
        a_max = self.scenario.max_acceleration
        a = a * (a_max / np.maximum(norm, a_max))[:, None]
        self.positions = self.positions + self.velocities * dt + 0.5 * dt * dt * a
        self.velocities = self.velocities + dt * a
