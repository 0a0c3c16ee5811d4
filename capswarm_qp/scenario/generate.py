"""Random, valid scenarios for tests and benchmarks: :func:`random_scenario`."""

from __future__ import annotations

from typing import Any

from .layout import random_document
from .loader import scenario_from_dict
from .record import Scenario


def random_scenario(
    n_units: int,
    n_objectives: int,
    n_obstacles: int = 0,
    seed: int = 0,
    **overrides: Any,
) -> Scenario:
    """A valid random scenario (the layout is described in :func:`random_document`).

    Args:
        n_units: Number of units, >= 1.
        n_objectives: Number of objectives, >= 1.
        n_obstacles: Number of cylinders, >= 0.
        seed: Seed of the ``numpy.random.Generator``.
        **overrides: Top-level tables merged into the scenario document, e.g.
            ``controller={"K": 0.5}`` or ``sim={"duration": 2.0}``.
    """
    doc = random_document(n_units, n_objectives, n_obstacles, seed)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(doc.get(key), dict):
            doc[key] = {**doc[key], **value}
        else:
            doc[key] = value
    return scenario_from_dict(doc, source=f"<random_scenario seed={seed}>")
