"""When every solver fails, the qp backend's fallback keeps the distance rows (issue 16,
item 2): closed-loop runs that measure the gap, and the scaling against a brute-force
reference."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import capswarm_qp as cq
from capswarm_qp.backends.qp import backend as qp_backend
from capswarm_qp.backends.qp.row_fallback import keep_rows
from capswarm_qp.backends.qp.solvers import SOLVERS
from capswarm_qp.backends.solution import StepSolution
from capswarm_qp.enums import Stage
from capswarm_qp.errors import SolveFailure
from capswarm_qp.geometry.distance import DistanceRows
from capswarm_qp.geometry.neighbours import min_pair_distance
from capswarm_qp.testing import make_doc

FALLBACKS = {Stage.FALLBACK_PINV.code, Stage.FALLBACK_SCALED.code, Stage.FALLBACK_STOP.code}


@pytest.fixture
def every_solver_fails(monkeypatch: pytest.MonkeyPatch) -> None:
    def fail(self: Any, prog: Any, x0: Any) -> Any:
        raise SolveFailure("made to fail")

    for cls in SOLVERS.values():
        monkeypatch.setattr(cls, "solve", fail)


def crossing(K_N: float, y0: float, z: float = 1.0) -> cq.Scenario:
    """A unit heading for an objective beyond a cylinder (the issue's case at a normal
    altitude)."""
    return cq.scenario_from_dict(make_doc(
        np.array([[-3.0, y0, z]]), np.array([[3.0, 0.0, z]]), [0.9],
        defaults={"radius": 0.1}, controller={"K_N": K_N}, sim={"duration": 12.0},
        obstacles=[{"type": "cylinder", "center": [0.0, 0.0], "radius": 0.5}]))


def gaps(res: cq.Result, sc: cq.Scenario) -> tuple[float, float, float]:
    """Smallest unit-unit, unit-obstacle and unit-objective surface gaps of a run [m]."""
    r = float(sc.radius.max())
    unit = (min(min_pair_distance(p) for p in res.positions) - 2 * r if sc.n_units > 1
            else np.inf)
    obstacle = float(res.obstacle_clearance(sc.obstacles).min()) - r
    d = np.linalg.norm(res.positions[:, :, None, :] - sc.objective_positions[None, None],
                       axis=3)
    objective = float(d.min()) - r - sc.safety.objective_radius
    return unit, obstacle, objective


@pytest.mark.parametrize("formulation", ["strict", "weighted"])
@pytest.mark.parametrize(("K_N", "y0"), [(0.0, 0.0), (0.0, 0.2), (1000.0, 0.0)])
def test_every_solver_failing_keeps_the_gap_to_an_obstacle(every_solver_fails: None,
                                                           formulation: str, K_N: float,
                                                           y0: float) -> None:
    sc = crossing(K_N, y0)
    res = cq.simulate(sc, backend="qp", formulation=formulation)
    stages = set(np.unique(res.diagnostics["stage"]).tolist())
    assert stages - {Stage.CLOSED_FORM.code} <= FALLBACKS and stages & FALLBACKS
    _, obstacle, _ = gaps(res, sc)
    assert obstacle >= sc.safety.d_safe - 1e-9, obstacle  # main: -0.60 m with K_N = 0
    if K_N == 0.0:  # the law alone heads into the cylinder: the fallback had to scale it
        assert Stage.FALLBACK_SCALED.code in stages


def test_solver_time_limits_keep_the_gap(scenarios_dir: Any) -> None:
    sc = crossing(0.0, 0.0)
    res = cq.simulate(sc, backend="qp", solver="clarabel", time_limit=1e-9, fallback=())
    assert set(np.unique(res.diagnostics["stage"]).tolist()) & FALLBACKS
    assert gaps(res, sc)[1] >= sc.safety.d_safe - 1e-9


def test_the_fallback_step_says_what_it_did(every_solver_fails: None) -> None:
    sc = crossing(0.0, 0.0)
    res = cq.simulate(sc, backend="qp", duration=12.0)
    k = int(np.flatnonzero(res.diagnostics["stage"] == Stage.FALLBACK_SCALED.code)[0])
    ctrl = cq.Controller(sc, "qp")
    ctrl.reset(res.velocities[k - 1])  # the command before step k, as in the run
    sol = ctrl.step_full(res.positions[k], float(res.t[k]))
    assert sol.stage == Stage.FALLBACK_SCALED and sol.solver == "pinv"
    assert any("slowed down to meet the distance rows" in e for e in sol.events)
    assert sol.status == cq.Status.FALLBACK and sol.fallbacks == len(ctrl.solver.chain) + 1


def hostile(problem: Any, settings: Any) -> StepSolution:
    """A fallback law that drives every unit at full speed to the swarm's centre."""
    P = problem.positions
    to_centre = P.mean(axis=0) - P
    norm = np.maximum(np.linalg.norm(to_centre, axis=1, keepdims=True), 1e-12)
    return StepSolution(qdot=problem.max_speed[:, None] * to_centre / norm)


