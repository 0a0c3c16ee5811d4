"""Liveness: the sidestep (capswarm_qp/step/sidestep.py) that breaks a head-on standstill,
and the deadlock figures of a run (capswarm_qp/sim/liveness.py)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import capswarm_qp as cq
from capswarm_qp.sim.liveness import PAIR_MARGIN, deadlocks
from capswarm_qp.sim.outcome import REST_SPEED, outcome
from capswarm_qp.step.sidestep import URGENT, sidestep


def head_on(**controller: object) -> cq.Scenario:
    """A camera unit and a thermal unit 12 m apart on one line, each serving the objective
    beside the other's start (the only one its sensor counts for), through a 1.2 m gap
    between two posts: each straight way runs into the other's objective."""
    doc = {
        "sim": {"dt": 0.01, "duration": 30.0},
        "controller": {"K": 0.5, **controller},
        "modalities": [{"name": "camera", "G": 1.0, "A": 0.3, "k": 1.0},
                       {"name": "thermal", "G": 1.0, "A": 0.3, "k": 1.0}],
        "defaults": {"radius": 0.15, "max_speed": 1.0},
        "units": [{"position": [-6.0, 0.0, 1.0], "capabilities": {"camera": {}}},
                  {"position": [6.0, 0.0, 1.0], "capabilities": {"thermal": {}}}],
        "objectives": [{"position": [4.5, 0.0, 1.0], "desired": {"camera": 0.9}},
                       {"position": [-4.5, 0.0, 1.0], "desired": {"thermal": 0.9}}],
        "obstacles": [{"type": "cylinder", "center": [0.0, 1.1], "radius": 0.5},
                      {"type": "cylinder", "center": [0.0, -1.1], "radius": 0.5}],
    }
    return cq.scenario_from_dict(doc)


def _final_error(res: cq.Result) -> float:
    V, Vd, _ = res.task_series()
    return float(np.abs(V[-1] - Vd[-1]).max())


def _min_gap(sc: cq.Scenario, res: cq.Result) -> float:
    d = np.linalg.norm(res.positions[:, 0] - res.positions[:, 1], axis=1)
    return float(d.min() - sc.radius.sum())


# -- the sidestep, term by term -------------------------------------------------------

def test_sidestep_is_the_closed_form(rng: np.random.Generator) -> None:
    P, n = 3, 5
    J = rng.normal(size=(P, n, 3))
    task = np.array([0.2, -0.1, 0.05])
    f = rng.uniform(0.1, 1.0, size=(P, n))
    u_avoid = rng.normal(size=(n, 3))
    K, gain = 0.5, 1.3
    s = sidestep(u_avoid, J, task, f, K, gain)
    for i in range(n):  # one unit at a time, from the formula of the module docstring
        t = sum(task[r] * J[r, i] for r in range(P))
        that = t / np.linalg.norm(t)
        against = max(0.0, -float(u_avoid[i] @ that))
        e = sum(abs(task[r]) * f[r, i] for r in range(P)) / f[:, i].sum()
        x = min(1.0, e / (K * URGENT))
        want = gain * against * x * x * (3 - 2 * x) * np.cross(that, [0.0, 0.0, 1.0])
        np.testing.assert_allclose(s[i], want, rtol=1e-13, atol=1e-15)
    assert (np.abs(s).sum(axis=1) > 0).sum() >= 2  # the draw has opposing units
    # horizontal, across the pull, and to its right
    pull = np.einsum("p,pna->na", task, J)
    assert np.all(s[:, 2] == 0.0)
    np.testing.assert_allclose(np.einsum("na,na->n", s, pull), 0.0, atol=1e-13)
    assert np.all(np.cross(pull, s)[:, 2] <= 1e-15)  # s is clockwise of the pull, seen from above


