"""The widened shadows' cone test of :class:`~capswarm_qp.geometry.shapes.vertical_cylinder.
CylinderShadow`, compiled (numba): one pass over every (objective, cylinder, unit) triple
with no (m, c, n) temporaries, then the planar geometry of the triples inside a cone.

The arithmetic is that of the array expressions it replaces, operation for operation (the
same bits): for the offset (opx, opy) of unit i from objective j, its range
rng = |(opx, opy)| and the objective->obstacle axis (ax, ay) of cylinder k,

    along = opx ax + opy ay,      inside the cone: along > rng cos(beta_jk),
    cross = opy ax - opx ay,      half chord h = sqrt(max(r_w^2 - (D cross / rng)^2, 0)),
    t_enter = D along / rng - h,  behind: rng > t_enter and rng > 0.

Formulation document: ``formulations/shadows.md``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ...jit import jit


@jit
def _cone_pass(opx, opy, rng, ax, ay, cosb, inside):  # type: ignore[no-untyped-def]
    """The cone test of every triple into ``inside`` ``(L, m, c, n)``; the count."""
    L, m, n = opx.shape
    c = ax.shape[2]
    count = 0
    for b in range(L):
        for j in range(m):
            for k in range(c):
                x, y, cb = ax[b, j, k], ay[b, j, k], cosb[b, j, k]
                for i in range(n):
                    t = opx[b, j, i] * x + opy[b, j, i] * y > rng[b, j, i] * cb
                    inside[b, j, k, i] = t
                    count += t
    return count


@jit
def _hit_geometry(opx, opy, rng, ax, ay, D, rw, inside, hit, a, cross, r, half,  # type: ignore[no-untyped-def]
                  t_enter, behind):
    """The triples of ``inside`` in flat order, their along / cross / range, half chord,
    entry and ``behind`` flag; ``inside`` cleared where the triple is not behind."""
    L, m, n = opx.shape
    c = ax.shape[2]
    h = 0
    for b in range(L):
        for j in range(m):
            for k in range(c):
                x, y = ax[b, j, k], ay[b, j, k]
                Dk, rk = D[b, j, k], rw[b, j, k]
                for i in range(n):
                    if not inside[b, j, k, i]:
                        continue
                    px, py, ri = opx[b, j, i], opy[b, j, i], rng[b, j, i]
                    al = px * x + py * y
                    cr = py * x - px * y
                    s = Dk * (cr / ri)
                    hc = np.sqrt(max(rk * rk - s * s, 0.0))
                    te = Dk * (al / ri) - hc
                    bh = ri > te and ri > 0.0
                    hit[h] = ((b * m + j) * c + k) * n + i
                    a[h], cross[h], r[h], half[h], t_enter[h], behind[h] = al, cr, ri, hc, te, bh
                    inside[b, j, k, i] = bh
                    h += 1


def cone_hits(opx: NDArray[np.float64], opy: NDArray[np.float64], rng: NDArray[np.float64],
              ax: NDArray[np.float64], ay: NDArray[np.float64], cosb: NDArray[np.float64],
              D: NDArray[np.float64], rw: NDArray[np.float64]) -> tuple[Any, ...] | None:
    """The triples in a widened cone of positions' offsets ``opx``, ``opy`` and ranges
    ``rng`` ``(L, m, n)`` [m] from the objectives, for the axes ``ax``, ``ay``, cosines
    ``cosb``, distances ``D`` and widened radii ``rw`` ``(L, m, c)``: ``(hit, a, cross,
    r, half_chord, t_enter, behind, inside)`` with ``hit`` the flat indices into
    ``(L, m, c, n)`` and ``inside`` that mask with the triples not behind cleared (None:
    no triple in a cone)."""
    L, m, n = opx.shape
    c = ax.shape[2]
    inside = np.empty((L, m, c, n), dtype=np.bool_)
    count = _cone_pass(opx, opy, rng, ax, ay, cosb, inside)
    if count == 0:
        return None
    hit = np.empty(count, dtype=np.intp)
    a, cross, r, half, t_enter = (np.empty(count) for _ in range(5))
    behind = np.empty(count, dtype=np.bool_)
    _hit_geometry(opx, opy, rng, ax, ay, D, rw, inside, hit, a, cross, r, half, t_enter,
                  behind)
    return hit, a, cross, r, half, t_enter, behind, inside
