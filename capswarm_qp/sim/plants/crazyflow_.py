"""The crazyflow quadrotor simulator as a plant (optional dependency; in progress)."""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import numpy as np
from numpy.typing import NDArray

from ...errors import OptionError
from .base import Plant

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ...scenario.record import Scenario


class CrazyflowPlant(Plant):
    """Crazyflie cf2x_L250 models in crazyflow 0.4.0 (see ``formulations/plants.md``)."""

    name: ClassVar[str] = "crazyflow"
    model_kind: ClassVar[str] = "double_integrator"

    def __init__(self, scenario: Scenario, dt: float) -> None:
        raise OptionError("plant 'crazyflow' is not available in this build")

    def step(self, command: NDArray[np.float64]) -> None:  # pragma: no cover
        raise OptionError("plant 'crazyflow' is not available in this build")
