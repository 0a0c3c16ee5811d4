"""Scenario loading: the paper's values and the catalogue of rejected input."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from cases import CATALOGUE, VALID, rep

import capswarm_qp as cq
from capswarm_qp.settings import FILE_GROUPS, QPOptions, markdown_table


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def test_valid_template_loads(tmp_path: Path) -> None:
    sc = cq.load_scenario(write(tmp_path, VALID))
    assert sc.n_units == 2 and sc.n_objectives == 1 and sc.obstacles.count == 1


@pytest.mark.parametrize("name", ["example_1", "example_2", "example_3a", "example_3b",
                                  "example_4"])
def test_paper_values(example: Callable[[str], cq.Scenario], name: str) -> None:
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
        assert sc.obstacles.to_tables() == [{"type": "cylinder", "center": [3.0, 2.0],
                                              "radius": 0.5}]
    else:
        assert sc.obstacles.count == 0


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


def test_every_shipped_scenario_loads(scenarios_dir: Path) -> None:
    files = sorted(scenarios_dir.glob("*.toml"))
    assert len(files) >= 5
    for f in files:
        cq.load_scenario(f)


@pytest.mark.parametrize(("marker", "groups"), [
    ("settings-table", FILE_GROUPS), ("qp-options-table", (QPOptions,))])
def test_readme_table_equals_the_declarations(marker: str, groups: tuple[type, ...]) -> None:
    text = (Path(__file__).resolve().parent.parent / "scenarios" / "README.md").read_text()
    start, end = f"<!-- {marker}:start -->\n", f"<!-- {marker}:end -->"
    assert start in text and end in text
    table = text[text.index(start) + len(start):text.index(end)]
    assert table == markdown_table(groups)


def test_to_dict_round_trips_every_shipped_scenario(scenarios_dir: Path) -> None:
    for f in sorted(scenarios_dir.glob("*.toml")):
        sc = cq.load_scenario(f)
        doc = sc.to_dict()
        back = cq.scenario_from_dict(json.loads(json.dumps(doc)), source=str(f))
        assert back == sc, f.name
        for name in ("initial_positions", "max_speed", "G", "A", "k", "radius",
                     "objective_positions"):
            np.testing.assert_array_equal(getattr(back, name), getattr(sc, name))
        assert back.controller == sc.controller and back.safety == sc.safety
        assert back.desired_profiles == sc.desired_profiles


@pytest.mark.parametrize("seed", range(8))
def test_to_dict_round_trips_random_scenarios(seed: int) -> None:
    rng = np.random.default_rng(seed)
    sc = cq.random_scenario(int(rng.integers(1, 30)), int(rng.integers(1, 6)),
                            int(rng.integers(0, 3)), seed=seed,
                            controller={"K": float(rng.uniform(0.1, 1.0)),
                                        "obstacle_rho": 0.3},
                            shadows={"widening": 0.2, "offset": -0.1})
    ramp = tuple(cq.scenario.DesiredProfile(np.array([0.0, float(rng.uniform(1, 9))]),
                                            np.array([p.values[0], p.values[0] + 0.3]))
                 for p in sc.desired_profiles)
    sc = sc.replace(desired_profiles=ramp)
    assert cq.scenario_from_dict(sc.to_dict()) == sc
    # equality is not vacuous: any changed value breaks it
    assert sc.replace(max_speed=sc.max_speed * 1.5) != sc
    assert sc.replace(controller=sc.controller.updated(K=2.0)) != sc


@pytest.mark.parametrize(("changes", "key", "message"), [
    ({"max_speed": -1.0}, "units[0].max_speed", "must be > 0, got -1"),
    ({"radius": 0.0}, "units[0].radius", "> 0"),
    ({"dt": float("nan")}, "sim.dt", "finite"),
    ({"M": 0.5}, "capability.M", ">= 1"),
    ({"initial_positions": [[0.0, 0.0, 0.0]]}, "initial_positions", "expected 4 values"),
    ({"speed": 1.0}, "speed", "not a field"),
])
def test_replace_validates_like_the_loader(example: Callable[[str], cq.Scenario],
                                           changes: dict[str, object], key: str,
                                           message: str) -> None:
    sc = example("example_3a")
    with pytest.raises(cq.ScenarioError) as info:
        sc.replace(**changes)
    assert info.value.key == key and message in str(info.value)


def test_replace_keeps_what_is_not_changed(example: Callable[[str], cq.Scenario]) -> None:
    sc = example("example_3b")
    faster = sc.replace(max_speed=[0.5, 0.5, 1.0, 1.0])
    np.testing.assert_array_equal(faster.max_speed, [0.5, 0.5, 1.0, 1.0])
    assert faster.replace(max_speed=sc.max_speed) == sc
    assert faster.source == sc.source and faster.obstacles == sc.obstacles