def test_sidestep_vanishes_when_nothing_opposes_or_the_task_is_met(
        rng: np.random.Generator) -> None:
    P, n = 2, 4
    J = rng.normal(size=(P, n, 3))
    task = np.array([0.3, 0.1])
    f = rng.uniform(0.1, 1.0, size=(P, n))
    pull = np.einsum("p,pna->na", task, J)
    assert np.all(sidestep(pull, J, task, f, 0.5, 1.0) == 0.0)  # avoidance along the pull
    assert np.abs(sidestep(-pull, J, 1e-9 * task, f, 0.5, 1.0)).max() < 1e-10  # task met
    assert np.abs(sidestep(-pull, J, task, f, 0.5, 1.0)).max() > 0.1
    # a batch axis gives each swarm's own answer
    B = 3
    Jb, tb = np.stack([J] * B), np.stack([task * (b + 1) for b in range(B)])
    ub, fb = np.stack([-pull] * B), np.stack([f] * B)
    Kb, gb = np.full((B, 1), 0.5), np.array([[1.0], [0.0], [2.0]])
    sb = sidestep(ub, Jb, tb, fb, Kb, gb)
    for b in range(B):
        np.testing.assert_array_equal(sb[b], sidestep(-pull, J, tb[b], f, 0.5, gb[b, 0]))


def test_sidestep_is_off_under_the_paper_law() -> None:
    sc = head_on(law="paper")
    ref = cq.simulate(sc, "pinv", duration=2.0)
    off = cq.simulate(sc, "pinv", duration=2.0, sidestep=0.0)
    np.testing.assert_array_equal(ref.positions, off.positions)


# -- two units head-on ----------------------------------------------------------------

@pytest.mark.parametrize("backend", ["pinv", "qp"])
def test_two_units_head_on_through_a_gap_do_not_deadlock(backend: str) -> None:
    sc = head_on()
    stuck = cq.simulate(sc, backend, sidestep=0.0)
    o = outcome(stuck, sc)
    # without the sidestep each unit stops in front of the other's objective: the task
    # is far from met and the whole swarm stands still to the end
    assert _final_error(stuck) > 0.5
    assert [d.kind for d in o.deadlocks] == ["swarm"] and o.deadlocks[0].end >= 29.4
    res = cq.simulate(sc, backend)
    o = outcome(res, sc)
    assert _final_error(res) <= 1e-3
    assert o.moving.size == 0
    assert all(d.end < 5.0 for d in o.deadlocks)  # at most the wait before the turn
    # each passed the other: the camera unit ends east of the posts, the thermal west
    assert res.positions[-1, 0, 0] > 1.0 and res.positions[-1, 1, 0] < -1.0
    if backend == "qp":
        assert _min_gap(sc, res) >= sc.safety.d_safe - 1e-9


@pytest.mark.xfail(strict=True, reason="the pinv law keeps no distance between two units "
                   "that meet head-on at full speed: the null-space projection removes "
                   "the pair repulsion along the task's direction, and the rate-limited "
                   "command cannot brake within the repulsion's 0.5 m range (the bodies "
                   "overlap by 0.28 m)")
def test_pinv_keeps_two_head_on_units_apart() -> None:
    sc = head_on()
    res = cq.simulate(sc, "pinv")
    assert _min_gap(sc, res) >= 0.0


# -- deadlock figures -----------------------------------------------------------------

def _still_run(err: np.ndarray, chatter: float = 0.0, drift: float = 0.0
               ) -> tuple[cq.Scenario, cq.Result]:
    """A 4 s record of Example 1's units at their starts (unit 0 chattering by
    ``chatter`` m every other sample and drifting at ``drift`` m/s along x) with the
    coverage error ``err`` (T+1,) on objective 0."""
    sc = cq.load_scenario("scenarios/example_1.toml")
    res = cq.simulate(sc, "pinv", duration=4.0)
    T1 = res.t.size
    pos = np.broadcast_to(sc.initial_positions, (T1,) + sc.initial_positions.shape).copy()
    pos[1::2, 0, 0] += chatter
    pos[:, 0, 0] += drift * res.t
    cov = res.desired.copy()
    cov[:, 0] = res.desired[:, 0] - err
    return sc, dataclasses.replace(res, positions=pos, coverage=cov)


def test_a_standstill_with_the_task_unmet_is_a_deadlock() -> None:
    t = np.arange(401) * 0.01
    sc, res = _still_run(np.where(t >= 1.0, 0.2, 0.2 + (1.0 - t)), chatter=0.01)
    found = deadlocks(res, sc.radius, sc.safety.d_safe, REST_SPEED)
    # still from 0 s (the units never move), stuck from 1 s (the error stops shrinking):
    # the first 1 s window with less than 5 % progress starts where 0.2 >= 0.95 err(t),
    # t = 0.9895 s
    assert [d.kind for d in found] == ["swarm"]
    assert found[0].start == pytest.approx(0.99, abs=0.006) and found[0].end == 4.0


