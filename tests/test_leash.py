"""The leash (capswarm_qp/step/leash.py, formulations/secondary_fields.md "The leash"):
the closed form against central differences of its potential, zero inside the radius,
batched against one by one, wired into the step, a unit pushed off held at the radius,
and off under the paper's law."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest
from cases import assert_same, varied

import capswarm_qp as cq
from capswarm_qp.interfaces.report import format_summary, summarize
from capswarm_qp.sim.outcome import outcome
from capswarm_qp.step.fields import FIELDS, SecondaryField
from capswarm_qp.step.leash import RAMP, leash, leash_radius
from capswarm_qp.testing import make_doc


def _psi(x: np.ndarray) -> np.ndarray:
    """Psi of the potential, written from its definition (Psi' = smoothstep)."""
    y = np.clip(x, 0.0, 1.0)
    return np.where(x >= 1.0, x - 0.5, y ** 3 - y ** 4 / 2.0)


def _potential(p: np.ndarray, objectives: np.ndarray, R: float, vmax: float) -> float:
    D = np.linalg.norm(p[None] - objectives, axis=1).min()
    return float(vmax * RAMP * _psi(np.array((D - R) / RAMP)))


def _terms(P: np.ndarray, O: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    diff = P[None, :, :] - O[:, None, :]  # (m, n, 3)
    return diff, np.linalg.norm(diff, axis=2)


def test_the_leash_is_minus_the_gradient_of_its_potential(
        rng: np.random.Generator) -> None:
    O = rng.uniform(-2.0, 2.0, (3, 3))
    R = 3.0
    # distances to the nearest objective spread over inside, the ramp and beyond
    P = O[rng.integers(0, 3, 40)] + rng.normal(size=(40, 3)) * rng.uniform(0.5, 6.0, (40, 1))
    vmax = rng.uniform(0.5, 2.0, 40)
    diff, dist = _terms(P, O)
    out = leash(diff, dist, R, vmax)
    assert out is not None
    h, checked = 1e-6, 0
    for i in range(40):
        sorted_d = np.sort(dist[:, i])
        if sorted_d[1] - sorted_d[0] < 1e-3:  # a tie of nearest objectives: no gradient
            continue
        grad = np.array([(_potential(P[i] + h * e, O, R, vmax[i])
                          - _potential(P[i] - h * e, O, R, vmax[i])) / (2 * h)
                         for e in np.eye(3)])
        np.testing.assert_allclose(out[i], -grad, atol=1e-7)
        checked += 1
    D = dist.min(axis=0)
    assert checked >= 35
    assert ((D > R) & (D < R + RAMP)).sum() >= 3 and (D >= R + RAMP).sum() >= 3
    # exactly zero inside the radius, the speed limit toward the objective beyond R + L
    np.testing.assert_array_equal(out[D <= R], 0.0)
    far = D >= R + RAMP
    np.testing.assert_allclose(np.linalg.norm(out[far], axis=1), vmax[far], rtol=1e-12)


def test_nothing_beyond_the_radius_gives_none(rng: np.random.Generator) -> None:
    O = rng.uniform(-1.0, 1.0, (2, 3))
    P = O[0] + rng.uniform(-1.0, 1.0, (5, 3))
    assert leash(*_terms(P, O), 10.0, np.ones(5)) is None
    assert leash(np.zeros((0, 5, 3)), np.zeros((0, 5)), 1.0, np.ones(5)) is None


def test_a_batch_of_radii_is_each_swarm_alone(rng: np.random.Generator) -> None:
    B, n, m = 4, 6, 2
    P, O = rng.uniform(-6.0, 6.0, (B, n, 3)), rng.uniform(-1.0, 1.0, (B, m, 3))
    diff = P[:, None, :, :] - O[:, :, None, :]
    dist = np.linalg.norm(diff, axis=3)
    radii = np.array([[2.0], [np.inf], [4.0], [0.5]])
    vmax = rng.uniform(0.5, 2.0, (B, n))
    out = leash(diff, dist, radii, vmax)
    assert out is not None
    for b in range(B):
        alone = leash(diff[b], dist[b], float(radii[b, 0]), vmax[b])
        if alone is None:
            np.testing.assert_array_equal(out[b], 0.0)
        else:
            np.testing.assert_array_equal(out[b], alone)
    np.testing.assert_array_equal(out[1], 0.0)


def test_the_radius_in_force() -> None:
    P = np.array([[3.0, 0.0, 1.0], [0.0, -7.0, 1.0]])
    O = np.array([[0.0, 0.0, 1.0], [0.0, -2.0, 1.0]])
    sc = cq.scenario_from_dict(make_doc(P, O))
    assert leash_radius(sc.controller, P, O) == pytest.approx(5.0 + 1.0)  # 5 m, plus 1 m
    assert leash_radius(sc.controller.updated(leash=2.5), P, O) == 2.5
    assert leash_radius(sc.controller.updated(law="paper"), P, O) is None
    with pytest.raises(cq.CapswarmError, match="leash"):
        cq.scenario_from_dict(make_doc(P, O, controller={"leash": 0.0}))


def test_the_step_adds_the_leash_beyond_the_radius() -> None:
    P = np.array([[0.5, 0.0, 1.0], [0.0, 4.5, 1.0]])
    O = np.array([[0.0, 0.0, 1.0]])
    sc = cq.scenario_from_dict(make_doc(P, O, 0.5))
    on = cq.build_step(sc, P, 0.0, settings=sc.controller.updated(leash=4.0))
    off = cq.build_step(sc, P, 0.0, settings=sc.controller.updated(leash=1e6))
    expect = leash(*_terms(P, O), 4.0, sc.max_speed)
    assert expect is not None and np.abs(expect[1]).max() > 0.1
    np.testing.assert_allclose(on.u - off.u, expect, atol=1e-15)
    np.testing.assert_array_equal(on.u_avoid, off.u_avoid)  # not an avoidance term


class _Outward(SecondaryField):
    """A constant push of 0.3 m/s along +x on the last unit (after the gain K_N)."""

    name: ClassVar[str] = "toy_outward"
    avoidance: ClassVar[bool] = False
    order: ClassVar[int] = 90

    @classmethod
    def create(cls, scenario: Any, settings: Any) -> _Outward:
        return cls()

    def value(self, ctx: Any) -> np.ndarray:
        v = np.zeros_like(ctx.positions)
        v[-1, 0] = 0.3 / ctx.settings.K_N
        return v


@pytest.fixture
def outward() -> Iterator[None]:
    """:class:`_Outward` registered (a batch with it registered runs each swarm alone:
    the batched step implements the built-in fields only)."""
    with FIELDS.registered(_Outward):
        yield


@pytest.mark.parametrize("backend", ["pinv", "qp"])
def test_a_unit_pushed_off_comes_to_rest_at_the_leash(
        backend: str, outward: None) -> None:
    """A unit that the task hardly needs (12 m out: |J column| 0.013) under a field
    that pushes it away: without the leash it leaves at the push's speed; with it, it
    comes to rest where the pull balances the push, S((D - R) / L) v_max = 0.3."""
    P = np.array([[0.8, 0.0, 1.0], [-0.8, 0.0, 1.0], [12.0, 0.0, 1.0]])
    O = np.array([[0.0, 0.0, 1.0]])
    sc = cq.scenario_from_dict(make_doc(P, O, 1.95, sim={"dt": 0.01, "duration": 30.0}))
    free = cq.simulate(sc, backend, leash=1e6)
    assert free.positions[-1, 2, 0] > 12.0 + 0.9 * 0.3 * 29.0  # it left at 0.3 m/s
    res = cq.simulate(sc, backend)
    R = 12.0 + 1.0
    x = np.linspace(0.0, 1.0, 100001)
    balance = R + RAMP * x[np.argmin(np.abs(x * x * (3 - 2 * x) - 0.3))]
    D = np.linalg.norm(res.positions[-1, 2] - O[0])
    assert D == pytest.approx(balance, abs=1e-3)
    where = outcome(res, sc)
    assert where.moving.size == 0
    V, Vd, _ = res.task_series()
    assert np.abs(V[-1] - Vd[-1]).max() <= 1e-3  # the others still meet the task


@pytest.mark.xfail(strict=True, reason="when the units that matter cannot meet the task "
                   "(here the sidestep keeps the two near units circling the objective at "
                   "0.97 m/s, V 0.97 against V_d 0.5), the pinv speed correction and the "
                   "qp's stage 1 use the far unit's column (|J| 0.013 at 12 m, 7.5e-4 at "
                   "15 m) before the leash, a secondary term: it is flown out at its speed "
                   "limit (pinv 15.8 m, qp 37.5 m at 30 s). A hard guard at R + L holds it "
                   "but stops units that cross between objectives (the head-on swap of "
                   "test_liveness: |V - V_d| 0.50 at 30 s)")
@pytest.mark.parametrize("backend", ["pinv", "qp"])
def test_a_unit_the_task_cannot_use_is_not_sent_away(
        backend: str, outward: None) -> None:
    P = np.array([[0.8, 0.0, 1.0], [-0.8, 0.0, 1.0], [12.0, 0.0, 1.0]])
    O = np.array([[0.0, 0.0, 1.0]])
    sc = cq.scenario_from_dict(make_doc(P, O, 0.5, sim={"dt": 0.01, "duration": 30.0}))
    res = cq.simulate(sc, backend)
    assert np.linalg.norm(res.positions[-1, 2] - O[0]) <= 12.0 + 1.0 + RAMP


def test_the_summary_reports_the_livelock(outward: None) -> None:
    """The case above, as the run summary tells it: the near units circle without end
    (and the far unit is pushed to and fro), the task unmet and not improving."""
    P = np.array([[0.8, 0.0, 1.0], [-0.8, 0.0, 1.0], [12.0, 0.0, 1.0]])
    O = np.array([[0.0, 0.0, 1.0]])
    sc = cq.scenario_from_dict(make_doc(P, O, 0.5, sim={"dt": 0.01, "duration": 30.0}))
    res = cq.simulate(sc, "pinv")
    found = outcome(res, sc).deadlocks
    assert [(d.kind, d.units) for d in found] == [("livelock", (0, 1, 2))]
    assert found[0].start < 6.0 and found[0].end == 30.0
    line = [ln for ln in format_summary(summarize(res, sc)).splitlines()
            if ln.startswith("deadlocks, livelocks")]
    assert line and "NO: 1 (units 0, 1, 2 moving with the task unmet" in line[0]


def test_the_paper_law_has_no_leash() -> None:
    sc = cq.load_scenario(Path(__file__).resolve().parent.parent / "scenarios" / "example_4.toml")
    ref = cq.simulate(sc, "pinv", duration=3.0, law="paper")
    wide = cq.simulate(sc, "pinv", duration=3.0, law="paper", leash=1e6)
    tight = cq.simulate(sc, "pinv", duration=3.0, law="paper", leash=0.5)
    np.testing.assert_array_equal(ref.positions, wide.positions)
    assert np.abs(tight.positions - ref.positions).max() > 0.01  # set, it acts


def test_the_leash_batches_alike() -> None:
    """A batch with the leash set tight (so that it acts) gives each swarm's run alone,
    and the leash acts in every run: with it off, every trajectory differs (all but one by
    over 1 mm)."""
    scenarios = [varied("free", seed, duration=1.0) for seed in range(8)]
    results = cq.simulate_batch(scenarios, leash=0.6)
    assert [r.meta["batch"] for r in results] == [8] * 8
    for sc, res in zip(scenarios, results, strict=True):
        assert_same(res, cq.simulate(sc, leash=0.6))
    off = cq.simulate_batch(scenarios, leash=1e6)
    moved = [float(np.abs(a.positions - b.positions).max())
             for a, b in zip(results, off, strict=True)]
    assert min(moved) > 1e-9 and sorted(moved)[1] > 1e-3, moved  # far above round-off
