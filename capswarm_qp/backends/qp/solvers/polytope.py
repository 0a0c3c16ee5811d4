"""The inscribed speed polytopes of the QP-only solvers, as program rows."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..program import Block, Program, stack_blocks


def polytope_block(prog: Program, directions: NDArray[np.float64], scale: float) -> Block:
    """Rows d_k . x_i <= scale vmax_i for every unit and facet direction ``(f, 3)``, and
    with rate limits d_k . (x_i - c_i) <= scale s_i (the inscribed polytope of each rate
    ball)."""
    n, f = prog.n, directions.shape[0]
    rr = np.repeat(np.arange(n * f), 3)
    cc = (3 * np.repeat(np.arange(n), f)[:, None] + np.arange(3)).reshape(-1)
    vals = np.tile(directions, (n, 1)).reshape(-1)
    speed = Block(rr, cc, vals, n * f, np.repeat(scale * prog.vmax, f))
    if prog.rate_center is None or prog.rate_radius is None:
        return speed
    offset = np.einsum("ka,na->nk", directions, prog.rate_center).reshape(-1)
    rate = Block(rr, cc, vals, n * f, np.repeat(scale * prog.rate_radius, f) + offset)
    return stack_blocks([speed, rate])
