"""The crazyflow quadrotor plant (issue 11, item 4): Crazyflie models in the closed loop.

Each simulator start costs ~15-20 s (imports and JIT), so one plant per swarm size is
shared by the module (``simulate`` resets a plant it is given and leaves it open). The
acceptance runs (60 s of Example 3a and of the 20-unit random scenario, both backends,
about 2 minutes together) are part of the default suite; figures in
``formulations/plants.md``.
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import pytest

import capswarm_qp as cq
from capswarm_qp.errors import CapswarmError, OptionError
from capswarm_qp.interfaces.cli import main
from capswarm_qp.interfaces.report import format_summary, summarize
from capswarm_qp.settings import DynamicsSettings
from capswarm_qp.sim.plants import crazyflow_
from capswarm_qp.sim.plants.crazyflow_ import TAU, CrazyflowPlant
from capswarm_qp.sim.simulate import SimulationInterrupted

#: This process's SCIPY_ARRAY_API before any simulator ran.
_SCIPY_FLAG = os.environ.get("SCIPY_ARRAY_API")


def _workers() -> list[psutil.Process]:
    """Simulator processes this test process started and that still run."""
    return [p for p in psutil.Process().children(recursive=True)
            if p.is_running() and p.status() != psutil.STATUS_ZOMBIE
            and any("_crazyflow_worker" in part for part in p.cmdline())]


@pytest.fixture(scope="module")
def example_3a() -> cq.Scenario:
    return cq.load_scenario(Path(__file__).resolve().parent.parent / "scenarios"
                            / "example_3a.toml")


@pytest.fixture(scope="module")
def random_20() -> cq.Scenario:
    return cq.random_scenario(20, 4, 2, seed=0)


@pytest.fixture(scope="module")
def quad_4(example_3a: cq.Scenario) -> Iterator[CrazyflowPlant]:
    with CrazyflowPlant(example_3a, example_3a.dt) as plant:
        yield plant
    assert plant._worker is None


@pytest.fixture(scope="module")
def quad_20(random_20: cq.Scenario) -> Iterator[CrazyflowPlant]:
    with CrazyflowPlant(random_20, random_20.dt) as plant:
        yield plant


def flight(sc: cq.Scenario, backend: str, plant: CrazyflowPlant, duration: float
           ) -> dict[str, Any]:
    """Fly ``sc`` on ``plant`` and on the ideal plant; the acceptance figures."""
    ideal = cq.simulate(sc, backend, duration=duration)
    res = cq.simulate(sc, backend, duration=duration, plant=plant)
    s, si = summarize(res, sc), summarize(ideal, sc)
    r = np.broadcast_to(sc.radius, (sc.n_units,))
    gap = np.inf  # smallest surface gap between a body and an obstacle [m]
    if sc.obstacles.count:
        d, _ = sc.obstacles.surface_distance(res.positions.reshape(-1, 3))
        gap = float((d.reshape(res.positions.shape[0], sc.n_units, -1)
                     - r[None, :, None]).min())
    return {"res": res, "summary": s, "min_altitude": res.meta["plant_info"]["min_altitude"],
            "max_tilt_deg": res.meta["plant_info"]["max_tilt_deg"],
            "min_centre": s.min_unit_distance, "two_radii": 2.0 * float(r.max()),
            "min_obstacle_gap": gap, "tracking_rms": s.tracking_rms,
            "speed_ratio": float((np.linalg.norm(res.plant_velocities, axis=2)
                                  / sc.max_speed[None]).max()),
            "dV": float(np.abs(s.final_V - si.final_V).max())}


def check_flight(f: dict[str, Any]) -> None:
    """Issue 11's quadrotor acceptance on one flight."""
    print({k: v for k, v in f.items() if k not in ("res", "summary")})
    assert f["min_altitude"] > 0.05  # above the simulator's floor: nobody fell
    assert f["max_tilt_deg"] < 45.0  # nobody tumbled
    assert f["min_centre"] >= f["two_radii"]  # no two bodies overlapped
    assert f["min_obstacle_gap"] > 0.0  # no obstacle penetration
    assert f["tracking_rms"] is not None and 0.0 < f["tracking_rms"] < 0.1
    assert f["dV"] <= 1e-3  # V as the ideal run's
    assert f["speed_ratio"] <= 1.1  # issue 24, item 7: flown within 10 % of the limit
    res = f["res"]
    assert np.all(np.isfinite(res.positions)) and res.meta["plant"] == "crazyflow"


# ----------------------------------------------------------------- no simulator needed


