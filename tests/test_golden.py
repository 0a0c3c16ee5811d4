"""Behaviour pinned across refactors: short runs of the paper's five examples with both
backends and every exact solver reproduce the trajectories recorded by
``tests/data/make_golden.py`` (made at commit fc8cab5, before the package was split into
one module per concept) to 1e-12, and the same stages. The runs use the paper's fields
(``law="paper"``): the stable fields, the default since, change the trajectories by
design (``formulations/smooth_commands.md``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import capswarm_qp as cq

HERE = Path(__file__).resolve().parent
SCENARIOS = HERE.parent / "scenarios"
GOLDEN = HERE / "data" / "golden_examples.npz"
EXAMPLES = ("example_1", "example_2", "example_3a", "example_3b", "example_4")
CONFIGS: dict[str, tuple[str, dict[str, object]]] = {
    "pinv": ("pinv", {}),
    "qp-strict-clarabel": ("qp", {"formulation": "strict", "solver": "clarabel"}),
    "qp-strict-dual-newton": ("qp", {"formulation": "strict", "solver": "dual-newton"}),
    "qp-weighted-clarabel": ("qp", {"formulation": "weighted", "solver": "clarabel"}),
    "qp-weighted-dual-newton": ("qp", {"formulation": "weighted", "solver": "dual-newton"}),
    "qp-strict-cvxpy": ("qp", {"formulation": "strict", "solver": "cvxpy"}),
}


@pytest.fixture(scope="module")
def golden() -> dict[str, np.ndarray]:
    with np.load(GOLDEN) as data:
        return {k: data[k] for k in data.files}


@pytest.mark.parametrize("example", EXAMPLES)
@pytest.mark.parametrize("label", list(CONFIGS))
def test_trajectories_are_unchanged(golden: dict[str, np.ndarray], example: str,
                                    label: str) -> None:
    backend, opts = CONFIGS[label]
    sc = cq.load_scenario(SCENARIOS / f"{example}.toml")
    res = cq.simulate(sc, backend, duration=3.0, law="paper", **opts)
    ref = golden[f"{example}/{label}/positions"]
    assert res.positions.shape == ref.shape
    assert float(np.abs(res.positions - ref).max()) <= 1e-12
    np.testing.assert_array_equal(res.diagnostics["stage"], golden[f"{example}/{label}/stage"])
