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


#: Samples per block of the all-pairs path of :func:`unit_gaps`.
_BLOCK = 4096


def unit_gaps(positions: NDArray[np.float64], radius: NDArray[np.float64],
              reach: float | None = None, centre: NDArray[np.float64] | None = None
              ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Smallest unit-unit centre distance and surface gap per sample, each ``(T,)`` [m],
    from positions ``(T, n, 3)`` and radii ``(n,)`` (inf for fewer than two units).

    Small swarms: all pairs at once over blocks of samples. Larger ones: a KD-tree per
    sample (a loop over time, never over pairs); there, with ``reach`` given, gaps of
    ``reach`` or more are reported as inf, and with ``reach = None`` every gap is exact
    (the pairs within the sample's smallest centre distance plus twice the spread of the
    radii). ``centre``: the smallest centre distances ``(T,)``, when the caller has them.
    """
    T, n, _ = positions.shape
    out_centre, gap = np.full(T, np.inf), np.full(T, np.inf)
    if n < 2:
        return out_centre, gap
    if n <= SMALL_N:
        i, j = np.triu_indices(n, 1)
        rsum = radius[i] + radius[j]
        for s in range(0, T, _BLOCK):
            d = np.linalg.norm(positions[s:s + _BLOCK, i] - positions[s:s + _BLOCK, j],
                               axis=2)
            out_centre[s:s + _BLOCK] = d.min(axis=1)
            gap[s:s + _BLOCK] = (d - rsum).min(axis=1)
        return out_centre, gap
    spread = 2.0 * float(radius.max() - radius.min())
    for s in range(T):
        out_centre[s] = (float(centre[s]) if centre is not None
                         else min_pair_distance(positions[s]))
        cutoff = (reach + 2.0 * float(radius.max()) if reach is not None
                  else out_centre[s] + spread + 1e-12)
        pairs = neighbour_pairs(positions[s], cutoff)
        if pairs.size:
            p, q = pairs[:, 0], pairs[:, 1]
            d = np.linalg.norm(positions[s, p] - positions[s, q], axis=1) - radius[p] - radius[q]
            gap[s] = d.min()
    return out_centre, gap


def nearest_distance(points: NDArray[np.float64], targets: NDArray[np.float64]
                     ) -> NDArray[np.float64]:
    """Distance of each point ``(n, 3)`` to its nearest target ``(m, 3)``, m >= 1:
    ``(n,)`` [m] (one vectorised pass over the n x m differences)."""
    diff = points[:, None, :] - targets[None, :, :]
    out: NDArray[np.float64] = np.sqrt(np.einsum("nma,nma->nm", diff, diff)).min(axis=1)
    return out
