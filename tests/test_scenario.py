"""Scenario loading: the paper's values and the catalogue of rejected input."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from cases import CATALOGUE, VALID, rep

import capswarm_qp as cq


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
