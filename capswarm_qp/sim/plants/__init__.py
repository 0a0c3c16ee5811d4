"""Unit dynamics for the closed loop: one module per plant, registered by name."""

from __future__ import annotations

from typing import TYPE_CHECKING

from ...errors import OptionError
from ...step.plant_model import PlantModel
from .base import PLANTS, Plant, register_plant
from .double_integrator import DoubleIntegrator
from .first_order import FirstOrder
from .single_integrator import SingleIntegrator

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ...scenario.record import Scenario


def plant_names() -> list[str]:
    """Every registered plant name (the optional ``crazyflow`` among them)."""
    return list(PLANTS.names())


def plant_class(name: str | None, scenario: Scenario) -> type[Plant]:
    """The plant class of ``name`` (default: the scenario's ``[dynamics] model``).

    Raises:
        OptionError: an unknown name.
    """
    name = scenario.dynamics.model if name is None else name
    if name not in PLANTS:
        raise OptionError(f"unknown plant {name!r} (expected one of: "
                          f"{', '.join(plant_names())})")
    return PLANTS[name]


def plant_model(plant: str | Plant | None, scenario: Scenario, dt: float) -> PlantModel:
    """The controller's model of the plant :func:`make_plant` would build, without building
    it (no simulator is started)."""
    if isinstance(plant, Plant):
        return plant.model()
    return plant_class(plant, scenario).controller_model(scenario, dt)


def make_plant(plant: str | Plant | None, scenario: Scenario, dt: float) -> Plant:
    """A plant by name (default: the scenario's ``[dynamics] model``) or as given.

    Raises:
        OptionError: an unknown name, or a plant built for another time step or number
            of units.
    """
    if isinstance(plant, Plant):
        if abs(plant.dt - dt) > 1e-12 * dt:
            raise OptionError(f"plant {plant.name!r} was built for dt = {plant.dt} s, the run "
                              f"uses dt = {dt} s")
        if plant.scenario.n_units != scenario.n_units:
            raise OptionError(f"plant {plant.name!r} was built for {plant.scenario.n_units} "
                              f"units, the scenario has {scenario.n_units}")
        return plant
    return plant_class(plant, scenario)(scenario, dt)


__all__ = ["PLANTS", "DoubleIntegrator", "FirstOrder", "Plant", "SingleIntegrator",
           "make_plant", "plant_class", "plant_names", "plant_model", "register_plant"]
