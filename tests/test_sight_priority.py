"""Sight priority (issue 23): the weighted nearest command against independent references,
its weights, a batch against its swarms one by one, and the blind unit of
``random_scenario(8, 3, 6, seed=2)`` that the task's null space held in a shadow."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from cases import assert_same, varied

import capswarm_qp as cq
from capswarm_qp.geometry.shadows import line_of_sight
from capswarm_qp.interfaces.report import format_summary, summarize
from capswarm_qp.settings import resolved_shadows
from capswarm_qp.step import StepBuilder
from capswarm_qp.step.sight_priority import prioritised, sight_weights


def _weighted_reference(J: np.ndarray, task: np.ndarray, u: np.ndarray,
                        W: np.ndarray) -> np.ndarray:
    """argmin sum_i W_i |x_i - u_i|^2 over the least-squares set of J x = task, by the
    substitution y = W^1/2 x and numpy's SVD pseudoinverse of A = J W^-1/2."""
    s = np.repeat(np.sqrt(W), 3)
    A = J / s
    Ap = np.linalg.pinv(A)
    y = Ap @ task + (np.eye(A.shape[1]) - Ap @ A) @ (s * u.reshape(-1))
    return (y / s).reshape(u.shape)


@pytest.mark.parametrize("rank_deficient", [False, True])
def test_the_weighted_nearest_command(rng: np.random.Generator, rank_deficient: bool) -> None:
    m, n = 3, 7
    for _ in range(20):
        J = rng.normal(size=(m, 3 * n)) * np.repeat(rng.uniform(0.05, 2.0, n), 3)
        if rank_deficient:
            J[2] = 2.0 * J[0]
        task, u = rng.normal(size=m), rng.normal(size=(n, 3))
        W = 1.0 + 100.0 * rng.uniform(0.0, 1.0, n) ** 2
        x = prioritised(J, task, u, W, 1e-12)
        np.testing.assert_allclose(x, _weighted_reference(J, task, u, W), atol=1e-9)
        # the optimality certificate: on the (least-squares) task set, and W (x - u) in
        # the row space of J
        Jp = np.linalg.pinv(J)
        np.testing.assert_allclose(J @ x.reshape(-1), J @ Jp @ task, atol=1e-9)
        g = np.repeat(W, 3) * (x - u).reshape(-1)
        np.testing.assert_allclose(Jp @ (J @ g), g, atol=1e-8)
        # the pinv law's eq. 9 with x_W as the secondary velocity returns x_W itself
        eq9 = Jp @ task + x.reshape(-1) - Jp @ (J @ x.reshape(-1))
        np.testing.assert_allclose(eq9, x.reshape(-1), atol=1e-9)
        # the blind unit keeps more of its own secondary velocity than eq. 9 leaves it
        plain = Jp @ task + u.reshape(-1) - Jp @ (J @ u.reshape(-1))
        heavy = int(np.argmax(W))
        assert (np.linalg.norm(x[heavy] - u[heavy])
                <= np.linalg.norm(plain.reshape(n, 3)[heavy] - u[heavy]) + 1e-12)


def test_a_batch_of_problems_is_each_alone(rng: np.random.Generator) -> None:
    B, m, n = 5, 3, 4
    J, task = rng.normal(size=(B, m, 3 * n)), rng.normal(size=(B, m))
    u, W = rng.normal(size=(B, n, 3)), 1.0 + rng.uniform(0.0, 50.0, (B, n))
    x = prioritised(J, task, u, W, 1e-12)
    for b in range(B):
        np.testing.assert_allclose(x[b], prioritised(J[b], task[b], u[b], W[b], 1e-12),
                                   rtol=0, atol=1e-13)