def test_missing_simulator_names_the_extra(monkeypatch: pytest.MonkeyPatch,
                                           example_3a: cq.Scenario) -> None:
    monkeypatch.setattr(crazyflow_.util, "find_spec", lambda name: None)
    for build in (lambda: CrazyflowPlant(example_3a, 0.01),
                  lambda: cq.simulate(example_3a, plant="crazyflow", duration=0.1)):
        with pytest.raises(OptionError, match=r"capswarm-qp\[quadrotor\]"):
            build()
    monkeypatch.setattr(crazyflow_.metadata, "version", lambda name: "0.3.0")
    monkeypatch.setattr(crazyflow_.util, "find_spec", lambda name: object())
    with pytest.raises(OptionError, match=r"crazyflow==0\.4\.0, found 0\.3\.0"):
        CrazyflowPlant(example_3a, 0.01)


@pytest.mark.parametrize("dt", [0.005, 0.015, 0.001])
def test_step_the_firmware_cannot_honour_is_refused(dt: float,
                                                     example_3a: cq.Scenario) -> None:
    with pytest.raises(OptionError, match="multiple of its state controller's 0.01 s"):
        CrazyflowPlant(example_3a, dt)
    assert not _workers()  # refused before a simulator started


def test_swarm_too_large_is_refused(monkeypatch: pytest.MonkeyPatch,
                                    example_3a: cq.Scenario) -> None:
    monkeypatch.setattr(crazyflow_, "MAX_UNITS", 3)
    with pytest.raises(OptionError, match="at most 3 units, the scenario has 4"):
        cq.simulate(example_3a, plant="crazyflow", duration=0.1)


def test_command_line_refuses_before_writing(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    code = main(["run", "scenarios/example_3a.toml", "--plant", "crazyflow", "--dt", "0.005",
                 "--out", str(out), "--no-progress"])
    assert code == 2 and not out.exists() and not _workers()
    assert "dt a whole multiple" in capsys.readouterr().err


def test_repulsion_cap_spans_the_quadrotors_response(example_3a: cq.Scenario) -> None:
    """The controller's model: first-order lag TAU, and the smooth law's repulsion cap
    over dt + 2 TAU instead of one step (``formulations/plants.md``)."""
    from capswarm_qp.step.context import ONE_STEP_ETA, StepContext

    model = CrazyflowPlant.controller_model(example_3a, 0.01)
    assert model.kind == "first_order" and np.all(model.tau == TAU)
    assert model.response_horizon == pytest.approx(0.01 + 2 * TAU)
    ideal = cq.sim.plants.plant_model("single_integrator", example_3a, 0.01)
    assert ideal.response_horizon == 0.01
    for plant, horizon in ((model, 0.01 + 2 * TAU), (ideal, 0.01)):
        ctx = StepContext(example_3a.initial_positions, 0.0, example_3a,
                          example_3a.controller, None, dt=0.01, gain=1000.0, one_step=True,
                          plant=plant)
        assert ctx.repulsion_slope(2.0) == pytest.approx(ONE_STEP_ETA / (2 * horizon * 1000))


def test_a_law_without_rate_limit_is_refused_on_the_vehicle(
        example_3a: cq.Scenario) -> None:
    """Issue 24, item 7: the paper's law flipped 5 of 12 quadrotors on urban.toml; it is
    refused before a simulator starts, and flies with its rate limit on."""
    before = len(_workers())
    with pytest.raises(OptionError, match="flies only rate-limited commands"):
        cq.simulate(example_3a, "pinv", plant="crazyflow", law="paper", duration=0.1)
    paper = example_3a.replace(controller=example_3a.controller.updated(law="paper"))
    with pytest.raises(OptionError, match="law 'paper' without controller.rate_limit"):
        cq.simulate(paper, "qp", plant="crazyflow", duration=0.1)
    assert len(_workers()) == before  # refused before any simulator started
    from capswarm_qp.sim.simulate import _check_flyable
    _check_flyable("crazyflow", paper, "pinv", {"rate_limit": True})  # allowed
    _check_flyable("first_order", paper, "pinv", {})  # a model, not a vehicle


def test_scenario_file_selects_the_quadrotors(tmp_path: Path) -> None:
    text = (Path(__file__).resolve().parent.parent / "scenarios" / "example_3a.toml"
            ).read_text()
    path = tmp_path / "quad.toml"
    path.write_text(text + '\n[dynamics]\nmodel = "crazyflow"\n')
    sc = cq.load_scenario(path)
    assert sc.dynamics.model == "crazyflow"
    assert cq.sim.plants.plant_class(None, sc) is CrazyflowPlant
    assert cq.sim.plants.plant_model(None, sc, 0.01).horizon == pytest.approx(0.01 + 2 * TAU)


def test_tilt_of_known_attitudes() -> None:
    half = np.radians(30.0) / 2.0  # 30 deg about x, then 90 deg about z (tilt unchanged)
    quats = np.array([[0.0, 0.0, 0.0, 1.0], [np.sin(half), 0.0, 0.0, np.cos(half)],
                      [0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)],
                      [0.0, 2.0, 0.0, 0.0]])  # 180 deg about y, not normalised
    np.testing.assert_allclose(np.degrees(crazyflow_.tilt(quats)), [0.0, 30.0, 0.0, 180.0],
                               atol=1e-9)


