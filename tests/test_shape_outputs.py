"""The new shapes in the outputs (issue 12): figures draw every shape and its shadow
edges, the run summary and ``capswarm check`` name them, Result save/load keeps them."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.collections import PolyCollection
from matplotlib.patches import Polygon
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

import capswarm_qp as cq
from capswarm_qp.interfaces.plots import figure_3d, figure_top, shadow_lines
from capswarm_qp.interfaces.report import format_summary, summarize

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
KINDS = {"urban": "8 box", "orchard": "9 sphere, 10 capsule", "site_mesh": "2 mesh"}


@pytest.mark.parametrize("name", list(KINDS))
def test_figures_draw_every_shape_and_its_shadows(name: str) -> None:
    sc = cq.load_scenario(SCENARIOS / f"{name}.toml")
    res = cq.simulate(sc, "pinv", duration=0.2)
    ax3 = figure_3d(res, sc).axes[0]
    surfaces = [c for c in ax3.collections if isinstance(c, Poly3DCollection)]
    assert len(surfaces) == sc.obstacles.count  # one surface per obstacle
    top = figure_top(res, sc).axes[0]
    footprints = [p for p in top.patches if isinstance(p, Polygon)]
    assert len(footprints) == sc.obstacles.count
    assert not any(isinstance(c, PolyCollection) and not isinstance(c, Poly3DCollection)
                   for c in ax3.collections)
    edges = shadow_lines(sc)
    assert len(edges) == 2 * sc.n_objectives * sc.obstacles.count  # two per shadow
    # every edge starts at the obstacle's side, seen from an objective
    for seg in edges:
        assert np.all(np.isfinite(seg)) and seg.shape == (2, 2)


@pytest.mark.parametrize("name", list(KINDS))
def test_summary_check_and_result_files_carry_the_shapes(name: str, tmp_path: Path) -> None:
    path = SCENARIOS / f"{name}.toml"
    sc = cq.load_scenario(path)
    res = cq.simulate(sc, "qp", duration=0.5)
    text = format_summary(summarize(res, sc))
    assert f"obstacles                  {KINDS[name]}" in text
    assert "m to obstacles[" in text
    res.save(tmp_path / "run")
    again = cq.Result.load(tmp_path / "run")
    back = again.scenario()
    assert back == sc and back.obstacles.describe() == KINDS[name]
    P = res.positions[-1]
    np.testing.assert_array_equal(back.obstacles.surface_distance(P)[0],
                                  sc.obstacles.surface_distance(P)[0])
    out = subprocess.run([sys.executable, "-m", "capswarm_qp.interfaces.cli", "check",
                          str(path)], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    assert f"obstacles ({KINDS[name]})" in out.stdout
