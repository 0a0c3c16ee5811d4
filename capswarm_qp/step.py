"""One control step as plain arrays: :class:`StepProblem` and :func:`build_step`.

Formulation document: ``formulations/pinv.md`` (the task and the secondary vector);
the backends in ``capswarm_qp.backends`` solve a StepProblem, they never build one.

    task = K (Vd - V) + dVd/dt                          [1/s]
    u    = K_N (v_r + v_c + v_o + v_LOS)                [m/s]
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .coverage import evaluate_coverage
from .distance import DistanceModel, DistanceRows
from .errors import OptionError
from .fields import objective_repulsion, obstacle_repulsion, unit_repulsion
from .scenario import ControllerSettings, Scenario
from .shadows import ShadowGeometry


@dataclass
class StepProblem:
    """Everything a backend needs for one step; plain arrays, no solver objects.

    Attributes:
        t: Time [s].
        positions: ``(n, 3)`` [m].
        J: Coverage Jacobian, flat unit-major ``(m, 3n)``: column ``3*i + a`` is unit i, axis a.
        V: Coverage ``(m,)``.
        desired: Vd(t) ``(m,)``.
        task: ``K (Vd - V) + dVd/dt`` ``(m,)`` [1/s].
        u: Secondary velocity ``K_N v`` ``(n, 3)`` [m/s].
        u_avoid: The collision-avoidance part of u (no line-of-sight term) ``(n, 3)`` [m/s].
        max_speed: ``(n,)`` [m/s].
        clearance: Per unit, the smallest of: centre distance to another unit, to an
            objective, and distance to an obstacle surface ``(n,)`` [m].
        f: Per-unit capability at each objective ``(m, n)``.
        in_shadow: ``(n, m, c)`` mask of units in each widened shadow.
        rows: Distance rows (qp backend with distance constraints), else None.
    """

    t: float
    positions: NDArray[np.float64]
    J: NDArray[np.float64]
    V: NDArray[np.float64]
    desired: NDArray[np.float64]
    task: NDArray[np.float64]
    u: NDArray[np.float64]
    u_avoid: NDArray[np.float64]
    max_speed: NDArray[np.float64]
    clearance: NDArray[np.float64]
    f: NDArray[np.float64]
    in_shadow: NDArray[np.bool_] = field(repr=False)
    rows: DistanceRows | None = None

    @property
    def n(self) -> int:
        return int(self.positions.shape[0])

    @property
    def m(self) -> int:
        return int(self.V.shape[0])


class StepBuilder:
    """Builds the step problems of one scenario, with its static parts computed once
    (shadow geometry of every objective-obstacle pair, constant desired values).

    Args:
        sc: The scenario.
        settings: Controller settings (gains, ranges); default: the scenario's own.
    """

    def __init__(self, sc: Scenario, settings: ControllerSettings | None = None,
                 distance_rows: bool = False) -> None:
        self.sc = sc
        self.distance = DistanceModel(sc) if distance_rows else None
        self.settings = settings if settings is not None else sc.controller
        self.shadows = (ShadowGeometry(sc.objective_positions, sc.obstacles,
                                       sc.shadows.widening, sc.shadows.offset)
                        if sc.shadows.enabled and sc.obstacles.count else None)
        constant = all(p.constant for p in sc.desired_profiles)
        self._desired = sc.desired(0.0) if constant else None
        self._no_shadow = np.zeros((sc.n_units, sc.n_objectives, sc.obstacles.count),
                                   dtype=bool)

    def build(self, positions: NDArray[np.float64], t: float) -> StepProblem:
        """Evaluate coverage, Jacobian and secondary fields at ``positions`` ``(n, 3)`` [m]
        and time ``t`` [s]."""
        sc, c = self.sc, self.settings
        positions = np.asarray(positions, dtype=float)
        n = sc.n_units
        if positions.shape != (n, 3):
            raise OptionError(f"positions must have shape ({n}, 3), got {positions.shape}")
        if not np.all(np.isfinite(positions)):
            raise OptionError("positions must be finite (got NaN or infinite coordinates)")
        cov = evaluate_coverage(positions, sc.objective_positions, sc.G, sc.A, sc.k, sc.M)
        if self._desired is not None:
            desired = self._desired
            task = c.K * (desired - cov.V)
        else:
            desired = sc.desired(t)
            task = c.K * (desired - cov.V)
            if c.feed_forward:
                task = task + sc.desired_rate(t)

        v_r, pairs, d_pairs = unit_repulsion(positions, c.rho)
        # one closed-form obstacle evaluation for the field and the distance rows
        obs_geo = sc.obstacles.surface_distance(positions) if sc.obstacles.count else None
        v_c, d_obs = obstacle_repulsion(positions, sc.obstacles, c.obstacle_rho, obs_geo)
        v_o = objective_repulsion(cov.diff, cov.dist, c.objective_rho)
        v_avoid = v_r + v_c + v_o
        if self.shadows is not None:
            v_los, in_shadow = self.shadows.field(positions)
            u = c.K_N * (v_avoid + v_los)
        else:
            in_shadow = self._no_shadow
            u = c.K_N * v_avoid

        clearance = cov.dist.min(axis=0)
        if d_obs.size:
            clearance = np.minimum(clearance, d_obs.min(axis=1))
        if pairs.shape[0]:
            np.minimum.at(clearance, pairs[:, 0], d_pairs)
            np.minimum.at(clearance, pairs[:, 1], d_pairs)

        rows = (self.distance.rows(positions, cov.dist, cov.diff, obs_geo)
                if self.distance is not None else None)
        return StepProblem(
            t=float(t), positions=positions, J=cov.J.reshape(cov.J.shape[0], 3 * n), V=cov.V,
            desired=desired, task=task, u=u, u_avoid=c.K_N * v_avoid,
            max_speed=sc.max_speed, clearance=clearance, f=cov.f, in_shadow=in_shadow,
            rows=rows,
        )


def build_step(
    sc: Scenario,
    positions: NDArray[np.float64],
    t: float,
    settings: ControllerSettings | None = None,
) -> StepProblem:
    """One step problem (see :class:`StepBuilder`; use it directly in a loop).

    Args:
        sc: The scenario.
        positions: ``(n, 3)`` [m].
        t: Time [s].
        settings: Controller settings (gains, ranges); default: the scenario's own.
    """
    return StepBuilder(sc, settings).build(positions, t)
