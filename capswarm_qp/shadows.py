"""Capability shadows and the line-of-sight escape field: paper eq. (8).

Formulation document: ``formulations/secondary_fields.md``.

Everything is planar (the vehicles may not fly over the obstacles, so the shadow of a
vertical cylinder is the same at every height). For objective j and obstacle c, seen from
the objective, the cylinder subtends the angles alpha_c +- beta with
beta = asin(R / D) (D the horizontal objective-axis distance). The shadow is widened by
``widening`` [rad] on each side ("so robots can see around the obstacle"): its edges are
alpha_L = alpha_c - beta_w and alpha_H = alpha_c + beta_w, beta_w = beta + widening.
A unit is in the shadow when its horizontal segment to the objective crosses the disk of
the equivalent widened radius D sin(beta_w) (it is behind the obstacle, inside the cone).
The split direction alpha_o = alpha_c + ``offset`` [rad] lies slightly to one side of the
exact centre, as the paper prescribes, to break the symmetry at the centre line.

    alpha_E = alpha_R - alpha_L, alpha_d = alpha_o - pi/2   when alpha_R <= alpha_o
    alpha_E = alpha_H - alpha_R, alpha_d = alpha_o + pi/2   when alpha_R >  alpha_o
    v_LOS   = alpha_E^3 [cos alpha_d, sin alpha_d, 0]

summed over every (unit, objective, obstacle) triple, vectorised as ``(n, m, c)`` arrays.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .geometry import Cylinders


def _wrap(angle: NDArray[np.float64]) -> NDArray[np.float64]:
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def shadow_field(
    positions: NDArray[np.float64],
    objectives: NDArray[np.float64],
    obstacles: Cylinders,
    widening: float,
    offset: float,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Line-of-sight escape field v_LOS and the in-shadow mask.

    Args:
        positions: Units, ``(n, 3)`` [m].
        objectives: Objective points, ``(m, 3)`` [m].
        obstacles: Vertical cylinders.
        widening: Angular widening of each shadow edge [rad], >= 0.
        offset: Offset of alpha_o from the shadow centre [rad].

    Returns:
        ``(v, in_shadow)``: v of shape ``(n, 3)`` [rad^3] and the boolean mask
        ``(n, m, c)`` of units in each (widened) shadow.
    """
    n, m, c = positions.shape[0], objectives.shape[0], obstacles.count
    if c == 0 or m == 0:
        return np.zeros((n, 3)), np.zeros((n, m, c), dtype=bool)
    oc = obstacles.centers[None, :, :] - objectives[:, None, :2]  # (m, c, 2)
    D = np.sqrt(np.einsum("mca,mca->mc", oc, oc))
    alpha_c = np.arctan2(oc[..., 1], oc[..., 0])
    half = np.arcsin(np.minimum(obstacles.radii[None, :] / np.maximum(D, 1e-300), 1.0))
    beta = np.minimum(half + widening, 0.5 * np.pi)  # (m, c)
    r_w = D * np.sin(beta)

    op = positions[:, None, :2] - objectives[None, :, :2]  # (n, m, 2)
    rng = np.sqrt(np.einsum("nma,nma->nm", op, op))
    alpha_r = np.arctan2(op[..., 1], op[..., 0])
    delta = _wrap(alpha_r[:, :, None] - alpha_c[None, :, :])  # (n, m, c)

    # entry distance of the ray (objective -> unit) into the widened disk
    s = D[None] * np.sin(delta)
    chord = np.sqrt(np.maximum(r_w[None] ** 2 - s**2, 0.0))
    t_enter = D[None] * np.cos(delta) - chord
    in_shadow = (np.abs(delta) < beta[None]) & (rng[:, :, None] > t_enter) & (rng[:, :, None] > 0.0)

    low = delta <= offset
    alpha_e = np.where(low, delta + beta[None], beta[None] - delta)
    alpha_d = alpha_c[None] + offset + np.where(low, -0.5 * np.pi, 0.5 * np.pi)
    mag = np.where(in_shadow, alpha_e**3, 0.0)
    v = np.zeros((n, 3))
    v[:, 0] = np.einsum("nmc,nmc->n", mag, np.cos(alpha_d))
    v[:, 1] = np.einsum("nmc,nmc->n", mag, np.sin(alpha_d))
    return v, in_shadow


def line_of_sight(
    positions: NDArray[np.float64], objectives: NDArray[np.float64], obstacles: Cylinders
) -> NDArray[np.bool_]:
    """Whether each unit sees each objective past the (unwidened) obstacles: ``(n, m)``."""
    n, m = positions.shape[0], objectives.shape[0]
    if obstacles.count == 0:
        return np.ones((n, m), dtype=bool)
    blocked = obstacles.blocks_segment(positions[:, None, :], objectives[None, :, :])
    return ~blocked.any(axis=-1)
