"""Direct tests of the building blocks: speed sets, row-space algebra, program assembly,
atomic writes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import HalfspaceIntersection

from capswarm_qp.atomic import write_atomic
from capswarm_qp.backends.qp.assembly import stage1_program, stage2_program
from capswarm_qp.backends.qp.program import Block, CscCache, dense_block, stack_blocks
from capswarm_qp.backends.qp.speed_sets import polyhedral_directions, worst_case_speed_loss
from capswarm_qp.backends.row_space import RowSpace
from capswarm_qp.errors import OptionError
from capswarm_qp.settings import QPOptions
from capswarm_qp.testing import dense_start


@pytest.mark.parametrize("facets", [6, 14, 26, 32, 64])
def test_inscribed_polytope_never_exceeds_the_ball(facets: int) -> None:
    D, s = polyhedral_directions(facets)
    # the polytope's vertices, from an independent half-space intersection
    hs = HalfspaceIntersection(np.column_stack([D, -s * np.ones(facets)]), np.zeros(3))
    radii = np.linalg.norm(hs.intersections, axis=1)
    assert radii.max() <= 1.0 + 1e-12  # never outside the unit ball
    assert radii.max() >= 1.0 - 1e-9  # and touching it: the scale is the largest possible
    # the worst speed loss is at a facet centre: 1 - s
    assert worst_case_speed_loss(facets) == pytest.approx(1.0 - s)
    assert np.linalg.norm(D, axis=1) == pytest.approx(np.ones(facets))


def test_polytope_refuses_too_few_facets() -> None:
    with pytest.raises(OptionError, match="at least 6"):
        polyhedral_directions(4)


@pytest.mark.parametrize(("m", "n"), [(1, 1), (3, 4), (5, 40)])
def test_row_space_equals_the_dense_pseudoinverse(rng: np.random.Generator, m: int,
                                                  n: int) -> None:
    J = rng.normal(size=(m, 3 * n))
    rs = RowSpace(J)
    assert rs.method == "cholesky" and rs.rank == m
    b, v = rng.normal(size=m), rng.normal(size=3 * n)
    Jp = np.linalg.pinv(J)
    np.testing.assert_allclose(rs.pinv(b), Jp @ b, atol=1e-12)
    Nv = rs.project(v)
    np.testing.assert_allclose(Nv, v - Jp @ (J @ v), atol=1e-12)
    np.testing.assert_allclose(J @ Nv, 0.0, atol=1e-12)  # in the null space
    np.testing.assert_allclose(rs.project(Nv), Nv, atol=1e-12)  # idempotent


def test_row_space_truncates_a_rank_deficient_jacobian(rng: np.random.Generator) -> None:
    A = rng.normal(size=(2, 12))
    J = np.vstack([A, A[0] + A[1], 2 * A[0]])  # rank 2 of 4 rows
    rs = RowSpace(J)
    assert rs.method == "truncated" and rs.rank == 2
    b = rng.normal(size=4)
    np.testing.assert_allclose(rs.pinv(b), np.linalg.pinv(J, rcond=1e-10) @ b, atol=1e-10)
    zero = RowSpace(np.zeros((2, 6)))
    assert zero.rank == 0 and np.all(zero.pinv(np.ones(2)) == 0.0)


def test_gram_inverse_decides_each_matrix_on_its_own(rng: np.random.Generator) -> None:
    """A stack of Gram matrices of every kind: well conditioned (the compiled Cholesky
    inverse, against numpy's inverse), nearly singular (the pivot test sends it to the
    truncated eigen-decomposition), rank deficient, zero, non-finite."""
    from capswarm_qp.backends.row_space import gram_inverse
    m = 4
    J = rng.normal(size=(60, m, 9))
    J[10:20, 3] = J[10:20, 0] + 1e-9 * rng.normal(size=(10, 9))  # pivot ~1e-9
    J[20:30, 2] = J[20:30, 0] - J[20:30, 1]  # rank 3
    J[30:33] = 0.0
    J[33, 0, 0] = np.inf
    J[34, 1, 1] = np.nan
    # near-singular across the pivot test's threshold (squared pivot ~ 1e3 rcond trace
    # at a spread ~6e-5): both sides of it, and matrices that a rule without the factor
    # 1e3 (threshold at ~2e-6) would decide the other way
    spread = np.logspace(-7, -2, 25)
    J[35:60, 3] = J[35:60, 0] + spread[:, None] * rng.normal(size=(25, 9))
    gram = J @ np.swapaxes(J, 1, 2)
    with np.errstate(invalid="ignore"):
        inv, chol, rank = gram_inverse(gram.copy(), 1e-12)
    # the rule, from numpy's factor
    expect = np.zeros(60, dtype=bool)
    for b in range(60):
        tr = np.trace(gram[b])
        if np.isfinite(tr) and tr > 0:
            try:
                L = np.linalg.cholesky(gram[b])
            except np.linalg.LinAlgError:
                continue
            expect[b] = np.diag(L).min() ** 2 > 1e-12 * tr * 1e3
    np.testing.assert_array_equal(chol, expect)
    assert chol[:10].all() and not chol[10:35].any()
    assert chol[35:60].any() and not chol[35:60].all()
    np.testing.assert_allclose(inv[:10], np.linalg.inv(gram[:10]), rtol=1e-10, atol=1e-12)
    for b in np.flatnonzero(chol[35:60]) + 35:  # near the threshold: to eps cond(G)
        ref = np.linalg.inv(gram[b])
        err = np.abs(inv[b] - ref).max() / np.abs(ref).max()
        assert err <= 1e-14 * np.linalg.cond(gram[b]), (b, err, np.linalg.cond(gram[b]))
    np.testing.assert_array_equal(rank[chol], m)
    np.testing.assert_array_equal(rank[20:30], 3)
    np.testing.assert_array_equal(rank[30:35], 0)
    np.testing.assert_array_equal(inv[30:35], 0.0)
    for b in range(20, 30):  # the truncated pseudoinverse
        np.testing.assert_allclose(inv[b], np.linalg.pinv(gram[b], rcond=1e-12, hermitian=True),
                                   rtol=1e-8, atol=1e-10)


def test_gram_inverse_compiles_one_variant() -> None:
    """An int rcond (rcond = 0) or a read-only or Fortran-ordered stack reach the one
    compiled variant of the Cholesky inverse (an int rcond had compiled a second)."""
    from capswarm_qp.backends.row_space import _cholesky_inverse, gram_inverse
    gram = np.asfortranarray(np.stack([np.eye(3) * 4.0, np.ones((3, 3))]))
    gram.flags.writeable = False
    for rcond in (1e-12, 0, np.float64(1e-9)):
        inv, chol, _ = gram_inverse(gram, rcond)
        np.testing.assert_array_equal(chol, [True, False])
        np.testing.assert_array_equal(inv[0], np.eye(3) * 0.25)
    assert len(_cholesky_inverse.signatures) == 1

def test_block_matvec_stack_and_csc_cache(rng: np.random.Generator) -> None:
    M1, M2 = rng.normal(size=(3, 5)), rng.normal(size=(2, 4))
    b = stack_blocks([dense_block(M1), dense_block(M2, col0=1, sign=-1.0)])
    dense = np.zeros((5, 5))
    dense[:3] = M1
    dense[3:, 1:] = -M2
    z = rng.normal(size=5)
    np.testing.assert_allclose(b.matvec(z), dense @ z, atol=1e-14)
    np.testing.assert_allclose(b.csc(5).toarray(), dense)
    cache = CscCache()
    a1, same1 = cache.csc("k", b, 5)
    b.vals = b.vals * 2.0  # new values, same pattern
    a2, same2 = cache.csc("k", b, 5)
    assert not same1 and same2
    np.testing.assert_allclose(a2.toarray(), 2.0 * dense)
    np.testing.assert_array_equal(a1.indices, a2.indices)
    assert Block.empty().nrows == 0


def test_program_blocks_equal_a_dense_assembly() -> None:
    sc = dense_start()
    from capswarm_qp.step import StepBuilder

    prob = StepBuilder(sc, distance_rows=True).build(sc.initial_positions, 0.0)
    rows = prob.rows
    assert rows is not None and rows.count > 0
    rows.bound[:2] = np.abs(rows.bound[:2]) + 0.01  # two rows inside d_safe: slacks
    opts = QPOptions()
    for prog in (stage2_program(prob, rows, opts), stage1_program(prob, rows, opts)):
        nx, ne, ns = prog.nx, prog.ne, prog.ns
        assert ns == 2 and prog.nz == nx + ne + ns
        E = prog.eq.csc(prog.nz).toarray()
        np.testing.assert_array_equal(E[:, :nx], prob.J)
        if ne:
            np.testing.assert_array_equal(E[:, nx:nx + ne], -np.eye(ne))
        G = prog.ineq.csc(prog.nz).toarray()
        assert G.shape[0] == rows.count + 2 * ns
        x = np.random.default_rng(1).normal(size=(prob.n, 3))
        z = np.concatenate([x.reshape(-1), np.zeros(ne + ns)])
        # row k: -n . (x_i - x_j) <= -bound  <=>  rows.values(x) >= bound
        np.testing.assert_allclose(G[: rows.count] @ z, -rows.values(x), atol=1e-12)
        np.testing.assert_array_equal(prog.ineq.rhs[: rows.count], -rows.bound)


def test_atomic_write_keeps_the_old_file_on_failure(tmp_path: Path) -> None:
    path = tmp_path / "f.txt"
    write_atomic(path, lambda fh: fh.write("old"), binary=False)

    def broken(fh: object) -> None:
        fh.write("half")  # type: ignore[attr-defined]
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        write_atomic(path, broken, binary=False)
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.txt"]  # no temporary left


def test_residuals_from_the_structure_equal_the_sparse_blocks(rng: np.random.Generator
                                                              ) -> None:
    from capswarm_qp.backends.qp.residuals import measure
    from capswarm_qp.step import StepBuilder

    sc = dense_start()
    prob = StepBuilder(sc, distance_rows=True).build(sc.initial_positions, 0.0)
    rows = prob.rows
    assert rows is not None
    rows.bound[:3] = np.abs(rows.bound[:3]) + 0.01
    for prog in (stage2_program(prob, rows, QPOptions()),
                 stage1_program(prob, rows, QPOptions())):
        for _ in range(5):
            z = rng.normal(size=prog.nz)
            res = measure(prog, z)
            eq = float(np.abs(prog.eq.matvec(z) - prog.eq.rhs).max())
            ineq = float(np.max(prog.ineq.matvec(z) - prog.ineq.rhs, initial=0.0))
            assert res.equality == pytest.approx(eq, rel=1e-12, abs=1e-12)
            assert res.rows == pytest.approx(ineq, rel=1e-12, abs=1e-12)
