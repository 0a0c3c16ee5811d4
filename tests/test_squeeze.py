"""Rows that do not give way (issue 24, item 2): seven units pressed together beside a
sphere by a demand above the swarm's total capability (V_d = 50 against sum(G) = 7).

Under the braking barrier each distance row counts on ``safety.brake_share`` of its units'
braking a_max dt (``formulations/plants.md``, "One unit, several rows"). Counting on all of
it (``brake_share = 1``), a unit pressed between two others is asked to brake for both at
once, the limits cannot meet every row, rows are relaxed and the layouts below cross
d_safe (by 2.1 mm, 0.14 mm and 0.06 mm, measured); with the default share of 1/2 they hold
it, and any row that is still relaxed is reported by the run summary as a fault.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import capswarm_qp as cq
from capswarm_qp.interfaces.report import format_summary, summarize

#: the layouts (units' starts [m]) of the squeeze: around x = 2.8 m, beside a sphere of
#: radius 1 m at (0, 0, 2) whose objective sits 0.15 m off its surface
LAYOUTS = {
    "a": [[3.541, 0.413, 2.480], [2.821, 0.412, 2.167], [3.076, -0.068, 1.337],
          [3.263, -0.871, 1.892], [2.708, -0.469, 2.276], [2.710, -0.197, 2.234],
          [2.586, 0.625, 2.158]],
    "b": [[2.861, 1.04, 1.646], [3.061, -0.088, 2.255], [2.797, -0.253, 1.61],
          [4.18, -0.035, 1.093], [2.508, 0.305, 1.775], [3.412, 0.451, 1.931],
          [2.588, -0.452, 1.685]],
    "c": [[2.224, -0.321, 2.279], [1.787, 0.174, 1.738], [2.849, -0.034, 2.091],
          [3.112, -0.341, 2.639], [3.127, 0.38, 2.524], [3.154, 0.38, 2.034],
          [2.158, -0.061, 1.654]],
}


def squeeze(layout: str, share: float | None = None) -> cq.Scenario:
    safety = {} if share is None else {"brake_share": share}
    data = {
        "name": f"squeeze_{layout}", "sim": {"dt": 0.01, "duration": 3.0},
        "controller": {"K": 0.2}, "safety": safety,
        "capability": {"G": 1.0, "A": 0.3, "k": 1.0, "M": 2.0},
        "defaults": {"max_speed": 1.0, "radius": 0.1},
        "obstacles": [{"type": "sphere", "center": [0.0, 0.0, 2.0], "radius": 1.0}],
        "units": [{"position": p} for p in LAYOUTS[layout]],
        "objectives": [{"position": [1.15, 0.0, 2.0], "desired": 50.0}],
    }
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", cq.CapswarmWarning)  # V_d above sum(G): meant
        return cq.scenario_from_dict(data)


def worst_gap(P: np.ndarray, sc: cq.Scenario) -> float:
    """Smallest unit-unit surface gap over the samples ``P`` ``(T, n, 3)``, from all pairs
    (n = 7) [m]."""
    d = np.linalg.norm(P[:, :, None] - P[:, None], axis=3)
    gap = d - sc.radius[None, :, None] - sc.radius[None, None, :]
    gap[:, np.arange(sc.n_units), np.arange(sc.n_units)] = np.inf
    return float(gap.min())


@pytest.mark.parametrize("law", ["smooth", "paper"])
@pytest.mark.parametrize("layout", ["a", "b"])
def test_squeeze_holds_d_safe(layout: str, law: str) -> None:
    sc = squeeze(layout)
    assert worst_gap(sc.initial_positions[None], sc) > sc.safety.d_safe  # every start outside it
    res = cq.simulate(sc, "qp", law=law)
    assert worst_gap(res.positions, sc) >= sc.safety.d_safe - 1e-9
    assert int(res.diagnostics["relaxed"].sum()) == 0
    text = format_summary(summarize(res, sc))
    assert "distance rows relaxed      never" in text
    assert "BELOW" not in text


def test_a_relaxed_row_is_reported_as_a_fault() -> None:
    """Counting on all of each unit's braking, layout a relaxes rows and crosses d_safe:
    the summary says so (the gap below d_safe, the relaxed steps as a fault)."""
    sc = squeeze("a", share=1.0)
    res = cq.simulate(sc, "qp", duration=1.5)
    gap = worst_gap(res.positions, sc)
    assert gap < sc.safety.d_safe - 1e-3
    s = summarize(res, sc)
    assert s.min_unit_gap == pytest.approx(gap, abs=1e-12)
    assert s.relaxed_steps is not None and s.relaxed_steps > 0
    assert s.max_relaxation > 0.01
    text = format_summary(s)
    assert "BELOW IT" in text and "distance rows relaxed      FAULT: on " in text


@pytest.mark.acceptance
@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_squeeze_holds_d_safe_for_longer(layout: str) -> None:
    sc = squeeze(layout)
    res = cq.simulate(sc, "qp", duration=8.0)
    assert worst_gap(res.positions, sc) >= sc.safety.d_safe - 1e-9
    assert int(res.diagnostics["relaxed"].sum()) == 0


def test_rows_the_rate_balls_imply_are_left_out_with_the_same_answer(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A row with bound <= floor - s_i - s_j holds for every command of the rate balls:
    the programs leave it out. On the same step problems (a benchmark scene, 60 steps from
    rest), against a backend that keeps every row in its programs: every row of the step
    is met by the answer, and where the task can be met (stage 2) the answers are the same
    to 1e-9 m/s."""
    from capswarm_qp.backends.qp import backend as qp_backend
    from capswarm_qp.interfaces.bench import bench_scenario
    from capswarm_qp.step.limits.distance import implied_rows_left_out

    sc = bench_scenario(100, 10, 0)
    pruned, full = cq.Controller(sc, backend="qp"), cq.Controller(sc, backend="qp")
    res = cq.simulate(sc, "qp", duration=0.6)
    left_out = compared = 0
    for k in range(res.n_steps):
        problem = pruned.build(res.positions[k], float(res.t[k]))
        assert problem.rows is not None and problem.rate is not None
        kept = implied_rows_left_out(problem.rows, problem.rate[1])
        left_out += problem.rows.count - kept.count
        a = pruned.solve(problem)
        monkeypatch.setattr(qp_backend, "implied_rows_left_out", lambda rows, radius: rows)
        b = full.solve(problem)
        monkeypatch.undo()
        assert a.stage == b.stage and a.rows == b.rows == problem.rows.count
        assert problem.rows.violation(a.qdot).max(initial=0.0) <= 1e-9
        if a.stage == cq.Stage.STAGE2:
            np.testing.assert_allclose(a.qdot, b.qdot, atol=1e-9)
            compared += 1
        pruned.accept(a)
    assert left_out >= 60 and compared >= 40


@pytest.mark.parametrize("n", [7, 60])
def test_the_smallest_unit_gap_against_all_pairs_with_unequal_bodies(n: int) -> None:
    """``Result.min_unit_gap`` against every pair, bodies of unequal radii, some
    overlapping: all pairs at once for 7 units, KD-tree pairs within the closest centres
    plus the radii's spread for 60 (above ``SMALL_N``)."""
    sc = squeeze("a")
    rng = np.random.default_rng(3)
    radius = rng.uniform(0.05, 0.4, size=n)
    res = cq.simulate(sc, "qp", duration=0.05)
    P = rng.uniform(-1.0, 1.0, size=(6, n, 3)) * (n / 7.0) ** (1.0 / 3.0)
    res.positions = P
    d = np.linalg.norm(P[:, :, None] - P[:, None], axis=3)
    gap = d - radius[None, :, None] - radius[None, None, :]
    gap[:, np.arange(n), np.arange(n)] = np.inf
    np.testing.assert_allclose(res.min_unit_gap(radius), gap.min(axis=(1, 2)), atol=1e-12)
    assert (gap.min(axis=(1, 2)) < 0).any()  # the case with overlapping bodies is there
