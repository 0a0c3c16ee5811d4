"""Hardening: the bad-input catalogue at the API and the command line, degenerate
geometry, property-based checks (hypothesis), interruption, a slow soak run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from cases import ALL, EXTRA, VALID, StepWatcher, law_excess
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import capswarm_qp as cq
from capswarm_qp.backends.pinv import solve_pinv
from capswarm_qp.geometry.neighbours import min_pair_distance
from capswarm_qp.interfaces.cli import main
from capswarm_qp.step import StepBuilder
from capswarm_qp.testing import make_doc


@pytest.mark.parametrize(("case", "text", "key", "message"), EXTRA, ids=[c[0] for c in EXTRA])
def test_rejected_at_the_api(tmp_path: Path, case: str, text: str, key: str,
                             message: str) -> None:
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(cq.ScenarioError) as info:
        cq.load_scenario(path)
    assert info.value.key == key and message in str(info.value)


@pytest.mark.parametrize(("case", "text", "key", "message"), ALL, ids=[c[0] for c in ALL])
def test_rejected_at_the_command_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                      case: str, text: str, key: str, message: str) -> None:
    path = tmp_path / "s.toml"
    path.write_text(text)
    for command in ("check", "run"):
        code = main([command, str(path), "--out", str(tmp_path / "o")] if command == "run"
                    else [command, str(path)])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2
        assert len(err) == 1 and err[0].startswith(f"capswarm: error: {path}: {key}")
        assert message in err[0] and "Traceback" not in err[0]
    assert not (tmp_path / "o").exists()


def test_npy_of_the_wrong_shape(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    np.save(tmp_path / "p.npy", np.zeros((4, 2)))
    text = VALID.replace("[[units]]\nposition = [1.0, 4.0, 1.0]\nmax_speed = 1.0\n", "")
    text = text.replace("[[units]]\nposition = [2.0, 5.0, 2.0]\nmax_speed = 1.0\n",
                        '[swarm]\npositions = "p.npy"\n')
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(cq.ScenarioError, match=r"swarm.positions: expected an \(n, 3\) array"):
        cq.load_scenario(path)
    assert main(["check", str(path)]) == 2
    assert "got shape (4, 2)" in capsys.readouterr().err
    np.save(tmp_path / "p.npy", np.array([[0.0, 0, 1], [3.0, 3, 1]]))
    np.save(tmp_path / "v.npy", np.ones(3))
    path.write_text(text.replace('positions = "p.npy"', 'positions = "p.npy"\nmax_speed = "v.npy"'))
    with pytest.raises(cq.ScenarioError, match=r"swarm.max_speed: expected an \(2,\) array"):
        cq.load_scenario(path)


@pytest.mark.parametrize(("args", "needle"), [
    (["--backend", "nope"], "invalid choice"),
    (["--backend", "qp", "--formulation", "lexi"], "invalid choice"),
    (["--backend", "qp", "--solver", "nope"], "solver 'nope' is unknown"),
    (["--backend", "qp", "--solver", "gurobi"], "solver 'gurobi' is not installed"),
    (["--dt", "nan"], "dt must be a finite number"),
    (["--duration", "0"], "duration must be a finite number"),
])
def test_bad_options_at_the_command_line(scenarios_dir: Path, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str],
                                         args: list[str], needle: str) -> None:
    try:
        code = main(["run", str(scenarios_dir / "example_1.toml"), "--out", str(tmp_path / "o"),
                     "--no-progress", *args])
    except SystemExit as exc:  # argparse's own errors exit 2 as well
        code = int(exc.code or 0)
    err = capsys.readouterr().err
    assert code == 2 and needle in err and "Traceback" not in err


def test_missing_and_not_toml_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", str(tmp_path / "absent.toml")]) == 2
    assert "file not found" in capsys.readouterr().err
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe\x00garbage")
    assert main(["check", str(tmp_path / "bin.toml")]) == 2
    assert "not UTF-8" in capsys.readouterr().err
    assert main(["check", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err


# ------------------------------------------------------------------ degenerate geometry
def test_degenerate_warnings(tmp_path: Path) -> None:
    P = np.array([[0.0, 0.0, 1.0], [2.0, 0.0, 1.0]])
    with pytest.warns(cq.CapswarmWarning, match="exceeds the swarm's total capability"):
        sc = cq.scenario_from_dict(make_doc(P, np.array([[1.0, 1.0, 1.0]]), 5.0))
    res = cq.simulate(sc, duration=2.0)
    assert np.all(np.isfinite(res.velocities)) and res.coverage[-1, 0] <= 2.0
    O4 = np.array([[1.5, 0, 0], [0, 1.5, 0], [0, 0, 2.5], [-1.5, 0, 0]])
    with pytest.warns(cq.CapswarmWarning, match="more rows than columns"):
        sc = cq.scenario_from_dict(make_doc(P[:1], O4, [0.3] * 4))
    sol = cq.Controller(sc).step_full(sc.initial_positions, 0.0)
    assert sol.inverse == "truncated" and np.all(np.isfinite(sol.qdot))
    O2 = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]])
    with pytest.warns(cq.CapswarmWarning, match="same point"):
        sc = cq.scenario_from_dict(make_doc(P, O2, [0.5, 0.9]))
    for backend in ("pinv", "qp"):
        res = cq.simulate(sc, backend=backend, duration=0.5)
        assert np.all(np.isfinite(res.velocities))


def test_unit_at_an_objective_during_a_run() -> None:
    # the objective repulsion and a zero gradient at d = 0: finite commands
    P = np.array([[1.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    O = np.array([[1.0, 0.0, 0.0]])
    doc = make_doc(P + [[0.2, 0, 0], [0, 0, 0]], O, 0.5)
    sc = cq.scenario_from_dict(doc)
    sol = cq.Controller(sc).step_full(P, 0.0)  # unit 0 exactly on the objective
    assert np.all(np.isfinite(sol.qdot)) and np.linalg.norm(sol.qdot[0]) > 0


def test_coincident_units_during_a_run(scenarios_dir: Path) -> None:
    sc = cq.load_scenario(scenarios_dir / "example_1.toml")
    P = sc.initial_positions.copy()
    P[1] = P[0]
    for backend in ("pinv", "qp"):
        sol = cq.Controller(sc, backend).step_full(P, 0.0)
        assert np.all(np.isfinite(sol.qdot)) and sol.status == "ok"
        assert np.all(np.linalg.norm(sol.qdot, axis=1) <= sc.max_speed * (1 + 1e-12))
        assert law_excess(sol) <= 1e-6 * sc.max_speed.max()


def test_unit_on_the_obstacle_surface_is_rejected() -> None:
    P = np.array([[0.6, 0.0, 1.0], [3.0, 3.0, 1.0]])
    doc = make_doc(P, np.array([[3.0, -3.0, 0.0]]), 0.5, defaults={"radius": 0.1},
                   obstacles=[{"type": "cylinder", "center": [0.0, 0.0], "radius": 0.5}])
    with pytest.raises(cq.ScenarioError, match="inside or touching"):
        cq.scenario_from_dict(doc)


# ------------------------------------------------------------------ properties (hypothesis)
PROPS = settings(max_examples=40, deadline=None,
                 suppress_health_check=[HealthCheck.too_slow])


@PROPS
@given(n=st.integers(2, 8), m=st.integers(1, 3), c=st.integers(0, 2), seed=st.integers(0, 10**6),
       backend=st.sampled_from(["pinv", "qp"]))
def test_property_commands_finite_and_within_limits(n: int, m: int, c: int, seed: int,
                                                    backend: str) -> None:
    try:
        sc = cq.random_scenario(max(n, 2 * c + 2), m, c, seed=seed)
    except ValueError:
        sc = None  # no room for the obstacles: not a scenario
    assume(sc is not None)
    res = cq.simulate(sc, backend=backend, duration=0.2)
    assert np.all(np.isfinite(res.velocities)) and np.all(np.isfinite(res.positions))
    speed = np.linalg.norm(res.velocities, axis=2)
    assert np.all(speed <= sc.max_speed * (1 + 1e-12))
    # the law met the limits itself: the final clip corrected at most its tolerance on
    # every step that reports convergence (a step that does not reports it)
    d = res.diagnostics
    trimmed = d["clip_correction"][d["converged"]]
    assert np.all(trimmed <= 1e-6 * sc.max_speed.max())


@st.composite
def separated_layouts(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, list[float],
                                                np.ndarray]:
    """Units and objectives on distinct cells of a 1.5 m lattice in [-6, 6]^3, moved by at
    most 0.02 m per axis (so every gap is >= 1.5 - 0.04 sqrt(3) > 1.4 m), levels in
    [0.1, 1] and tasks u in [-3, 3]^3: drawn by hypothesis itself, so a failure shrinks to
    few units on near cells with round numbers."""
    n, m = draw(st.integers(2, 7)), draw(st.integers(1, 3))
    cell = st.tuples(*[st.integers(-4, 4)] * 3)
    cells = np.array(draw(st.lists(cell, min_size=n + m, max_size=n + m, unique=True)), float)
    jitter = draw(arrays(float, (n + m, 3), elements=st.floats(-0.02, 0.02)))
    at = 1.5 * cells + jitter
    levels = draw(st.lists(st.floats(0.1, 1.0), min_size=m, max_size=m))
    u = draw(arrays(float, (n, 3), elements=st.floats(-3.0, 3.0)))
    return at[:n], at[n:], levels, u


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.filter_too_much])
@given(layout=separated_layouts())
def test_property_strict_qp_equals_pinv_when_nothing_active(
        layout: tuple[np.ndarray, np.ndarray, list[float], np.ndarray]) -> None:
    P, O, levels, u = layout
    assert min_pair_distance(P) >= 1.4  # no pair within the detection distance
    assert np.linalg.norm(P[:, None] - O[None], axis=2).min() >= 1.4
    sc = cq.scenario_from_dict(make_doc(P, O, levels,
                                        defaults={"max_speed": 40.0},
                                        controller={"rate_limit": False},
                                        safety={"detection": 1.0}))
    prob = StepBuilder(sc, distance_rows=True).build(P, 0.0)
    prob.u = u.copy()
    ref = solve_pinv(prob, sc.controller)
    # nothing active includes the speed limits: eq. 9's command within them (a draw with
    # a unit at 40 m/s needs the correction, where Clarabel's answer is ~1e-6 off exact)
    assume(ref.iterations == 0 and not ref.clipped)
    for solver in ("dual-newton", "clarabel"):  # the default, and the solver behind it
        sol = cq.Controller(sc, backend="qp", solver=solver,
                            closed_form_shortcut=False).solve(prob)
        assert sol.solver == solver and np.abs(sol.qdot - ref.qdot).max() <= 1e-7


@PROPS
@given(seed=st.integers(0, 10**6), backend=st.sampled_from(["pinv", "qp"]))
def test_property_simulate_is_deterministic(seed: int, backend: str) -> None:
    sc = cq.random_scenario(6, 2, 1, seed=seed)
    a = cq.simulate(sc, backend=backend, duration=0.1)
    b = cq.simulate(sc, backend=backend, duration=0.1)
    assert a.positions.tobytes() == b.positions.tobytes()
    assert a.velocities.tobytes() == b.velocities.tobytes()


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10**6), n=st.integers(4, 12))
def test_property_qp_distances_hold_from_any_start_outside_d_safe(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    r, d_safe = 0.1, 0.05
    pts: list[np.ndarray] = []
    while len(pts) < n:  # packed start: gaps between d_safe and 0.3 m
        p = rng.uniform([-1.6, -1.0, 0.5], [-0.2, 1.0, 1.5])
        if np.hypot(p[0] + 0.0, p[1]) < 0.5 + r + d_safe + 0.01:
            continue
        if all(np.linalg.norm(p - q) >= 2 * r + d_safe + 0.01 for q in pts):
            pts.append(p)
    P = np.array(pts)
    O = np.array([[2.5, 0.8, 1.0], [2.5, -0.8, 1.0]])
    doc = make_doc(P, O, [1.5, 1.5], sim={"duration": 1.0}, defaults={"radius": r},
                   obstacles=[{"type": "cylinder", "center": [0.0, 0.0], "radius": 0.5}])
    sc = cq.scenario_from_dict(doc)
    res = cq.simulate(sc, backend="qp")
    gaps = min(min_pair_distance(p) for p in res.positions) - 2 * r
    clearance = float(res.obstacle_clearance(sc.obstacles).min()) - r
    assert gaps >= d_safe - 1e-9 and clearance >= d_safe - 1e-9


# ------------------------------------------------------------------ faults and files
def test_solver_time_limit_falls_back(scenarios_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    sc = cq.load_scenario(scenarios_dir / "example_3b.toml")
    res = cq.simulate(sc, backend="qp", solver="clarabel", time_limit=1e-7, duration=0.2)
    stages = res.diagnostics["stage"]
    assert np.all(np.isfinite(res.velocities))
    assert np.all((stages == 1) | (stages == 5))  # closed form, or the pinv fallback
    assert np.any(stages == 5)


def test_interrupted_run_saves_a_partial_result(scenarios_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "o"
    proc = subprocess.Popen([sys.executable, "-m", "capswarm_qp", "run",
                             str(scenarios_dir / "example_3b.toml"), "--out", str(out),
                             "--duration", "600"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            # a shell without job control starts background jobs with
                            # SIGINT ignored, and Python then never raises
                            # KeyboardInterrupt: give the child the default disposition
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    watch = StepWatcher(proc)
    watch.wait_for(10)  # the closed loop steps (not a fixed sleep)
    proc.send_signal(signal.SIGINT)
    err = watch.finish()
    assert proc.returncode == 130, err
    assert "interrupted" in err and "partial result" in err and "Traceback" not in err
    res = cq.Result.load(out)
    assert res.meta["complete"] is False and 10 <= res.n_steps < 60000
    assert res.positions.shape[0] == res.n_steps + 1


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["pinv", "qp"])
def test_soak_200_units_20000_steps(backend: str) -> None:
    sc = cq.random_scenario(200, 10, 3, seed=1, sim={"duration": 200.0})
    tracemalloc.start()
    marks: list[int] = []

    def progress(done: int, total: int) -> None:
        if done in (total // 4, total):
            marks.append(tracemalloc.get_traced_memory()[0])

    t0 = time.time()
    res = cq.simulate(sc, backend=backend, progress=progress)
    elapsed = time.time() - t0
    tracemalloc.stop()
    assert res.n_steps == 20000
    assert np.all(np.isfinite(res.positions)) and np.all(np.isfinite(res.velocities))
    assert np.all(np.linalg.norm(res.velocities, axis=2) <= sc.max_speed * (1 + 1e-12))
    if backend == "qp":
        r = float(sc.radius.max())
        gaps = min(min_pair_distance(p) for p in res.positions[::10]) - 2 * r
        assert gaps >= sc.safety.d_safe - 1e-9
    growth = marks[1] - marks[0]
    print(f"soak {backend}: {elapsed:.1f} s, traced memory growth {growth / 1e6:.2f} MB, "
          f"pid {os.getpid()}")
    assert growth < 20e6  # flat: the result arrays are allocated up front


# ------------------------------------------------------------------ found in review
def test_weighted_closed_form_on_a_singular_gram_does_not_raise() -> None:
    doc = make_doc(np.array([[0.0, 0.0, 0.0]]), np.array([[0.5, 0, 0], [0.5, 0, 0]]),
                   [0.5, 0.5], capability={"G": 1e6})
    with pytest.warns(cq.CapswarmWarning):
        sc = cq.scenario_from_dict(doc)
    res = cq.simulate(sc, backend="qp", formulation="weighted", duration=0.05)
    assert np.all(np.isfinite(res.velocities))


@pytest.mark.parametrize("opts", [{"objective_rho": 0.0}, {"obstacle_rho": 0.0}, {"K": 0.0},
                                  {"rcond": 0.0}, {"speed_tolerance": 5.0},
                                  {"promote_ratio": 2.0}])
def test_option_overrides_follow_the_loader_rules(scenarios_dir: Path,
                                                  opts: dict[str, float]) -> None:
    sc = cq.load_scenario(scenarios_dir / "example_3a.toml")
    with pytest.raises(cq.OptionError):
        cq.simulate(sc, duration=0.05, **opts)


@pytest.mark.parametrize(("opts", "match"), [
    ({"solver": "daqp", "time_limit": 0.1}, "time_limit"),
    ({"solver": "dual-newton", "tolerance": 1e-13}, "tolerance"),
])
def test_options_a_solver_cannot_honour_are_refused(scenarios_dir: Path, opts: dict[str, object],
                                                   match: str) -> None:
    sc = cq.load_scenario(scenarios_dir / "example_1.toml")
    with pytest.raises(cq.OptionError, match=match):
        cq.Controller(sc, backend="qp", **opts)


def test_runs_too_large_to_allocate(scenarios_dir: Path, tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    sc = cq.load_scenario(scenarios_dir / "example_1.toml")
    with pytest.raises(cq.OptionError, match="GB of result arrays"):
        cq.simulate(sc, dt=1e-300)
    assert main(["run", str(scenarios_dir / "example_1.toml"), "--duration", "1e300",
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "GB of result arrays" in err and "Traceback" not in err


def test_unusable_out_folder_fails_before_the_run(scenarios_dir: Path, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    afile = tmp_path / "afile"
    afile.write_text("")
    t0 = time.perf_counter()
    assert main(["run", str(scenarios_dir / "example_1.toml"), "--out", str(afile),
                 "--no-progress"]) == 2
    assert time.perf_counter() - t0 < 2.0  # before the 6,000 steps, not after
    assert "--out" in capsys.readouterr().err


def test_bench_size_beyond_the_layout_budget_is_a_clear_error(
        capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    # 4x400 used to fail for lack of room; the layout now grows (issue 16, item 17)
    assert main(["bench", "--sizes", "4x100000000", "--steps", "1", "--out", str(tmp_path),
                 "--no-progress"]) == 2
    assert "size 4x100000000" in capsys.readouterr().err


def test_non_finite_positions_are_rejected_for_every_size() -> None:
    for n in (4, 40):
        sc = cq.random_scenario(n, 2, 0, seed=1)
        P = sc.initial_positions.copy()
        P[1, 2] = np.nan
        for backend in ("pinv", "qp"):
            with pytest.raises(cq.OptionError, match="finite"):
                cq.Controller(sc, backend).step(P, 0.0)
