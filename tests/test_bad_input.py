"""Bad input (issue 16, items 4, 9, 10, 11, 14-17): output folders a name cannot escape,
output checked before the work, numbers and types that do not fit, budgets checked up
front, runs that end at their duration, one-line messages, API misuse as OptionError,
random layouts that grow instead of failing."""

from __future__ import annotations

import copy
import datetime
import resource
import subprocess
import sys
import time
import tomllib
import tracemalloc
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from cases import VALID

import capswarm_qp as cq
from capswarm_qp.interfaces.cli import main

BIG = 10**400


def cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "capswarm_qp", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=300,
                          preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_AS,
                                                                (3 << 30, 3 << 30)))


def one_line_error(p: subprocess.CompletedProcess[str]) -> str:
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    return lines[0]


# ------------------------------------------------------------------ item 4: names
@pytest.mark.parametrize("name", ["../escaped", "/tmp/capswarm-abs", "a/b", "..", ".", "",
                                  "a\\b", "new\nline", " padded "])
def test_a_name_cannot_send_results_outside_runs(tmp_path: Path, name: str) -> None:
    work = tmp_path / "work"
    work.mkdir()
    (work / "s.toml").write_text(VALID.replace('name = "t"', f"name = {json_str(name)}"))
    for command in ("check", "run"):
        line = one_line_error(cli(command, "s.toml", "--duration", "0.05", cwd=work)
                              if command == "run" else cli(command, "s.toml", cwd=work))
        assert ": name: " in line
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["s.toml", "work"]


def json_str(text: str) -> str:
    import json

    return json.dumps(text)


def test_a_file_stem_that_is_no_folder_name_gets_a_safe_default(tmp_path: Path) -> None:
    (tmp_path / "..toml").write_text(VALID.replace('name = "t"\n', ""))
    sc = cq.load_scenario(tmp_path / "..toml")
    assert sc.name not in ("", ".", "..") and "/" not in sc.name
    p = cli("run", "..toml", "--duration", "0.05", "--no-figures", "--no-progress",
            cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "runs" / sc.name / "result.npz").is_file()


# ------------------------------------------------------------------ item 9: output first
@pytest.fixture
def read_only_folder(tmp_path: Path) -> Iterator[Path]:
    folder = tmp_path / "ro"
    folder.mkdir()
    (folder / "afile").write_text("")
    yield folder


@pytest.mark.parametrize("where", ["a file", "below a file", "/proc"])
def test_an_unwritable_output_fails_before_the_work(scenarios_dir: Path, tmp_path: Path,
                                                    read_only_folder: Path, where: str) -> None:
    out = {"a file": read_only_folder / "afile", "below a file": read_only_folder / "afile" / "x",
           "/proc": Path("/proc/capswarm-out")}[where]
    t0 = time.perf_counter()
    line = one_line_error(cli("bench", "--sizes", "200x10,500x20", "--steps", "50",
                              "--out", str(out), "--no-progress"))
    assert "--out" in line and time.perf_counter() - t0 < 20.0  # not after the benchmark
    line = one_line_error(cli("run", str(scenarios_dir / "example_1.toml"), "--out", str(out),
                              "--no-progress"))
    assert "--out" in line


