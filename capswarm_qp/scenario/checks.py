"""Checks of a scenario's geometry at load, and warnings about degenerate set-ups.

See ``scenarios/README.md`` (sections "Checks on the geometry" and "Warnings").
"""

from __future__ import annotations

import warnings

import numpy as np
from numpy.typing import NDArray

from ..document import DocumentReader
from ..errors import CapswarmWarning
from ..geometry.neighbours import neighbour_pairs
from ..registry import PLANTS
from .record import Scenario


def _fmt(x: float) -> str:
    return repr(int(x)) if float(x).is_integer() else repr(float(x))


def check_geometry(r: DocumentReader, sc: Scenario) -> None:
    """Refuse unit bodies that start inside or touching an obstacle, on another unit or
    on an objective, below the ground or outside the fence or ceiling, and objectives
    inside an obstacle or below the ground."""
    q = sc.initial_positions
    check_work_area(r, sc)
    if sc.obstacles.count:
        with np.errstate(over="ignore", invalid="ignore"):
            d, normal = sc.obstacles.surface_distance(q)
        check_finite_geometry(r, sc, d, normal)
        bad = np.argwhere(d < sc.radius[:, None])
        if bad.size:
            i, c = bad[0]
            raise r.fail(f"units[{i}].position", f"unit body (radius {_fmt(sc.radius[i])}) "
                         f"starts inside or touching obstacles[{c}]")
        d_o, _ = sc.obstacles.surface_distance(sc.objective_positions)
        bad = np.argwhere(d_o <= 0.0)
        if bad.size:
            j, c = bad[0]
            raise r.fail(f"objectives[{j}].position", f"lies inside obstacles[{c}]")
    pairs = neighbour_pairs(q, 2.0 * float(sc.radius.max()))
    if pairs.size:
        dist = np.linalg.norm(q[pairs[:, 0]] - q[pairs[:, 1]], axis=1)
        overlap = dist < sc.radius[pairs[:, 0]] + sc.radius[pairs[:, 1]]
        if overlap.any():
            i, j = pairs[np.argmax(overlap)]
            i, j = min(i, j), max(i, j)
            raise r.fail(f"units[{j}].position", f"unit starts on units[{i}] (centres "
                         f"{dist[np.argmax(overlap)]:.3g} m apart, bodies overlap)")
    diff = q[None, :, :] - sc.objective_positions[:, None, :]
    dist = np.linalg.norm(diff, axis=2)
    bad = np.argwhere(dist < sc.radius[None, :])
    if bad.size:
        j, i = bad[0]
        raise r.fail(f"units[{i}].position", f"unit starts on objectives[{j}]")


def check_finite_geometry(r: DocumentReader, sc: Scenario, d: NDArray[np.float64],
                          normal: NDArray[np.float64]) -> None:
    """Refuse an obstacle whose distance or normal from a unit's start is not finite: its
    numbers (a size, an axis, a scale) overflow somewhere in its geometry, and a NaN
    distance would make it invisible to every avoidance term."""
    bad = ~(np.isfinite(d) & np.all(np.isfinite(normal), axis=-1))
    if bad.any():
        i, c = np.argwhere(bad)[0]
        raise r.fail(f"obstacles[{c}]", f"its geometry is not finite (distance "
                     f"{float(d[i, c])!r} from units[{i}]): a size, axis or scale of extreme "
                     "magnitude overflows")


def check_work_area(r: DocumentReader, sc: Scenario) -> None:
    """Every unit body starts on or above the ground and its centre inside the fence and
    below the ceiling; every objective lies on or above the ground (``[workspace]``)."""
    area = sc.work_area
    q = sc.initial_positions
    low = q[:, 2] - sc.radius - area.ground
    if (low < 0.0).any():
        i = int(np.argmax(low < 0.0))
        raise r.fail(f"units[{i}].position", f"unit body (radius {_fmt(sc.radius[i])}, "
                     f"centre z = {_fmt(q[i, 2])}) starts below the ground "
                     f"(workspace.ground = {_fmt(area.ground)})")
    below = sc.objective_positions[:, 2] < area.ground
    if below.any():
        j = int(np.argmax(below))
        raise r.fail(f"objectives[{j}].position", f"lies below the ground "
                     f"(workspace.ground = {_fmt(area.ground)})")
    for name, bound in area.bounds.items():
        if name == "ground" or not np.isfinite(bound):
            continue
        axis = {"c": 2, "x": 0, "y": 1}[name[0]]
        out = q[:, axis] > bound if name in ("ceiling", "x_max", "y_max") else (
            q[:, axis] < bound)
        if out.any():
            i = int(np.argmax(out))
            raise r.fail(f"units[{i}].position", f"unit starts outside the work area "
                         f"({'xyz'[axis]} = {_fmt(q[i, axis])}, workspace.{name} = "
                         f"{_fmt(bound)})")


def warn_barrier(sc: Scenario) -> None:
    """Warn when the distance rows of the qp backend could not hold with the file's own
    dt, plant and law (the qp backend refuses such a run; ``formulations/plants.md``)."""
    # the plant of [dynamics] model, through the registry (the simulator is a layer up)
    plant = PLANTS[sc.dynamics.model].controller_model(sc, sc.dt)
    rate_limited = sc.controller.rate_limited
    safety = sc.safety
    for key, message in plant.barrier_setup(safety, rate_limited)[1]:
        warnings.warn(f"{sc.source}: {key}: {message} (the qp backend with distance "
                      f"constraints refuses to run)", CapswarmWarning, stacklevel=5)


def warn_degenerate(sc: Scenario) -> None:
    """Warn (:class:`~capswarm_qp.errors.CapswarmWarning`) about valid but degenerate
    set-ups: unreachable desired values (per task row: a modality no unit carries is
    unreachable), more task rows than coordinates, coincident objectives."""
    src = sc.source
    total = sc.capability_model.total_capability()
    single = sc.modalities is None
    for p, prof in enumerate(sc.desired_profiles):
        peak = float(prof.values.max())
        if peak <= total[p]:
            continue
        name = sc.task_pairs[p][1]
        if single:
            why = (f"{peak:g} exceeds the swarm's total capability sum(G) = {total[p]:g}: it "
                   f"cannot be reached (V saturates below it)")
        elif total[p] == 0.0:
            why = f"no unit carries {name!r}: unreachable (V stays 0 below {peak:g})"
        else:
            why = (f"{peak:g} exceeds the total capability of the units carrying {name!r}, "
                   f"sum(G) = {total[p]:g}: it cannot be reached (V saturates below it)")
        warnings.warn(f"{src}: {sc.pair_key(p)}: {why}", CapswarmWarning, stacklevel=4)
    rows = sc.n_task
    if rows > 3 * sc.n_units:
        what = "objectives" if single else "task rows ((objective, modality) pairs)"
        warnings.warn(f"{src}: {rows} {what} for {3 * sc.n_units} coordinates: "
                      f"J has more rows than columns; the task is met in the least-squares "
                      f"sense (truncated pseudoinverse)", CapswarmWarning, stacklevel=4)
    warn_barrier(sc)
    O = sc.objective_positions
    if sc.n_objectives > 1:
        dup = neighbour_pairs(O, 1e-9)
        if dup.size:
            a, b = sorted(dup[0])
            warnings.warn(f"{src}: objectives[{a}] and objectives[{b}] are at the same point: J "
                          f"loses rank; unless their desired values are equal the task is met "
                          f"in the least-squares sense", CapswarmWarning, stacklevel=4)
