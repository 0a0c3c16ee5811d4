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


class ShadowGeometry:
    """The static part of eq. (8): per (objective, obstacle) pair, computed once.

    Attributes (all ``(m, c)``): ``D`` horizontal objective-axis distance [m], ``alpha_c``
    direction of the obstacle from the objective [rad], ``beta`` widened half-angle [rad],
    ``r_w`` equivalent widened radius [m], and the push directions of both sides.
    """

    def __init__(self, objectives: NDArray[np.float64], obstacles: Cylinders,
                 widening: float, offset: float) -> None:
        self.objectives_xy = objectives[:, :2].copy()
        self.offset = offset
        self.m, self.c = objectives.shape[0], obstacles.count
        oc = obstacles.centers[None, :, :] - self.objectives_xy[:, None, :]  # (m, c, 2)
        self.D = np.sqrt(np.einsum("mca,mca->mc", oc, oc))
        self.alpha_c = np.arctan2(oc[..., 1], oc[..., 0])
        half = np.arcsin(np.minimum(obstacles.radii[None, :] / np.maximum(self.D, 1e-300), 1.0))
        self.beta = np.minimum(half + widening, 0.5 * np.pi)
        self.r_w = self.D * np.sin(self.beta)
        a_lo = self.alpha_c + offset - 0.5 * np.pi  # alpha_d when alpha_R <= alpha_o
        a_hi = self.alpha_c + offset + 0.5 * np.pi  # alpha_d when alpha_R >  alpha_o
        self.dir_lo = np.stack([np.cos(a_lo), np.sin(a_lo)], axis=-1)  # (m, c, 2)
        self.dir_hi = np.stack([np.cos(a_hi), np.sin(a_hi)], axis=-1)
        self.axis = np.stack([np.cos(self.alpha_c), np.sin(self.alpha_c)], axis=-1)
        self.cos_beta = np.cos(self.beta)

    def field(self, positions: NDArray[np.float64]
              ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """v_LOS ``(n, 3)`` [rad^3] and the in-shadow mask ``(n, m, c)``.

        The cone test runs on dot and cross products for every triple (no trigonometry);
        angles are computed only for the triples found inside a shadow.
        """
        n = positions.shape[0]
        if self.c == 0 or self.m == 0:
            return np.zeros((n, 3)), np.zeros((n, self.m, self.c), dtype=bool)
        op = positions[:, None, :2] - self.objectives_xy[None, :, :]  # (n, m, 2)
        rng = np.sqrt(np.einsum("nma,nma->nm", op, op))
        # components of the unit's offset along and across the objective->obstacle axis
        along = op[:, :, None, 0] * self.axis[None, :, :, 0] + op[:, :, None, 1] * self.axis[
            None, :, :, 1]  # (n, m, c)
        in_shadow = along > rng[:, :, None] * self.cos_beta[None]
        idx = np.nonzero(in_shadow)
        v = np.zeros((n, 3))
        if idx[0].size == 0:
            return v, in_shadow
        i, j, k = idx
        a = along[idx]
        ax = self.axis[j, k]
        b = op[i, j, 1] * ax[:, 0] - op[i, j, 0] * ax[:, 1]  # cross(axis, offset)
        r = rng[i, j]
        D, r_w = self.D[j, k], self.r_w[j, k]
        # behind the widened disk: beyond the ray's entry point t = D cos - sqrt(r_w^2 - D^2 sin^2)
        cos_d, sin_d = a / r, b / r
        t_enter = D * cos_d - np.sqrt(np.maximum(r_w**2 - (D * sin_d) ** 2, 0.0))
        behind = (r > t_enter) & (r > 0.0)
        in_shadow[i[~behind], j[~behind], k[~behind]] = False
        i, j, k, a, b = i[behind], j[behind], k[behind], a[behind], b[behind]
        delta = np.arctan2(b, a)
        beta = self.beta[j, k]
        low = delta <= self.offset
        mag = np.where(low, delta + beta, beta - delta) ** 3
        direction = np.where(low[:, None], self.dir_lo[j, k], self.dir_hi[j, k])
        for axis in range(2):
            v[:, axis] = np.bincount(i, weights=mag * direction[:, axis], minlength=n)
        return v, in_shadow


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
    return ShadowGeometry(objectives, obstacles, widening, offset).field(positions)


def line_of_sight(
    positions: NDArray[np.float64], objectives: NDArray[np.float64], obstacles: Cylinders
) -> NDArray[np.bool_]:
    """Whether each unit sees each objective past the (unwidened) obstacles: ``(n, m)``."""
    n, m = positions.shape[0], objectives.shape[0]
    if obstacles.count == 0:
        return np.ones((n, m), dtype=bool)
    blocked = obstacles.blocks_segment(positions[:, None, :], objectives[None, :, :])
    return ~blocked.any(axis=-1)