def test_the_weights() -> None:
    escape = np.array([[0.0, 0.0, 0.0], [0.03, 0.04, 0.0], [0.012, 0.0, 0.016],
                       [3.0, 0.0, 0.0]])
    vmax = np.array([1.0, 2.0, 1.0, 2.0])  # b = 0, 1/2, 2/5 and 1 (full from 5 %)
    np.testing.assert_allclose(sight_weights(escape, vmax, 100.0), [1.0, 26.0, 17.0, 101.0])
    assert sight_weights(np.zeros((3, 3)), vmax, 100.0) is None  # nobody escapes
    assert sight_weights(escape, vmax, 0.0) is None  # off
    # a unit that the others push weighs as if it escaped, the larger of the two: c = 1/2
    # at 10 % of its limit (full from 20 %)
    pairs = np.array([[0.1, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.6, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(sight_weights(escape, vmax, 100.0, pairs),
                               [26.0, 26.0, 101.0, 101.0])
    assert sight_weights(np.zeros((4, 3)), vmax, 100.0, pairs) is None  # nobody escapes


def test_the_laws_choice() -> None:
    sc = cq.load_scenario("scenarios/example_3a.toml")
    smooth = resolved_shadows(sc.shadows, sc.controller)
    paper = resolved_shadows(sc.shadows, sc.controller.updated(law="paper"))
    assert (smooth.priority, paper.priority) == (100.0, 0.0)  # the paper's law: off
    mine = dataclasses.replace(sc.shadows, priority=7.0)
    assert resolved_shadows(mine, sc.controller.updated(law="paper")).priority == 7.0
    assert resolved_shadows(mine, sc.controller).priority == 7.0


def _priority(sc: cq.Scenario, gamma: float) -> cq.Scenario:
    return sc.replace(shadows=dataclasses.replace(sc.shadows, priority=gamma))


def test_sight_priority_batches_alike() -> None:
    """A batch of shadowed swarms gives each swarm's run alone, and the priority acts in
    them: with it off, the trajectories differ."""
    scenarios = [_priority(varied("cylinder", seed, duration=1.0), 100.0)
                 for seed in range(8)]
    results = cq.simulate_batch(scenarios)
    assert [r.meta["batch"] for r in results] == [8] * 8
    for sc, res in zip(scenarios, results, strict=True):
        assert_same(res, cq.simulate(sc))
    off = cq.simulate_batch([_priority(sc, 0.0) for sc in scenarios])
    moved = [float(np.abs(a.positions - b.positions).max())
             for a, b in zip(results, off, strict=True)]
    assert sorted(moved)[-3] > 1e-3, moved  # acts in several swarms, far above round-off


def test_the_diagnostics_count_the_weighed_units() -> None:
    """``prioritised`` per step: the units whose weight exceeds 1, as the step problem
    has them (recomputed here from the builder's own problems), alike in a batch, and 0
    throughout with the priority off; the summary counts the steps."""
    sc = _priority(cq.random_scenario(8, 3, 6, seed=2, sim={"duration": 2.0}), 100.0)
    res = cq.simulate(sc, "pinv")
    counts = res.diagnostics["prioritised"]
    assert counts.max() >= 1 and (counts > 0).sum() >= 50  # it acts in this run
    builder = StepBuilder(sc)
    for s in (0, 50, 100, 150):
        ref = builder.build(res.positions[s], res.t[s], None if s == 0 else
                            res.velocities[s - 1])
        expect = 0 if ref.prioritised is None else int(ref.prioritised.sum())
        assert counts[s] == expect
    batched = cq.simulate_batch([sc, sc])
    np.testing.assert_array_equal(batched[1].diagnostics["prioritised"], counts)
    off = cq.simulate(_priority(sc, 0.0), "pinv")
    assert not off.diagnostics["prioritised"].any()
    line = [ln for ln in format_summary(summarize(res, sc)).splitlines()
            if ln.startswith("steps with sight priority")]
    assert line == [f"steps with sight priority  {int((counts > 0).sum())}"]


def _blind_to_what_they_hold(sc: cq.Scenario, positions: np.ndarray) -> np.ndarray:
    f = sc.capability_model.evaluate(positions, sc.objective_positions).f
    holds = f >= 0.05 * f.sum(axis=1, keepdims=True)
    los = line_of_sight(positions, sc.objective_positions, sc.obstacles)
    return np.flatnonzero((holds.T & ~los).any(axis=1))


@pytest.fixture(scope="module")
def held_blind() -> tuple[cq.Scenario, np.ndarray]:
    """random_scenario(8, 3, 6, seed=2) run 60 s without the priority (pinv): the last
    positions."""
    sc = cq.random_scenario(8, 3, 6, seed=2)
    res = cq.simulate(_priority(sc, 0.0), "pinv", duration=60.0)
    return sc, res.positions[-1]


@pytest.mark.acceptance
@pytest.mark.parametrize("backend", ["pinv", "qp"])
def test_the_unit_the_null_space_held_blind_ends_in_sight(
        held_blind: tuple[cq.Scenario, np.ndarray], backend: str) -> None:
    """Without the priority unit 5 ends blind to objective 0 (the task's null space keeps
    almost none of its escape); with it, every unit ends at rest in sight of what it
    holds, the task met."""
    sc, blind_end = held_blind
    assert _blind_to_what_they_hold(sc, blind_end).tolist() == [5]
    res = cq.simulate(_priority(sc, 100.0), backend, duration=60.0)
    assert _blind_to_what_they_hold(sc, res.positions[-1]).size == 0
    assert np.linalg.norm(res.velocities[-1], axis=1).max() <= 0.02
    V, Vd, _ = res.task_series()
    assert np.abs(V[-1] - Vd[-1]).max() <= 1e-3


@pytest.mark.acceptance
@pytest.mark.xfail(strict=True, reason="from the rest point of the run without the "
                   "priority, the rows the others could take over are nearly parallel: "
                   "J x = task pins unit 5 for any gamma (1e4: under 0.015 m/s), still "
                   "blind after 30 s (formulations/secondary_fields.md, Sight priority)")
def test_a_unit_already_held_blind_is_freed(
        held_blind: tuple[cq.Scenario, np.ndarray]) -> None:
    sc, start = held_blind
    res = cq.simulate(_priority(sc.replace(initial_positions=start), 100.0), "pinv",
                      duration=30.0)
    assert _blind_to_what_they_hold(sc, res.positions[-1]).size == 0


def test_a_pair_push_alone_weighs_nobody_in_a_batch(rng: np.random.Generator) -> None:
    """Shaping on a batch of two swarms, one with a unit that escapes and one with only
    a pair push: each swarm gets what its single step gives, bit for bit (the push alone
    weighs nobody: its single step leaves u unchanged and reports no weighed unit)."""
    from capswarm_qp.step.shaping import Shaping

    n, m = 4, 2
    J = rng.normal(size=(2, m, n, 3))
    task, u = rng.normal(size=(2, m)), rng.normal(size=(2, n, 3))
    vmax = np.full((2, n), 1.0)
    v_sight = np.zeros((2, n, 3))
    v_sight[0, 1] = [1e-4, 0.0, 0.0]  # swarm 0: unit 1 escapes (K_N 1000: 0.1 m/s)
    v_pairs = np.zeros((2, n, 3))
    v_pairs[1, 2] = [0.5, 0.0, 0.0]  # swarm 1: a pair push only
    f, diff, dist = np.ones((2, m, n)), np.ones((2, m, n, 3)), np.ones((2, m, n))

    def shaping(batch: bool) -> Shaping:
        gain = np.full((2, 1), 0.2) if batch else 0.2
        K_N = np.full((2, 1, 1), 1000.0) if batch else 1000.0
        K_R = np.full((2, 1, 1), 1.0) if batch else 1.0
        return Shaping(K=gain, K_N=K_N, K_R=K_R, max_speed=vmax if batch else vmax[0],
                       sidestep=0.0, leash=None, priority=100.0, rcond=1e-10)

    out, weighed = shaping(True).apply(np.zeros_like(u), u, J, task, f, diff, dist,
                                       v_sight, v_pairs)
    assert weighed is not None
    for b in range(2):
        one, mask = shaping(False).apply(np.zeros_like(u[b]), u[b], J[b], task[b], f[b],
                                         diff[b], dist[b], v_sight[b], v_pairs[b])
        np.testing.assert_array_equal(out[b], one)
        np.testing.assert_array_equal(weighed[b], np.zeros(n, bool) if mask is None else mask)
    assert not np.array_equal(out[0], u[0]) and weighed[0, 1]  # swarm 0 was weighed
    np.testing.assert_array_equal(out[1], u[1])
