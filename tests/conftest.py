"""Shared helpers: small in-memory scenarios and random configurations."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

import capswarm_qp as cq

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"


def make_doc(positions: np.ndarray, objectives: np.ndarray, desired: Any = 1.0,
             **sections: Any) -> dict[str, Any]:
    """A scenario document with the given unit and objective positions."""
    if not isinstance(desired, list):
        desired = [desired] * len(objectives)
    doc: dict[str, Any] = {
        "units": [{"position": [float(x) for x in p]} for p in positions],
        "objectives": [{"position": [float(x) for x in o], "desired": d}
                       for o, d in zip(objectives, desired, strict=True)],
    }
    doc.update(sections)
    return doc


def random_positions(rng: np.random.Generator, n: int, scale: float = 3.0,
                     min_sep: float = 0.3) -> np.ndarray:
    """n points in a cube, at least ``min_sep`` apart (rejection sampling)."""
    pts: list[np.ndarray] = []
    while len(pts) < n:
        p = rng.uniform(-scale, scale, 3)
        if all(np.linalg.norm(p - q) >= min_sep for q in pts):
            pts.append(p)
    return np.array(pts)


def bind_cones(prob: cq.StepProblem, rng: np.random.Generator, push: float) -> None:
    """Make the speed cones bind on a feasible problem: x0 = J^+ task meets the task with
    every |x0_i| strictly below its new limit, and a secondary vector ``push`` times the
    largest |x0_i| drives the paper's command over the limits."""
    x0 = (np.linalg.pinv(prob.J) @ prob.task).reshape(prob.n, 3)
    s0 = np.linalg.norm(x0, axis=1)
    prob.max_speed = 1.1 * s0 + 0.1 * s0.max()
    prob.u = rng.normal(size=(prob.n, 3)) * push * s0.max()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def example(name: str) -> cq.Scenario:
    return cq.load_scenario(SCENARIOS / f"{name}.toml")
