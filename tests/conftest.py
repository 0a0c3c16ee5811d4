"""Fixtures: the step-problem families (built once per session, on first use, and handed
to each test as its own copy), a seeded generator and the shipped scenarios. Helpers
live in :mod:`capswarm_qp.testing` and the bad-input catalogue in ``tests/cases.py``; no
test module imports another."""

from __future__ import annotations

import copy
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
def _families() -> dict[str, testing.Family]:
    return {}


def _family(store: dict[str, testing.Family], name: str,
            make: Callable[[], testing.Family]) -> testing.Family:
    """Built once per session, handed out as a copy (a test may change its problems)."""
    if name not in store:
        store[name] = make()
    return copy.deepcopy(store[name])


@pytest.fixture
def free_family(_families: dict[str, testing.Family]) -> testing.Family:
    """200 problems with nothing active."""
    return _family(_families, "free", lambda: testing.free_problems(200))


@pytest.fixture
def binding_family(_families: dict[str, testing.Family]) -> testing.Family:
    """280 small problems with binding cones, then 12 of 100-200 units."""
    return _family(_families, "binding", lambda: testing.binding_problems(280, seed=5)
                   + testing.large_binding_problems(12))


@pytest.fixture
def infeasible_family(_families: dict[str, testing.Family]) -> testing.Family:
    """30 problems whose task cannot be met under the limits."""
    return _family(_families, "infeasible", lambda: testing.infeasible_problems(30))
