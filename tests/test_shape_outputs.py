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
from capswarm_qp.interfaces.plots import figure_3d, figure_top, shadow_lines, shadow_tops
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


def test_shadow_tops_rise_at_each_obstacles_top_elevation() -> None:
    """Boxes have tops: each shadow's two top edges rise from the objective at the
    largest elevation of the box's top face seen from it (here: the top face's nearest
    horizontal point, from the box's corners), and the 3-D figure draws them."""
    sc = cq.load_scenario(SCENARIOS / "urban.toml")
    tops = shadow_tops(sc)
    O = sc.objective_positions
    (group,) = sc.obstacles.groups
    slopes = []
    for j in range(sc.n_objectives):
        for k in range(sc.obstacles.count):
            verts = group.surface(k)[0]  # type: ignore[attr-defined]
            roof = verts[verts[:, 2] >= verts[:, 2].max() - 1e-9]  # the 4 top corners
            c = roof[:, :2].mean(axis=0)
            ring = roof[np.argsort(np.arctan2(*(roof[:, :2] - c).T[::-1]))][:, :2]
            p = O[j, :2]
            gaps = []
            for a, b in zip(ring, np.roll(ring, -1, axis=0), strict=True):
                t = np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
                gaps.append(float(np.linalg.norm(a + t * (b - a) - p)))
            slopes.append((roof[0, 2] - O[j, 2]) / min(gaps))
    assert len(tops) == 2 * sc.n_objectives * sc.obstacles.count
    for seg in tops:
        run = float(np.hypot(*(seg[1, :2] - seg[0, :2])))
        rise = float(seg[1, 2] - seg[0, 2]) / run
        assert min(abs(rise - s) / s for s in slopes) <= 1e-3  # the model samples edges
    res = cq.simulate(sc, "pinv", duration=0.1)
    ax3 = figure_3d(res, sc).axes[0]
    rising = [ln for ln in ax3.lines
              if np.ptp(np.asarray(ln.get_data_3d()[2])) > 1e-6  # type: ignore[attr-defined]
              and ln.get_linestyle() == "--"]
    assert rising  # the top edges are drawn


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
