"""Capability function (eq. 1, 5) and coverage Jacobian against independent references."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

import capswarm_qp as cq
from capswarm_qp.model.capability import capability
from capswarm_qp.model.coverage import evaluate_coverage


def test_jacobian_matches_central_differences(rng: np.random.Generator) -> None:
    worst = 0.0
    for _ in range(120):
        n, m = int(rng.integers(1, 7)), int(rng.integers(1, 5))
        P = rng.uniform(-3, 3, (n, 3))
        O = rng.uniform(-3, 3, (m, 3))
        G = rng.uniform(0.5, 2.0, n)
        A = rng.uniform(0.1, 1.0, n)
        k = rng.uniform(0.5, 2.0, n)
        M = float(rng.choice([2, 3, 4]))
        J = evaluate_coverage(P, O, G, A, k, M).J
        h = 1e-6
        fd = np.zeros_like(J)
        for i in range(n):
            for a in range(3):
                Pp, Pm = P.copy(), P.copy()
                Pp[i, a] += h
                Pm[i, a] -= h
                fd[:, i, a] = (evaluate_coverage(Pp, O, G, A, k, M).V
                               - evaluate_coverage(Pm, O, G, A, k, M).V) / (2 * h)
        worst = max(worst, float(np.abs(J - fd).max()))
    assert worst <= 1e-6


@pytest.mark.parametrize("M", [1.0, 2.0, 3.0, 4.0])
def test_peak_and_continuity_at_k(M: float) -> None:
    G, A, k = 1.7, 0.4, 1.3
    eps = 1e-9
    f, df = capability(np.array([k - eps, k, k + eps]), G, A, k, M)
    np.testing.assert_allclose(f, G, rtol=0, atol=1e-8)  # peak value G at d = k
    np.testing.assert_allclose(df, 0.0, atol=1e-7)  # C^1: both branch slopes vanish at k


def test_closed_form_values() -> None:
    # d < k: G sin^M(pi/2 d/k); d >= k: G sin(pi/2 exp(A (k - d)))
    f, _ = capability(np.array([0.5, 3.0]), 2.0, 0.3, 1.0, 3.0)
    assert f[0] == pytest.approx(2.0 * np.sin(np.pi / 4) ** 3, rel=1e-14)
    assert f[1] == pytest.approx(2.0 * np.sin(np.pi / 2 * np.exp(0.3 * (1.0 - 3.0))), rel=1e-14)


def test_chain_rule_factor_for_k_not_one() -> None:
    # ERRATA item 2: the near-branch derivative carries pi/(2k); check against the
    # derivative of the closed form by differences in d.
    G, A, k, M = 1.0, 0.3, 2.5, 2.0
    d = np.linspace(0.1, 2.4, 9)
    _, df = capability(d, G, A, k, M)
    h = 1e-6
    fd = (capability(d + h, G, A, k, M)[0] - capability(d - h, G, A, k, M)[0]) / (2 * h)
    np.testing.assert_allclose(df, fd, rtol=1e-6, atol=1e-9)


def test_unit_at_objective_has_zero_value_and_gradient() -> None:
    P = np.array([[1.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    O = np.array([[1.0, 0.0, 0.0]])
    ev = evaluate_coverage(P, O, np.ones(2), np.full(2, 0.3), np.ones(2), 2.0)
    assert ev.f[0, 0] == 0.0
    assert np.all(ev.J[0, 0] == 0.0)
    assert np.all(np.isfinite(ev.J))


def test_paper_stacked_state_reading(example: Callable[[str], cq.Scenario]) -> None:
    # q = [1 2 3 4 4 5 6 7 1 2 3 4]^T is [x..., y..., z...]: unit i at (i, i+3, i).
    q = np.array([1, 2, 3, 4, 4, 5, 6, 7, 1, 2, 3, 4], dtype=float)
    sc = example("example_1")
    np.testing.assert_array_equal(sc.initial_positions, q.reshape(3, 4).T)


@pytest.mark.parametrize("exponent", ["one", "per_swarm"])
def test_batched_coverage_equals_each_swarm_bit_for_bit(rng: np.random.Generator,
                                                        exponent: str) -> None:
    """A batch large enough for the gathered near branch gives every swarm the values of
    its own evaluation exactly (the batch path squares for M = 2 as the single one does;
    per-swarm exponents go through the masked branch)."""
    B, m, n = 24, 3, 9  # 648 (unit, objective) pairs: the batch's gathered branch
    P = rng.uniform(-2.0, 2.0, (B, n, 3))
    O = rng.uniform(-2.0, 2.0, (B, m, 3))
    G, A = rng.uniform(0.5, 2.0, (B, 1, n)), rng.uniform(0.5, 3.0, (B, 1, n))
    k = rng.uniform(0.8, 2.0, (B, 1, n))  # near and far pairs both
    M = (np.full((B, 1, 1), 2.0) if exponent == "one"
         else rng.uniform(1.5, 3.5, (B, 1, 1)))
    # a pair whose sin^2 libm's pow rounds 1 ulp away from the square (found on a bench
    # batch): d = 0.4980632661083443 m exactly (sqrt(x^2) = x), k = 1 m, G = 1
    P[0, 0] = O[0, 0] + [0.4980632661083443, 0.0, 0.0]
    G[0, 0, 0], k[0, 0, 0] = 1.0, 1.0
    full = tuple(np.ascontiguousarray(np.broadcast_to(x, (B, m, n))) for x in (G, A, k))
    batch = evaluate_coverage(P, O, *full, M)
    near = batch.dist < full[2]
    assert 0.1 < near.mean() < 0.9
    for b in range(B):
        one = evaluate_coverage(P[b], O[b], G[b, 0], A[b, 0], k[b, 0], float(M[b, 0, 0]))
        for name in ("V", "J", "f", "dist"):
            assert np.array_equal(getattr(batch, name)[b], getattr(one, name)), name


def _closed_form(d: np.ndarray, G: np.ndarray, A: np.ndarray, k: np.ndarray,
                 M: np.ndarray | float) -> np.ndarray:
    """Eq. (1)-(2) written out, element by element (no shared code with capability)."""
    out = np.empty(d.shape)
    for i in np.ndindex(d.shape):
        Mi = float(np.broadcast_to(M, d.shape)[i])
        if d[i] < k[i]:
            out[i] = G[i] * np.sin(0.5 * np.pi * d[i] / k[i]) ** Mi
        else:
            out[i] = G[i] * np.sin(0.5 * np.pi * np.exp(A[i] * (k[i] - d[i])))
    return out


@pytest.mark.parametrize("per_pair_M", [False, True])
def test_large_arrays_take_the_masked_paths_to_the_same_values(per_pair_M: bool) -> None:
    """From 256 pairs on, the near branch is evaluated only where d < k: with one
    exponent (gathered) and with an exponent per pair (masked ufuncs). Both give eq. (1)-(2)
    written out on every pair, near and far, and derivatives that match central
    differences, for exponents other than 2 (where sin^(M-1) = sin)."""
    rng = np.random.default_rng(11)
    shape = (24, 16)  # 384 pairs
    k = rng.uniform(0.5, 2.0, shape)
    d = k * rng.uniform(0.05, 3.0, shape)  # about a third near (d < k)
    G, A = rng.uniform(0.5, 2.0, shape), rng.uniform(0.1, 1.0, shape)
    M = rng.uniform(1.5, 4.0, shape) if per_pair_M else 3.0
    near = d < k
    assert 50 < near.sum() < near.size - 50
    f, df = capability(d, G, A, k, M)
    np.testing.assert_allclose(f, _closed_form(d, G, A, k, M), rtol=1e-13, atol=1e-15)
    h = 1e-6
    fd = (_closed_form(d + h, G, A, k, M) - _closed_form(d - h, G, A, k, M)) / (2 * h)
    np.testing.assert_allclose(df, fd, rtol=1e-6, atol=1e-8)