def test_a_hostile_fallback_law_cannot_close_any_gap(every_solver_fails: None,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(qp_backend, "solve_pinv", hostile)
    rng = np.random.default_rng(4)
    pts: list[np.ndarray] = []
    while len(pts) < 12:  # a ring of units around a cylinder and an objective
        a = rng.uniform(0, 2 * np.pi)
        p = np.array([2.0 * np.cos(a), 2.0 * np.sin(a), rng.uniform(0.6, 1.4)])
        if all(np.linalg.norm(p - q) >= 0.5 for q in pts):
            pts.append(p)
    doc = make_doc(np.array(pts), np.array([[0.0, 1.0, 1.0], [3.5, 0.0, 1.0]]), [1.0, 0.5],
                   defaults={"radius": 0.1}, sim={"duration": 4.0},
                   obstacles=[{"type": "cylinder", "center": [0.0, -0.6], "radius": 0.4}])
    sc = cq.scenario_from_dict(doc)
    res = cq.simulate(sc, backend="qp")
    unit, obstacle, objective = gaps(res, sc)
    d_safe = sc.safety.d_safe
    assert min(unit, obstacle, objective) >= d_safe - 1e-9, (unit, obstacle, objective)
    # the hostile law alone would close them: the units did approach
    assert np.linalg.norm(res.positions[-1] - res.positions[0], axis=1).max() > 0.5


# ------------------------------------------------------------------ the scaling itself
def random_rows(rng: np.random.Generator, n: int, k: int) -> DistanceRows:
    i = rng.integers(0, n, k)
    j = np.where(rng.random(k) < 0.6, rng.integers(0, n, k), -1)
    j = np.where(j == i, -1, j)
    normal = rng.normal(size=(k, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    gap = rng.uniform(-0.02, 0.6, k)
    bound = -5.0 * (gap - 0.05)
    kind = np.where(j >= 0, 0, 1).astype(np.int8)
    return DistanceRows(i.astype(np.intp), j.astype(np.intp), kind, np.zeros(k, np.intp),
                        normal, gap, bound)


def groups_by_flood_fill(n: int, rows: DistanceRows) -> list[set[int]]:
    """Independent reference: groups of units linked by unit-unit rows."""
    left, out = set(range(n)), []
    links = [(a, b) for a, b in zip(rows.i.tolist(), rows.j.tolist(), strict=True) if b >= 0]
    while left:
        todo, seen = [left.pop()], set()
        while todo:
            u = todo.pop()
            seen.add(u)
            for a, b in links:
                for x, y in ((a, b), (b, a)):
                    if x == u and y not in seen:
                        todo.append(y)
                        left.discard(y)
        out.append(seen)
    return out


@pytest.mark.parametrize("seed", range(40))
def test_keep_rows_is_the_largest_scale_per_group(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, k = int(rng.integers(2, 12)), int(rng.integers(1, 25))
    rows = random_rows(rng, n, k)
    qdot = rng.normal(size=(n, 3))
    kept = keep_rows(qdot, rows)
    relaxed = np.minimum(rows.bound, 0.0)
    assert np.all(rows.values(kept.qdot) >= relaxed)  # every row n . x >= min(b, 0)
    for group in groups_by_flood_fill(n, rows):
        g = sorted(group)
        s = np.linalg.norm(kept.qdot[g], axis=1) / np.linalg.norm(qdot[g], axis=1)
        assert np.ptp(s) <= 1e-12 and 0.0 <= s[0] <= 1.0  # one scale per group

        def feasible(scale: float, g: list[int] = g) -> bool:
            trial = kept.qdot.copy()
            trial[g] = scale * qdot[g]
            return bool(np.all(rows.values(trial) >= relaxed - 1e-15))

        lo, hi = 0.0, 1.0  # bisection for the largest feasible scale of this group
        if feasible(1.0):
            lo = 1.0
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if feasible(mid) else (lo, mid)
        assert abs(s[0] - lo) <= 1e-9


def test_zero_velocity_is_the_last_resort() -> None:
    rng = np.random.default_rng(1)
    rows = random_rows(rng, 5, 8)
    rows.normal[0] = np.nan  # a row the scaled command cannot be checked against
    rows.bound[0] = -1.0
    kept = keep_rows(rng.normal(size=(5, 3)), rows)
    assert kept.stopped and np.all(kept.qdot == 0.0)
