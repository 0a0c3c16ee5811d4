"""Capability shadows: the line-of-sight escape field (eq. 8) and line-of-sight tests.

Formulation document: ``formulations/secondary_fields.md``.

Each obstacle shape type supplies its own shadow model (the vertical cylinder's is the
paper's eq. 8, :class:`~capswarm_qp.geometry.shapes.vertical_cylinder.CylinderShadow`);
:class:`ShadowField` sums them over every shape type of a scenario and assembles the
in-shadow mask in the scenario's obstacle order.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..settings import ShadowSettings
from .obstacles import Obstacles


class ShadowField:
    """The static geometry of every (objective, obstacle) shadow, built once.

    Args:
        objectives: Objective points ``(m, 3)`` [m].
        obstacles: The scenario's obstacles.
        settings: Widening and offset of the shadows.
    """

    def __init__(self, objectives: NDArray[np.float64], obstacles: Obstacles,
                 settings: ShadowSettings) -> None:
        self.n_objectives = objectives.shape[0]
        self.n_obstacles = obstacles.count
        self.models = obstacles.shadow_models(objectives, settings)

    def field(self, positions: NDArray[np.float64]
              ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """v_LOS ``(n, 3)`` [rad^3] and the in-shadow mask ``(n, m, c)``."""
        n = positions.shape[0]
        if len(self.models) == 1:
            return self.models[0][0].field(positions)
        v = np.zeros((n, 3))
        mask = np.zeros((n, self.n_objectives, self.n_obstacles), dtype=bool)
        for model, cols in self.models:
            v_g, mask_g = model.field(positions)
            v += v_g
            mask[:, :, cols] = mask_g
        return v, mask


def shadow_field(positions: NDArray[np.float64], objectives: NDArray[np.float64],
                 obstacles: Obstacles, settings: ShadowSettings
                 ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Line-of-sight escape field v_LOS ``(n, 3)`` [rad^3] and the in-shadow mask
    ``(n, m, c)`` of units ``(n, 3)`` [m] for objectives ``(m, 3)`` [m] (builds the
    static geometry; use :class:`ShadowField` in a loop)."""
    return ShadowField(objectives, obstacles, settings).field(positions)


def line_of_sight(positions: NDArray[np.float64], objectives: NDArray[np.float64],
                  obstacles: Obstacles) -> NDArray[np.bool_]:
    """Whether each unit sees each objective past the (unwidened) obstacles: ``(n, m)``."""
    n, m = positions.shape[0], objectives.shape[0]
    if obstacles.count == 0:
        return np.ones((n, m), dtype=bool)
    blocked = obstacles.blocks_segment(positions[:, None, :], objectives[None, :, :])
    return np.logical_not(blocked.any(axis=-1))
