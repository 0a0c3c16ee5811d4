"""The pinv law's nearest-command correction (``speed_correction = "nearest"``, the smooth
law's default): the exact projection of eq. 9's command onto the task's affine set and the
velocity sets where they meet (against Dykstra's alternating projection and Clarabel
through cvxpy), the penalised command where they do not (against cvxpy), and the warm
start that changes no answer."""

from __future__ import annotations

import dataclasses
import warnings

import cvxpy as cp
import numpy as np
import pytest
from cases import law_excess
from scipy.optimize import lsq_linear

import capswarm_qp as cq
from capswarm_qp.backends.nearest import NEAREST_WEIGHT
from capswarm_qp.backends.pinv import PinvBackend, solve_pinv
from capswarm_qp.backends.row_space import RowSpace
from capswarm_qp.settings import ControllerSettings
from capswarm_qp.testing import Family, dykstra, paper_command


def settings(sc: cq.Scenario, **changes: object) -> ControllerSettings:
    values: dict[str, object] = {"law": "smooth", "rate_limit": False, "promote": False,
                                 "speed_correction": "nearest", **changes}
    return dataclasses.replace(sc.controller, **values)  # type: ignore[arg-type]


def reference(J: np.ndarray, x0: np.ndarray, r: np.ndarray, center: np.ndarray | None,
              rate: np.ndarray | None, weight: float | None) -> np.ndarray:
    """min |x - x0|^2 (+ weight dist(x, {J x = J x0})^2) within the balls, by Clarabel."""
    n = r.size
    x = cp.Variable(3 * n)
    X = cp.reshape(x, (n, 3), order="C")
    cons = [cp.norm(X, 2, axis=1) <= r]
    if center is not None and rate is not None:
        cons.append(cp.norm(X - center, 2, axis=1) <= rate)
    target = J @ x0
    if weight is None:
        cons.append(J @ x == target)
        objective = cp.sum_squares(x - x0)
    else:
        # dist(x, A)^2 = |J^+ (J x - J x0)|^2
        objective = cp.sum_squares(x - x0) + weight * cp.sum_squares(
            np.linalg.pinv(J) @ (J @ x - target))
    with warnings.catch_warnings():
        # at these tolerances Clarabel sometimes reports "may be inaccurate" while
        # agreeing to 1e-7 (looser tolerances move its answer by 1e-5: checked)
        warnings.simplefilter("ignore", UserWarning)
        cp.Problem(cp.Minimize(objective), cons).solve(
            solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    return np.asarray(x.value)


def kkt_distance(J: np.ndarray, x0: np.ndarray, r: np.ndarray, center: np.ndarray | None,
                 rate: float | np.ndarray | None, weight: float | None,
                 x: np.ndarray) -> float:
    """An optimality certificate, independent of any solver's stopping rule: a bound on
    |x - x*| for the problem of :func:`reference` at a feasible x.

    f(x) = |x - x0|^2 (+ w |P (x - x0)|^2, P = J^+ J) is strongly convex with modulus 2;
    with e = grad f(x) + sum_k l_k grad h_k(x) (+ J^T v for the task's equality), l >= 0 on
    the balls active at x, every feasible y has f(y) - f(x) >= e.(y - x) + |y - x|^2, so
    |x* - x| <= |e|. The multipliers are the bounded least squares that minimise |e|."""
    n = r.size
    X = x.reshape(n, 3)
    g = 2.0 * (x - x0)
    if weight is not None:
        g = g + 2.0 * weight * (np.linalg.pinv(J) @ (J @ (x - x0)))
    cols = []
    balls = [(X, np.broadcast_to(r, (n,)))]
    if center is not None and rate is not None:
        balls.append((X - center, np.broadcast_to(rate, (n,))))
    for Y, radius in balls:
        norm = np.linalg.norm(Y, axis=1)
        for i in np.flatnonzero(norm >= radius * (1.0 - 1e-9)):  # active: on the sphere
            c = np.zeros(3 * n)
            c[3 * i:3 * i + 3] = Y[i] / norm[i]
            cols.append(c)
    M = np.column_stack(cols) if cols else np.zeros((3 * n, 0))
    lower = [0.0] * M.shape[1]
    if weight is None:  # the task's equality: free multipliers
        M = np.column_stack([M, J.T])
        lower += [-np.inf] * J.shape[0]
    if M.shape[1] == 0:
        return float(np.linalg.norm(g))
    fit = lsq_linear(M, -g, bounds=(lower, [np.inf] * M.shape[1]), method="bvls", tol=1e-15)
    return float(np.linalg.norm(g + M @ fit.x))


def test_binding_limits_give_the_exact_projection(binding_family: Family) -> None:
    worst, worst_task = 0.0, 0.0
    for sc, prob in binding_family[:60]:
        s = settings(sc)
        sol = solve_pinv(prob, s)
        x0 = paper_command(prob)
        exact = dykstra(prob.J, prob.task, x0, prob.max_speed)
        assert sol.converged and sol.iterations > 0
        worst = max(worst, float(np.abs(sol.qdot.reshape(-1) - exact).max()))
        worst_task = max(worst_task, sol.task_residual)
        assert np.all(np.linalg.norm(sol.qdot, axis=1) <= prob.max_speed * (1 + 1e-12))
        assert law_excess(sol) <= 1e-12 * prob.max_speed.max()  # in the balls itself
        # the paper's loop reaches a point of the same set, never a nearer one
        loop = solve_pinv(prob, settings(sc, speed_correction="alternating",
                                         max_iterations=20000, speed_tolerance=1e-12))
        assert (np.linalg.norm(sol.qdot.reshape(-1) - x0)
                <= np.linalg.norm(loop.qdot.reshape(-1) - x0) + 1e-9)
    assert worst <= 1e-8 and worst_task <= 1e-10


def test_rate_limits_meet_the_optimality_certificate(binding_family: Family) -> None:
    """With rate balls too, the command is the optimum of the problem of
    :func:`reference` (exact when the task is kept, penalised when it cannot be): the KKT
    certificate bounds its distance to the optimum by 1e-12 when the task is kept (the
    exact projection) and by 1e-7 m/s when it is penalised (the dual Newton method's
    stopping rule; measured: 3.0e-8 at worst). Clarabel's answer, at its tightest
    tolerances, moved by 1.7e-6 with the CPU's BLAS kernels (OpenBLAS on Nehalem kernels,
    numpy without X86_V3): a reference that cannot be trusted to 1e-6 (issue 24, item 9)."""
    rng = np.random.default_rng(5)
    worst = {True: 0.0, False: 0.0}  # converged (task kept) or penalised
    counts = {True: 0, False: 0}
    for sc, prob in binding_family[:30]:
        n = prob.n
        x0 = paper_command(prob)
        # rate balls around a previous command inside the speed balls, wide enough
        # that the task stays attainable for most problems
        toward = x0.reshape(n, 3) / np.linalg.norm(x0.reshape(n, 3), axis=1)[:, None]
        center = toward * (prob.max_speed * rng.uniform(0.0, 0.9, n))[:, None]
        rate = 0.8 * prob.max_speed
        prob.rate = (center, rate)
        sol = solve_pinv(prob, settings(sc, rate_limit=True))
        q = sol.qdot
        assert np.all(np.linalg.norm(q, axis=1) <= prob.max_speed * (1 + 1e-12))
        assert np.all(np.linalg.norm(q - center, axis=1) <= rate * (1 + 1e-12))
        assert law_excess(sol) <= 1e-12 * prob.max_speed.max()
        if sol.converged:
            assert np.linalg.norm(prob.J @ (q.reshape(-1) - x0)) <= 1e-10
        bound = kkt_distance(prob.J, x0, prob.max_speed, center, rate,
                             None if sol.converged else NEAREST_WEIGHT, q.reshape(-1))
        worst[sol.converged] = max(worst[sol.converged], bound)
        counts[sol.converged] += 1
    assert counts[True] >= 6 and counts[False] >= 3, counts
    assert worst[True] <= 1e-12 and worst[False] <= 1e-7, worst


def test_unattainable_task_gives_the_penalised_command(infeasible_family: Family) -> None:
    worst = 0.0
    for sc, prob in infeasible_family:
        sol = solve_pinv(prob, settings(sc))
        x0 = paper_command(prob)
        assert not sol.converged  # the task cannot be kept: reported, not hidden
        assert np.all(np.linalg.norm(sol.qdot, axis=1) <= prob.max_speed * (1 + 1e-12))
        assert law_excess(sol) <= 1e-12 * prob.max_speed.max()  # in the balls itself
        ref = reference(prob.J, x0, prob.max_speed, None, None, NEAREST_WEIGHT)
        worst = max(worst, float(np.abs(sol.qdot.reshape(-1) - ref).max()
                                 / prob.max_speed.max()))
        # no farther from the task's affine set than the paper's loop and its clip
        loop = solve_pinv(prob, settings(sc, speed_correction="alternating"))
        rs = RowSpace(prob.J)
        gap = np.linalg.norm(rs.pinv(prob.J @ (sol.qdot.reshape(-1) - x0)))
        gap_loop = np.linalg.norm(rs.pinv(prob.J @ (loop.qdot.reshape(-1) - x0)))
        assert gap <= gap_loop * (1 + 1e-3) + 1e-12
    assert worst <= 1e-6


def test_warm_start_changes_no_answer(monkeypatch: pytest.MonkeyPatch) -> None:
    # a layout whose units press on their speed limits at every step
    sc = cq.random_scenario(12, 3, 1, seed=10, sim={"duration": 3.0})
    warm = cq.simulate(sc)
    solve = PinvBackend.solve

    def cold(self: PinvBackend, problem: cq.StepProblem) -> cq.StepSolution:
        self.reset()  # forget the previous step's multipliers
        return solve(self, problem)

    monkeypatch.setattr(PinvBackend, "solve", cold)
    alone = cq.simulate(sc)
    np.testing.assert_allclose(warm.positions, alone.positions, rtol=0, atol=1e-9)
    its_warm, its_cold = warm.diagnostics["iterations"], alone.diagnostics["iterations"]
    np.testing.assert_array_equal(warm.diagnostics["converged"],
                                  alone.diagnostics["converged"])
    assert (its_warm > 0).mean() > 0.3  # the correction is at work in this run
    assert its_warm.sum() < 0.8 * its_cold.sum()


def test_dual_newton_batch_equals_each_swarm_alone() -> None:
    """One set of kernels: every swarm of a batch gets exactly the arithmetic it gets
    alone (strict, weighted and penalised duals, with and without rate balls)."""
    from capswarm_qp.backends.balls import VelocitySets
    from capswarm_qp.backends.qp.dual_newton.batch import solve_dual_newton_batch

    rng = np.random.default_rng(0)
    B, n, m = 48, 5, 3
    J = rng.normal(size=(B, m, 3 * n))
    x0 = rng.normal(size=(B, n, 3))
    task = (J @ x0.reshape(B, -1, 1))[..., 0]
    task[::5] *= 40.0  # some unattainable
    r = rng.uniform(0.3, 1.0, (B, n))
    c = rng.normal(size=(B, n, 3)) * 0.2
    s = rng.uniform(0.05, 0.4, (B, n))
    for kw in ({}, {"weight": 1e3}, {"metric_weight": 1e4}):
        for rate in (False, True):
            sets = VelocitySets(r, c if rate else None, s if rate else None)
            res = solve_dual_newton_batch(J, task, x0, sets, **kw)  # type: ignore[arg-type]
            assert len(set(res.iterations.tolist())) >= 3  # swarms leave at different steps
            for b in range(B):
                one = solve_dual_newton_batch(
                    J[b:b + 1], task[b:b + 1], x0[b:b + 1],
                    VelocitySets(r[b:b + 1], c[b:b + 1] if rate else None,
                                 s[b:b + 1] if rate else None), **kw)  # type: ignore[arg-type]
                np.testing.assert_array_equal(one.x[0], res.x[b])
                np.testing.assert_array_equal(one.lam[0], res.lam[b])
                assert one.iterations[0] == res.iterations[b]
                assert one.converged[0] == res.converged[b]
                assert one.infeasible[0] == res.infeasible[b]
            if not kw:
                assert res.infeasible.any() and res.converged.any()


def test_mixed_batch_equals_the_strict_and_the_penalised_calls() -> None:
    """The nearest command solves the exact projection of some swarms and the penalised
    program of others in one Newton iteration (``penalised``, per-swarm caps): each
    swarm's answer equals, bit for bit, what the all-strict (no metric) or all-penalised
    call gives it, and the runaway test fires only on strict swarms."""
    from capswarm_qp.backends.balls import VelocitySets
    from capswarm_qp.backends.qp.dual_newton.batch import solve_dual_newton_batch

    rng = np.random.default_rng(3)
    B, n, m = 40, 4, 2
    J = rng.normal(size=(B, m, 3 * n))
    x0 = rng.normal(size=(B, n, 3))
    task = (J @ x0.reshape(B, -1, 1))[..., 0]
    task[::3] *= 30.0  # unattainable within the sets: the strict dual runs away
    r = rng.uniform(0.3, 1.0, (B, n))
    c = rng.normal(size=(B, n, 3)) * 0.2
    s = rng.uniform(0.05, 0.4, (B, n))
    pen = rng.random(B) < 0.5
    caps = np.where(pen, 60, 20)
    for rate in (False, True):
        sets = VelocitySets(r, c if rate else None, s if rate else None)
        mixed = solve_dual_newton_batch(J, task, x0, sets, metric_weight=1e4,
                                        penalised=pen, max_iter=caps)
        strict = solve_dual_newton_batch(J, task, x0, sets, max_iter=20)
        penal = solve_dual_newton_batch(J, task, x0, sets, metric_weight=1e4, max_iter=60)
        for ref, rows in ((strict, ~pen), (penal, pen)):
            np.testing.assert_array_equal(mixed.x[rows], ref.x[rows])
            np.testing.assert_array_equal(mixed.lam[rows], ref.lam[rows])
            np.testing.assert_array_equal(mixed.iterations[rows], ref.iterations[rows])
            np.testing.assert_array_equal(mixed.converged[rows], ref.converged[rows])
            np.testing.assert_array_equal(mixed.infeasible[rows], ref.infeasible[rows])
        assert mixed.infeasible[~pen].any() and mixed.converged[pen].all()
        # caps that bind: each swarm stops at its own
        mixed = solve_dual_newton_batch(J, task, x0, sets, metric_weight=1e4,
                                        penalised=pen, max_iter=np.where(pen, 60, 2))
        strict = solve_dual_newton_batch(J, task, x0, sets, max_iter=2)
        np.testing.assert_array_equal(mixed.x[~pen], strict.x[~pen])
        np.testing.assert_array_equal(mixed.iterations[~pen], strict.iterations[~pen])
        np.testing.assert_array_equal(mixed.x[pen], penal.x[pen])
        np.testing.assert_array_equal(mixed.iterations[pen], penal.iterations[pen])
        assert (mixed.iterations[~pen] == 2).any() and mixed.iterations[pen].max() > 2
        assert not mixed.converged[~pen].all()
