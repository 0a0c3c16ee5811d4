"""The fallback command when every solver failed: the paper's law, kept on the rows.

Formulation document: ``formulations/qp.md`` (section "Solvers and the fallback chain").

The pinv law knows nothing of the distance rows ``n . (qdot_i - qdot_j) >= b``. The
fallback scales it so that every row with ``b <= 0`` holds and no row with ``b > 0``
(a pair already inside d_safe) approaches: the rows ``n . x >= min(b, 0)``. Units linked
by rows (unit-unit rows join two units) form groups, the connected components of that
graph; each group g gets one scale ``s_g`` in [0, 1]. Within a group every row value
scales by the same ``s_g``, so a row that holds at s = 1 holds for every smaller scale
(``v >= b'`` with ``b' <= 0``: either ``v >= 0`` or ``s v >= v``), and a violated row
(``v < b' <= 0``) holds exactly for ``s <= b' / v``; the largest such scale is the
minimum over the group's violated rows. Scaling keeps every unit inside its speed limit.
Units in no row keep the pinv command.

What it guarantees, with the first-order barrier (gamma dt <= 1) and distances that are
convex in the positions (spheres, convex obstacles): a pair that starts at or beyond
d_safe ends the step at or beyond it, and a pair already inside does not get closer. It
does not push such a pair out (only a solver can). When the scaled command fails its own
check (a non-finite row value), zero velocity is sent: it meets every row ``n . x >= b'``
by construction (``b' <= 0``) and moves nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components

from ...geometry.distance import DistanceRows

#: A scale is shrunk by this relative amount so that rounding never leaves a row short.
_MARGIN = 1e-12


@dataclass
class RowFallback:
    """The command that keeps the rows.

    Attributes:
        qdot: ``(n, 3)`` [m/s].
        scaled: Units whose command was scaled down (s < 1).
        stopped: Whether the scaled command failed its check and zero was sent.
        unmet: Rows with b > 0 whose separation the command does not deliver.
        shortfall: The largest ``b - n . qdot`` over those rows [m/s].
    """

    qdot: NDArray[np.float64]
    scaled: int
    stopped: bool
    unmet: int
    shortfall: float


def keep_rows(qdot: NDArray[np.float64], rows: DistanceRows) -> RowFallback:
    """Scale ``qdot`` ``(n, 3)`` group by group onto the rows (see the module docstring)."""
    n = qdot.shape[0]
    if rows.count == 0:
        return RowFallback(qdot, 0, False, 0, 0.0)
    bound = np.minimum(rows.bound, 0.0)
    value = rows.values(qdot)
    short = value < bound
    out, scaled, stopped = qdot, 0, False
    if short.any():
        pairs = rows.j >= 0
        graph = sp.coo_matrix((np.ones(int(pairs.sum())), (rows.i[pairs], rows.j[pairs])),
                              shape=(n, n))
        _, group = connected_components(graph, directed=False)
        scale = np.ones(int(group.max()) + 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            limit = np.clip(bound[short] / value[short], 0.0, 1.0) * (1.0 - _MARGIN)
        np.minimum.at(scale, group[rows.i[short]], limit)
        s = scale[group]
        out = qdot * s[:, None]
        scaled = int((s < 1.0).sum())
    if not (np.all(np.isfinite(out)) and np.all(rows.values(out) >= bound)):
        out, stopped = np.zeros_like(qdot), True  # the last resort: meets every row
    left = np.maximum(rows.bound - rows.values(out), 0.0)
    unmet = (rows.bound > 0.0) & (left > 1e-9)
    return RowFallback(out, scaled, stopped, int(unmet.sum()),
                       float(left[unmet].max(initial=0.0)))
