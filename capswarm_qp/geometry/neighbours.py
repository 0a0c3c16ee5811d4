"""Neighbour search between points: KD-tree pairs, never a loop over all pairs.

Formulation document: ``formulations/secondary_fields.md`` (the repulsion ranges).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

#: Below this many points, pairs are found by one vectorised pass over the n(n-1)/2
#: candidates (at most 496), which is faster than building a KD-tree.
SMALL_N = 32
_TRIU: dict[int, NDArray[np.intp]] = {}


def _triu(n: int) -> NDArray[np.intp]:
    if n not in _TRIU:
        _TRIU[n] = np.column_stack(np.triu_indices(n, 1)).astype(np.intp)
    return _TRIU[n]


def neighbour_pairs(points: NDArray[np.float64], radius: float) -> NDArray[np.intp]:
    """All index pairs ``(i, j)``, ``i < j``, with ``|p_i - p_j| < radius`` [m].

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