def test_converging_or_met_is_not_a_deadlock() -> None:
    t = np.arange(401) * 0.01
    sc, res = _still_run(0.5 * np.exp(-0.2 * t))  # K = 0.2 converging: 18 % per second
    assert deadlocks(res, sc.radius, sc.safety.d_safe, REST_SPEED) == []
    sc, res = _still_run(np.full(401, 5e-4))  # met (|V - Vd| <= 1e-3)
    assert deadlocks(res, sc.radius, sc.safety.d_safe, REST_SPEED) == []
    sc, res = _still_run(np.full(401, 0.2), drift=0.03)  # unit 0 flies on at 3 cm/s
    assert deadlocks(res, sc.radius, sc.safety.d_safe, REST_SPEED) == []


def test_a_pair_held_at_d_safe_is_a_deadlock() -> None:
    sc, res = _still_run(np.full(401, 0.2))
    pos = res.positions.copy()
    gap = sc.safety.d_safe + 0.5 * PAIR_MARGIN
    # units 0 and 1 pressed together from 2 s on; unit 2 keeps flying (no swarm stall)
    k2 = 200
    pos[k2:, 1] = pos[k2:, 0] + [sc.radius[0] + sc.radius[1] + gap, 0.0, 0.0]
    pos[:, 2, 1] += 0.05 * np.arange(pos.shape[0])
    found = deadlocks(dataclasses.replace(res, positions=pos), sc.radius,
                      sc.safety.d_safe, REST_SPEED)
    assert [(d.kind, d.units) for d in found] == [("pair", (0, 1))]
    assert found[0].start == pytest.approx(2.0, abs=0.11) and found[0].end == 4.0
    # a pair farther apart than d_safe + the margin is not held
    pos[k2:, 1, 0] += PAIR_MARGIN
    assert deadlocks(dataclasses.replace(res, positions=pos), sc.radius,
                     sc.safety.d_safe, REST_SPEED) == []


def _circling_run(err: np.ndarray, duration: float = 8.0) -> tuple[cq.Scenario, cq.Result]:
    """A record of Example 1's units, 0 and 1 circling their starts at 1 m/s on 0.5 m
    circles (back where they began every 3.1 s: their net displacement over a period is
    nil) and the others at their starts, with the coverage error ``err`` (T+1,)."""
    sc = cq.load_scenario("scenarios/example_1.toml")
    res = cq.simulate(sc, "pinv", duration=duration)
    T1 = res.t.size
    pos = np.broadcast_to(sc.initial_positions, (T1,) + sc.initial_positions.shape).copy()
    angle = res.t / 0.5  # 1 m/s on a 0.5 m radius
    for i in (0, 1):
        pos[:, i, 0] += 0.5 * (np.cos(angle) - 1.0)
        pos[:, i, 1] += 0.5 * np.sin(angle)
    cov = res.desired.copy()
    cov[:, 0] = res.desired[:, 0] - err
    return sc, dataclasses.replace(res, positions=pos, coverage=cov)


def test_motion_without_progress_is_a_livelock() -> None:
    t = np.arange(801) * 0.01
    sc, res = _circling_run(np.full(801, 0.2))
    found = deadlocks(res, sc.radius, sc.safety.d_safe, REST_SPEED)
    assert [(d.kind, d.units) for d in found] == [("livelock", (0, 1))]
    assert found[0].start == 0.0 and found[0].end == 8.0
    assert "units 0, 1 moving with the task unmet" in found[0].describe()
    # the same motion while the task converges (18 % per second), or once it is met, or
    # for less than LIVELOCK_TIME, is not
    for e, T in ((0.5 * np.exp(-0.2 * t), 8.0), (np.full(801, 5e-4), 8.0),
                 (np.full(401, 0.2), 4.0)):
        sc, res = _circling_run(e, T)
        assert deadlocks(res, sc.radius, sc.safety.d_safe, REST_SPEED) == []


def test_a_standstill_inside_a_livelock_window_is_the_standstill() -> None:
    """Units circling for 3 s, then the whole swarm still to 8 s, the task unmet and not
    improving: one swarm deadlock, no livelock (no 5 s window without the standstill)."""
    sc, res = _circling_run(np.full(801, 0.2))
    pos = res.positions.copy()
    pos[300:] = pos[300]
    found = deadlocks(dataclasses.replace(res, positions=pos), sc.radius,
                      sc.safety.d_safe, REST_SPEED)
    assert [d.kind for d in found] == ["swarm"]