# ----------------------------------------------------------------- on the simulator


def test_simulator_leaves_this_process_alone(quad_4: CrazyflowPlant) -> None:
    """crazyflow runs in the child: it is not imported here and this process's
    environment (SCIPY_ARRAY_API, which crazyflow sets) is as it was (jax is not checked:
    other packages of the suite may import it)."""
    quad_4.reset(quad_4.scenario.initial_positions)
    quad_4.step(np.zeros((quad_4.scenario.n_units, 3)))
    assert "crazyflow" not in sys.modules
    assert os.environ.get("SCIPY_ARRAY_API") == _SCIPY_FLAG
    assert len(_workers()) >= 1


def test_braking_is_within_the_controllers_model(quad_4: CrazyflowPlant) -> None:
    """A unit cruising at 0.5 m/s along x brakes with its command ramped down at a_max:
    the distance it still covers is at most what the controller's first-order model
    (tau = TAU, exact discretisation, from the plant's velocity when braking starts)
    predicts, and the velocity follows the command (peak within 30 %)."""
    sc, dt = quad_4.scenario, quad_4.dt
    a, v = 2.0, 0.5
    ramp = np.minimum(np.arange(1, 301) * a * dt, v)
    speed = np.concatenate([ramp, ramp[::-1] - ramp[0], np.zeros(200)])
    quad_4.reset(sc.initial_positions)
    peak = 0.0
    for k, s in enumerate(speed):
        if k == 300:  # braking starts: the model takes over from here
            start, vel = quad_4.positions.copy(), quad_4.velocities.copy()
        u = np.zeros((sc.n_units, 3))
        u[:, 0] = s
        quad_4.step(u)
        peak = max(peak, float(quad_4.velocities[:, 0].max()))
    plant_distance = quad_4.positions[:, 0] - start[:, 0]
    beta = np.exp(-dt / TAU)
    pos = np.zeros(sc.n_units)
    vx = vel[:, 0]
    for s in speed[300:]:  # v+ = u + (v - u) beta, p+ = p + dt u + (v - u) tau (1 - beta)
        pos = pos + dt * s + (vx - s) * TAU * (1.0 - beta)
        vx = s + (vx - s) * beta
    assert np.all(plant_distance <= pos + 1e-3), (plant_distance, pos)
    assert np.all(plant_distance > 0.5 * pos)  # a real braking distance was measured
    assert 0.9 * v < peak < 1.3 * v
    assert np.degrees(quad_4.max_tilt) < 30.0 and quad_4.min_altitude > 0.5


def test_units_cruising_at_their_limit_hold_their_height(quad_4: CrazyflowPlant) -> None:
    """Issue 24, item 7: four units cruise level at their 1 m/s limit for 20 s on a slow
    turn (0.3 rad/s; ramped at 2 m/s^2); none sinks more than 1 cm below its commanded
    (level) track. With a position setpoint whose 5 cm leash was clipped on its 3-D
    length they sank 5 cm here, and up to 1.05 m on longer flights
    (``../shared/notes/quadrotor-sim.md``); now 0.002 m."""
    sc, dt = quad_4.scenario, quad_4.dt
    quad_4.reset(sc.initial_positions)
    z0 = quad_4.positions[:, 2].copy()
    v = float(sc.max_speed.min())
    sink = 0.0
    for k in range(2000):
        s, a = min((k + 1) * 2.0 * dt, v), 0.3 * k * dt
        u = np.zeros((sc.n_units, 3))
        u[:, 0], u[:, 1] = s * np.cos(a), s * np.sin(a)
        quad_4.step(u)
        sink = max(sink, float((z0 - quad_4.positions[:, 2]).max()))
    speed = np.linalg.norm(quad_4.velocities, axis=1)
    assert np.all(speed > 0.95 * v)  # they did cruise at the limit
    assert sink <= 0.01, sink


