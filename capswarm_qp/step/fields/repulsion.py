"""Repulsion fields of the secondary task: paper eq. (7) with ERRATA item 3.

Formulation document: ``formulations/secondary_fields.md``.

Each field has magnitude (1/d - 1/rho)^2 when d < rho and 0 otherwise (the paper prints
">= rho"), directed away from the other unit, the obstacle surface or the objective.
Distances are floored at ``D_FLOOR`` so that coincident points give a large finite push
(in a fixed direction when the direction itself is undefined) instead of inf or NaN.
The three fields are :mod:`.unit_repulsion`, :mod:`.obstacle_repulsion` and
:mod:`.objective_repulsion`; the functions here are their vectorised kernels.

The smooth law caps each magnitude at ``slope (rho - d)`` (a field that cannot overshoot in
one step: with slope = eta / (c dt K_R) the velocity K_R F never exceeds eta (rho - d) /
(c dt), c = 2 for a unit pair whose members both move, 1 against a fixed body;
``formulations/smooth_commands.md``). ``slope = None`` is the paper's field.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ...geometry.neighbours import neighbour_pairs

#: Smallest distance used in the 1/d term [m]; below it the magnitude saturates.
D_FLOOR = 1e-6
#: Push direction used when two points coincide (normalised below).
FALLBACK_DIRECTION = np.array([1.0, 0.5, 0.25]) / np.linalg.norm([1.0, 0.5, 0.25])


def repulsion_magnitude(d: NDArray[np.float64], rho: NDArray[np.float64] | float,
                        slope: NDArray[np.float64] | float | None = None
                        ) -> NDArray[np.float64]:
    """(1/d - 1/rho)^2 where d < rho, else 0 (d floored at ``D_FLOOR``) [1/m^2]; with
    ``slope`` [1/m^3] at most slope (rho - d). ``rho`` and ``slope`` broadcast against
    ``d`` (per swarm of a batch: ``(B, 1)`` against ``(B, p)``)."""
    de = np.maximum(d, D_FLOOR)
    mag = np.where(d < rho, (1.0 / de - 1.0 / rho) ** 2, 0.0)
    if slope is not None:
        mag = np.minimum(mag, slope * np.maximum(rho - d, 0.0))
    return mag


def pair_repulsion(n: int, pairs: NDArray[np.intp], diff: NDArray[np.float64],
                   d: NDArray[np.float64], rho: NDArray[np.float64] | float,
                   slope: NDArray[np.float64] | float | None = None) -> NDArray[np.float64]:
    """v_r ``(..., n, 3)`` [1/m^2] from neighbour pairs ``(p, 2)``, their ``p_i - p_j``
    ``(..., p, 3)`` [m] and distances ``(..., p)`` [m]: each pair pushes both units apart.

    Leading axes are a batch of swarms sharing the candidate pairs (a pair at or beyond
    ``rho``, which broadcasts against ``d``, pushes with exactly zero); the pushes of each
    unit are summed in pair order whatever the batch.
    """
    lead = d.shape[:-1]
    if pairs.shape[0] == 0:
        return np.zeros(lead + (n, 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        direction = np.where((d > 0.0)[..., None], diff / d[..., None], FALLBACK_DIRECTION)
    push = (repulsion_magnitude(d, rho, slope)[..., None] * direction).reshape(-1, 3)
    swarms = int(np.prod(lead, dtype=np.intp))
    first, second = pairs[:, 0], pairs[:, 1]
    if lead:
        offset = (n * np.arange(swarms, dtype=np.intp))[:, None]
        first, second = (offset + first).reshape(-1), (offset + second).reshape(-1)
    v = np.zeros((swarms * n, 3))
    for axis in range(3):
        v[:, axis] += np.bincount(first, weights=push[:, axis], minlength=swarms * n)
        v[:, axis] -= np.bincount(second, weights=push[:, axis], minlength=swarms * n)
    return v.reshape(lead + (n, 3))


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
    pairs = neighbour_pairs(positions, rho)
    diff = positions[pairs[:, 0]] - positions[pairs[:, 1]]
    d = np.sqrt(np.einsum("pa,pa->p", diff, diff))
    return pair_repulsion(positions.shape[0], pairs, diff, d, rho), pairs, d


def surface_repulsion(d: NDArray[np.float64], normal: NDArray[np.float64],
                      rho: NDArray[np.float64] | float,
                      slope: NDArray[np.float64] | float | None = None
                      ) -> NDArray[np.float64]:
    """v_c ``(..., n, 3)`` [1/m^2] from signed surface distances ``(..., n, c)`` [m] and
    outward normals ``(..., n, c, 3)``. Zero without a body in range (the sum of exact
    zeros the einsum would form)."""
    if not np.any(d < rho):
        return np.zeros(normal.shape[:-2] + normal.shape[-1:])
    return np.einsum("...nc,...nca->...na", repulsion_magnitude(d, rho, slope), normal)


def point_repulsion(diff: NDArray[np.float64], dist: NDArray[np.float64],
                    rho: NDArray[np.float64] | float,
                    slope: NDArray[np.float64] | float | None = None
                    ) -> NDArray[np.float64]:
    """v_o ``(..., n, 3)`` [1/m^2] from ``p_i - o_j`` ``(..., m, n, 3)`` [m] and distances
    ``(..., m, n)`` [m]. Zero without an objective in range (the sum of exact zeros the
    einsum would form)."""
    if not np.any(dist < rho):
        return np.zeros(diff.shape[:-3] + diff.shape[-2:])
    mag = repulsion_magnitude(dist, rho, slope)
    with np.errstate(divide="ignore", invalid="ignore"):
        direction = np.where((dist > 0.0)[..., None], diff / dist[..., None],
                             FALLBACK_DIRECTION)
    return np.einsum("...mn,...mna->...na", mag, direction)


def slide_along(push: NDArray[np.float64], d: NDArray[np.float64],
                normal: NDArray[np.float64], rho: NDArray[np.float64] | float
                ) -> NDArray[np.float64]:
    """A push ``(..., n, 3)`` with its part into every near surface removed: for each
    (unit, surface) pair closer than 1.5 ``rho`` [m] (signed distances ``(..., n, c)``
    [m], outward normals ``(..., n, c, 3)``), min(p . n, 0) n scaled by s =
    smoothstep((1.5 rho - d) / (0.5 rho)) (1 inside the repulsion's range rho, 0 at 1.5
    rho: continuous) is taken off, so that a shadow push that presses a unit against an
    obstacle (or the ground) slides it along the surface instead of balancing the
    repulsion into a standstill (``formulations/secondary_fields.md``, "Settling where
    it can see")."""
    near = d < 1.5 * rho
    if not np.any(near):
        return push
    x = np.clip((1.5 * rho - d) / (0.5 * rho), 0.0, 1.0)
    s = np.where(near, x * x * (3.0 - 2.0 * x), 0.0)
    into = np.minimum(np.einsum("...na,...nca->...nc", push, normal), 0.0) * s
    out: NDArray[np.float64] = push - np.einsum("...nc,...nca->...na", into, normal)
    return out
