"""Batched stepping with the qp backend (issue 14): ``simulate_batch(backend="qp")``
against ``simulate`` of each scenario alone, the swarms handed to their own backend
(distance rows, Clarabel steps) and the isolation of a failing swarm."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from cases import assert_same, varied

import capswarm_qp as cq
from capswarm_qp.backends.qp import backend as backend_module
from capswarm_qp.backends.qp import batch as qp_batch
from capswarm_qp.enums import Stage

CLOSED, STAGE2, STAGE12 = Stage.CLOSED_FORM.code, Stage.STAGE2.code, Stage.STAGE1_2.code


def qp_varied(kind: str, seed: int, duration: float = 0.3) -> cq.Scenario:
    """The acceptance shapes of :func:`cases.varied` with a tenth of the task gain, so
    that most steps are the closed form or dual-newton's (with the full gain most tasks
    are beyond the speed limits: Clarabel's strict stages 1 + 2, the per-swarm path)."""
    sc = varied(kind, seed, duration)
    return sc.replace(controller=sc.controller.updated(K=0.1 * sc.controller.K))


def counting(monkeypatch: pytest.MonkeyPatch) -> list[tuple[int, int]]:
    """Record (step, swarm) of every step a swarm gets from its own backend."""
    calls: list[tuple[int, int]] = []
    real = qp_batch.BatchQP._solve_alone

    def spy(self: Any, b: int, problem: Any, *args: Any) -> None:
        calls.append((args[-2], b))
        real(self, b, problem, *args)

    monkeypatch.setattr(qp_batch.BatchQP, "_solve_alone", spy)
    return calls


@pytest.mark.parametrize("kind", ["free", "cylinder", "large"])
def test_qp_batch_equals_one_by_one(kind: str, monkeypatch: pytest.MonkeyPatch) -> None:
    scenarios = [qp_varied(kind, seed) for seed in range(64)]
    calls = counting(monkeypatch)
    results = cq.simulate_batch(scenarios, "qp")
    monkeypatch.undo()
    assert [r.meta["batch"] for r in results] == [64] * 64  # one batch, not a fallback
    for sc, res in zip(scenarios, results, strict=True):
        assert_same(res, cq.simulate(sc, "qp"))
    stage = np.array([r.diagnostics["stage"] for r in results])
    iterations = np.array([r.diagnostics["iterations"] for r in results])
    rows = np.array([r.diagnostics["rows"] for r in results])
    # what the cases exercise: closed forms, batched dual-newton steps of different
    # lengths within one step, and Clarabel steps handed to the swarms' own backends
    # (measured: closed form 18-80 %, dual-newton 11-76 %, Clarabel 6-8 % of the steps)
    assert (stage == CLOSED).mean() > 0.1
    newton = np.where(stage == STAGE2, iterations, -1)
    assert (newton > 0).mean() > 0.1
    assert max(len(set(newton[:, s].tolist()) - {-1}) for s in range(30)) > 3
    assert 0 < (stage == STAGE12).mean() < 0.3
    # only the steps that need Clarabel (or rows) went to a swarm's own backend
    alone = np.zeros(stage.shape, dtype=bool)
    for s, b in calls:
        alone[b, s] = True
    np.testing.assert_array_equal(alone, (stage == STAGE12) | (rows > 0))


def near_pair(seed: int, gap: float) -> cq.Scenario:
    """A free (4, 2) scenario whose first two units start ``gap`` [m] apart (surface)."""
    sc = qp_varied("free", seed)
    p = sc.initial_positions.copy()
    p[1] = p[0] + [float(sc.radius[0] + sc.radius[1]) + gap, 0.0, 0.0]
    return sc.replace(initial_positions=p)


def test_swarms_with_distance_rows_batch_alike() -> None:
    # rows inside d_safe (slacks: Clarabel), rows outside it (dual-newton's active set),
    # none: each swarm on its own path within one batch
    scenarios = [near_pair(seed, (0.03, 0.1, 3.0)[seed % 3]) for seed in range(12)]
    results = cq.simulate_batch(scenarios, "qp")
    assert [r.meta["batch"] for r in results] == [12] * 12
    for sc, res in zip(scenarios, results, strict=True):
        assert_same(res, cq.simulate(sc, "qp"))
    rows = np.array([r.diagnostics["rows"] for r in results])
    relaxed = np.array([r.diagnostics["relaxed"] for r in results])
    stage = np.array([r.diagnostics["stage"] for r in results])
    # (measured: 2 of 4 swarms with a 0.1 m gap get rows, every one with 0.03 m; some
    # steps relax a row; most steps with rows are dual-newton's active set)
    assert relaxed.sum() > 0 and (rows.max(axis=1) > 0).sum() >= 5
    assert ((rows == 0) & (stage == STAGE2)).any() and ((rows > 0) & (stage == STAGE2)).any()


