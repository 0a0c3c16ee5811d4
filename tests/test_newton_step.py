"""One dual Newton step and the stopping rule of the batch kernel
(``capswarm_qp/backends/compiled.py::newton_steps``) against numpy, on speed balls: the
dual gradient g(lam) = J Proj(u - J^T lam / 2) - task - R lam and its Hessian
H = (1/2) sum_i J_i D_i J_i^T + R in closed form (D_i = I inside the ball, else
(r / |y|)(I - a a^T) with a = y / |y|), the direction solve(H, g), the line search's
condition on phi'(s) = g(lam + s d) . d, and the stop at the first iterate with
|g|_inf <= tol max(1, |task|_inf)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from capswarm_qp.backends.qp.dual_newton.batch import SEARCH_TOLERANCE, solve_dual_newton_batch
from capswarm_qp.step.velocity_sets import VelocitySets
from capswarm_qp.testing import parallel_rows

RIDGE = 1e-12  # solve_dual_newton_batch's default


def dual_reference(J: np.ndarray, task: np.ndarray, u: np.ndarray, r: np.ndarray,
                   R: np.ndarray, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """g(lam) and H(lam) of one swarm on speed balls (module docstring), the ridge
    RIDGE trace / m added where a unit is outside its ball."""
    n, m = u.shape[0], J.shape[0]
    y = u - 0.5 * (J.T @ lam).reshape(n, 3)
    ny = np.linalg.norm(y, axis=1)
    out = ny > r
    x = np.where(out[:, None], y * (r / ny)[:, None], y)
    g = J @ x.ravel() - task - R @ lam
    H = np.zeros((m, m))
    for i in range(n):
        Ji = J[:, 3 * i:3 * i + 3]
        if out[i]:
            a = y[i] / ny[i]
            D = r[i] / ny[i] * (np.eye(3) - np.outer(a, a))
        else:
            D = np.eye(3)
        H += 0.5 * Ji @ D @ Ji.T
    if out.any():
        H += RIDGE * np.trace(H) / m * np.eye(m)
    return g, H + R


def problems(seed: int, B: int) -> dict[str, np.ndarray]:
    """B swarms of (n, m) = (5, 3): |task|_inf from 0.3 to 20 1/s, units far outside their balls
    and inside them, so full steps and searched ones both occur."""
    rng = np.random.default_rng(seed)
    n, m = 5, 3
    J = rng.normal(size=(B, m, 3 * n))
    u = rng.normal(size=(B, n, 3)) * rng.uniform(0.2, 3.0, (B, n, 1))
    # |task|_inf on either side of 1 and of 2, so that max(1, |task|_inf) matters
    task = rng.normal(size=(B, m))
    task *= np.resize([0.3, 0.8, 1.5, 1.9, 6.0, 20.0], B)[:, None] / np.abs(task).max(axis=1,
                                                                                  keepdims=True)
    r = rng.uniform(0.5, 2.0, (B, n))
    lam0 = rng.normal(size=(B, m))
    return {"J": J, "u": u, "task": task, "r": r, "lam0": lam0}


def metric_R(J: np.ndarray, w: float) -> np.ndarray:
    return (J @ np.swapaxes(J, -1, -2)) / (2.0 * w)


@pytest.mark.parametrize("start", ["far", "near"])
@pytest.mark.parametrize("penalty", ["strict", "weight", "metric"])
def test_one_newton_step_is_the_numpy_direction_and_a_line_search_stop(
        penalty: str, start: str) -> None:
    """From lam0, one step goes along d = H^-1 g (the Hessian is positive definite on
    these problems, so d is an ascent direction and neither fallback applies) by s in
    (0, 1]: s = 1 where phi'(1) >= -1e-9 phi'(0) or g(lam + d) meets the tolerance, else
    |phi'(s)| <= SEARCH_TOLERANCE phi'(0) (or 31 trials, which these never need). The
    start is random ("far", phi'(0) of order 1 to 100) or within 0.3 of the weighted
    dual's answer ("near", phi'(0) down to ~0.01), so the condition is relative."""
    p = problems(3, 40)
    B, m = p["task"].shape
    if start == "near":
        opt = solve_dual_newton_batch(p["J"], p["task"], p["u"], VelocitySets(p["r"]),
                                      weight=0.7)
        assert opt.converged.all()
        p["lam0"] = opt.lam + 0.3 * np.random.default_rng(1).normal(size=opt.lam.shape)
    kw: dict[str, float] = {}
    R = np.zeros((B, m, m))
    if penalty == "weight":
        kw["weight"] = 0.7
        R[:] = np.eye(m) / (2 * 0.7)
    elif penalty == "metric":
        kw["metric_weight"] = 0.7
        R = metric_R(p["J"], 0.7)
    res = solve_dual_newton_batch(p["J"], p["task"], p["u"], VelocitySets(p["r"]),
                                  lam0=p["lam0"], max_iter=1, tol=1e-14, **kw)
    full = searched = 0
    for b in range(B):
        J, task, u, r, lam0 = (p[k][b] for k in ("J", "task", "u", "r", "lam0"))
        g0, H0 = dual_reference(J, task, u, r, R[b], lam0)
        assert np.linalg.eigvalsh(H0).min() > 0
        d = np.linalg.solve(H0, g0)
        assert res.iterations[b] == 1
        step = res.lam[b] - lam0
        s = float(step @ d / (d @ d))
        np.testing.assert_allclose(step, s * d, rtol=1e-9, atol=1e-12 * np.abs(d).max())
        g1, _ = dual_reference(J, task, u, r, R[b], res.lam[b])
        slope0, slope1 = g0 @ d, g1 @ d
        if s == pytest.approx(1.0, abs=1e-12):
            full += 1
            assert slope1 >= -1e-9 * abs(slope0) - 1e-12 * abs(slope0)
        else:
            searched += 1
            assert 0.0 < s < 1.0
            assert abs(slope1) <= SEARCH_TOLERANCE * abs(slope0) * (1 + 1e-6)
    assert full >= 5 and searched >= 5, (full, searched)


@pytest.mark.parametrize("tol", [1e-3, 1e-6])
def test_the_iteration_stops_at_the_first_iterate_within_the_scaled_tolerance(
        tol: float) -> None:
    """With a cap of k steps for k = 0, 1, ...: a swarm takes min(k, K) steps, where K is
    the first iterate whose numpy gradient has |g|_inf <= tol max(1, |task|_inf), and
    reports converged exactly there (the tasks reach ~20, so the scale is not tol). The
    weighted dual, strongly concave: no task is unattainable, so no other stop applies."""
    p = problems(5, 24)
    B = p["task"].shape[0]
    scale = tol * np.maximum(1.0, np.abs(p["task"]).max(axis=1))
    assert (scale > 2 * tol).sum() >= B // 3
    first = np.full(B, -1)
    checked = 0
    for k in range(12):
        res = solve_dual_newton_batch(p["J"], p["task"], p["u"], VelocitySets(p["r"]),
                                      lam0=p["lam0"], max_iter=k, tol=tol, weight=0.7)
        assert not res.infeasible.any()
        for b in range(B):
            g, _ = dual_reference(p["J"][b], p["task"][b], p["u"][b], p["r"][b],
                                  np.eye(3) / 1.4, res.lam[b])
            inside = np.abs(g).max() <= scale[b]
            if first[b] < 0:
                assert res.iterations[b] == k
                if inside:
                    first[b] = k
            else:
                assert res.iterations[b] == first[b]  # stopped there, not later
            if abs(np.abs(g).max() - scale[b]) > 1e-6 * scale[b]:  # no tie at the bound
                assert res.converged[b] == inside
                checked += 1
    assert (first >= 1).all() and (first >= 3).any()
    assert checked >= 10 * B


def test_evaluations_count_the_start_and_every_trial() -> None:
    """Every unit well inside its ball: the dual is quadratic, one Newton step is exact
    and taken in full, so the primal points evaluated are the start and that step's one
    trial."""
    p = problems(7, 6)
    u = 0.01 * p["u"]
    res = solve_dual_newton_batch(p["J"], 0.01 * p["task"], u, VelocitySets(p["r"] + 10.0),
                                  tol=1e-12)
    np.testing.assert_array_equal(res.iterations, 1)
    np.testing.assert_array_equal(res.evaluations, 2)
    assert res.converged.all()


def test_the_line_search_finds_the_root_faster_than_bisection() -> None:
    """Regula falsi with the Illinois rule: on the searched steps of the one-step problems
    the trials after the full step average under 7 (measured 3.8 strict, 3.0 weighted),
    where bisection alone needs about log2(1 / SEARCH_TOLERANCE) ~ 10 halvings of [0, 1]
    to bring phi'(s) within SEARCH_TOLERANCE phi'(0) of 0 (phi' about linear there)."""
    p = problems(3, 40)
    for kw in ({}, {"weight": 0.7}):
        res = solve_dual_newton_batch(p["J"], p["task"], p["u"], VelocitySets(p["r"]),
                                      lam0=p["lam0"], max_iter=1, tol=1e-14, **kw)
        trials = res.evaluations - 1  # the start point is one evaluation
        searched = trials[trials > 1]  # the full step is trial 0
        assert searched.size >= 20
        assert searched.mean() - 1 < 7.0, kw


def _runaway_rule(lam: np.ndarray, g: np.ndarray, k: int) -> np.ndarray:
    """The slow-runaway rule at Newton step k from the norms |lam_j|, |g_j| ``(K+1, B)``
    after each step j: k >= 6, |lam_k| > 4 max(|lam_{k-5}|, 1e-300) and
    |g_k| > |g_{k-5}| / 2."""
    if k < 6:
        return np.zeros(lam.shape[1], dtype=bool)
    return (lam[k] > 4.0 * np.maximum(lam[k - 5], 1e-300)) & (g[k] > 0.5 * g[k - 5])


@pytest.mark.parametrize("alpha", [None, 3.0 / 7.0, 1.0])
def test_a_runaway_stops_at_the_first_step_its_rule_holds(alpha: float | None) -> None:
    """Parallel rows that contradict each other, every unit inside its ball: the
    multipliers grow by the same step s each Newton step and |g| stays. Some swarms'
    first iterates leave the finite range (infeasible at step 1 or 2, the last iterate
    kept); the others stop where the rule first holds, read from runs capped at every
    step. From rest |lam_6| / |lam_1| = 6: step 6. Warm-started at lam_0 = alpha s:
    (alpha + 6) / (alpha + 1) = 4.5 at alpha = 3/7, just above the factor 4, again step
    6; at alpha = 1, (1 + k) / (k - 4) <= 3.5 from step 6 on, so the rule never holds and
    the swarm runs to its cap, not flagged. Under a deadline, the same answers, returned
    as soon as every swarm is done."""
    J, task, u, r = parallel_rows(np.random.default_rng(11), 40, 2, consistent=False)
    sets = VelocitySets(r)
    lam0 = None
    if alpha is not None:
        lam0 = alpha * solve_dual_newton_batch(J, task, u, sets, max_iter=1).lam
    full = solve_dual_newton_batch(J, task, u, sets, lam0=lam0)
    started = time.perf_counter()
    timed = solve_dual_newton_batch(J, task, u, sets, lam0=lam0, deadline=started + 120.0)
    assert time.perf_counter() - started < 30.0
    for field in ("lam", "iterations", "infeasible", "converged"):
        np.testing.assert_array_equal(getattr(timed, field), getattr(full, field))
    assert not full.converged.any()
    K = full.iterations
    top = int(min(K.max(), 12))
    capped = [solve_dual_newton_batch(J, task, u, sets, lam0=lam0, max_iter=j)
              for j in range(top + 1)]
    lam = np.stack([np.linalg.norm(c.lam, axis=1) for c in capped])
    g = np.stack([np.linalg.norm(np.einsum("bmk,bk->bm", J, c.x.reshape(40, -1)) - task,
                                 axis=1) for c in capped])
    fast = K <= 2
    assert fast.sum() >= 5 and (~fast).sum() >= 5  # both routes are exercised
    for i in range(40):
        k = min(int(K[i]), top)
        kept = np.array_equal(capped[k].lam[i], capped[k - 1].lam[i])
        assert kept == bool(fast[i])  # the last iterate kept where lam left the range
    assert full.infeasible[fast].all()
    slow = ~fast
    if alpha == 1.0:
        assert np.all(K[slow] == 60) and not full.infeasible[slow].any()
        assert not any(_runaway_rule(lam, g, j)[slow].any() for j in range(6, top + 1))
    else:
        assert np.all(K[slow] == 6) and full.infeasible[slow].all()
        assert _runaway_rule(lam, g, 6)[slow].all()
        np.testing.assert_allclose(lam[6, slow] / lam[1, slow], 6.0 if alpha is None else 4.5,
                                   rtol=1e-9)
