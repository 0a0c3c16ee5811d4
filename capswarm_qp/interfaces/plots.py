"""Figures of a run: 3-D trajectories, coverage against time, top-down view with shadows.

Uses matplotlib's object API (no pyplot state), so it works without a display.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import IO, Any

import numpy as np
from matplotlib.figure import Figure
from numpy.typing import NDArray

from ..atomic import write_atomic
from ..scenario.record import Scenario
from ..sim.result import Result
from .view import draw_paths, drawn_shadows, marker_size, unit_colour_bar, view_of


def shadow_lines(scenario: Scenario, length: float = 20.0) -> list[NDArray[np.float64]]:
    """The two edges (unwidened) of every shadow, as ``(2, 2)`` xy segments [m], from
    each obstacle shape's own model (running ``length`` away from the objective)."""
    out: list[NDArray[np.float64]] = []
    for group in scenario.obstacles.groups:
        out += group.shadow_edges(scenario.objective_positions, length)
    return out


def shadow_tops(scenario: Scenario, length: float = 20.0) -> list[NDArray[np.float64]]:
    """The top edges of the shadows of obstacles with a finite height, as ``(2, 3)``
    segments [m] (see :meth:`~capswarm_qp.geometry.shapes.base.ObstacleShape.
    shadow_tops`)."""
    out: list[NDArray[np.float64]] = []
    for group in scenario.obstacles.groups:
        out += group.shadow_tops(scenario.objective_positions, length)
    return out


def _clip_segment_3d(seg: NDArray[np.float64], lim: Any, cap: float
                     ) -> NDArray[np.float64] | None:
    """The part of a rising 3-D segment within the xy limits and below ``cap`` [m]
    (None when nothing is left)."""
    xy = _clip_segment(seg[:, :2], lim)
    d = seg[1, :2] - seg[0, :2]
    span = float(d @ d)
    if span <= 0.0:
        return None
    t = np.clip((xy - seg[0, :2]) @ d / span, 0.0, 1.0)
    z = seg[0, 2] + t * (seg[1, 2] - seg[0, 2])
    if z[0] > cap:
        return None
    if z[1] > cap and z[1] != z[0]:
        t1 = t[0] + (t[1] - t[0]) * (cap - z[0]) / (z[1] - z[0])
        xy = np.array([xy[0], seg[0, :2] + t1 * d])
        z = np.array([z[0], cap])
    return np.column_stack([xy, z])


#: Trajectories are drawn with at most this many samples per line (the figure does not
#: change visibly; rendering 6,000-sample 3-D lines is slow).
MAX_SAMPLES = 1500


def _decimate(P: NDArray[np.float64]) -> NDArray[np.float64]:
    stride = max(1, int(np.ceil(P.shape[0] / MAX_SAMPLES)))
    if stride == 1:
        return P
    return np.concatenate([P[::stride], P[-1:]])


