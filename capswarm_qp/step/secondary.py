"""The secondary velocity from the fields (shared by the single and the batched step).

    u = K_N (v_r + v_c + v_o + v_LOS)                    [m/s]   (law = "paper", eq. 9)
    u = K_R (v_r + v_c + v_o) + clip_i(K_N v_LOS)        [m/s]   (law = "smooth")

clip_i: each unit's shadow push radially clipped to its speed limit (no unit can fly it
faster anyway). Leading axes broadcast: a batch passes ``(B, n, 3)`` fields with gains
``(B, 1, 1)`` and speed limits ``(B, n)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Gain = float | NDArray[np.float64]


def secondary_velocity(v_avoid: NDArray[np.float64], v_other: NDArray[np.float64] | None,
                       paper_sum: bool, K_N: Gain, K_R: Gain,
                       clip_to: NDArray[np.float64] | None
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(u_avoid, u)`` [m/s], shapes of ``v_avoid`` (``(..., n, 3)``): the avoidance part
    and the whole secondary velocity; ``clip_to`` the speed limits ``(..., n)`` [m/s] of
    the smooth law's shadow clip (None: no clip)."""
    if paper_sum:
        u_avoid = K_N * v_avoid
        return u_avoid, K_N * (v_avoid if v_other is None else v_avoid + v_other)
    u_avoid = K_R * v_avoid
    if v_other is None:
        return u_avoid, u_avoid
    push = K_N * v_other
    if clip_to is not None:
        norm = np.sqrt(np.einsum("...na,...na->...n", push, push))
        scale: NDArray[np.float64] = clip_to / np.maximum(norm, clip_to)
        push = push * scale[..., None]
    return u_avoid, u_avoid + push


def ordered_sum(terms: list[tuple[int, NDArray[np.float64]]]) -> NDArray[np.float64]:
    """Fields ``(order, v)`` summed left to right by ascending order (a stable sort: the
    given order among equals), as the single step's loop over the fields sums them."""
    terms = sorted(terms, key=lambda t: t[0])
    out = terms[0][1]
    for _, v in terms[1:]:
        out = out + v
    return out
