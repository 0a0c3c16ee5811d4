"""Write ``golden_examples.npz``: short runs of the paper's five examples with both backends
and every exact solver, made by the code of commit fc8cab5 (before the package was split
into one module per concept, issue 10). ``tests/test_golden.py`` checks that the current
code reproduces them to 1e-12. Rerun this only to pin a deliberate change of behaviour,
and say so in the commit message.

    python tests/data/make_golden.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import capswarm_qp as cq

HERE = Path(__file__).resolve().parent
SCENARIOS = HERE.parent.parent / "scenarios"
EXAMPLES = ("example_1", "example_2", "example_3a", "example_3b", "example_4")
DURATION = 3.0
#: label -> (backend, options)
CONFIGS: dict[str, tuple[str, dict[str, object]]] = {
    "pinv": ("pinv", {}),
    "qp-strict-clarabel": ("qp", {"formulation": "strict", "solver": "clarabel"}),
    "qp-strict-dual-newton": ("qp", {"formulation": "strict", "solver": "dual-newton"}),
    "qp-weighted-clarabel": ("qp", {"formulation": "weighted", "solver": "clarabel"}),
    "qp-weighted-dual-newton": ("qp", {"formulation": "weighted", "solver": "dual-newton"}),
    "qp-strict-cvxpy": ("qp", {"formulation": "strict", "solver": "cvxpy"}),
}


def main() -> None:
    arrays = {}
    for ex in EXAMPLES:
        sc = cq.load_scenario(SCENARIOS / f"{ex}.toml")
        for label, (backend, opts) in CONFIGS.items():
            res = cq.simulate(sc, backend, duration=DURATION, **opts)
            arrays[f"{ex}/{label}/positions"] = res.positions
            arrays[f"{ex}/{label}/stage"] = res.diagnostics["stage"]
            print(ex, label, res.n_steps, "steps")
    np.savez_compressed(HERE / "golden_examples.npz", **arrays)


if __name__ == "__main__":
    main()
