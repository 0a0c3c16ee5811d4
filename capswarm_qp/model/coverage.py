"""Swarm coverage V(q) and its Jacobian: paper eq. (3), (4), (5).

Formulation document: ``formulations/capability_coverage.md``.

V_j = sum_i f(d_ij) and dV_j/dp_i = f'(d_ij) (p_i - o_j) / d_ij (ERRATA item 2: one ROW
of J per objective). At d_ij = 0 the direction is undefined; the gradient is set to 0
there (for M >= 2 it is 0 in the limit anyway).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .capability import capability


@dataclass(frozen=True)
class CoverageEval:
    """Coverage and its Jacobian at one configuration, plus reusable intermediates.

    ``V``, ``J`` and ``f`` are per task row: per objective here, per asked (objective,
    modality) pair from :meth:`capswarm_qp.model.modalities.ModalityModel.evaluate`
    (P rows); ``diff`` and ``dist`` are always per objective.

    Attributes:
        V: Coverage per task row, shape ``(m,)``.
        J: Jacobian, shape ``(m, n, 3)``; ``J[j, i, a] = dV_j / dp_i[a]`` [1/m].
        f: Per-unit capability at each task row, shape ``(m, n)``.
        diff: ``p_i - o_j``, shape ``(m_o, n, 3)`` [m] (per objective).
        dist: ``|p_i - o_j|``, shape ``(m_o, n)`` [m] (per objective).
    """

    V: NDArray[np.float64]
    J: NDArray[np.float64]
    f: NDArray[np.float64]
    diff: NDArray[np.float64]
    dist: NDArray[np.float64]


def evaluate_coverage(
    positions: NDArray[np.float64],
    objectives: NDArray[np.float64],
    G: NDArray[np.float64],
    A: NDArray[np.float64],
    k: NDArray[np.float64],
    M: float | NDArray[np.float64],
    tiled: NDArray[np.float64] | None = None,
) -> CoverageEval:
    """Evaluate V and J for unit positions ``(..., n, 3)`` and objective points
    ``(..., m, 3)``; leading axes are a batch of swarms (none for one swarm).

    Per-unit parameters are ``(n,)`` arrays, or ``(..., 1, n)`` for a batch, and ``M`` a
    number or ``(..., 1, 1)`` (see :func:`capswarm_qp.capability.capability`). Cost
    O(n m) per swarm; no array larger than ``(..., m, n, 3)`` is formed. ``tiled``: the
    objectives already broadcast to ``(..., m, n, 3)`` (contiguous; a batch's static
    copy, so that the subtraction runs in long inner loops), else None.
    """
    if tiled is None:
        tiled = objectives[..., :, None, :]
    diff = positions[..., None, :, :] - tiled
    dist = np.sqrt(np.einsum("...mna,...mna->...mn", diff, diff))
    f, df = capability(dist, G, A, k, M)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(dist > 0.0, df / dist, 0.0)
    J = diff * scale[..., None]
    V = f.sum(axis=-1)
    return CoverageEval(V=V, J=J, f=f, diff=diff, dist=dist)
