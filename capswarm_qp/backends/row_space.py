"""Row-space linear algebra of J without any 3n x 3n matrix.

Formulation document: ``formulations/pinv.md`` (section "Rank loss"); used by both
backends (the pinv law, avoidance promotion, the qp closed-form shortcut).

J^+ = J^T (J J^T)^+ is applied through the m x m matrix J J^T:
- its inverse from a Cholesky factor when J J^T is safely positive definite (the paper's
  J^T (J J^T)^-1), and
- otherwise (m > 3n, degenerate geometry, all units far away) an eigen-decomposition of
  J J^T truncated at ``rcond * lambda_max``: the exact Moore-Penrose pseudoinverse of the
  numerically rank-deficient J (equivalent to a truncated SVD of J).
The null-space projector is applied as ``N v = v - J^+ (J v)``.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..jit import arg, jit


def gram_inverse(gram: NDArray[np.float64], rcond: float
                 ) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.intp]]:
    """(J J^T)^+ of a stack of Gram matrices ``(B, m, m)``, each decided on its own: the
    inverse from the Cholesky factor where it is safely positive definite (squared
    smallest pivot above ``1e3 * rcond * trace``; compiled, :func:`_cholesky_inverse`),
    else the eigen-decomposition truncated at ``rcond * lambda_max`` (zero for a zero or
    non-finite Gram matrix).

    Returns:
        ``(inverse (B, m, m), cholesky (B,), rank (B,))``.
    """
    count, m = gram.shape[0], gram.shape[-1]
    inv = np.zeros((count, m, m))
    chol = np.zeros(count, dtype=bool)
    rank = np.zeros(count, dtype=np.intp)
    if m == 0 or count == 0:
        return inv, chol, rank
    gram = arg(gram)
    usable = np.zeros(count, dtype=bool)
    # (float: an int rcond, e.g. rcond = 0, would compile a second variant, seconds)
    _cholesky_inverse(gram, float(rcond), inv, chol, usable)
    rank[chol] = m
    rest = np.flatnonzero(usable & ~chol)
    if rest.size:
        w, U = np.linalg.eigh(gram[rest])
        keep = w > rcond * w.max(axis=-1, keepdims=True)
        # dropped directions are divided by inf: exact zeros
        inv[rest] = (U / np.where(keep, w, np.inf)[:, None, :]) @ np.swapaxes(U, -1, -2)
        rank[rest] = keep.sum(axis=-1)
    return inv, chol, rank


@jit
def _cholesky_inverse(gram: NDArray[np.float64], rcond: float, inv: NDArray[np.float64],
                      chol: NDArray[np.bool_], usable: NDArray[np.bool_]) -> None:
    """Per Gram matrix: ``usable`` where its trace is finite and > 0; where its Cholesky
    factor L exists and its squared smallest pivot exceeds ``1e3 * rcond * trace``,
    ``inv`` = L^-T L^-1 and ``chol`` True (the others are left to the caller)."""
    m = gram.shape[1]
    L = np.empty((m, m))
    Li = np.empty((m, m))
    for b in range(gram.shape[0]):
        G = gram[b]
        scale = 0.0
        for i in range(m):
            scale += G[i, i]
        if not (scale > 0.0 and scale < np.inf):
            continue
        usable[b] = True
        ok = True
        pivot = np.inf
        L[:, :] = 0.0
        for j in range(m):
            acc = G[j, j]
            for q in range(j):
                acc -= L[j, q] * L[j, q]
            if not acc > 0.0:
                ok = False
                break
            L[j, j] = np.sqrt(acc)
            pivot = min(pivot, L[j, j])
            for i in range(j + 1, m):
                acc = G[i, j]
                for q in range(j):
                    acc -= L[i, q] * L[j, q]
                L[i, j] = acc / L[j, j]
        if not ok or not pivot * pivot > rcond * scale * 1e3:
            continue
        # L^-1 (lower triangular, well conditioned by the test above)
        Li[:, :] = 0.0
        for j in range(m):
            Li[j, j] = 1.0 / L[j, j]
            for i in range(j + 1, m):
                acc = 0.0
                for q in range(j, i):
                    acc -= L[i, q] * Li[q, j]
                Li[i, j] = acc / L[i, i]
        for i in range(m):
            for j in range(i + 1):
                acc = 0.0
                for q in range(i, m):
                    acc += Li[q, i] * Li[q, j]
                inv[b, i, j] = acc
                inv[b, j, i] = acc
        chol[b] = True


class RowSpace:
    """Factorisation of J J^T for applying J^+ and the null-space projector.

    When J J^T is safely positive definite (Cholesky succeeds and the squared smallest
    pivot exceeds ``1e3 * rcond * trace``) its inverse is formed once from the Cholesky
    factor: an m x m matrix, so that each later application costs three matrix-vector
    products and no solver call (the speed-correction loop applies the projector up to
    hundreds of times per step). Otherwise the truncated eigen-decomposition is used.

    ``J`` is ``(m, 3n)`` for one swarm or ``(B, m, 3n)`` for a batch (each swarm's
    inverse decided on its own by :func:`gram_inverse`); vectors then carry the same
    leading axis.

    Attributes:
        method: ``"cholesky"`` or ``"truncated"`` (one swarm); ``cholesky``: per swarm.
        rank: Numerical rank used (an int for one swarm, ``(B,)`` for a batch).
    """

    def __init__(self, J: NDArray[np.float64], rcond: float = 1e-12) -> None:
        self.J = J
        self.batched = J.ndim == 3
        stack = J if self.batched else J[None]
        gram = stack @ np.swapaxes(stack, -1, -2)
        inv, chol, rank = gram_inverse(gram, rcond)
        self.cholesky = chol
        self._inv = inv if self.batched else inv[0]
        self._JT = np.swapaxes(J, -1, -2)
        self.ranks = rank
        self.rank: Any = rank if self.batched else int(rank[0])
        self.method = "cholesky" if bool(chol.all()) else "truncated"

    def replaced(self, index: NDArray[np.intp], other: RowSpace) -> RowSpace:
        """A batch's row space with the swarms ``index`` taken from ``other`` (a batch of
        ``len(index)``)."""
        out = copy.copy(self)
        out.J = self.J.copy()
        out.J[index] = other.J
        out._JT = np.swapaxes(out.J, -1, -2)
        out._inv = self._inv.copy()
        out._inv[index] = other._inv
        return out

    def stacked(self) -> RowSpace:
        """This row space as a batch (of one, for a single swarm's)."""
        if self.batched:
            return self
        out = copy.copy(self)
        out.J, out._JT, out._inv = self.J[None], self._JT[None], self._inv[None]
        out.batched, out.rank = True, self.ranks
        return out

    def take(self, index: NDArray[np.intp]) -> RowSpace:
        """The swarms ``index`` of a batch's row space (a batch of ``len(index)``)."""
        out = copy.copy(self)
        out.J, out._JT, out._inv = self.J[index], self._JT[index], self._inv[index]
        out.cholesky, out.ranks = self.cholesky[index], self.ranks[index]
        out.rank = out.ranks
        return out

    def solve(self, b: NDArray[np.float64],
              index: NDArray[np.intp] | None = None) -> NDArray[np.float64]:
        """(J J^T)^+ b for b of shape ``(m,)`` or ``(m, k)`` (a batch: ``(B, m, k)``, or
        the swarms ``index`` only)."""
        inv = self._inv if index is None else self._inv[index]
        return inv @ b

    def pinv(self, b: NDArray[np.float64],
             index: NDArray[np.intp] | None = None) -> NDArray[np.float64]:
        """J^+ b: from task space ``(m,)`` to a flat velocity ``(3n,)`` (a batch:
        ``(B, m)`` to ``(B, 3n)``, or the swarms ``index`` only)."""
        if not self.batched:
            return self.J.T @ (self._inv @ b)
        if index is None:
            return (self._JT @ (self._inv @ b[..., None]))[..., 0]
        return (self._JT[index] @ (self._inv[index] @ b[..., None]))[..., 0]

    def project(self, v: NDArray[np.float64],
                index: NDArray[np.intp] | None = None) -> NDArray[np.float64]:
        """Null-space projection ``N v = v - J^+ (J v)`` of a flat ``(3n,)`` vector (a
        batch: ``(B, 3n)``, or the swarms ``index`` only)."""
        if not self.batched:
            return v - self.J.T @ (self._inv @ (self.J @ v))
        if index is None:
            J, JT, inv = self.J, self._JT, self._inv
        else:
            J, JT, inv = self.J[index], self._JT[index], self._inv[index]
        return v - (JT @ (inv @ (J @ v[..., None])))[..., 0]