def figure_3d(result: Result, scenario: Scenario, shadows: bool | None = None) -> Figure:
    """3-D trajectories, start markers (triangles), objectives, obstacles, ground shadows
    (the view, colours and shadows as :mod:`.view` says)."""
    fig = Figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    view = view_of(result, scenario)
    P = view.clipped(_decimate(result.positions))
    n = P.shape[1]
    named = draw_paths(ax, P, three_d=True)
    ax.scatter(P[0, :, 0], P[0, :, 1], P[0, :, 2], marker="^", s=marker_size(n, 50), c="k",
               label="start")
    O = scenario.objective_positions
    ax.scatter(O[:, 0], O[:, 1], O[:, 2], marker="*", s=120, c="r", label="objectives")
    top = max(float(np.nanmax(P[:, :, 2])), float(O[:, 2].max()), 1.0)
    for group in scenario.obstacles.groups:
        group.draw_3d(ax, top)
    lim = view.lim
    edges, left_out = drawn_shadows(shadow_lines(scenario), shadows)
    for seg in edges:
        seg = _clip_segment(seg, lim)
        ax.plot(seg[:, 0], seg[:, 1], [0.0, 0.0], "k:", lw=0.8)
    tops = shadow_tops(scenario) if edges else []
    # the lines start at the obstacles' tops and rise: drawn up to 1.25 x the highest
    # start (or 1.5 x the motion's height)
    cap = max([1.5 * top] + [1.25 * float(e[0, 2]) for e in tops])
    for edge in tops:  # a unit above these lines sees over the obstacle
        part = _clip_segment_3d(edge, lim, cap)
        if part is not None:
            ax.plot(part[:, 0], part[:, 1], part[:, 2], "k--", lw=0.6, alpha=0.6)
    ax.set_xlim(lim[0], lim[1])
    ax.set_ylim(lim[2], lim[3])
    z_hi = max(cap if tops else top, top)
    ax.set_zlim(min(0.0, float(np.nanmin(P[:, :, 2]))), z_hi)
    # equal scale on x and y (z keeps its own: the motion is flat next to the scene)
    ax.set_box_aspect((lim[1] - lim[0], lim[3] - lim[2],
                       max(0.35 * max(lim[1] - lim[0], lim[3] - lim[2]), 1e-9)))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(f"{scenario.name}: 3-D motion (shadows at z = 0; dashed: shadow tops"
                 f"{left_out}){view.note()}", fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    if not named:
        unit_colour_bar(fig, ax, n, pad=0.16)
    return fig


def figure_coverage(result: Result, scenario: Scenario) -> Figure:
    """Coverage V_j(t) against Vd_j(t); with several modalities one panel per modality
    (the objectives that ask for it)."""
    if result.coverage.ndim == 3:
        return figure_coverage_modalities(result, scenario)
    fig = Figure(figsize=(7, 4))
    ax = fig.add_subplot()
    for j in range(result.coverage.shape[1]):
        line, = ax.plot(result.t, result.coverage[:, j], label=f"V_{j}")
        ax.plot(result.t, result.desired[:, j], "--", c=line.get_color(), lw=0.8,
                label=f"Vd_{j}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("coverage")
    ax.set_title(f"{scenario.name}: capability coverage")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def figure_coverage_modalities(result: Result, scenario: Scenario) -> Figure:
    """One panel per modality: V_(j, mu)(t) against Vd_(j, mu)(t) for every objective j
    that asks for mu (``result.coverage`` ``(T+1, m, K)``)."""
    names = result.modalities
    fig = Figure(figsize=(7, 2.2 + 1.8 * len(names)))
    axes = fig.subplots(len(names), 1, sharex=True, squeeze=False)[:, 0]
    asked = ~np.isnan(result.desired[0])  # (m, K)
    for mu, (ax, name) in enumerate(zip(axes, names, strict=True)):
        for j in np.flatnonzero(asked[:, mu]):  # the few objectives asking for mu
            line, = ax.plot(result.t, result.coverage[:, j, mu], label=f"V_{j}")
            ax.plot(result.t, result.desired[:, j, mu], "--", c=line.get_color(), lw=0.8,
                    label=f"Vd_{j}")
        ax.set_ylabel("coverage")
        ax.set_title(f"{name}", fontsize=9, loc="left")
        ax.grid(alpha=0.3)
        if asked[:, mu].any():
            ax.legend(fontsize=7, ncol=2)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"{scenario.name}: capability coverage per modality")
    fig.tight_layout()
    return fig


def figure_top(result: Result, scenario: Scenario, shadows: bool | None = None) -> Figure:
    """Top-down view: trajectories, obstacles, objectives and shadow lines (dotted) (the
    view, colours and shadows as :mod:`.view` says)."""
    fig = Figure(figsize=(6, 6))
    ax = fig.add_subplot()
    P = _decimate(result.positions)
    n = P.shape[1]
    named = draw_paths(ax, P, three_d=False)
    ax.scatter(P[0, :, 0], P[0, :, 1], marker="^", c="k", s=marker_size(n, 40),
               label="start", zorder=3)
    ax.scatter(P[-1, :, 0], P[-1, :, 1], marker="o", c="k", s=marker_size(n, 15),
               label="end", zorder=3)
    O = scenario.objective_positions
    ax.scatter(O[:, 0], O[:, 1], marker="*", c="r", s=120, label="objectives", zorder=3)
    for group in scenario.obstacles.groups:
        group.draw_top(ax)
    view = view_of(result, scenario)
    lim = view.lim
    edges, left_out = drawn_shadows(shadow_lines(scenario), shadows)
    for seg in edges:
        seg = _clip_segment(seg, lim)
        ax.plot(seg[:, 0], seg[:, 1], "k:", lw=0.8)
    ax.set_xlim(lim[0], lim[1])
    ax.set_ylim(lim[2], lim[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{scenario.name}: top-down view{left_out.replace(';', ',')}{view.note()}",
                 fontsize=9)
    ax.legend(fontsize=7)
    if not named:
        unit_colour_bar(fig, ax, P.shape[1])
    return fig


def _clip_segment(seg: NDArray[np.float64], lim: tuple[float, float, float, float]
                  ) -> NDArray[np.float64]:
    """Shorten a segment (from its start) to stay within the plot box."""
    a, b = seg
    d = b - a
    t_max = 1.0
    for axis, (lo, hi) in enumerate(((lim[0], lim[1]), (lim[2], lim[3]))):
        if d[axis] > 0:
            t_max = min(t_max, max((hi - a[axis]) / d[axis], 0.0))
        elif d[axis] < 0:
            t_max = min(t_max, max((lo - a[axis]) / d[axis], 0.0))
    return np.array([a, a + t_max * d])


def _save_png(fig: Figure, fh: IO[Any]) -> None:
    fig.savefig(fh, format="png", dpi=110)


def save_figures(result: Result, scenario: Scenario, directory: str | Path,
                 shadows: bool | None = None) -> list[Path]:
    """Write ``trajectories_3d.png``, ``coverage.png``, ``top_down.png`` and
    ``speed.png`` atomically; ``shadows`` as :func:`figure_top`."""
    from .plot_speed import figure_speed

    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    makers: tuple[tuple[str, Any], ...] = (
        ("trajectories_3d.png", partial(figure_3d, shadows=shadows)),
        ("coverage.png", figure_coverage),
        ("top_down.png", partial(figure_top, shadows=shadows)), ("speed.png", figure_speed))
    for name, make in makers:
        fig = make(result, scenario)
        path = out / name
        write_atomic(path, partial(_save_png, fig))
        paths.append(path)
    return paths
