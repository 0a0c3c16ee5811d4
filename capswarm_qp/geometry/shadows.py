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

    def field(self, positions: NDArray[np.float64],
              weight: NDArray[np.float64] | None = None
              ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """v_LOS ``(n, 3)`` [rad^3] and the in-shadow mask ``(n, m, c)``; ``weight``
        ``(m, n)`` scales each (objective, unit) push (:func:`serving_weight`)."""
        n = positions.shape[0]
        if len(self.models) == 1:
            return self.models[0][0].field(positions, weight)
        v = np.zeros((n, 3))
        mask = np.zeros((n, self.n_objectives, self.n_obstacles), dtype=bool)
        for model, cols in self.models:
            v_g, mask_g = model.field(positions, weight)
            v += v_g
            mask[:, :, cols] = mask_g
        return v, mask


    def visibility(self, positions: NDArray[np.float64]
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """vis_ij ``(m, n)`` = the product over every shape set's visibility, and its
        gradient ``(m, n, 3)`` [1/m]; None when no unit is in a widened shadow."""
        out: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        for model, _ in self.models:
            got = model.visibility(positions)
            if got is None:
                continue
            if out is None:
                out = got
            else:
                vis, grad = out
                out = (vis * got[0], grad * got[0][..., None] + vis[..., None] * got[1])
        return out


def serving_weight(f: NDArray[np.float64], share: float) -> NDArray[np.float64] | None:
    """How much of objective j's shadow push unit i gets: ``(..., m, n)`` from the
    capabilities ``f`` ``(..., m, n)``; None (every push whole) when ``share`` is 0.

    w_ij = smoothstep(s_ij / share), s_ij = f_ij / sum_k f_kj the unit's share of V_j:
    1 for a unit holding at least ``share`` of the coverage, fading to 0 with its share,
    so that the push of a unit that serves nothing vanishes (it comes to rest) and no
    unit is pushed on by the shadow of an objective it has left
    (``formulations/secondary_fields.md``, "Settling where it can see").
    """
    if share <= 0.0:
        return None
    total = f.sum(axis=-1, keepdims=True)
    x = np.clip(f / (share * np.maximum(total, 1e-300)), 0.0, 1.0)
    out: NDArray[np.float64] = x * x * (3.0 - 2.0 * x)
    return out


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
