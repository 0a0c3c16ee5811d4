"""The inscribed speed polytopes of the QP-only solvers, as program rows."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..program import Block, Program


def polytope_block(prog: Program, directions: NDArray[np.float64], scale: float) -> Block:
    """Rows d_k . x_i <= scale vmax_i for every unit and facet direction ``(f, 3)``."""
    n, f = prog.n, directions.shape[0]
    rr = np.repeat(np.arange(n * f), 3)
    cc = (3 * np.repeat(np.arange(n), f)[:, None] + np.arange(3)).reshape(-1)
    return Block(rr, cc, np.tile(directions, (n, 1)).reshape(-1), n * f,
                 np.repeat(scale * prog.vmax, f))
