"""Row-space linear algebra of J without any 3n x 3n matrix.

Formulation document: ``formulations/pinv.md`` (section "Rank loss").

J^+ = J^T (J J^T)^+ is applied through a factor of the m x m matrix J J^T:
- Cholesky when J J^T is safely positive definite (the paper's J^T (J J^T)^-1), and
- otherwise (m > 3n, degenerate geometry, all units far away) an eigen-decomposition of
  J J^T truncated at ``rcond * lambda_max``: the exact Moore-Penrose pseudoinverse of the
  numerically rank-deficient J (equivalent to a truncated SVD of J).
The null-space projector is applied as ``N v = v - J^+ (J v)``.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
from numpy.typing import NDArray


class RowSpace:
    """Factorisation of J J^T for applying J^+ and the null-space projector.

    Attributes:
        method: ``"cholesky"`` or ``"truncated"``.
        rank: Numerical rank used.
    """

    def __init__(self, J: NDArray[np.float64], rcond: float = 1e-12) -> None:
        self.J = J
        m = J.shape[0]
        gram = J @ J.T
        scale = float(np.trace(gram))
        self._chol = None
        self._U: NDArray[np.float64] | None = None
        self._w: NDArray[np.float64] | None = None
        if m and scale > 0.0 and np.isfinite(scale):
            try:
                c, low = scipy.linalg.cho_factor(gram, check_finite=False)
                diag = np.abs(np.diag(c))
                if diag.min() ** 2 > rcond * scale * 1e3:
                    self._chol = (c, low)
            except np.linalg.LinAlgError:
                pass
        if self._chol is not None:
            self.method, self.rank = "cholesky", m
            return
        self.method = "truncated"
        if m == 0 or not (scale > 0.0 and np.isfinite(scale)):
            self._U, self._w, self.rank = np.zeros((m, 0)), np.zeros(0), 0
            return
        w, U = np.linalg.eigh(gram)
        keep = w > rcond * w.max()
        self._U, self._w = U[:, keep], w[keep]
        self.rank = int(keep.sum())

    def solve(self, b: NDArray[np.float64]) -> NDArray[np.float64]:
        """(J J^T)^+ b for b of shape ``(m,)`` or ``(m, k)``."""
        if self._chol is not None:
            return scipy.linalg.cho_solve(self._chol, b, check_finite=False)
        assert self._U is not None and self._w is not None
        coef = self._U.T @ b
        coef = coef / (self._w if coef.ndim == 1 else self._w[:, None])
        return self._U @ coef

    def pinv(self, b: NDArray[np.float64]) -> NDArray[np.float64]:
        """J^+ b: from task space ``(m,)`` to a flat velocity ``(3n,)``."""
        return self.J.T @ self.solve(b)

    def project(self, v: NDArray[np.float64]) -> NDArray[np.float64]:
        """Null-space projection ``N v = v - J^+ (J v)`` of a flat ``(3n,)`` vector."""
        return v - self.pinv(self.J @ v)
