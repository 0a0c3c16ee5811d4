"""Closed-loop runs with several modalities: ``scenarios/multimodal.toml`` with both
backends (every asked pair reached, non-carriers never pulled, qp = pinv when nothing is
active, feed-forward and promotion on the stacked task), more task rows than coordinates,
and the results, figure and summary with a modality axis."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import capswarm_qp as cq
from capswarm_qp.backends.pinv import promoted_units, solve_pinv
from capswarm_qp.backends.row_space import RowSpace
from capswarm_qp.testing import dense_reference


# ------------------------------------------------------------------ closed loop
@pytest.fixture(scope="module")
def multimodal_runs() -> dict[str, tuple[cq.Scenario, cq.Result]]:
    path = Path(__file__).resolve().parent.parent / "scenarios" / "multimodal.toml"
    sc = cq.load_scenario(path)
    return {backend: (sc, cq.simulate(sc, backend)) for backend in ("pinv", "qp")}


@pytest.mark.parametrize("backend", ["pinv", "qp"])
def test_multimodal_reaches_every_asked_pair(
        multimodal_runs: dict[str, tuple[cq.Scenario, cq.Result]], backend: str) -> None:
    sc, res = multimodal_runs[backend]
    assert res.coverage.shape == (res.t.size, sc.n_objectives, 2)
    asked = ~np.isnan(res.desired[-1])
    assert asked.sum() == sc.n_task == 4
    V, Vd, labels = res.task_series()
    assert labels == ["0 camera", "1 thermal", "2 camera", "2 thermal"]
    assert np.abs(V[-1] - Vd[-1]).max() <= 1e-3
    # the recorded coverage is the model's at the recorded positions
    np.testing.assert_allclose(V[-1], cq.coverage(sc, res.positions[-1])[0], rtol=1e-12)
    assert np.all(np.isnan(res.coverage[:, ~asked]))
    assert np.all(res.speed_ratio(sc.max_speed) <= 1.0 + 1e-9)


@pytest.mark.parametrize("backend", ["pinv", "qp"])
def test_lacking_units_have_zero_columns_along_the_trajectories(
        multimodal_runs: dict[str, tuple[cq.Scenario, cq.Result]], backend: str) -> None:
    sc, res = multimodal_runs[backend]
    model = sc.capability_model
    lacking = ~model.carries[model.pair_modality]  # (P, n)
    for q in res.positions[::10]:
        V, J = cq.coverage(sc, q)
        assert np.all(J[lacking] == 0.0)


def pull_scenario(carried: str) -> cq.Scenario:
    """Two camera units far west and south of a camera-only objective, unit 2 (carrying
    ``carried``) 2 m east of it, and a thermal objective whose demand the thermal units
    already meet at the start."""
    doc: dict[str, Any] = {
        "sim": {"duration": 15.0},
        "modalities": [{"name": "camera"}, {"name": "thermal", "k": 1.5, "A": 0.5}],
        "units": [{"position": [-5.0, 0.0, 1.0], "capabilities": {"camera": {}}},
                  {"position": [0.0, -5.0, 1.0], "capabilities": {"camera": {}}},
                  {"position": [2.0, 0.0, 1.0], "capabilities": {carried: {}}},
                  {"position": [8.0, 1.5, 1.0], "capabilities": {"thermal": {}}}],
        "objectives": [{"position": [0.0, 0.0, 1.0], "desired": {"camera": 1.95}},
                       {"position": [8.0, 0.0, 1.0], "desired": {"thermal": 0.0}}]}
    V, _ = cq.coverage(cq.scenario_from_dict(doc), np.array([u["position"] for u in
                                                            doc["units"]]))
    doc["objectives"][1]["desired"] = {"thermal": float(V[1])}
    return cq.scenario_from_dict(doc)


@pytest.mark.parametrize(("backend", "options"), [
    ("pinv", {}), ("qp", {}), ("qp", {"closed_form_shortcut": False}),
    ("qp", {"closed_form_shortcut": False, "solver": "dual-newton"})])
def test_a_unit_lacking_a_modality_is_not_pulled_by_an_objective_asking_only_for_it(
        backend: str, options: dict[str, object]) -> None:
    sc = pull_scenario("thermal")
    res = cq.simulate(sc, backend, **options)
    V, Vd, _ = res.task_series()
    assert V[-1, 0] - V[0, 0] > 0.1  # the camera units were pulled in
    moved = float(np.linalg.norm(res.positions[:, 2] - res.positions[0, 2], axis=1).max())
    # exact for the pinv law and the qp closed form; at solver precision otherwise
    assert moved <= (0.0 if options.get("closed_form_shortcut", True) else 1e-9)
    # the same unit with a camera instead is pulled toward the objective
    given = cq.simulate(pull_scenario("camera"), backend, **options)
    d = np.linalg.norm(given.positions[:, 2] - sc.objective_positions[0], axis=1)
    assert d[0] - d.min() > 0.2


def test_qp_equals_pinv_when_nothing_is_active(
        multimodal_runs: dict[str, tuple[cq.Scenario, cq.Result]]) -> None:
    sc, res = multimodal_runs["pinv"]
    fast = sc.replace(max_speed=100.0)
    builder = cq.Controller(fast).builder
    worst, checked = 0.0, 0
    for s in range(0, res.n_steps, 400):
        prob = builder.build(res.positions[s], res.t[s])
        ref = solve_pinv(prob, fast.controller)
        if ref.iterations or ref.clipped or ref.promoted.size:
            continue
        for solver in ("clarabel", "dual-newton"):
            sol = cq.Controller(fast, "qp", solver=solver, distance_constraints=False,
                                closed_form_shortcut=False).solve(prob)
            assert sol.stage == "stage2" and sol.fallbacks == 0
            worst = max(worst, float(np.abs(sol.qdot - ref.qdot).max()))
        checked += 1
    assert checked >= 10 and worst <= 1e-7


def test_more_task_rows_than_coordinates_is_least_squares() -> None:
    # one unit carrying both modalities, two objectives asking for both: P = 4 > 3n = 3
    doc = {"modalities": [{"name": "camera"}, {"name": "thermal", "k": 1.5, "A": 0.5}],
           "defaults": {"max_speed": 1e6},
           "workspace": {"ground": -1.0},  # no plane near: the task alone
           "units": [{"position": [0.3, 0.2, 0.1],
                      "capabilities": {"camera": {}, "thermal": {}}}],
           "objectives": [{"position": [1.5, 0.0, 0.0],
                           "desired": {"camera": 0.3, "thermal": 0.5}},
                          {"position": [0.0, 1.4, 0.2],
                           "desired": {"camera": 0.7, "thermal": 0.2}}]}
    with pytest.warns(cq.CapswarmWarning, match=r"4 task rows \(\(objective, modality\) "
                                                r"pairs\) for 3 coordinates"):
        sc = cq.scenario_from_dict(doc)
    ctrl = cq.Controller(sc)
    ctrl.reference = None  # no rate ball: the law's own command
    prob = ctrl.build(sc.initial_positions, 0.0)
    assert prob.J.shape == (4, 3)
    x_ls, *_ = np.linalg.lstsq(prob.J, prob.task, rcond=None)
    r_ls = float(np.linalg.norm(prob.J @ x_ls - prob.task))
    assert r_ls > 1e-3  # the task is not attainable
    sol = solve_pinv(prob, sc.controller)
    # one unit: both modalities of an objective pull along the same direction, rank 2
    assert sol.inverse == "truncated" and sol.rank == np.linalg.matrix_rank(prob.J) == 2
    np.testing.assert_allclose(sol.qdot.reshape(-1), x_ls, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(sol.qdot, dense_reference(prob), rtol=1e-9, atol=1e-12)
    sigma = float(np.linalg.svd(prob.J, compute_uv=False)[1])  # smallest non-zero
    for solver in ("clarabel", "dual-newton"):
        qp = cq.Controller(sc, "qp", solver=solver).solve(prob)
        assert qp.stage == "stage1+2"
        assert qp.task_residual == pytest.approx(r_ls, rel=1e-8)
        # stage 2 (u = 0: the least norm) may move within |J x - task| <= r_1 (1 + 1e-9),
        # in the row space: |J (x - x_ls)|^2 <= r_1^2 ((1 + 1e-9)^2 - 1), so
        # |x - x_ls| <= sqrt(2.1e-9) r_1 / sigma (the smallest non-zero singular value)
        assert np.linalg.norm(qp.qdot.reshape(-1) - x_ls) <= np.sqrt(2.1e-9) * r_ls / sigma
    for backend, options in (("pinv", {}), ("qp", {}), ("qp", {"formulation": "weighted"})):
        res = cq.simulate(sc, backend, duration=2.0, **options)
        assert np.all(np.isfinite(res.positions)) and res.coverage.shape == (201, 2, 2)


# ------------------------------------------------------------------ output
def test_results_figures_and_summary(
        multimodal_runs: dict[str, tuple[cq.Scenario, cq.Result]], tmp_path: Path,
        example: Callable[[str], cq.Scenario]) -> None:
    from capswarm_qp.interfaces.plots import figure_coverage
    from capswarm_qp.interfaces.report import format_summary, summarize

    sc, res = multimodal_runs["qp"]
    back = cq.Result.load(res.save(tmp_path / "multi"))
    np.testing.assert_array_equal(back.coverage, res.coverage)  # NaN where not asked
    assert back.modalities == ("camera", "thermal")
    np.testing.assert_array_equal(back.settling_time(), res.settling_time())
    fig = figure_coverage(back, sc)
    axes = fig.get_axes()
    assert [ax.get_title(loc="left") for ax in axes] == ["camera", "thermal"]
    assert [len(ax.get_lines()) for ax in axes] == [4, 4]  # V and Vd of two objectives each
    summary = summarize(back, sc)
    text = format_summary(summary)
    for label, v in zip(("0 camera", "1 thermal", "2 camera", "2 thermal"), summary.final_V,
                        strict=True):
        assert any(line.startswith(label) and f"{v:.6f}" in line for line in text.splitlines())
    assert summary.line_of_sight
    # a single-modality result keeps its (T+1, m) arrays and loads as before
    single = cq.simulate(example("example_1"), duration=0.5)
    again = cq.Result.load(single.save(tmp_path / "single"))
    assert again.coverage.shape == (51, 2) and again.modalities == ()
    np.testing.assert_array_equal(again.coverage, single.coverage)
    assert len(figure_coverage(again, example("example_1")).get_axes()) == 1
    assert format_summary(summarize(again, example("example_1"))).startswith(
        "objective   final V")
    # arrays that do not match the modalities of the stored metadata are refused
    npz = tmp_path / "single" / "result.npz"
    with np.load(npz) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["meta_json"] = np.array(str(arrays["meta_json"]).replace(
        '"format"', '"modalities": ["a", "b"], "format"'))
    np.savez(npz, **arrays)
    with pytest.raises(cq.ResultError, match=r"coverage has shape \(51, 2\), expected "
                                             r"\(T\+1, m, 2\) for the 2 modalities"):
        cq.Result.load(tmp_path / "single")


@pytest.mark.parametrize("backend", ["pinv", "qp"])
def test_feed_forward_on_a_modality_ramp(scenarios_dir: Path, backend: str) -> None:
    # objectives[2].desired.thermal ramps at 0.07 /s from t = 10 s to 20 s. Until 10 s
    # dVd/dt = 0 and the runs coincide; with the paper's law (no rate limit to spread the
    # step of dVd/dt at 10 s) the task is met exactly on the ramp in both, so the error of
    # that pair differs by the first-order lag rate / K (1 - exp(-K tau))
    sc = cq.load_scenario(scenarios_dir / "multimodal.toml")
    K, rate = sc.controller.K, sc.desired_rate(15.0)[3]
    assert rate == pytest.approx(0.07)
    lag = rate / K * (1.0 - np.exp(-K * 10.0))
    runs = [cq.simulate(sc, backend, duration=20.0, feed_forward=ff, law="paper")
            for ff in (True, False)]
    np.testing.assert_array_equal(runs[0].positions[:1001], runs[1].positions[:1001])
    assert max(float(r.diagnostics["task_residual"][1000:].max()) for r in runs) <= 1e-12
    err = [r.task_series()[1][:, 3] - r.task_series()[0][:, 3] for r in runs]
    # forward Euler at K dt = 2e-3 shifts the discrete lag by O(K dt) relative
    assert err[1][-1] - err[0][-1] == pytest.approx(lag, rel=2e-3)
    # the default (rate-limited) law: feed-forward still removes the lag
    runs = [cq.simulate(sc, backend, duration=20.0, feed_forward=ff) for ff in (True, False)]
    err = [r.task_series()[1][-1, 3] - r.task_series()[0][-1, 3] for r in runs]
    assert abs(err[0]) < 0.05 * lag < 0.05 * err[1]


def test_promotion_on_the_stacked_task(scenarios_dir: Path, rng: np.random.Generator) -> None:
    sc = cq.load_scenario(scenarios_dir / "multimodal.toml")
    prob = cq.build_step(sc, sc.initial_positions, 0.0)
    n = prob.n
    prob.u_avoid = rng.normal(size=(n, 3))
    prob.clearance = np.zeros(n)  # every unit is a candidate
    # dense reference: |N e_i| / |a_i| with the 3n x 3n projector (n = 9: affordable here)
    N = np.eye(3 * n) - np.linalg.pinv(prob.J) @ prob.J
    ratio = np.empty(n)
    for i in range(n):
        e = np.zeros(3 * n)
        e[3 * i:3 * i + 3] = prob.u_avoid[i]
        ratio[i] = np.linalg.norm(N @ e) / np.linalg.norm(e)
    threshold = float(np.median(ratio))
    settings = sc.controller.updated(promote_ratio=threshold)
    got = promoted_units(prob, RowSpace(prob.J, settings.rcond), settings)
    np.testing.assert_array_equal(got, np.flatnonzero(ratio < threshold))
    assert 0 < got.size < n
    sol = solve_pinv(prob, settings)
    np.testing.assert_array_equal(sol.promoted, got)


def test_check_lists_the_modalities_and_their_carriers(
        capsys: pytest.CaptureFixture[str]) -> None:
    import tomllib

    from capswarm_qp.interfaces.cli import main

    path = Path(__file__).resolve().parent.parent / "scenarios" / "multimodal.toml"
    doc = tomllib.loads(path.read_text())
    carriers = {k["name"]: sum(k["name"] in u["capabilities"] for u in doc["units"])
                for k in doc["modalities"]}
    asked = sum(len(o["desired"]) if isinstance(o["desired"], dict) else 1
                for o in doc["objectives"])
    assert main(["check", str(path)]) == 0
    line = capsys.readouterr().out.splitlines()[1]
    expected = ", ".join(f"{name} ({count} units)" for name, count in carriers.items())
    assert line == f"  modalities: {expected}; {asked} asked (objective, modality) pairs"