@pytest.mark.parametrize("options", [{"distance_constraints": False},
                                     {"closed_form_shortcut": False},
                                     {"law": "paper", "check_tolerance": 1e-8}])
def test_qp_options_batch_alike(options: dict[str, Any]) -> None:
    scenarios = [qp_varied("cylinder", seed) for seed in range(6)]
    results = cq.simulate_batch(scenarios, "qp", **options)
    for sc, res in zip(scenarios, results, strict=True):
        assert res.meta["batch"] == 6 and res.meta["options"] == options
        assert_same(res, cq.simulate(sc, "qp", **options))


def test_unbatchable_qp_options_run_one_by_one() -> None:
    scenarios = [qp_varied("free", seed) for seed in range(3)]
    for options in ({"formulation": "weighted"}, {"solver": "clarabel"},
                    {"time_limit": 1.0}):
        results = cq.simulate_batch(scenarios, "qp", duration=0.05, **options)
        assert [r.meta.get("batch") for r in results] == [None] * 3
    # a different qp option is a different batch
    assert qp_batch.batchable(cq.QPOptions()) and not qp_batch.batchable(
        cq.QPOptions(formulation="weighted"))


MARKER = 0.777  # the failing swarm's first speed limit


def with_marker(count: int, bad: int) -> list[cq.Scenario]:
    scenarios = [qp_varied("large", seed) for seed in range(count)]
    speeds = scenarios[bad].max_speed.copy()
    speeds[0] = MARKER
    scenarios[bad] = scenarios[bad].replace(max_speed=speeds)
    return scenarios


def test_kernel_fault_hands_the_swarm_to_its_own_backend(
        monkeypatch: pytest.MonkeyPatch) -> None:
    bad = 2
    scenarios = with_marker(5, bad)
    real = qp_batch.solve_dual_newton_batch
    failed: list[float] = []

    def faulty(J: Any, task: Any, u: Any, sets: Any, **kw: Any) -> Any:
        if bool(np.any(sets.radius[:, 0] == MARKER)):
            failed.append(1.0)
            raise np.linalg.LinAlgError("injected fault")
        return real(J, task, u, sets, **kw)

    monkeypatch.setattr(qp_batch, "solve_dual_newton_batch", faulty)
    results = cq.simulate_batch(scenarios, "qp")
    monkeypatch.undo()
    assert failed
    for b, (sc, res) in enumerate(zip(scenarios, results, strict=True)):
        # every swarm, the failing one too (its own backend solved its steps)
        assert_same(res, cq.simulate(sc, "qp"))
        assert ("faults" in res.meta) == (b == bad)
    faults = results[bad].meta["faults"]
    assert faults and all("injected fault" in f["error"] for f in faults)
    stage = results[bad].diagnostics["stage"]
    assert sorted(f["step"] for f in faults) == np.flatnonzero(stage != CLOSED).tolist()


