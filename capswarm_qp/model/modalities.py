"""Several capability modalities: the stacked coverage task of (objective, modality) pairs.

Formulation document: ``formulations/capability_coverage.md`` (section "Several
modalities").

A modality mu (a camera, a thermal imager, ...) has its own capability function (eq. 1, 2)
with per-unit parameters G_mu,i, A_mu,i, k_mu,i and an exponent M_mu; a unit that does
not carry mu contributes nothing to it (c_mu,i = 0). For every asked pair p = (j, mu):

    V_p = sum_i c_mu,i f_mu(d_ij; G_mu,i, A_mu,i, k_mu,i, M_mu)
    dV_p/dp_i = c_mu,i f_mu'(d_ij) (p_i - o_j) / d_ij          (exactly 0 when c_mu,i = 0)

The asked pairs are stacked into one task vector of length P (objective-major, modalities
in declaration order within an objective); the step sees J ``(P, 3n)`` and the task
``(P,)`` exactly like the single-modality ``(m, 3n)`` and ``(m,)``. With one implicit
modality carried by every unit (a file without ``[[modalities]]``) the pairs are the
objectives and the evaluation is :func:`~capswarm_qp.model.coverage.evaluate_coverage`
itself (bit-identical to the single-modality code path).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .capability import capability
from .coverage import CoverageEval, evaluate_coverage


@dataclass(frozen=True, eq=False)
class ModalityModel:
    """Per-(modality, unit) capability parameters and the asked (objective, modality) pairs.

    Attributes:
        G: Peak capability ``(K, n)`` [capability units]; only read where ``carries``.
        A: Tail decay ``(K, n)`` [1/m].
        k: Distance of peak capability ``(K, n)`` [m].
        M: Near-branch exponent per modality ``(K,)`` [-].
        carries: ``(K, n)`` mask: unit i carries modality mu.
        pair_objective: Objective index of each task row ``(P,)``.
        pair_modality: Modality index of each task row ``(P,)``.
        single: One implicit modality carried by every unit, pairs = objectives in order
            (the single-modality fast path).
    """

    G: NDArray[np.float64]
    A: NDArray[np.float64]
    k: NDArray[np.float64]
    M: NDArray[np.float64]
    carries: NDArray[np.bool_]
    pair_objective: NDArray[np.intp]
    pair_modality: NDArray[np.intp]
    single: bool = False

    @staticmethod
    def single_modality(G: NDArray[np.float64], A: NDArray[np.float64],
                        k: NDArray[np.float64], M: float, m: int) -> ModalityModel:
        """The implicit modality of a file without ``[[modalities]]``: per-unit ``(n,)``
        parameters, every unit carries it, one task row per objective (``m`` of them)."""
        return ModalityModel(
            G=G[None, :], A=A[None, :], k=k[None, :], M=np.array([float(M)]),
            carries=np.ones((1, G.shape[0]), dtype=bool),
            pair_objective=np.arange(m, dtype=np.intp),
            pair_modality=np.zeros(m, dtype=np.intp), single=True)

    @property
    def n_modalities(self) -> int:
        return int(self.G.shape[0])

    @property
    def n_pairs(self) -> int:
        """P, the task dimension."""
        return int(self.pair_objective.shape[0])

    def evaluate(self, positions: NDArray[np.float64], objectives: NDArray[np.float64]
                 ) -> CoverageEval:
        """V and J of the asked pairs at unit positions ``(n, 3)`` [m], objectives
        ``(m, 3)`` [m].

        Returns:
            A :class:`CoverageEval` whose ``V`` ``(P,)``, ``J`` ``(P, n, 3)`` and ``f``
            ``(P, n)`` are per task pair and whose ``diff`` ``(m, n, 3)`` and ``dist``
            ``(m, n)`` are per objective. Cost O(P n); the loop runs over the modalities
            only.
        """
        if self.single:
            return evaluate_coverage(positions, objectives, self.G[0], self.A[0], self.k[0],
                                     float(self.M[0]))
        diff = positions[None, :, :] - objectives[:, None, :]
        dist = np.sqrt(np.einsum("mna,mna->mn", diff, diff))
        n, P = positions.shape[0], self.n_pairs
        V = np.empty(P)
        J = np.empty((P, n, 3))
        f_all = np.empty((P, n))
        for mu, rows, objs in self._groups(objectives.shape[0]):
            # views when modality mu is asked at every objective (rows are then a stride)
            d = dist if objs is None else dist[objs]  # (p_mu, n)
            g = diff if objs is None else diff[objs]
            f, df = capability(d, self.G[mu], self.A[mu], self.k[mu], float(self.M[mu]))
            carry = self.carries[mu]
            if not carry.all():
                f = np.where(carry, f, 0.0)
                df = np.where(carry, df, 0.0)
            with np.errstate(divide="ignore", invalid="ignore"):
                scale = np.where(d > 0.0, df / d, 0.0)
            if isinstance(rows, slice):
                np.multiply(g, scale[:, :, None], out=J[rows])
            else:
                J[rows] = g * scale[:, :, None]
            f_all[rows] = f
            V[rows] = f.sum(axis=1)
        return CoverageEval(V=V, J=J, f=f_all, diff=diff, dist=dist)

    def _groups(self, m: int) -> list[tuple[int, slice | NDArray[np.intp],
                                            NDArray[np.intp] | None]]:
        """Per modality with asked pairs: its task rows (a slice when they are evenly
        spaced) and their objectives (None when they are all objectives in order)."""
        out: list[tuple[int, slice | NDArray[np.intp], NDArray[np.intp] | None]] = []
        for mu in range(self.n_modalities):
            rows = np.flatnonzero(self.pair_modality == mu)
            if rows.size == 0:
                continue
            objs = self.pair_objective[rows]
            all_objectives = rows.size == m and bool(np.all(objs == np.arange(m)))
            step = int(rows[1] - rows[0]) if rows.size > 1 else 1
            even = bool(np.all(np.diff(rows) == step))
            out.append((mu, slice(int(rows[0]), int(rows[-1]) + 1, step) if even else rows,
                        None if all_objectives else objs))
        return out

    def total_capability(self) -> NDArray[np.float64]:
        """Per task pair, the sum of G over the units that carry its modality ``(P,)``:
        the largest coverage the pair can reach (V saturates below it)."""
        G = np.where(self.carries, self.G, 0.0).sum(axis=1)
        return G[self.pair_modality]

    def grid(self, series: NDArray[np.float64], m: int) -> NDArray[np.float64]:
        """Spread per-pair values ``(..., P)`` onto an ``(..., m, K)`` grid of (objective,
        modality), NaN where the pair is not asked."""
        out = np.full(series.shape[:-1] + (m, self.n_modalities), np.nan)
        out[..., self.pair_objective, self.pair_modality] = series
        return out
