"""Figures that read at any size (capswarm_qp/interfaces/view.py): the view's limits, the
units' colours and the shadow edges drawn."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

import capswarm_qp as cq
from capswarm_qp.interfaces.plots import figure_3d, figure_top
from capswarm_qp.interfaces.view import (
    GROWTH,
    LEGEND_UNITS,
    MARGIN,
    MAX_SHADOW_EDGES,
    drawn_shadows,
    view_of,
)


@pytest.fixture(scope="module")
def run() -> tuple[cq.Scenario, cq.Result]:
    sc = cq.random_scenario(12, 2, 0, seed=3, sim={"duration": 0.5})
    return sc, cq.simulate(sc, "pinv")


def test_a_runaway_unit_does_not_squash_the_view(run: tuple[cq.Scenario, cq.Result]) -> None:
    sc, res = run
    core = np.concatenate([res.positions[0, :, :2], sc.objective_positions[:, :2]])
    lo, hi = core.min(axis=0), core.max(axis=0)
    grow = max(GROWTH * float((hi - lo).max()), 3.0)
    plain = view_of(res, sc)
    assert plain.outside.size == 0 and plain.farthest == 0.0
    x0, x1, y0, y1 = plain.lim
    P = res.positions[..., :2].reshape(-1, 2)
    assert x0 <= P[:, 0].min() and P[:, 0].max() <= x1 and y0 <= P[:, 1].min() <= y1
    pos = res.positions.copy()
    pos[-1, 4, 0] = hi[0] + 1000.0  # unit 4 ends 1 km east
    view = view_of(dataclasses.replace(res, positions=pos), sc)
    assert view.outside.tolist() == [4]
    assert view.lim[1] <= hi[0] + grow + MARGIN + 1e-12  # the view stops growing
    assert view.farthest == pytest.approx(hi[0] + 1000.0 - view.lim[1], rel=1e-12)
    assert "1 unit leaves the view" in view.note()
    # a 3-D axis does not clip: the sample outside becomes NaN, the others stay
    clipped = view.clipped(pos)
    assert np.isnan(clipped[-1, 4]).all() and np.isfinite(np.delete(clipped[-1], 4, 0)).all()


@pytest.mark.parametrize("n", [3, LEGEND_UNITS + 2])
def test_units_get_a_legend_entry_or_a_colour_bar(n: int) -> None:
    sc = cq.random_scenario(n, 2, 1, seed=1, sim={"duration": 0.2})
    res = cq.simulate(sc, "pinv")
    for make in (figure_top, figure_3d):
        fig = make(res, sc)
        labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
        units = [t for t in labels if t.startswith("unit ")]
        assert len(units) == (n if n <= LEGEND_UNITS else 0)
        assert len(fig.axes) == (1 if n <= LEGEND_UNITS else 2)  # the colour bar's axis


def test_many_shadow_edges_are_left_out_unless_asked() -> None:
    edges = [np.zeros((2, 2))] * (MAX_SHADOW_EDGES + 2)
    drawn, note = drawn_shadows(edges, None)
    assert drawn == [] and f"{MAX_SHADOW_EDGES + 2} shadow edges not drawn" in note
    assert len(drawn_shadows(edges, True)[0]) == MAX_SHADOW_EDGES + 2
    assert drawn_shadows(edges[:4], None) == (edges[:4], "")
    assert drawn_shadows(edges[:4], False) == ([], "")


def _legend(ax: Any) -> list[str]:
    legend = ax.get_legend()
    assert legend is not None
    return [t.get_text() for t in legend.get_texts()]


def test_figures_number_units_and_objectives_from_0_as_the_api() -> None:
    """Issue 24, item 4: the figures said "unit 1" for ``res.positions[:, 0]`` and
    "V_1" for ``res.coverage[:, 0]`` while the summary, the files and the errors count
    from 0. Every legend, colour bar and animation label now uses the API's numbers."""
    from capswarm_qp.interfaces.animation import _scene
    from capswarm_qp.interfaces.plot_speed import figure_speed
    from capswarm_qp.interfaces.plots import figure_coverage
    from capswarm_qp.interfaces.report import format_summary, summarize

    sc = cq.random_scenario(5, 3, 1, seed=4, sim={"duration": 0.1})
    res = cq.simulate(sc, "pinv")
    units = [f"unit {i}" for i in range(sc.n_units)]
    for make in (figure_top, figure_3d, figure_speed):
        assert [t for t in _legend(make(res, sc).axes[0]) if t.startswith("unit")] == units
    coverage = _legend(figure_coverage(res, sc).axes[0])
    assert coverage == [f"{v}_{j}" for j in range(sc.n_objectives) for v in ("V", "Vd")]
    fig, _ = _scene(res, sc, "top", 1.0)
    ticks = [t.get_text() for t in fig.axes[1].get_xticklabels()]
    assert ticks == [str(j) for j in range(sc.n_objectives)]
    table = format_summary(summarize(res, sc)).splitlines()
    first = table.index("unit   max speed / limit") + 1
    assert [row.split()[0] for row in table[first:first + sc.n_units]] == [
        str(i) for i in range(sc.n_units)]
    big = cq.random_scenario(LEGEND_UNITS + 3, 2, 0, seed=2, sim={"duration": 0.05})
    res = cq.simulate(big, "pinv")
    for make in (figure_top, figure_3d):
        bar = make(res, big).axes[-1]  # the colour bar: unit 0 to unit n - 1
        assert bar.get_ylim() == (0.0, float(big.n_units - 1))
