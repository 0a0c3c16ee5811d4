"""The commands against time: each unit's commanded speed over its limit, with the
plant's speed when the plant is not ideal, and the commanded acceleration against the
units' a_max (``formulations/smooth_commands.md``)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from ..scenario.record import Scenario
from ..sim.result import Result

#: Units drawn one by one (above it: the median and the 10-90 % band only).
MAX_LINES = 12


def figure_speed(result: Result, scenario: Scenario) -> Figure:
    """Two panels: |command_i| / vmax_i against t (dashed: the plant's speed), and the
    commanded acceleration |u_k - u_{k-1}| / dt against t with a_max."""
    fig = Figure(figsize=(8, 6))
    ax_v, ax_a = fig.subplots(2, 1, sharex=True)
    t = result.t[:-1]
    dt = float(result.meta.get("dt", scenario.dt))
    speed = np.linalg.norm(result.velocities, axis=2) / scenario.max_speed[None, :]
    plant = result.plant_velocities
    ideal = result.meta.get("plant", "single_integrator") == "single_integrator"
    start = np.zeros((1,) + result.velocities.shape[1:])  # the units start at rest
    acc = np.linalg.norm(np.diff(np.concatenate([start, result.velocities]), axis=0),
                         axis=2) / dt
    n = speed.shape[1]
    if n <= MAX_LINES:
        for i in range(n):  # plotting, not the control loop
            line, = ax_v.plot(t, speed[:, i], lw=1.0, label=f"unit {i}")
            if plant is not None and not ideal:
                ax_v.plot(result.t, np.linalg.norm(plant[:, i], axis=1)
                          / scenario.max_speed[i], "--", lw=0.8, c=line.get_color())
            ax_a.plot(t, acc[:, i], lw=0.8, c=line.get_color())
    else:
        for data, ax in ((speed, ax_v), (acc, ax_a)):
            lo, mid, hi = np.percentile(data, [10, 50, 90], axis=1)
            ax.fill_between(t, lo, hi, alpha=0.3, label="10-90 % of units")
            ax.plot(t, mid, lw=1.0, label="median")
            ax.plot(t, data.max(axis=1), lw=0.6, label="max")
    ax_v.axhline(1.0, c="k", ls=":", lw=0.8, label="limit")
    ax_v.set_ylabel("|command| / limit")
    ax_v.set_title(f"{scenario.name}: commanded speed"
                   + ("" if ideal or plant is None else " (dashed: the plant's)"))
    ax_v.legend(fontsize=7, ncol=2)
    a_max = float(scenario.max_acceleration.max())
    ax_a.axhline(a_max, c="k", ls=":", lw=0.8, label=f"a_max {a_max:g} m/s^2")
    if acc.size and float(acc.max()) > 5.0 * a_max:  # the paper's law: spikes of 100+
        ax_a.set_yscale("symlog", linthresh=max(0.1 * a_max, 1e-3))
    else:
        ax_a.set_ylim(0.0, 1.15 * max(a_max, float(acc.max(initial=0.0))))
    ax_a.set_xlabel("t [s]")
    ax_a.set_ylabel("|du/dt| [m/s^2]")
    ax_a.legend(fontsize=7)
    for ax in (ax_v, ax_a):
        ax.grid(alpha=0.3)
    return fig
