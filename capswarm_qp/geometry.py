"""Obstacle shapes, closed-form distances, line-of-sight tests and neighbour search.

Formulation document: ``formulations/secondary_fields.md``.

The paper's obstacle is a vertical cylinder of unbounded height (ERRATA: the vehicles
may not fly over it). Every function here is vectorised over units and obstacles; pair
searches go through a KD-tree (``scipy.spatial.cKDTree``), never over all pairs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class Cylinders:
    """A set of vertical cylinders of unbounded height.

    Attributes:
        centers: Axis positions (x, y), shape ``(c, 2)`` [m].
        radii: Radii, shape ``(c,)`` [m].
    """

    centers: NDArray[np.float64]
    radii: NDArray[np.float64]

    @property
    def count(self) -> int:
        return int(self.radii.shape[0])

    @staticmethod
    def empty() -> Cylinders:
        return Cylinders(np.zeros((0, 2)), np.zeros(0))

    def surface_distance(
        self, points: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Signed distance from points to each cylinder surface and the outward normal.

        Args:
            points: Shape ``(n, 3)`` [m].

        Returns:
            ``(d, normal)``: d of shape ``(n, c)`` [m] (negative inside), and the
            horizontal outward unit normal of shape ``(n, c, 3)`` (an arbitrary fixed
            horizontal direction for a point exactly on the axis).
        """
        rel = points[:, None, :2] - self.centers[None, :, :]
        r = np.sqrt(np.einsum("nca,nca->nc", rel, rel))
        d = r - self.radii[None, :]
        normal = np.zeros(rel.shape[:2] + (3,))
        on_axis = r <= 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            normal[:, :, :2] = np.where(on_axis[:, :, None], 0.0, rel / r[:, :, None])
        normal[on_axis, 0] = 1.0
        return d, normal

    def blocks_segment(
        self,
        a: NDArray[np.float64],
        b: NDArray[np.float64],
        widen: float = 0.0,
    ) -> NDArray[np.bool_]:
        """Whether the segment a-b passes through each cylinder (radius + ``widen``).

        Since the cylinders are unbounded in z, this is the 2-D test of the projected
        segment against the disk. Touching the surface does not block.

        Args:
            a: Segment starts, shape ``(..., 3)`` [m].
            b: Segment ends, broadcastable with ``a`` [m].
            widen: Added to every radius [m].

        Returns:
            Boolean array of shape ``broadcast(a, b).shape[:-1] + (c,)``.
        """
        a2 = np.asarray(a)[..., None, :2]
        b2 = np.asarray(b)[..., None, :2]
        ab = b2 - a2
        ac = self.centers - a2
        den = np.einsum("...a,...a->...", ab, ab)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(den > 0.0, np.einsum("...a,...a->...", ac, ab) / den, 0.0)
        t = np.clip(t, 0.0, 1.0)
        closest = a2 + t[..., None] * ab - self.centers
        dist = np.sqrt(np.einsum("...a,...a->...", closest, closest))
        return dist < (self.radii + widen)


#: Below this many points, pairs are found by one vectorised pass over the n(n-1)/2
#: candidates (at most 496), which is faster than building a KD-tree.
SMALL_N = 32
_TRIU: dict[int, NDArray[np.intp]] = {}


def _triu(n: int) -> NDArray[np.intp]:
    if n not in _TRIU:
        _TRIU[n] = np.column_stack(np.triu_indices(n, 1)).astype(np.intp)
    return _TRIU[n]


def neighbour_pairs(points: NDArray[np.float64], radius: float) -> NDArray[np.intp]:
    """All index pairs ``(i, j)``, ``i < j``, with ``|p_i - p_j| < radius``.

    Uses a KD-tree, O(n log n + pairs), above ``SMALL_N`` points. Returns ``(p, 2)``.
    """
    n = points.shape[0]
    if n < 2 or radius <= 0.0:
        return np.zeros((0, 2), dtype=np.intp)
    if n <= SMALL_N:
        cand = _triu(n)
        diff = points[cand[:, 0]] - points[cand[:, 1]]
        return cand[np.einsum("pa,pa->p", diff, diff) < radius * radius]
    tree = cKDTree(points)
    pairs = tree.query_pairs(radius, output_type="ndarray")
    return pairs.astype(np.intp, copy=False)


def min_pair_distance(points: NDArray[np.float64]) -> float:
    """Smallest distance between two distinct points (inf for fewer than two) [m]."""
    if points.shape[0] < 2:
        return float("inf")
    tree = cKDTree(points)
    d, _ = tree.query(points, k=2)
    return float(d[:, 1].min())