@pytest.mark.parametrize("ticks", [1, 7])
def test_reference_is_the_first_order_closed_form(ticks: int) -> None:
    """The setpoints' reference is a first-order lag solved exactly: from w0 under a
    constant u, w(t) = u + (w0 - u) e^(-t/tau) and the distance u t + (w0 - u) tau
    (1 - e^(-t/tau)), at every tick; the acceleration fed forward is w'(t)."""
    rng = np.random.default_rng(4)
    u, w0 = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    offset, vel, acc = crazyflow_.reference(u, w0, ticks)
    t = np.arange(ticks + 1)[:, None, None] / crazyflow_.STATE_FREQ
    tau = crazyflow_.REFERENCE_TAU
    decay = np.exp(-t / tau)
    np.testing.assert_allclose(vel, u + (w0 - u) * decay, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(offset, u * t + (w0 - u) * tau * (1.0 - decay),
                               rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(acc, -(w0 - u) * decay[:-1] / tau, rtol=1e-12, atol=1e-14)
    assert offset.shape == vel.shape == (ticks + 1, 5, 3) and acc.shape == (ticks, 5, 3)


@pytest.mark.parametrize("v", [0.06, 0.5])
def test_vehicles_do_not_outrun_their_command(quad_4: CrazyflowPlant, v: float) -> None:
    """Issue 24, item 7: the command steps to a speed v along x, then up, then down (a
    reversal), each time rate-limited at 2 m/s^2 as the smooth law issues it; the flown
    speed stays within 5 % of v. 0.06 m/s is about the slowest unit of
    ``random_scenario(8, 3, 3)``: with a position setpoint that integrated the command,
    such steps overshot by 25-54 %; with the reference and no lead, by 8-23 %."""
    sc, dt = quad_4.scenario, quad_4.dt
    quad_4.reset(sc.initial_positions)
    u, peak = np.zeros((sc.n_units, 3)), 0.0
    for axis, sign in ((0, 1.0), (2, 1.0), (2, -1.0)):
        goal = np.zeros((sc.n_units, 3))
        goal[:, axis] = sign * v
        for _ in range(150):
            d = goal - u
            size = np.linalg.norm(d, axis=1, keepdims=True)
            u = u + d * np.minimum(1.0, 2.0 * dt / np.maximum(size, 1e-300))
            quad_4.step(u)
            peak = max(peak, float(np.linalg.norm(quad_4.velocities, axis=1).max()))
    assert np.all(np.abs(quad_4.velocities[:, 2] + v) < 0.02 * v)  # they did fly it
    assert peak <= 1.05 * v, peak / v


def test_interrupted_run_ends_the_simulator(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                            example_3a: cq.Scenario) -> None:
    """Ctrl-C mid-run of a scenario whose ``[dynamics] model`` is crazyflow: the run
    stops after the current step and the simulator process that ``simulate`` started is
    gone; it left nothing in the working folder (MuJoCo writes MUJOCO_LOG.TXT into its
    own)."""
    before = {p.pid for p in _workers()}
    monkeypatch.chdir(tmp_path)
    sc = example_3a.replace(dynamics=DynamicsSettings(model="crazyflow"))

    def progress(done: int, total: int) -> None:
        if done >= 20:
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(SimulationInterrupted) as info:
        cq.simulate(sc, duration=1.0, progress=progress)
    assert info.value.result.meta["plant"] == "crazyflow"
    assert {p.pid for p in _workers()} <= before
    assert list(tmp_path.iterdir()) == []


def test_simulator_that_died_is_reported(example_3a: cq.Scenario) -> None:
    """The child killed mid-run: the next step raises a CapswarmError saying so (the
    command line prints it as one line), and close() still succeeds."""
    plant = CrazyflowPlant(example_3a, 0.01)
    try:
        plant.step(np.zeros((4, 3)))
        assert plant._worker is not None
        plant._worker.proc.kill()
        plant._worker.proc.wait()
        with pytest.raises(CapswarmError, match="the crazyflow simulator stopped"):
            plant.step(np.zeros((4, 3)))
    finally:
        plant.close()
    assert plant._worker is None
    plant.close()  # idempotent
    with pytest.raises(CapswarmError, match="was closed"):
        plant.step(np.zeros((4, 3)))


@pytest.mark.acceptance  # four 60 s runs on crazyflow: about 3.5 minutes
@pytest.mark.parametrize("backend", ["pinv", "qp"])
@pytest.mark.parametrize("name", ["example_3a", "random_20"])
def test_acceptance_60_s(name: str, backend: str, request: pytest.FixtureRequest) -> None:
    """Issue 11's quadrotor acceptance: 60 s of Example 3a and of the 20-unit random
    scenario on crazyflow, both backends (20-45 s each)."""
    plant: CrazyflowPlant = request.getfixturevalue("quad_4" if name == "example_3a"
                                                    else "quad_20")
    sc: cq.Scenario = request.getfixturevalue(name)
    f = flight(sc, backend, plant, 60.0)
    check_flight(f)
    text = format_summary(f["summary"])
    assert "plant                      crazyflow, tracking error RMS" in text
    assert "lowest unit" in text and "largest tilt" in text
