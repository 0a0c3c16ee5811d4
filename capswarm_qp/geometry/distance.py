"""Distance constraints of the qp backend: one linear row per close pair, from geometry.

Formulation document: ``formulations/qp.md`` (section "Distance constraints").

Unit bodies are spheres (per-unit radius), objectives keep-out spheres
(``safety.objective_radius``), obstacles any registered shape. For every pair whose surface
gap d is below ``safety.detection`` one row of a first-order control barrier function for
the holonomic model:

    n . (qdot_i - qdot_j) >= -gamma (d - d_safe)      unit i, unit j
    n . qdot_i            >= -gamma (d - d_safe)      unit i, obstacle or objective

with n the unit normal from the other body to unit i (the gradient of d). A row whose
right-hand side is below -(vmax_i + vmax_j) cannot bind under the speed cones and is left
out (provably inactive: the answer is the same with or without it).

Sphere-sphere pairs (unit-unit from a KD-tree, unit-objective from the coverage distances)
use the exact closed form, vectorised. A unit-obstacle gap is the obstacle shape's signed
surface distance from the unit centre c minus the unit radius, and n its outward normal
(the gradient of the distance at c): closed forms for the primitives and the unbounded
cylinder (exact at every altitude: the former python-fcl stand-in of height 1e4 m
constrained nothing above 5 km), python-fcl in unsigned mode for meshes
(signed mode goes through GJK/EPA: witness errors up to 3.5e-3 m, and an uncaught C++
error at exact touching that ends the process),
with a broad phase so that only units within the detection range are queried. Inside a
shape the gap is negative and the normal points out through the nearest surface.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..settings import SafetySettings
from .neighbours import neighbour_pairs
from .obstacles import Obstacles

KIND_UNIT, KIND_OBSTACLE, KIND_OBJECTIVE = 0, 1, 2

#: A rule for the rows' bounds: ``bound(i, j, normal, d - d_safe) -> (k,)`` [m/s].
BoundRule = Callable[[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64],
                      NDArray[np.float64]], NDArray[np.float64]]


@dataclass
class DistanceRows:
    """Rows ``normal . (qdot_i - qdot_j) >= bound`` (j = -1: no second unit).

    Attributes (all of length k): ``i``, ``j`` unit indices; ``kind`` (0 unit, 1 obstacle,
    2 objective) and ``other`` (index of the other unit, obstacle or objective);
    ``normal`` ``(k, 3)``; ``gap`` the surface gap d [m]; ``bound`` -gamma (d - d_safe)
    [m/s] (or the plant's braking barrier); ``floor`` what the row can always be held to
    [m/s]: 0 (standing still), or n . (c_i - c_j) for the centres c of the rate balls
    (keeping the previous command). A row with ``bound > floor`` cannot be met for sure:
    it gets a slack that may relax it down to its floor, never below.
    """

    i: NDArray[np.intp]
    j: NDArray[np.intp]
    kind: NDArray[np.int8]
    other: NDArray[np.intp]
    normal: NDArray[np.float64]
    gap: NDArray[np.float64]
    bound: NDArray[np.float64]
    floor: NDArray[np.float64] | None = None

    @property
    def count(self) -> int:
        return int(self.i.shape[0])

    @property
    def floors(self) -> NDArray[np.float64]:
        """``floor``, zeros when not set (the ideal plant: standing still)."""
        return self.floor if self.floor is not None else np.zeros(self.count)

    def relaxable(self) -> NDArray[np.intp]:
        """Indices of the rows with ``bound > floor`` (each gets a bounded slack)."""
        return np.flatnonzero(self.bound > self.floors)

    @staticmethod
    def empty() -> DistanceRows:
        z = np.zeros(0, dtype=np.intp)
        return DistanceRows(z, z, np.zeros(0, dtype=np.int8), z, np.zeros((0, 3)),
                            np.zeros(0), np.zeros(0))

    def values(self, qdot: NDArray[np.float64]) -> NDArray[np.float64]:
        """normal . (qdot_i - qdot_j) for velocities ``(n, 3)``: ``(k,)`` [m/s]."""
        rel = qdot[self.i].copy()
        has_j = self.j >= 0
        rel[has_j] -= qdot[self.j[has_j]]
        return np.einsum("ka,ka->k", self.normal, rel)

    def violation(self, qdot: NDArray[np.float64]) -> NDArray[np.float64]:
        """How far each row is violated by ``qdot`` (0 where it holds) [m/s]."""
        return np.maximum(self.bound - self.values(qdot), 0.0)


class DistanceModel:
    """Builds :class:`DistanceRows` for one swarm; FCL objects are made once.

    Args:
        radius: Unit body radii ``(n,)`` [m].
        max_speed: Speed limits ``(n,)`` [m/s] (rows that cannot bind are left out).
        obstacles: The obstacles.
        safety: d_safe, gamma, detection range and objective keep-out radius.
        detection: The detection range in force [m] (default ``safety.detection``, or 1 m
            when that is left to the plant: see ``StepBuilder``).
    """

    def __init__(self, radius: NDArray[np.float64], max_speed: NDArray[np.float64],
                 obstacles: Obstacles, safety: SafetySettings, detection: float | None = None
                 ) -> None:
        self.gamma, self.d_safe = safety.gamma, safety.d_safe
        resolved = detection if detection is not None else safety.detection
        self.detection = float(resolved if resolved is not None else 1.0)
        self.objective_radius = safety.objective_radius
        #: the share of a unit's braking one row counts on (``safety.brake_share``)
        self.brake_share = safety.brake_share
        self.radius = radius
        self.vmax = max_speed
        self.prune = True  # leave out the rows that provably cannot bind
        self.obstacles = obstacles
        #: centre distance below which obstacle gaps must be exact [m]
        self.within = self.detection + float(radius.max(initial=0.0))

    def rows(self, positions: NDArray[np.float64], obj_dist: NDArray[np.float64],
             obj_diff: NDArray[np.float64],
             obstacle_geometry: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
             bound: BoundRule | None = None) -> DistanceRows:
        """Rows at ``positions`` ``(n, 3)``, given the unit-objective distances ``(m, n)``
        and differences ``p_i - o_j`` ``(m, n, 3)`` already computed for the coverage, and
        optionally the closed-form obstacle distances and normals (``surface_distance``).
        ``bound(i, j, normal, d - d_safe)`` replaces the rows' bound -gamma (d - d_safe)
        (the braking barrier of a plant, ``formulations/plants.md``)."""
        found = [self._unit_rows(positions), self._objective_rows(obj_dist, obj_diff),
                 self._obstacle_rows(positions, obstacle_geometry)]
        parts = [p for p in found if p is not None]
        if not parts:
            return DistanceRows.empty()
        cat = [np.concatenate([p[f] for p in parts]) for f in range(6)]
        i, j, kind, other, normal, gap = cat
        if bound is None:
            bounds = -self.gamma * (gap - self.d_safe)
        else:
            bounds = bound(i.astype(np.intp), j.astype(np.intp), normal, gap - self.d_safe)
        # a row can bind only if the speed cones allow that much approach speed:
        # |n . (x_i - x_j)| <= vmax_i + vmax_j, so rows with -bound >= that are provably
        # inactive and are left out (the answer is unchanged)
        reach = self.vmax[i] + np.where(j >= 0, self.vmax[np.maximum(j, 0)], 0.0)
        keep = (-bounds < reach) if self.prune else np.ones(bounds.shape, dtype=bool)
        if not keep.all():
            i, j, kind, other, normal, gap, bounds = (
                a[keep] for a in (i, j, kind, other, normal, gap, bounds))
        return DistanceRows(i.astype(np.intp), j.astype(np.intp), kind.astype(np.int8),
                            other.astype(np.intp), normal.reshape(-1, 3), gap, bounds)

    def _unit_rows(self, P: NDArray[np.float64]) -> tuple[NDArray, ...] | None:
        reach = 2.0 * float(self.radius.max()) + self.detection
        pairs = neighbour_pairs(P, reach)
        if pairs.shape[0] == 0:
            return None
        diff = P[pairs[:, 0]] - P[pairs[:, 1]]
        dist = np.sqrt(np.einsum("pa,pa->p", diff, diff))
        gap = dist - self.radius[pairs[:, 0]] - self.radius[pairs[:, 1]]
        keep = gap < self.detection
        if not keep.any():
            return None
        pairs, diff, dist, gap = pairs[keep], diff[keep], dist[keep], gap[keep]
        with np.errstate(invalid="ignore", divide="ignore"):
            normal = np.where((dist > 0)[:, None], diff / dist[:, None], [1.0, 0.0, 0.0])
        return (pairs[:, 0], pairs[:, 1], np.full(len(gap), KIND_UNIT), pairs[:, 1],
                normal, gap)

    def _objective_rows(self, dist: NDArray[np.float64], diff: NDArray[np.float64]
                        ) -> tuple[NDArray, ...] | None:
        gap = dist - self.radius[None, :] - self.objective_radius  # (m, n)
        jj, ii = np.nonzero(gap < self.detection)
        if ii.size == 0:
            return None
        d = dist[jj, ii]
        with np.errstate(invalid="ignore", divide="ignore"):
            normal = np.where((d > 0)[:, None], diff[jj, ii] / d[:, None], [1.0, 0.0, 0.0])
        return (ii, np.full(ii.size, -1), np.full(ii.size, KIND_OBJECTIVE), jj, normal,
                gap[jj, ii])

    def _obstacle_rows(self, P: NDArray[np.float64],
                       geometry: tuple[NDArray, NDArray] | None = None
                       ) -> tuple[NDArray, ...] | None:
        if geometry is None and self.obstacles.count == 0:
            return None
        # every shape's surface distance is exact within the range asked for (closed
        # forms; meshes through python-fcl): reused from the step's obstacle field
        d_axis, normal = geometry if geometry is not None else self.obstacles.surface_distance(
            P, self.within)
        gap = d_axis - self.radius[:, None]
        ii, cc = np.nonzero(gap < self.detection)
        if ii.size == 0:
            return None
        return (ii, np.full(ii.size, -1), np.full(ii.size, KIND_OBSTACLE), cc,
                normal[ii, cc], gap[ii, cc])
