"""Speed sets: the exact ball ||qdot_i|| <= vmax_i and inscribed polyhedral approximations.

Formulation document: ``formulations/qp.md`` (section "Speed cones").

For QP-only solvers each ball is replaced by the polytope {x : d_k . x <= s vmax} with
unit directions d_k spread on the sphere (a Fibonacci lattice) and the scale s chosen so
that every vertex lies on or inside the ball: the limit is never exceeded. The
polytope's vertices are the poles of the facets of conv{d_k}; a facet at distance b from
the origin gives a vertex at distance 1/b, so s = min over facets of b. The worst-case
speed loss (in the direction of a facet centre of the polytope) is 1 - s.
"""

from __future__ import annotations

from functools import cache

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import ConvexHull

from ...errors import OptionError


@cache
def _polytope(facets: int) -> tuple[NDArray[np.float64], float]:
    if facets < 6:
        raise OptionError(f"a 3-D polytope needs at least 6 facets here, got {facets}")
    if facets == 6:
        d = np.vstack([np.eye(3), -np.eye(3)])
    else:
        k = np.arange(facets) + 0.5
        z = 1.0 - 2.0 * k / facets
        r = np.sqrt(1.0 - z * z)
        phi = np.pi * (1.0 + 5**0.5) * k
        d = np.column_stack([r * np.cos(phi), r * np.sin(phi), z])
    hull = ConvexHull(d)
    scale = float((-hull.equations[:, 3]).min())  # facet distances of conv{d_k}
    return d, scale


def polyhedral_directions(facets: int) -> tuple[NDArray[np.float64], float]:
    """Facet normals ``(facets, 3)`` and the scale s in (0, 1] of the inscribed polytope
    {x : d_k . x <= s r} of a ball of radius r."""
    d, scale = _polytope(int(facets))
    return d.copy(), scale


def worst_case_speed_loss(facets: int) -> float:
    """Largest relative speed lost by the inscribed polytope, over all directions [-]."""
    return 1.0 - _polytope(int(facets))[1]
