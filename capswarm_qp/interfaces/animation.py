"""An animation of a run: the swarm (top-down with the obstacles and their shadows, or
3-D) beside bars of the coverage V_j against Vd_j, as a GIF or an MP4.

Uses matplotlib's animation module on a bare Figure (no pyplot state, works without a
display). GIF frames go through Pillow's writer (a dependency of matplotlib, no ffmpeg);
MP4 through ffmpeg, the binary that ``imageio-ffmpeg`` ships (``pip install
capswarm-qp[video]``) or one on the PATH. The file is written atomically: a failure or a
signal leaves any previous file untouched.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter
from matplotlib.figure import Figure
from numpy.typing import NDArray

from ..atomic import replaced_atomically
from ..errors import OptionError
from ..geometry.shadows import line_of_sight
from ..scenario.record import Scenario
from ..sim.result import Result
from .plots import _clip_segment, shadow_lines
from .view import view_of

#: File suffixes an animation can be written as.
FORMATS = (".gif", ".mp4")
VIEWS = ("top", "3d")


def ffmpeg_executable() -> str | None:
    """The ffmpeg binary: imageio-ffmpeg's if installed, else one on the PATH."""
    try:
        import imageio_ffmpeg

        return str(imageio_ffmpeg.get_ffmpeg_exe())
    except (ImportError, RuntimeError):
        return shutil.which("ffmpeg")


def check_target(path: str | Path) -> Path:
    """Refuse a file name the animation cannot be written as (before a run).

    Raises:
        OptionError: an unknown suffix, or ``.mp4`` without an ffmpeg binary.
    """
    path = Path(path)
    if path.suffix.lower() not in FORMATS:
        raise OptionError(f"animation {path}: expected a {' or '.join(FORMATS)} file name")
    if path.suffix.lower() == ".mp4" and ffmpeg_executable() is None:
        raise OptionError(f"animation {path}: MP4 needs ffmpeg (pip install imageio-ffmpeg) "
                          f"or write a .gif")
    return path


def frame_indices(samples: int, frames: int) -> NDArray[np.intp]:
    """Up to ``frames`` sample indices spread evenly over ``samples``, first and last
    included."""
    count = max(2, min(int(frames), samples)) if samples > 1 else 1
    return np.unique(np.linspace(0, samples - 1, count).round().astype(np.intp))


def animate(result: Result, scenario: Scenario, path: str | Path, *, view: str = "top",
            frames: int = 120, fps: int = 15, trail: float = 3.0, dpi: int = 80) -> Path:
    """Write an animation of ``result`` to ``path`` (``.gif`` or ``.mp4``).

    Args:
        result: The run.
        scenario: Its scenario (obstacles, objectives, names).
        path: Target file; its suffix selects the format.
        view: ``"top"`` (top-down, the shadows dotted; units that do not see every
            objective drawn hollow) or ``"3d"``.
        frames: Most frames (samples are picked evenly, the last one always).
        fps: Frames per second of the file.
        trail: Length of each unit's trail [s].
        dpi: Resolution (the figure is 10 x 4.5 inches).

    Returns:
        ``path``.

    Raises:
        OptionError: an unknown view, format or a missing ffmpeg for MP4.
    """
    path = check_target(path)
    if view not in VIEWS:
        raise OptionError(f"view must be one of {', '.join(VIEWS)}, got {view!r}")
    fig, update = _scene(result, scenario, view, trail)
    index = frame_indices(result.t.shape[0], frames)
    anim = FuncAnimation(fig, update, frames=list(index), blit=False)
    writer: Any
    if path.suffix.lower() == ".gif":
        writer = PillowWriter(fps=fps)
    else:
        import matplotlib

        matplotlib.rcParams["animation.ffmpeg_path"] = ffmpeg_executable()
        # yuv420p (what players expect) needs even sizes: pad by one pixel if odd
        writer = FFMpegWriter(fps=fps, codec="libx264", extra_args=[
            "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p"])
    path.parent.mkdir(parents=True, exist_ok=True)
    with replaced_atomically(path) as tmp:
        anim.save(str(tmp), writer=writer, dpi=dpi)
    return path


