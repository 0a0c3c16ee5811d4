"""The ideal plant of the paper: every unit flies its command exactly, p+ = p + dt u."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from .base import Plant, register_plant


@register_plant
class SingleIntegrator(Plant):
    """p_{k+1} = p_k + dt u_k, v_{k+1} = u_k (forward Euler of the holonomic model)."""

    name: ClassVar[str] = "single_integrator"
    model_kind: ClassVar[str] = "single_integrator"

    def step(self, command: NDArray[np.float64]) -> None:
        self.positions = self.positions + self.dt * command
        self.velocities = np.array(command, dtype=float)
