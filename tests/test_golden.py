"""Behaviour pinned across refactors: short runs of the paper's five examples with both
backends and every exact solver reproduce the trajectories recorded by
``tests/data/make_golden.py`` (made at commit fc8cab5, before the package was split into
one module per concept) to 1e-12, and the same stages. The runs use the paper's fields
(``law="paper"``): the stable fields, the default since, change the trajectories by
design (``formulations/smooth_commands.md``).

Tolerance: 1e-12 for every run whose steps are all closed-form or pinv (numpy only).
A step solved by a solver (Clarabel, cvxpy, dual-newton's iterations) is determined only
to the solver's stopping accuracy (1e-8 for Clarabel's gap and feasibility), and an
interior point's last iterate moves by that much when its inputs move by one ulp: numpy
dispatches its kernels by CPU (AVX-512 on the machine that recorded the goldens, AVX2 on
an AMD EPYC since), and on that machine the recording commit's own code differs from its
goldens by up to 1.2e-7 m after 300 steps (first at step 2 to 8), in runs among obstacles
only, while every closed-form and pinv run stays within 5e-15. Such runs are compared at
1e-6 m (8x that), still far below what a changed formula moves (>= 1e-4 m in 3 s), and
their stages must match exactly."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import capswarm_qp as cq
from capswarm_qp.enums import Stage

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
    stage = golden[f"{example}/{label}/stage"]
    numpy_only = np.isin(stage, [Stage.CLOSED_FORM.code, Stage.PINV.code]).all()
    assert float(np.abs(res.positions - ref).max()) <= (1e-12 if numpy_only else 1e-6)
    np.testing.assert_array_equal(res.diagnostics["stage"], stage)
