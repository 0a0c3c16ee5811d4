"""Signals during a run (issue 16, items 5 and 6): SIGTERM and SIGHUP save a partial
result, a second Ctrl-C while it is written is held back, and a Ctrl-C that a solver
catches itself (OSQP, SCS) still stops the run."""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from cases import StepWatcher

import capswarm_qp as cq
from capswarm_qp.backends.qp.solvers import SOLVERS
from capswarm_qp.interfaces.cli import main


@pytest.fixture(autouse=True)
def deliverable_stop_signals() -> Iterator[None]:
    """Stop signals at their default disposition in this process during each test: the
    command line keeps an inherited SIG_IGN (a test runner started as a background job
    of a non-interactive shell inherits SIGINT ignored), so the in-process tests would
    otherwise see the run ignore the Ctrl-C they send and finish (exit 0)."""
    defaults: dict[signal.Signals, Any] = {signal.SIGINT: signal.default_int_handler,
                                           signal.SIGTERM: signal.SIG_DFL,
                                           signal.SIGHUP: signal.SIG_DFL}
    previous = {s: signal.getsignal(s) for s in defaults}
    for s, handler in defaults.items():
        if previous[s] == signal.SIG_IGN:
            signal.signal(s, handler)
    yield
    for s, handler in previous.items():
        if handler is not None:  # (None: set outside Python, and not restorable from it)
            signal.signal(s, handler)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_termination_signals_save_a_partial_result(scenarios_dir: Path, tmp_path: Path,
                                                   sig: signal.Signals) -> None:
    out = tmp_path / "o"
    # the child starts with the signal at its default disposition: the command line keeps
    # an inherited SIG_IGN (nohup), so a test runner started under nohup would otherwise
    # see the run ignore SIGHUP and finish
    proc = subprocess.Popen([sys.executable, "-m", "capswarm_qp", "run",
                             str(scenarios_dir / "example_3b.toml"), "--out", str(out),
                             "--duration", "600"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(sig, signal.SIG_DFL))
    # the signal must land once the run steps, not while the interpreter still imports
    # or compiles (fixed sleeps failed on a loaded machine): wait for the progress bar
    watch = StepWatcher(proc)
    watch.wait_for(10)
    proc.send_signal(sig)
    err = watch.finish()
    assert proc.returncode == 128 + sig, err
    assert "partial result" in err and "Traceback" not in err
    res = cq.Result.load(out)
    assert res.meta["complete"] is False and 10 <= res.n_steps < 60000
    assert res.positions.shape[0] == res.n_steps + 1 and np.all(np.isfinite(res.positions))


def _signal_at_step(monkeypatch: pytest.MonkeyPatch, sig: int, step: int) -> None:
    """Make the closed loop receive ``sig`` during step ``step`` (as if sent from outside)."""
    real = cq.Controller.run_step
    calls = {"n": 0}

    def run_step(self: cq.Controller, positions: np.ndarray, t: float,  # type: ignore[no-untyped-def]
                 velocity: np.ndarray | None = None):
        calls["n"] += 1
        if calls["n"] == step:
            os.kill(os.getpid(), sig)
        return real(self, positions, t, velocity)

    monkeypatch.setattr(cq.Controller, "run_step", run_step)


def test_second_ctrl_c_while_saving_is_held_back(scenarios_dir: Path, tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    _signal_at_step(monkeypatch, signal.SIGINT, 20)
    real_fsync = os.fsync
    sent = []

    def fsync(fd: int) -> None:  # a Ctrl-C in the middle of every file written
        sent.append(fd)
        os.kill(os.getpid(), signal.SIGINT)
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    out = tmp_path / "o"
    code = main(["run", str(scenarios_dir / "example_1.toml"), "--out", str(out),
                 "--no-progress"])
    err = capsys.readouterr().err
    assert code == 130 and "Traceback" not in err and "partial result" in err
    assert sent  # the second Ctrl-C did arrive during the write
    monkeypatch.undo()
    res = cq.Result.load(out)
    assert res.meta["complete"] is False and res.n_steps == 20
    assert not list(out.glob(".*.tmp"))


def test_signal_after_the_last_step_keeps_the_complete_result(
        scenarios_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    sc = cq.load_scenario(scenarios_dir / "example_1.toml")
    _signal_at_step(monkeypatch, signal.SIGTERM, 5)
    with pytest.raises(cq.SimulationInterrupted) as info:
        cq.simulate(sc, duration=0.05)
    assert info.value.signum == signal.SIGTERM
    assert info.value.result.meta["complete"] is True and info.value.result.n_steps == 5


# ------------------------------------------------------------------ solvers that catch SIGINT
_libc = ctypes.CDLL(None, use_errno=True)


def _sigint_handler_address() -> int:
    """Address of the process's SIGINT handler as the kernel has it (struct sigaction
    starts with the handler on Linux and macOS)."""
    buf = ctypes.create_string_buffer(512)
    assert _libc.sigaction(signal.SIGINT, None, buf) == 0
    return int(ctypes.c_void_p.from_buffer(buf).value or 0)


class _CtrlCInsideSolver(threading.Thread):
    """Sends one SIGINT while a foreign (non-Python) SIGINT handler is installed, i.e.
    while the solver's own interrupt listener is active: the signal goes to the solver."""

    def __init__(self, python_handler: int) -> None:
        super().__init__(daemon=True)
        self.python_handler = python_handler
        self.sent = False
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.is_set():
            if _sigint_handler_address() not in (self.python_handler, 0, 1):
                os.kill(os.getpid(), signal.SIGINT)
                self.sent = True
                return
            time.sleep(0)


CATCHERS = [name for name, cls in SOLVERS.items() if getattr(cls, "catches_sigint", False)
            and cls.installed()]


def test_the_solvers_that_catch_sigint_are_marked() -> None:
    assert {"osqp", "qpsolvers:osqp", "qpsolvers:scs"} <= set(CATCHERS)


@pytest.mark.parametrize("solver", ["osqp", "qpsolvers:osqp"])
def test_ctrl_c_caught_by_the_solver_stops_the_run(solver: str) -> None:
    sc = cq.random_scenario(30, 3, 0, seed=3, sim={"duration": 5.0})  # 1 ms solves
    signal.signal(signal.SIGINT, signal.default_int_handler)
    sender = _CtrlCInsideSolver(_sigint_handler_address())
    sender.start()
    try:
        with pytest.raises(cq.SimulationInterrupted) as info:
            cq.simulate(sc, backend="qp", solver=solver, closed_form_shortcut=False,
                        fallback=())
    finally:
        sender.done.set()
        sender.join()
    assert sender.sent
    res = info.value.result
    assert res.meta["complete"] is False and res.n_steps < 500


def test_ctrl_c_reported_by_scs_stops_the_run(monkeypatch: pytest.MonkeyPatch) -> None:
    # SCS reports a Ctrl-C caught in its iterations as status "interrupted" (-5); one
    # caught during its setup it drops silently (nothing to detect from Python)
    import qpsolvers

    real, real_step = qpsolvers.solve_problem, cq.Controller.run_step
    calls = {"n": 0, "steps": 0, "at": -1}  # a step may solve more than once (promotion)

    def solve_problem(problem, solver, **kwargs):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        sol = real(problem, solver=solver, **kwargs)
        if calls["n"] == 5:
            sol.found, sol.extras = False, {"status": "interrupted", "status_val": -5}
            calls["at"] = calls["steps"]  # the step it happened in
        return sol

    def run_step(self, *args):  # type: ignore[no-untyped-def]
        calls["steps"] += 1
        return real_step(self, *args)

    monkeypatch.setattr(qpsolvers, "solve_problem", solve_problem)
    monkeypatch.setattr(cq.Controller, "run_step", run_step)
    sc = cq.random_scenario(6, 2, 1, seed=3, sim={"duration": 1.0})
    with pytest.raises(cq.SimulationInterrupted) as info:
        cq.simulate(sc, backend="qp", solver="qpsolvers:scs", closed_form_shortcut=False)
    # the step of the interrupted solve ends on its fallback, then the run stops
    assert calls["at"] >= 2  # after at least one whole step
    assert info.value.signum == signal.SIGINT and info.value.result.n_steps == calls["at"]
