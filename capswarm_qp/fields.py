"""Repulsion fields of the secondary task: paper eq. (7) with ERRATA item 3.

Formulation document: ``formulations/secondary_fields.md``.

Each field has magnitude (1/d - 1/rho)^2 when d < rho and 0 otherwise (the paper prints
">= rho"), directed away from the other unit, the obstacle surface or the objective.
Distances are floored at ``D_FLOOR`` so that coincident points give a large finite push
(in a fixed direction when the direction itself is undefined) instead of inf or NaN.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .geometry import Cylinders, neighbour_pairs

#: Smallest distance used in the 1/d term [m]; below it the magnitude saturates.
D_FLOOR = 1e-6
#: Push direction used when two points coincide (normalised below).
_FALLBACK_DIR = np.array([1.0, 0.5, 0.25]) / np.linalg.norm([1.0, 0.5, 0.25])


def repulsion_magnitude(d: NDArray[np.float64], rho: float) -> NDArray[np.float64]:
    """(1/d - 1/rho)^2 where d < rho, else 0 (d floored at ``D_FLOOR``) [1/m^2]."""
    de = np.maximum(d, D_FLOOR)
    return np.where(d < rho, (1.0 / de - 1.0 / rho) ** 2, 0.0)


def unit_repulsion(
    positions: NDArray[np.float64], rho: float
) -> tuple[NDArray[np.float64], NDArray[np.intp], NDArray[np.float64]]:
    """Unit-unit repulsion v_r for every unit.

    Args:
        positions: Shape ``(n, 3)`` [m].
        rho: Range of the field [m].

    Returns:
        ``(v, pairs, d)``: v of shape ``(n, 3)`` [1/m^2], the neighbour pairs found by
        the KD-tree ``(p, 2)`` and their distances ``(p,)`` [m].
    """
    n = positions.shape[0]
    v = np.zeros((n, 3))
    pairs = neighbour_pairs(positions, rho)
    if pairs.shape[0] == 0:
        return v, pairs, np.zeros(0)
    diff = positions[pairs[:, 0]] - positions[pairs[:, 1]]
    d = np.sqrt(np.einsum("pa,pa->p", diff, diff))
    with np.errstate(divide="ignore", invalid="ignore"):
        direction = np.where((d > 0.0)[:, None], diff / d[:, None], _FALLBACK_DIR)
    push = repulsion_magnitude(d, rho)[:, None] * direction
    for axis in range(3):
        v[:, axis] += np.bincount(pairs[:, 0], weights=push[:, axis], minlength=n)
        v[:, axis] -= np.bincount(pairs[:, 1], weights=push[:, axis], minlength=n)
    return v, pairs, d


def obstacle_repulsion(
    positions: NDArray[np.float64], obstacles: Cylinders, rho: float,
    geometry: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Obstacle repulsion v_c, based on the distance to each obstacle surface.

    ``geometry`` is ``obstacles.surface_distance(positions)`` when the caller already has it.

    Returns:
        ``(v, d)``: v of shape ``(n, 3)`` [1/m^2] and the surface distances ``(n, c)`` [m]
        (negative inside an obstacle).
    """
    n = positions.shape[0]
    if obstacles.count == 0:
        return np.zeros((n, 3)), np.zeros((n, 0))
    d, normal = geometry if geometry is not None else obstacles.surface_distance(positions)
    mag = repulsion_magnitude(d, rho)
    return np.einsum("nc,nca->na", mag, normal), d


def objective_repulsion(
    diff: NDArray[np.float64], dist: NDArray[np.float64], rho: float
) -> NDArray[np.float64]:
    """Objective repulsion v_o from precomputed ``p_i - o_j`` ``(m, n, 3)`` and distances.

    Returns:
        v of shape ``(n, 3)`` [1/m^2].
    """
    mag = repulsion_magnitude(dist, rho)
    with np.errstate(divide="ignore", invalid="ignore"):
        direction = np.where((dist > 0.0)[:, :, None], diff / dist[:, :, None], _FALLBACK_DIR)
    return np.einsum("mn,mna->na", mag, direction)