def _scene(result: Result, scenario: Scenario, view: str, trail: float) -> tuple[Figure, Any]:
    """The figure and its per-frame update function."""
    fig = Figure(figsize=(10, 4.5))
    grid = fig.add_gridspec(1, 2, width_ratios=(1.6, 1.0))
    P, O = result.positions, scenario.objective_positions
    lim = view_of(result, scenario).lim
    if view == "3d":
        ax = fig.add_subplot(grid[0], projection="3d")
        top = max(float(P[:, :, 2].max()), float(O[:, 2].max()), 1.0)
        for group in scenario.obstacles.groups:
            group.draw_3d(ax, top)
        ax.scatter(O[:, 0], O[:, 1], O[:, 2], marker="*", s=120, c="r")
        ax.set_xlim(lim[0], lim[1])
        ax.set_ylim(lim[2], lim[3])
        ax.set_zlim(0.0, top + 0.5)
    else:
        ax = fig.add_subplot(grid[0])
        for group in scenario.obstacles.groups:
            group.draw_top(ax)
        for seg in shadow_lines(scenario):
            seg = _clip_segment(seg, lim)
            ax.plot(seg[:, 0], seg[:, 1], "k:", lw=0.8)
        ax.scatter(O[:, 0], O[:, 1], marker="*", c="r", s=120, zorder=3)
        ax.set_xlim(lim[0], lim[1])
        ax.set_ylim(lim[2], lim[3])
        ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    bars_ax = fig.add_subplot(grid[1])
    m = result.coverage.shape[1]
    x = np.arange(m)
    bars = bars_ax.bar(x, result.coverage[0], width=0.5, color="tab:blue", label="V")
    targets = bars_ax.scatter(x, result.desired[0], marker="_", s=600, c="k", zorder=3,
                              label="Vd")
    bars_ax.set_xticks(x, [f"{j}" for j in range(m)])
    bars_ax.set_xlabel("objective")
    bars_ax.set_ylim(0.0, 1.15 * max(float(result.coverage.max()),
                                      float(result.desired.max()), 1e-9))
    bars_ax.legend(loc="upper right", fontsize=8)
    if view == "top":
        fig.text(0.01, 0.01, "dotted: shadow edges; hollow: a unit without line of sight to "
                 "every objective", fontsize=7)
    fig.tight_layout(rect=(0.0, 0.03, 1.0, 1.0))
    dt = float(result.t[1] - result.t[0]) if result.t.shape[0] > 1 else 1.0
    span = max(1, int(round(trail / dt)))
    trails = [ax.plot([], [], lw=1.0)[0] for _ in range(P.shape[1])]
    dots = ax.scatter(P[0, :, 0], P[0, :, 1], s=30, c="k", zorder=4)

    def update(k: int) -> list[Any]:
        a = max(0, k - span)
        for i, line in enumerate(trails):
            line.set_data(P[a:k + 1, i, 0], P[a:k + 1, i, 1])
            if view == "3d":
                line.set_3d_properties(P[a:k + 1, i, 2])
        if view == "3d":
            dots._offsets3d = (P[k, :, 0], P[k, :, 1], P[k, :, 2])
        else:
            dots.set_offsets(P[k, :, :2])
            sees = np.logical_and.reduce(line_of_sight(P[k], O, scenario.obstacles), axis=1)
            dots.set_facecolor(np.where(sees[:, None], [[0.0, 0.0, 0.0, 1.0]],
                                        [[1.0, 1.0, 1.0, 1.0]]))
            dots.set_edgecolor("k")
        for bar, value in zip(bars, result.coverage[k], strict=True):
            bar.set_height(value)
        targets.set_offsets(np.column_stack([x, result.desired[k]]))
        ax.set_title(f"{scenario.name}: t = {result.t[k]:.2f} s")
        bars_ax.set_title("coverage")
        return [*trails, dots, *bars, targets]

    return fig, update