# ------------------------------------------------------------------ items 10, 11: numbers, types
def _paths(d: Any, pre: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    if isinstance(d, dict):
        for k, v in d.items():
            yield pre + (k,)
            yield from _paths(v, pre + (k,))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield pre + (i,)
            yield from _paths(v, pre + (i,))


WRONG = [BIG, -BIG, [1, 2], {"a": 1}, [{"a": 1}], "x", True, datetime.date(2020, 1, 1),
         datetime.time(1, 2), float("nan"), [], {}, [[1, 2], [3]], "a\nb"]


def test_every_key_refuses_every_wrong_value_with_one_line() -> None:
    doc = tomllib.loads(VALID)
    doc["generate"] = {"n_units": 3, "n_objectives": 2, "n_obstacles": 1, "seed": 0}
    generated = {k: v for k, v in doc.items() if k not in ("units", "objectives", "obstacles")}
    plain = {k: v for k, v in doc.items() if k != "generate"}
    bad = []
    for base in (plain, generated):
        for path in list(_paths(base)):
            for value in WRONG:
                d = copy.deepcopy(base)
                target = d
                for k in path[:-1]:
                    target = target[k]
                target[path[-1]] = value
                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        cq.scenario_from_dict(d, source="s.toml")
                except cq.ScenarioError as exc:
                    if "\n" in str(exc):
                        bad.append(f"{path} = {value!r}: two lines")
                except Exception as exc:  # noqa: BLE001 - what the test is about
                    bad.append(f"{path} = {value!r}: {type(exc).__name__}")
    assert not bad, bad[:10]


@pytest.mark.parametrize(("call", "needle"), [
    (lambda sc: cq.simulate(sc, dt=BIG), "dt"),
    (lambda sc: cq.simulate(sc, duration=BIG), "duration"),
    (lambda sc: cq.simulate(sc, duration=-BIG), "duration"),
    (lambda sc: cq.simulate(sc, dt="0.1"), "dt"),
    (lambda sc: cq.simulate(sc, dt=[0.1]), "dt"),
    (lambda sc: cq.simulate("example_1.toml"), "Scenario"),
    (lambda sc: cq.Controller(sc, K=BIG), "K"),
    (lambda sc: cq.Controller(sc, ["qp"]), "backend"),
    (lambda sc: cq.Controller(sc, {"qp": 1}), "backend"),
    (lambda sc: cq.Controller({"name": "x"}), "Scenario"),
    (lambda sc: cq.Controller(sc, "qp", solver=["clarabel"]), "solver"),
    (lambda sc: cq.Controller(sc, "qp", fallback="clarabel"), "fallback"),
    (lambda sc: cq.Controller(sc, promote=1), "promote"),
    (lambda sc: cq.random_scenario(BIG, 1), "n_units"),
    (lambda sc: cq.random_scenario("3", 1), "n_units"),
    (lambda sc: cq.random_scenario(3.5, 1), "n_units"),
    (lambda sc: cq.random_scenario(True, 1), "n_units"),
    (lambda sc: cq.random_scenario(3, 1, seed=-1), "seed"),
    (lambda sc: cq.random_scenario(3, 1, seed=[1]), "seed"),
    (lambda sc: cq.random_scenario(0, 1), "n_units"),
    (lambda sc: cq.random_scenario(3, 1, -1), "n_obstacles"),
    (lambda sc: cq.random_scenario(3, 1, 10**6), "n_obstacles"),
], ids=lambda v: v if isinstance(v, str) else "")
def test_wrong_values_at_the_api_are_option_errors(example: Any, call: Any,
                                                   needle: str) -> None:
    sc = example("example_1")
    with pytest.raises(cq.OptionError, match=needle) as info:
        call(sc)
    assert "\n" not in str(info.value)


# ------------------------------------------------------------------ item 14: budgets
@pytest.mark.parametrize("sizes", ["n_units = 3\nn_objectives = 100000000",
                                   "n_units = 100000000\nn_objectives = 1",
                                   "n_units = 1000000\nn_objectives = 10000"])
def test_generate_refuses_what_it_cannot_hold_before_allocating(tmp_path: Path,
                                                                sizes: str) -> None:
    (tmp_path / "g.toml").write_text(f'name = "g"\n[generate]\n{sizes}\n')
    t0 = time.perf_counter()
    line = one_line_error(cli("check", str(tmp_path / "g.toml")))
    assert "generate" in line and "GB to lay out" in line
    assert time.perf_counter() - t0 < 20.0


def test_random_scenario_refuses_a_huge_layout_without_allocating_it() -> None:
    tracemalloc.start()
    with pytest.raises(cq.OptionError, match="GB to lay out"):
        cq.random_scenario(10, 10**8)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 10e6


# ------------------------------------------------------------------ item 15: the duration
@pytest.mark.parametrize(("duration", "dt"), [(0.05, 10.0), (1.0, 0.3), (0.1, 0.07),
                                              (2.0, 2.5)])
def test_a_run_is_a_whole_number_of_steps(example: Any, scenarios_dir: Path, tmp_path: Path,
                                          duration: float, dt: float) -> None:
    sc = example("example_1")
    with pytest.raises(cq.OptionError, match="duration"):
        cq.simulate(sc, duration=duration, dt=dt)
    line = one_line_error(cli("run", str(scenarios_dir / "example_1.toml"), "--duration",
                              str(duration), "--dt", str(dt), "--out", str(tmp_path / "o")))
    assert "duration" in line and not (tmp_path / "o" / "result.npz").exists()
    text = VALID.replace("dt = 0.01\nduration = 1.0", f"dt = {dt}\nduration = {duration}")
    (tmp_path / "s.toml").write_text(text)
    with pytest.raises(cq.ScenarioError) as info:
        cq.load_scenario(tmp_path / "s.toml")
    assert info.value.key == "sim.duration"


@pytest.mark.parametrize(("duration", "dt"), [(0.3, 0.1), (1.0, 0.01), (0.05, 0.05),
                                              (7.0, 0.7)])
def test_a_run_ends_exactly_at_its_duration(example: Any, duration: float, dt: float) -> None:
    res = cq.simulate(example("example_1"), duration=duration, dt=dt)
    assert abs(res.t[-1] - duration) <= 1e-12 * duration
    assert res.n_steps == round(duration / dt) and res.meta["duration"] == duration


# ------------------------------------------------------------------ item 16: one line, OptionError
@pytest.mark.parametrize("table", ["", "[sim]", "[controller]", "[capability]", "[[units]]",
                                   "[[objectives]]", "[[obstacles]]"])
def test_a_key_with_a_newline_gives_a_one_line_message(tmp_path: Path, table: str) -> None:
    text = ('"bad\\nkey" = 1\n' + VALID if not table
            else VALID.replace(table, f'{table}\n"bad\\nkey" = 1', 1))
    (tmp_path / "s.toml").write_text(text)
    line = one_line_error(cli("check", str(tmp_path / "s.toml")))
    assert "bad\\nkey" in line and "unknown key" in line


@pytest.mark.parametrize("positions", [
    lambda P: P.astype(complex) + 1j, lambda P: P > 0, lambda P: P.astype(str),
    lambda P: P.astype(object), lambda P: [[1.0, 2.0, 3.0], [1.0]], lambda P: P[:, :2],
    lambda P: np.where(P > 1, np.nan, P), lambda P: "positions",
], ids=["complex", "bool", "text", "objects", "ragged", "shape", "nan", "string"])
@pytest.mark.parametrize("backend", ["pinv", "qp"])
def test_positions_that_are_not_real_coordinates_are_option_errors(
        example: Any, positions: Any, backend: str) -> None:
    sc = example("example_1")
    with pytest.raises(cq.OptionError, match="positions"):
        cq.Controller(sc, backend).step(positions(sc.initial_positions), 0.0)


@pytest.mark.parametrize("t", [float("nan"), float("inf"), "0", None, [0.0], BIG])
def test_a_time_that_is_not_a_finite_number_is_an_option_error(example: Any, t: Any) -> None:
    sc = example("example_4")
    with pytest.raises(cq.OptionError, match="time"):
        cq.Controller(sc).step(sc.initial_positions, t)


def test_integer_and_read_only_positions_give_the_float_command(example: Any) -> None:
    sc = example("example_3a")
    P = np.round(sc.initial_positions)
    for backend in ("pinv", "qp"):
        ref = cq.Controller(sc, backend).step(P.copy(), 0.0)
        read_only = P.copy()
        read_only.flags.writeable = False
        for given in (P.astype(np.int64), P.astype(np.int32), read_only, P.tolist()):
            np.testing.assert_array_equal(cq.Controller(sc, backend).step(given, 0.0), ref)


# ------------------------------------------------------------------ item 17: layouts grow
@pytest.mark.parametrize(("n", "m", "c", "seed"), [(9, 4, 3, 12840), (1, 1, 50, 0),
                                                   (2, 10, 8, 3), (5, 2, 20, 7),
                                                   (3, 30, 4, 1)])
def test_random_scenario_grows_the_layout_instead_of_failing(n: int, m: int, c: int,
                                                             seed: int) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", cq.CapswarmWarning)
        sc = cq.random_scenario(n, m, c, seed=seed)  # the loader checks every clearance
        again = cq.random_scenario(n, m, c, seed=seed)
    assert (sc.n_units, sc.n_objectives, sc.obstacles.count) == (n, m, c)
    assert sc == again  # deterministic
    res = cq.simulate(sc, duration=0.05)
    assert np.all(np.isfinite(res.positions))


def test_generate_grows_the_layout_too(tmp_path: Path) -> None:
    (tmp_path / "g.toml").write_text('name = "g"\n[generate]\nn_units = 9\nn_objectives = 4\n'
                                     'n_obstacles = 3\nseed = 12840\n')
    p = cli("check", str(tmp_path / "g.toml"))
    assert p.returncode == 0 and "9 units, 4 objectives, 3 obstacles" in p.stdout, p.stderr


def test_run_via_main_refuses_a_bad_name_without_writing(tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch,
                                                        capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.toml").write_text(VALID.replace('name = "t"', 'name = "../../outside"'))
    assert main(["run", "s.toml", "--duration", "0.05", "--no-progress"]) == 2
    assert ": name: " in capsys.readouterr().err
    assert not (tmp_path / "runs").exists() and not (tmp_path.parent / "outside").exists()
