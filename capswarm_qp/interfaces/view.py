"""What a figure of a run shows, so that it reads at 3 units and at 1,000 (issue 23, item 6):
the view's limits, the units' colours and which shadow edges are drawn.

- **Limits.** The view holds the starts and the objectives with a margin, and the
  trajectories and obstacles only as far as :data:`GROWTH` times that core's size (at least
  :data:`MIN_GROWTH` m) beyond it: a unit that flies off does not squash the scene into a
  corner; :attr:`View.outside` names the units whose path leaves the view and the figures
  say so in their title.
- **Colours.** Up to :data:`LEGEND_UNITS` units each gets a colour of the default cycle and
  a legend entry (``unit 0``, ``unit 1``, ...: numbered from 0 as in the files and the API);
  beyond, a colour map by unit number and a colour bar, no per-unit entry.
- **Shadows.** ``shadows=None`` (the default) draws the shadow edges when there are at most
  :data:`MAX_SHADOW_EDGES` of them (each objective and obstacle adds two), and says in the
  title that it left them out otherwise; True or False forces either.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize, to_rgba_array
from numpy.typing import NDArray

from ..scenario.record import Scenario
from ..sim.result import Result

#: Units named one by one in a legend, at most.
LEGEND_UNITS = 10
#: Shadow edges drawn by default, at most.
MAX_SHADOW_EDGES = 80
#: How far beyond the core (starts, objectives) the view may grow, as a share of its size.
GROWTH = 0.5
#: ... and at least [m].
MIN_GROWTH = 3.0
#: Margin around what the view holds [m].
MARGIN = 1.0


@dataclass(frozen=True)
class View:
    """The xy box a figure shows, and the units that leave it.

    Attributes:
        lim: ``(x0, x1, y0, y1)`` [m].
        outside: Units with a sample outside the box ``(k,)``.
        farthest: Largest distance of a sample outside the box from it [m] (0: none).
    """

    lim: tuple[float, float, float, float]
    outside: NDArray[np.intp]
    farthest: float

    def note(self) -> str:
        """``""``, or ``"\n2 units leave the view, up to 71 m beyond it"`` (a title's
        second line)."""
        k = self.outside.size
        if k == 0:
            return ""
        return (f"\n{k} unit{'s' if k > 1 else ''} leave{'' if k > 1 else 's'} the view, "
                f"up to {self.farthest:.0f} m beyond it")

    def clipped(self, P: NDArray[np.float64]) -> NDArray[np.float64]:
        """Positions ``(T, n, 3)`` with the samples outside the box set to NaN (a 3-D
        axis does not clip its lines)."""
        x0, x1, y0, y1 = self.lim
        out = ((P[..., 0] < x0) | (P[..., 0] > x1) | (P[..., 1] < y0) | (P[..., 1] > y1))
        return np.where(out[..., None], np.nan, P)


def view_of(result: Result, scenario: Scenario) -> View:
    """The :class:`View` of a run (module docstring)."""
    P = result.positions[:, :, :2]
    core = np.concatenate([P[0], scenario.objective_positions[:, :2]])
    lo, hi = core.min(axis=0), core.max(axis=0)
    grow = np.maximum(GROWTH * float((hi - lo).max()), MIN_GROWTH)
    a_lo, a_hi = lo - grow, hi + grow  # what the view may hold
    flat = P.reshape(-1, 2)
    extra = [flat, scenario.obstacles.extent_xy().reshape(-1, 2)]
    for pts in extra:
        if pts.size:
            inside = pts[np.all((pts >= a_lo) & (pts <= a_hi), axis=1)]
            if inside.size:
                lo, hi = np.minimum(lo, inside.min(axis=0)), np.maximum(hi, inside.max(axis=0))
    lo, hi = lo - MARGIN, hi + MARGIN
    beyond = np.maximum(np.maximum(lo - P, P - hi), 0.0)  # (T+1, n, 2)
    dist = np.sqrt(np.einsum("kna,kna->kn", beyond, beyond))
    out = np.flatnonzero(dist.max(axis=0, initial=0.0) > 0.0).astype(np.intp)
    return View((float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])), out,
                float(dist.max(initial=0.0)))


def unit_colours(n: int) -> tuple[NDArray[np.float64], bool]:
    """RGBA colours of ``n`` units ``(n, 4)`` and whether each gets a legend entry
    (module docstring): the default cycle up to :data:`LEGEND_UNITS`, a colour map beyond."""
    if n <= LEGEND_UNITS:
        return np.asarray(to_rgba_array([f"C{i}" for i in range(n)])), True
    return np.asarray(colormaps["viridis"](np.linspace(0.0, 1.0, n))), False


def draw_paths(ax: Any, P: NDArray[np.float64], three_d: bool) -> bool:
    """Each unit's path ``P`` ``(T, n, 3)``: one line with a legend entry per unit up to
    :data:`LEGEND_UNITS` units, beyond one collection of all paths (one draw call, not n).
    Returns whether the units were named."""
    n = P.shape[1]
    colours, named = unit_colours(n)
    if named:  # at most LEGEND_UNITS lines
        for i in range(n):
            xyz = (P[:, i, 0], P[:, i, 1]) + ((P[:, i, 2],) if three_d else ())
            ax.plot(*xyz, lw=1.2, c=colours[i], label=f"unit {i}")
        return True
    paths = np.swapaxes(P if three_d else P[..., :2], 0, 1)  # (n, T, d)
    if three_d:
        from mpl_toolkits.mplot3d.art3d import Line3DCollection

        ax.add_collection3d(Line3DCollection(paths, colors=colours, linewidths=0.8))
    else:
        from matplotlib.collections import LineCollection

        ax.add_collection(LineCollection(list(paths), colors=colours, linewidths=0.8))
    return False


def unit_colour_bar(fig: Any, ax: Any, n: int, pad: float = 0.02) -> None:
    """The colour bar of the units' colour map (more than :data:`LEGEND_UNITS` units), by
    unit number from 0 as in the files and the API."""
    mappable = ScalarMappable(norm=Normalize(0, n - 1), cmap=colormaps["viridis"])
    fig.colorbar(mappable, ax=ax, label="unit", shrink=0.7, pad=pad)


def marker_size(n: int, size: float) -> float:
    """A marker's area for ``n`` units: ``size`` up to :data:`LEGEND_UNITS`, shrinking
    with 1 / sqrt(n) beyond (at least a fifth)."""
    return size if n <= LEGEND_UNITS else max(0.2 * size,
                                              size * float(np.sqrt(LEGEND_UNITS / n)))


def drawn_shadows(edges: list[NDArray[np.float64]], shadows: bool | None
                  ) -> tuple[list[NDArray[np.float64]], str]:
    """The shadow edges to draw, and the title's note when they are left out."""
    if shadows is None:
        if len(edges) > MAX_SHADOW_EDGES:
            return [], f"; {len(edges)} shadow edges not drawn"
        return edges, ""
    return (edges if shadows else []), ""
