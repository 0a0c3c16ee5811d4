"""Sparse program assembly: :class:`Block` (triplets), :class:`CscCache`, :class:`Program`.

Formulation document: ``formulations/qp.md`` (section "Variables and assembly").

A :class:`Program` is one optimisation problem over z = [x, e, s] (x = qdot, unit-major
3n; e = J x - task, m, where the task is a cost; s >= 0 slacks of the distance rows that
start inside d_safe):

    min 1/2 z' diag(p) z + q' z   s.t.  eq z = eq.rhs,  ineq z <= ineq.rhs,
                                        |x_i| <= vmax_i,  optionally |x_i - c_i| <= s_i
                                        (rate limits) and |R x - r0| <= r_max.

It keeps the structure it was built from (J, task, u, the distance rows), so that a
structure-exploiting solver (dual-newton) never pays for the sparse blocks, which are
assembled on first use and cached.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ...enums import ProgramKind
from ...geometry.distance import DistanceRows
from ..balls import VelocitySets


@dataclass
class Block:
    """A sparse matrix as triplets (rows, cols, vals) with ``nrows`` rows, and a
    right-hand side. The triplet order depends only on the problem's structure, so the
    CSC permutation can be cached between steps (see :class:`CscCache`)."""

    rows: NDArray[np.intp]
    cols: NDArray[np.intp]
    vals: NDArray[np.float64]
    nrows: int
    rhs: NDArray[np.float64]

    def matvec(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        out = np.bincount(self.rows, weights=self.vals * z[self.cols], minlength=self.nrows)
        return out.astype(np.float64, copy=False)

    def csc(self, ncols: int) -> sp.csc_matrix:
        return sp.csc_matrix((self.vals, (self.rows, self.cols)), shape=(self.nrows, ncols))

    @staticmethod
    def empty() -> Block:
        z = np.zeros(0, dtype=np.intp)
        return Block(z, z, np.zeros(0), 0, np.zeros(0))


def stack_blocks(blocks: list[Block]) -> Block:
    """The blocks one below the other."""
    offsets = np.cumsum([0] + [b.nrows for b in blocks[:-1]])
    return Block(np.concatenate([b.rows + o for b, o in zip(blocks, offsets, strict=True)]),
                 np.concatenate([b.cols for b in blocks]),
                 np.concatenate([b.vals for b in blocks]),
                 int(sum(b.nrows for b in blocks)), np.concatenate([b.rhs for b in blocks]))


def dense_block(M: NDArray[np.float64], col0: int = 0, sign: float = 1.0) -> Block:
    """A dense matrix ``(r, c)`` as a block over columns ``col0 .. col0 + c``."""
    r, c = M.shape
    return Block(np.repeat(np.arange(r), c), np.tile(np.arange(col0, col0 + c), r),
                 sign * M.ravel(), r, np.zeros(r))


class CscCache:
    """CSC arrays of a triplet pattern, computed once per pattern key."""

    def __init__(self) -> None:
        self._key: Any = None
        self._perm: NDArray[np.intp] | None = None
        self._indices: NDArray[np.int64] | None = None
        self._indptr: NDArray[np.int64] | None = None

    def csc(self, key: Any, blk: Block, ncols: int) -> tuple[sp.csc_matrix, bool]:
        """The CSC matrix of ``blk`` and whether its pattern equals the previous one."""
        same = key == self._key and self._perm is not None
        if not same:
            perm = np.lexsort((blk.rows, blk.cols))
            self._perm = perm
            self._indices = blk.rows[perm].astype(np.int64)
            self._indptr = np.concatenate(
                [[0], np.cumsum(np.bincount(blk.cols, minlength=ncols))]).astype(np.int64)
            self._key = key
        assert self._perm is not None
        data = blk.vals[self._perm]
        mat = sp.csc_matrix((data, self._indices, self._indptr), shape=(blk.nrows, ncols))
        return mat, same


@dataclass
class Program:
    """One solve (see the module docstring).

    Attributes:
        kind: Which program (:class:`~capswarm_qp.enums.ProgramKind`).
        J: Task Jacobian ``(m, 3n)`` [1/m]; task: right-hand side of J x (- e) = task
            ``(m,)`` [1/s]; u: secondary velocity, flat ``(3n,)`` [m/s].
        rows: The distance rows n . (x_i - x_j) >= bound - s.
        relax: Indices of the rows that cannot be met for sure (bound > floor: they get
            a slack each, at most bound - floor).
        x_hessian, track_u: The cost of x is x_hessian/2 |x|^2, minus 2 u . x when
            ``track_u`` (i.e. |x - u|^2 for x_hessian = 2).
        e_hessian: The cost of e is e_hessian/2 |e|^2.
        slack_hessian, slack_cost: The cost of each slack, slack_hessian/2 s^2 + slack_cost s.
        p, q: Diagonal of the Hessian and linear cost over z (built from the above on
            first use).
        vmax: Speed-ball radii ``(n,)`` [m/s].
        rate_center, rate_radius: The rate balls |x_i - c_i| <= s_i (None: no rate limit).
        weight: w of the weighted formulation (None otherwise).
        R, r0, r_max: The stage-2 residual bound |R x - r0| <= r_max (None: absent).
        after_stage1: Strict stage 2 run on the best-residual set found by stage 1.
        key: Structure of the program; equal keys mean equal sparsity patterns.
    """

    kind: ProgramKind
    J: NDArray[np.float64]
    task: NDArray[np.float64]
    u: NDArray[np.float64]
    rows: DistanceRows
    relax: NDArray[np.intp]
    ne: int
    x_hessian: float
    track_u: bool
    e_hessian: float
    slack_hessian: float
    slack_cost: float
    vmax: NDArray[np.float64]
    rate_center: NDArray[np.float64] | None = None
    rate_radius: NDArray[np.float64] | None = None
    weight: float | None = None
    R: NDArray[np.float64] | None = None
    r0: NDArray[np.float64] | None = None
    r_max: float = 0.0
    after_stage1: bool = False
    key: tuple[Any, ...] = field(default=())

    @property
    def sets(self) -> VelocitySets:
        """The per-unit velocity sets (speed balls, with the rate balls when present)."""
        return VelocitySets(self.vmax, self.rate_center, self.rate_radius)

    @property
    def n(self) -> int:
        return int(self.vmax.shape[0])

    @property
    def nx(self) -> int:
        return 3 * self.n

    @property
    def ns(self) -> int:
        return int(self.relax.size)

    @property
    def nz(self) -> int:
        return self.nx + self.ne + self.ns

    @cached_property
    def p(self) -> NDArray[np.float64]:
        """Diagonal of the Hessian over z ``(nz,)``."""
        nx, ne = self.nx, self.ne
        p = np.empty(self.nz)
        p[:nx] = self.x_hessian
        p[nx:nx + ne] = self.e_hessian
        p[nx + ne:] = self.slack_hessian
        return p

    @cached_property
    def q(self) -> NDArray[np.float64]:
        """Linear cost over z ``(nz,)``."""
        nx, ne = self.nx, self.ne
        q = np.zeros(self.nz)
        if self.track_u:
            q[:nx] = -2.0 * self.u
        q[nx + ne:] = self.slack_cost
        return q

    @cached_property
    def eq(self) -> Block:
        """J x (- e) = task; empty when the residual bound replaces it."""
        if self.R is not None:
            return Block.empty()
        m, nx = self.J.shape[0], self.nx
        eq = dense_block(self.J)
        if self.ne:
            eq.rows = np.concatenate([eq.rows, np.arange(m)])
            eq.cols = np.concatenate([eq.cols, nx + np.arange(m)])
            eq.vals = np.concatenate([eq.vals, -np.ones(m)])
        eq.rhs = self.task.astype(float).copy()
        return eq

    @cached_property
    def ineq(self) -> Block:
        """Distance rows -n . (x_i - x_j) - s <= -bound and 0 <= s <= bound - floor
        (relaxed rows only: the slack never relaxes a row below its floor, what standing
        still or keeping the previous command achieves)."""
        rows, relax, nx, ne, ns = self.rows, self.relax, self.nx, self.ne, self.ns
        parts: list[Block] = []
        k = rows.count
        if k:
            ri = np.repeat(np.arange(k), 3)
            ci = (3 * rows.i[:, None] + np.arange(3)).reshape(-1)
            vi = -rows.normal.reshape(-1)
            has_j = np.flatnonzero(rows.j >= 0)
            rj = np.repeat(has_j, 3)
            cj = (3 * rows.j[has_j][:, None] + np.arange(3)).reshape(-1)
            vj = rows.normal[has_j].reshape(-1)
            parts.append(Block(np.concatenate([ri, rj, relax]),
                               np.concatenate([ci, cj, nx + ne + np.arange(ns)]),
                               np.concatenate([vi, vj, -np.ones(ns)]), k, -rows.bound))
        if ns:
            cs = nx + ne + np.arange(ns)
            parts.append(Block(np.arange(ns), cs, -np.ones(ns), ns, np.zeros(ns)))
            parts.append(Block(np.arange(ns), cs, np.ones(ns), ns,
                               rows.bound[relax] - rows.floors[relax]))
        return stack_blocks(parts) if parts else Block.empty()
