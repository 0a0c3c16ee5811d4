"""Fixtures: the step-problem families (built once per session, on first use), a seeded
generator and the shipped scenarios. Helpers live in :mod:`capswarm_qp.testing` and the
bad-input catalogue in ``tests/cases.py``; no test module imports another."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import capswarm_qp as cq
from capswarm_qp import testing

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def scenarios_dir() -> Path:
    return ROOT / "scenarios"


@pytest.fixture(scope="session")
def example(scenarios_dir: Path) -> Callable[[str], cq.Scenario]:
    """Load a shipped scenario by name: ``example("example_3a")``."""
    return lambda name: cq.load_scenario(scenarios_dir / f"{name}.toml")


@pytest.fixture(scope="session")
def free_family() -> testing.Family:
    """200 problems with nothing active."""
    return testing.free_problems(200)


@pytest.fixture(scope="session")
def binding_family() -> testing.Family:
    """280 small problems with binding cones, then 12 of 100-200 units."""
    return testing.binding_problems(280, seed=5) + testing.large_binding_problems(12)


@pytest.fixture(scope="session")
def infeasible_family() -> testing.Family:
    """30 problems whose task cannot be met under the limits."""
    return testing.infeasible_problems(30)