def test_failing_swarm_holds_position_and_others_go_on(
        monkeypatch: pytest.MonkeyPatch) -> None:
    bad = 1
    scenarios = with_marker(4, bad)
    real_kernel = qp_batch.solve_dual_newton_batch
    real_solve = backend_module.QPBackend.solve

    def kernel(J: Any, task: Any, u: Any, sets: Any, **kw: Any) -> Any:
        if bool(np.any(sets.radius[:, 0] == MARKER)):
            raise FloatingPointError("injected kernel fault")
        return real_kernel(J, task, u, sets, **kw)

    def solve(self: Any, problem: Any, rows: Any = None) -> Any:
        if problem.time >= 0.2 and problem.max_speed[0] == MARKER:
            raise np.linalg.LinAlgError("injected solve fault")
        return real_solve(self, problem, rows)

    monkeypatch.setattr(qp_batch, "solve_dual_newton_batch", kernel)
    monkeypatch.setattr(backend_module.QPBackend, "solve", solve)
    results = cq.simulate_batch(scenarios, "qp")
    monkeypatch.undo()
    for b, (sc, res) in enumerate(zip(scenarios, results, strict=True)):
        if b != bad:
            assert_same(res, cq.simulate(sc, "qp"))
            assert "faults" not in res.meta
    res = results[bad]
    held = [f["step"] for f in res.meta["faults"] if "solve fault" in f["error"]]
    assert held == list(range(20, 30))
    alone = cq.simulate(scenarios[bad], "qp", duration=0.2)
    np.testing.assert_allclose(res.positions[:21], alone.positions, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(res.velocities[20:], 0.0)
    np.testing.assert_array_equal(res.positions[20:],
                                  np.broadcast_to(res.positions[20], (11, 20, 3)))
    assert not res.diagnostics["converged"][20:].any()
    assert (res.diagnostics["stage"][20:] == Stage.FALLBACK_STOP.code).all()


@pytest.mark.parametrize("law", ["smooth", "paper"])  # braking barrier / paper's row
def test_row_screen_finds_every_swarm_with_rows(law: str, rng: np.random.Generator) -> None:
    from capswarm_qp.backends.qp.batch_rows import RowScreen
    from capswarm_qp.step.batch import BatchBuilder
    from capswarm_qp.step.builder import StepBuilder

    scenarios = [qp_varied("cylinder", seed) for seed in range(40)]
    settings = [sc.controller.updated(law=law) for sc in scenarios]
    builder = BatchBuilder(scenarios, settings, 0.01)
    screen = RowScreen(scenarios, settings, builder, 0.01, True)
    # states from spread out to packed: units around the objectives and the cylinder
    q = builder.initial.copy()
    q[:, :, :2] = (builder.objectives[:, :1, :2]
                   + rng.normal(size=(40, 4, 2)) * np.geomspace(0.05, 3.0, 40)[:, None, None])
    velocity = rng.normal(size=q.shape) * 0.3
    near = screen.near(q)
    alone = np.zeros(40, dtype=bool)
    for b, (sc, st) in enumerate(zip(scenarios, settings, strict=True)):
        single = StepBuilder(sc, st, distance_rows=True, dt=0.01)
        rows = single.build(q[b], 0.0, velocity[b], velocity[b]).rows
        assert rows is not None
        alone[b] = rows.count > 0
    np.testing.assert_array_equal(near, alone)  # a superset, and here not a wider one
    assert 5 <= alone.sum() <= 35


def test_batched_set_tests_decide_as_the_single_ones(rng: np.random.Generator) -> None:
    from capswarm_qp.backends.balls import VelocitySets
    from capswarm_qp.backends.qp.closed_form import meets_constraints
    from capswarm_qp.geometry.distance import DistanceRows

    B, n = 200, 5
    radius = rng.uniform(0.5, 1.5, (B, n))
    center = rng.normal(size=(B, n, 3)) * 0.2
    rate = rng.uniform(0.2, 0.5, (B, n))
    for sets in (VelocitySets(radius), VelocitySets(radius, center, rate)):
        spread = rng.uniform(0.02, 0.4, (B, 1, 1))
        x = (0.0 if sets.center is None else center) + rng.normal(size=(B, n, 3)) * spread
        x[3, 2, 1] = np.nan
        batched = qp_batch.meets_sets(x, sets)
        excess = qp_batch._excess(x, sets)
        for b in range(B):
            one = (VelocitySets(radius[b]) if sets.center is None
                   else VelocitySets(radius[b], center[b], rate[b]))
            assert batched[b] == meets_constraints(x[b], one, DistanceRows.empty())
            if b != 3:
                assert excess[b] == pytest.approx(one.excess(x[b]), abs=1e-15)
        assert 20 < batched.sum() < B - 20  # both answers occur


def test_batched_arithmetic_fault_hands_every_swarm_over(
        monkeypatch: pytest.MonkeyPatch) -> None:
    scenarios = [qp_varied("free", seed, duration=0.1) for seed in range(3)]
    calls = counting(monkeypatch)

    def broken(*args: Any, **kwargs: Any) -> Any:
        raise np.linalg.LinAlgError("injected row-space fault")

    monkeypatch.setattr(qp_batch, "RowSpace", broken)
    results = cq.simulate_batch(scenarios, "qp")
    monkeypatch.undo()
    assert len(calls) == 3 * 10  # every swarm, every step on its own backend
    for sc, res in zip(scenarios, results, strict=True):
        assert_same(res, cq.simulate(sc, "qp"))


def test_a_backend_takes_a_first_adapter_of_its_own_solver_only() -> None:
    """The batch gives each swarm's backend its HandedOver adapter through the
    constructor (no edit of another object's chain); one of another solver is refused."""
    from capswarm_qp.backends.qp.backend import QPBackend
    from capswarm_qp.errors import OptionError

    sc = qp_varied("cylinder", 1)
    opts = cq.QPOptions()
    first = qp_batch.HandedOver(opts, sc.n_units)
    backend = QPBackend(sc.n_units, sc.controller, opts, first=first)
    assert backend.chain[0] is first and [a.name for a in backend.chain] == [
        a.name for a in QPBackend(sc.n_units, sc.controller, opts).chain]
    with pytest.raises(OptionError, match="first solver given is 'dual-newton'"):
        QPBackend(sc.n_units, sc.controller, cq.QPOptions(solver="clarabel"), first=first)
