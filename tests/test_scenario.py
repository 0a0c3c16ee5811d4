"""Scenario loading: the paper's values and the catalogue of rejected input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import SCENARIOS, example

import capswarm_qp as cq

VALID = """\
name = "t"
[sim]
dt = 0.01
duration = 1.0
[controller]
K = 0.2
K_N = 1000.0
rho = 0.5
[capability]
G = 1.0
A = 0.3
k = 1.0
M = 2.0
[[units]]
position = [1.0, 4.0, 1.0]
max_speed = 1.0
[[units]]
position = [2.0, 5.0, 2.0]
max_speed = 1.0
[[objectives]]
position = [1.0, 0.0, 0.0]
desired = 1.0
[[obstacles]]
type = "cylinder"
center = [3.0, 2.0]
radius = 0.5
"""


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def test_valid_template_loads(tmp_path: Path) -> None:
    sc = cq.load_scenario(write(tmp_path, VALID))
    assert sc.n_units == 2 and sc.n_objectives == 1 and sc.obstacles.count == 1


@pytest.mark.parametrize("name", ["example_1", "example_2", "example_3a", "example_3b",
                                  "example_4"])
def test_paper_values(name: str) -> None:
    sc = example(name)
    assert sc.n_units == 4 and sc.n_objectives == 2
    np.testing.assert_array_equal(sc.objective_positions, [[1, 0, 0], [4, -2, 4]])
    c = sc.controller
    assert (c.K, c.K_N, c.rho) == (0.2, 1000.0, 0.5)
    assert np.all(sc.A == 0.3) and np.all(sc.G == 1.0) and np.all(sc.k == 1.0)
    vmax = {"example_1": [1, 1, 1, 1], "example_2": [2, 1, 1, 1],
            "example_3a": [2, 1, 1, 1], "example_3b": [0.1, 0.1, 1, 1],
            "example_4": [2, 1, 1, 1]}[name]
    np.testing.assert_array_equal(sc.max_speed, vmax)
    vd = [0.5, 2.0] if name == "example_4" else [1.0, 1.0]
    np.testing.assert_array_equal(sc.desired(0.0), vd)
    if name != "example_4":
        np.testing.assert_array_equal(sc.initial_positions,
                                      [[i, i + 3, i] for i in range(1, 5)])
    if name in ("example_3a", "example_3b", "example_4"):
        np.testing.assert_array_equal(sc.obstacles.centers, [[3, 2]])
        np.testing.assert_array_equal(sc.obstacles.radii, [0.5])
    else:
        assert sc.obstacles.count == 0


def rep(old: str, new: str) -> str:
    assert old in VALID
    return VALID.replace(old, new, 1)


CATALOGUE = [
    ("not toml", "this is = = not toml", "", "not valid TOML"),
    ("unknown top key", "colour = 1\n" + VALID, "colour", "unknown key"),
    ("unknown sim key", rep("dt = 0.01", "dt = 0.01\nsteps = 3"), "sim.steps", "unknown key"),
    ("unknown unit key", rep("max_speed = 1.0", "max_speed = 1.0\nspeed = 2"),
     "units[0].speed", "unknown key"),
    ("string for number", rep("dt = 0.01", 'dt = "fast"'), "sim.dt", "expected a number"),
    ("bool for number", rep("K = 0.2", "K = true"), "controller.K", "expected a number"),
    ("nan", rep("K_N = 1000.0", "K_N = nan"), "controller.K_N", "finite"),
    ("inf", rep("duration = 1.0", "duration = inf"), "sim.duration", "finite"),
    ("zero dt", rep("dt = 0.01", "dt = 0.0"), "sim.dt", "> 0"),
    ("negative duration", rep("duration = 1.0", "duration = -2.0"), "sim.duration", "> 0"),
    ("negative speed", rep("max_speed = 1.0", "max_speed = -1"), "units[0].max_speed",
     "must be > 0, got -1"),
    ("zero speed", rep("max_speed = 1.0", "max_speed = 0"), "units[0].max_speed", "> 0"),
    ("zero k", rep("k = 1.0", "k = 0.0"), "capability.k", "> 0"),
    ("negative G", rep("G = 1.0", "G = -1.0"), "capability.G", "> 0"),
    ("M below one", rep("M = 2.0", "M = 0.5"), "capability.M", ">= 1"),
    ("two coordinates", rep("position = [1.0, 4.0, 1.0]", "position = [1.0, 4.0]"),
     "units[0].position", "expected 3 coordinates"),
    ("four coordinates", rep("position = [1.0, 4.0, 1.0]", "position = [1.0, 4.0, 1.0, 2.0]"),
     "units[0].position", "expected 3 coordinates"),
    ("string coordinate", rep("position = [1.0, 4.0, 1.0]", 'position = [1.0, "a", 1.0]'),
     "units[0].position[1]", "expected a number"),
    ("no units", VALID.replace("[[units]]\nposition = [1.0, 4.0, 1.0]\nmax_speed = 1.0\n", "")
     .replace("[[units]]\nposition = [2.0, 5.0, 2.0]\nmax_speed = 1.0\n", ""), "units",
     "at least one"),
    ("no objectives", rep("[[objectives]]\nposition = [1.0, 0.0, 0.0]\ndesired = 1.0\n", ""),
     "objectives", "at least one"),
    ("missing desired", rep("desired = 1.0\n", ""), "objectives[0].desired", "missing"),
    ("missing position", rep("position = [2.0, 5.0, 2.0]\n", ""), "units[1].position",
     "missing"),
    ("duplicate units", rep("position = [2.0, 5.0, 2.0]", "position = [1.0, 4.0, 1.0]"),
     "units[1].position", "starts on units[0]"),
    ("unit inside obstacle", rep("position = [2.0, 5.0, 2.0]", "position = [3.1, 2.0, 2.0]"),
     "units[1].position", "inside or touching obstacles[0]"),
    ("unit on objective", rep("position = [2.0, 5.0, 2.0]", "position = [1.0, 0.0, 0.0]"),
     "units[1].position", "starts on objectives[0]"),
    ("objective inside obstacle", rep("position = [1.0, 0.0, 0.0]", "position = [3.0, 2.2, 0.0]"),
     "objectives[0].position", "inside obstacles[0]"),
    ("unknown obstacle type", rep('type = "cylinder"', 'type = "cone"'), "obstacles[0].type",
     "unknown obstacle type"),
    ("zero obstacle radius", rep("radius = 0.5", "radius = 0.0"), "obstacles[0].radius", "> 0"),
    ("sim not a table", VALID.replace("[sim]\ndt = 0.01\nduration = 1.0\n", "sim = 3\n"),
     "sim", "expected a table"),
    ("ramp not increasing", rep("desired = 1.0", "desired = [[0.0, 1.0], [0.0, 2.0]]"),
     "objectives[0].desired", "strictly increasing"),
]


@pytest.mark.parametrize(("case", "text", "key", "message"), CATALOGUE,
                         ids=[c[0] for c in CATALOGUE])
def test_rejected(tmp_path: Path, case: str, text: str, key: str, message: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(cq.ScenarioError) as info:
        cq.load_scenario(path)
    err = info.value
    assert err.source == str(path) and err.key == key
    assert message in str(err)
    assert str(err).startswith(f"{path}: {key}" if key else f"{path}: ")


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(cq.ScenarioError, match="file not found"):
        cq.load_scenario(tmp_path / "absent.toml")


def test_ramp_profile_and_rate(tmp_path: Path) -> None:
    sc = cq.load_scenario(write(tmp_path, rep("desired = 1.0",
                                              "desired = [[2.0, 1.0], [6.0, 1.8]]")))
    assert sc.desired(0.0)[0] == 1.0 and sc.desired(4.0)[0] == pytest.approx(1.4)
    assert sc.desired(9.0)[0] == pytest.approx(1.8)
    assert sc.desired_rate(1.0)[0] == 0.0 and sc.desired_rate(7.0)[0] == 0.0
    assert sc.desired_rate(3.0)[0] == pytest.approx(0.2)


def test_every_shipped_scenario_loads() -> None:
    files = sorted(SCENARIOS.glob("*.toml"))
    assert len(files) >= 5
    for f in files:
        cq.load_scenario(f)
