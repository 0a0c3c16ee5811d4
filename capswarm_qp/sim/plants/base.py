"""The plant protocol: what the simulator integrates, and the registry of plants.

Formulation document: ``formulations/plants.md``. A plant holds the units' state
(positions and velocities), advances it by one control step under a command (a velocity
setpoint per unit), and tells the controller its :class:`~capswarm_qp.step.plant_model.
PlantModel` (so that rate balls and distance rows hold on the plant, not only on the
command). Adding a plant is one module with a subclass and a :func:`register_plant`
call, or in another package an entry point of the ``capswarm_qp.plants`` group
(:mod:`capswarm_qp.registry`); either way ``[dynamics] model`` and ``--plant`` accept its
name.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, ClassVar, cast

import numpy as np
from numpy.typing import NDArray

from ...registry import PLANTS as _PLANTS
from ...registry import Registry
from ...step.plant_model import PlantModel

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ...scenario.record import Scenario


class Plant(ABC):
    """The units' dynamics in closed loop.

    Args:
        scenario: The scenario (per-unit limits and parameters).
        dt: Control step [s].
    """

    #: Registry name (``--plant`` on the command line, ``[dynamics] model`` in files).
    name: ClassVar[str]
    #: The controller's model kind (``capswarm_qp.step.plant_model.MODELS``).
    model_kind: ClassVar[str]
    #: A real vehicle's dynamics (attitude, thrust limits): it flies only rate-limited
    #: commands (a law without a rate limit is refused before the plant starts).
    vehicle: ClassVar[bool] = False

    def __init__(self, scenario: Scenario, dt: float) -> None:
        self.scenario = scenario
        self.dt = float(dt)
        n = scenario.n_units
        self.positions: NDArray[np.float64] = scenario.initial_positions.astype(float).copy()
        self.velocities: NDArray[np.float64] = np.zeros((n, 3))

    def reset(self, positions: NDArray[np.float64],
              velocities: NDArray[np.float64] | None = None) -> None:
        """Start from ``positions`` ``(n, 3)`` [m] and ``velocities`` [m/s] (default rest)."""
        self.positions = np.array(positions, dtype=float)
        self.velocities = (np.zeros_like(self.positions) if velocities is None
                           else np.array(velocities, dtype=float))

    @abstractmethod
    def step(self, command: NDArray[np.float64]) -> None:
        """Advance by one control step under ``command`` ``(n, 3)`` [m/s]."""

    def model(self) -> PlantModel:
        """The controller's view of this plant."""
        return type(self).controller_model(self.scenario, self.dt)

    @classmethod
    def controller_model(cls, scenario: Scenario, dt: float) -> PlantModel:
        """The controller's view of this plant for ``scenario`` at step ``dt`` [s], known
        before the plant is built (a simulator need not start to check a run's set-up)."""
        kind = cls.model_kind
        return PlantModel(kind, float(dt), scenario.max_acceleration, scenario.max_speed,
                          scenario.tau if kind == "first_order" else None)

    def info(self) -> dict[str, float]:
        """Figures of the run the plant measured itself (in the result's
        ``meta["plant_info"]``); none by default."""
        return {}

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release resources (simulator processes); a no-op by default."""

    def __enter__(self) -> Plant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


#: Plant types by name (entry points: ``capswarm_qp.plants``;
#: :data:`capswarm_qp.registry.PLANTS`).
PLANTS = cast("Registry[type[Plant]]", _PLANTS)


def register_plant(cls: type[Plant]) -> type[Plant]:
    """Class decorator: make a plant selectable by its name."""
    out: type[Plant] = PLANTS.register(cls)
    return out
