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

import math

import numpy as np
from numpy.typing import NDArray


class RowSpace:
    """Factorisation of J J^T for applying J^+ and the null-space projector.

    When J J^T is safely positive definite (Cholesky succeeds and the squared smallest
    pivot exceeds ``1e3 * rcond * trace``) its inverse is formed once from the Cholesky
    factor: an m x m matrix, so that each later application costs three matrix-vector
    products and no solver call (the speed-correction loop applies the projector up to
    hundreds of times per step). Otherwise the truncated eigen-decomposition is used.

    Attributes:
        method: ``"cholesky"`` or ``"truncated"``.
        rank: Numerical rank used.
    """

    def __init__(self, J: NDArray[np.float64], rcond: float = 1e-12) -> None:
        self.J = J
        m = J.shape[0]
        gram = J @ J.T
        scale = float(gram.trace()) if m else 0.0
        self._inv: NDArray[np.float64] | None = None
        finite = math.isfinite(scale)
        if m and scale > 0.0 and finite:
            try:
                L = np.linalg.cholesky(gram)
                if float(np.abs(L.diagonal()).min()) ** 2 > rcond * scale * 1e3:
                    Linv = np.linalg.inv(L)  # triangular, well conditioned (checked above)
                    self._inv = Linv.T @ Linv
            except np.linalg.LinAlgError:
                pass
        if self._inv is not None:
            self.method, self.rank = "cholesky", m
            return
        self.method = "truncated"
        if m == 0 or not (scale > 0.0 and finite):
            self._inv, self.rank = np.zeros((m, m)), 0
            return
        w, U = np.linalg.eigh(gram)
        keep = w > rcond * w.max()
        Uk = U[:, keep]
        self._inv = (Uk / w[keep]) @ Uk.T
        self.rank = int(keep.sum())

    def solve(self, b: NDArray[np.float64]) -> NDArray[np.float64]:
        """(J J^T)^+ b for b of shape ``(m,)`` or ``(m, k)``."""
        assert self._inv is not None
        return self._inv @ b

    def pinv(self, b: NDArray[np.float64]) -> NDArray[np.float64]:
        """J^+ b: from task space ``(m,)`` to a flat velocity ``(3n,)``."""
        return self.J.T @ (self._inv @ b)  # type: ignore[operator]

    def project(self, v: NDArray[np.float64]) -> NDArray[np.float64]:
        """Null-space projection ``N v = v - J^+ (J v)`` of a flat ``(3n,)`` vector."""
        return v - self.J.T @ (self._inv @ (self.J @ v))  # type: ignore[operator]
