"""The work area: the ground, a ceiling and a box fence as half-spaces, :class:`Workspace`.

Formulation document: ``formulations/secondary_fields.md`` ("The work area").

Each bound is a plane with an inward unit normal n and offset h, the allowed side being
n . p >= h for a unit centre p. Its signed distance d = n . p - h and normal n are those
of an obstacle surface, so the step appends them to the obstacles' (``StepContext.
obstacle_geometry``): the obstacle repulsion v_c, the qp distance rows n . qdot_i >=
-gamma (d - r_i - d_safe) and the clearance act on them unchanged. The ground bounds the
body (d - r >= 0), the ceiling and fence the centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

#: (name, inward normal, which bound) of the planes, in this order.
_PLANES = (("ground", (0.0, 0.0, 1.0)), ("ceiling", (0.0, 0.0, -1.0)),
           ("x_min", (1.0, 0.0, 0.0)), ("x_max", (-1.0, 0.0, 0.0)),
           ("y_min", (0.0, 1.0, 0.0)), ("y_max", (0.0, -1.0, 0.0)))


@dataclass(frozen=True)
class Workspace:
    """The planes that bound the units.

    Attributes:
        ground: Height of the ground [m] (-inf: none).
        ceiling: Highest unit centre [m] (+inf: none).
        box: ``(x_min, x_max, y_min, y_max)`` of the fence [m] (+-inf: open side).
    """

    ground: float = -np.inf
    ceiling: float = np.inf
    box: tuple[float, float, float, float] = (-np.inf, np.inf, -np.inf, np.inf)

    @property
    def bounds(self) -> dict[str, float]:
        """Every bound by its setting name."""
        x0, x1, y0, y1 = self.box
        return {"ground": self.ground, "ceiling": self.ceiling, "x_min": x0, "x_max": x1,
                "y_min": y0, "y_max": y1}

    @property
    def names(self) -> tuple[str, ...]:
        """Names of the finite bounds, in plane order."""
        b = self.bounds
        return tuple(name for name, _ in _PLANES if np.isfinite(b[name]))

    @property
    def count(self) -> int:
        """Number of planes."""
        return len(self.names)

    def planes(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Inward normals ``(w, 3)`` and offsets ``(w,)`` [m]: the allowed side is
        n . p >= h."""
        b = self.bounds
        normals = np.array([n for name, n in _PLANES if np.isfinite(b[name])],
                           dtype=float).reshape(-1, 3)
        offsets = np.array([b[name] * (1.0 if sum(n) > 0 else -1.0)
                            for name, n in _PLANES if np.isfinite(b[name])], dtype=float)
        return normals, offsets

    def surface_distance(self, positions: NDArray[np.float64]
                         ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Signed centre distance to every plane ``(..., n, w)`` [m] (negative beyond
        it) and the planes' inward normals ``(..., n, w, 3)``, the obstacles' layout."""
        normals, offsets = self.planes()
        d = positions @ normals.T - offsets
        return d, np.broadcast_to(normals, d.shape + (3,))

    def excursion(self, positions: NDArray[np.float64]) -> NDArray[np.float64]:
        """How far each centre ``(..., n, 3)`` lies beyond the ceiling or fence
        ``(..., n)`` [m] (0 inside; the ground, which bounds bodies, is left out)."""
        normals, offsets = self.planes()
        keep = np.array([name != "ground" for name in self.names], dtype=bool)
        if not keep.any():
            return np.zeros(positions.shape[:-1])
        d = positions @ normals[keep].T - offsets[keep]
        return np.maximum(-d.min(axis=-1), 0.0)
