"""The shipped scenarios with boxes, spheres and capsules, and a mesh (issue 12): both
backends reach the desired coverage, no unit is ever inside an obstacle, every
contributing unit sees its objective at the end, and with the qp backend's distance rows
no obstacle gap falls below d_safe at any sample."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import capswarm_qp as cq
from capswarm_qp.geometry.shadows import line_of_sight
from capswarm_qp.interfaces.report import summarize

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"


@pytest.mark.parametrize("backend", ["pinv", "qp"])
@pytest.mark.parametrize("name", ["urban", "orchard", "site_mesh"])
def test_shape_scenarios_meet_the_acceptance(name: str, backend: str) -> None:
    sc = cq.load_scenario(SCENARIOS / f"{name}.toml")
    res = cq.simulate(sc, backend)
    s = summarize(res, sc)
    assert np.abs(s.final_V - s.final_Vd).max() <= 1e-3, (s.final_V, s.final_Vd)
    T1, n, _ = res.positions.shape
    d, _ = sc.obstacles.surface_distance(res.positions.reshape(-1, 3))
    gap = d.reshape(T1, n, -1) - sc.radius[None, :, None]
    assert gap.min() > 0.0  # no unit body ever touches an obstacle
    if backend == "qp":  # distance rows on by default
        assert gap.min() >= sc.safety.d_safe - 1e-9, gap.min()
    assert s.line_of_sight
    # nobody saw an objective at the start: every unit left the shadows it began in
    los0 = line_of_sight(res.positions[0], sc.objective_positions, sc.obstacles)
    assert not los0.any()
    los = np.stack([line_of_sight(p, sc.objective_positions, sc.obstacles)
                    for p in res.positions[::25]])
    ev = sc.capability_model.evaluate(res.positions[-1], sc.objective_positions)
    share = ev.f / ev.f.sum(axis=1, keepdims=True)
    for j, i in zip(*np.nonzero(share >= 0.1), strict=True):
        seen = np.flatnonzero(los[:, i, j])
        assert seen.size, f"unit {i} never sees objective {j}"
        print(f"{name}/{backend}: unit {i} sees objective {j} from t = "
              f"{res.t[::25][seen[0]]:.2f} s")
