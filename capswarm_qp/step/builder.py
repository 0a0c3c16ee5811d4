"""Building the step problem: :class:`StepBuilder` and :func:`build_step`.

Formulation document: ``formulations/pinv.md`` (the task and the secondary vector).

The builder only assembles, like mink's ``solve_ik``: the coverage task (eq. 3-6), a loop
over the registered secondary fields (:data:`~capswarm_qp.step.fields.FIELDS`, eq. 7, 8)
and a loop over the registered limits (:data:`~capswarm_qp.step.limits.LIMITS`). Static
parts (shadow geometry, python-fcl objects, constant desired values) are built once per
scenario.

    task = K (Vd - V) + dVd/dt                          [1/s]
    u    = K_N (v_r + v_c + v_o + v_LOS)                [m/s]
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ..errors import OptionError
from ..model.coverage import evaluate_coverage
from ..settings import ControllerSettings
from ..values import real_array, real_number
from .context import StepContext
from .fields import FIELDS, SecondaryField
from .limits import LIMITS, Limit
from .problem import StepProblem

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ..scenario.record import Scenario


class StepBuilder:
    """Builds the step problems of one scenario.

    Args:
        scenario: The scenario.
        settings: Controller settings (gains, ranges); default: the scenario's own.
        distance_rows: Whether the distance rows are computed (qp backend).
    """

    def __init__(self, scenario: Scenario, settings: ControllerSettings | None = None,
                 distance_rows: bool = False) -> None:
        self.scenario = scenario
        self.settings = settings if settings is not None else scenario.controller
        made_fields = [f.create(scenario, self.settings) for f in FIELDS]
        self.fields: list[SecondaryField] = [f for f in made_fields if f is not None]
        made_limits = [lim.create(scenario, distance_rows) for lim in LIMITS.values()]
        self.limits: list[Limit] = [lim for lim in made_limits if lim is not None]
        constant = all(p.constant for p in scenario.desired_profiles)
        self._desired = scenario.desired(0.0) if constant else None
        self._no_shadow = np.zeros((scenario.n_units, scenario.n_objectives,
                                    scenario.obstacles.count), dtype=bool)

    def limit(self, name: str) -> Any:
        """The limit called ``name`` (e.g. ``"distance"``)."""
        for lim in self.limits:
            if lim.name == name:
                return lim
        raise OptionError(f"no limit {name!r} in this step (active: "
                          f"{', '.join(lim.name for lim in self.limits)})")

    def task(self, V: NDArray[np.float64], time: float
             ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Desired coverage Vd(t) ``(m,)`` and the task K (Vd - V) + dVd/dt [1/s]."""
        sc, K = self.scenario, self.settings.K
        if self._desired is not None:
            return self._desired, K * (self._desired - V)
        desired = sc.desired(time)
        task = K * (desired - V)
        if self.settings.feed_forward:
            task = task + sc.desired_rate(time)
        return desired, task

    def build(self, positions: NDArray[np.float64], time: float) -> StepProblem:
        """Evaluate coverage, Jacobian, secondary fields and limits at ``positions``
        ``(n, 3)`` [m] and time ``time`` [s]."""
        sc, settings = self.scenario, self.settings
        n = sc.n_units
        positions = real_array(positions, (n, 3), "positions")
        time = real_number(time, "time")
        cov = evaluate_coverage(positions, sc.objective_positions, sc.G, sc.A, sc.k, sc.M)
        desired, task = self.task(cov.V, time)
        ctx = StepContext(positions, time, sc, settings, cov)

        v_avoid: NDArray[np.float64] | None = None
        v_other: NDArray[np.float64] | None = None
        for f in self.fields:
            v = f.value(ctx)
            if f.avoidance:
                v_avoid = v if v_avoid is None else v_avoid + v
            else:
                v_other = v if v_other is None else v_other + v
        if v_avoid is None:
            v_avoid = np.zeros((n, 3))
        u = settings.K_N * (v_avoid if v_other is None else v_avoid + v_other)

        limits: dict[str, Any] = {lim.target: lim.compute(ctx) for lim in self.limits}
        return StepProblem(
            time=float(time), positions=positions, J=cov.J.reshape(cov.J.shape[0], 3 * n),
            V=cov.V, desired=desired, task=task, u=u, u_avoid=settings.K_N * v_avoid,
            clearance=self.clearance(ctx), f=cov.f,
            in_shadow=ctx.outputs.get("in_shadow", self._no_shadow), **limits,
        )

    def clearance(self, ctx: StepContext) -> NDArray[np.float64]:
        """Per unit, the smallest centre distance to an objective or to another unit
        within ``rho``, and surface distance to an obstacle ``(n,)`` [m]."""
        clearance = ctx.coverage.dist.min(axis=0)
        geometry = ctx.obstacle_geometry
        if geometry is not None and geometry[0].size:
            clearance = np.minimum(clearance, geometry[0].min(axis=1))
        pairs, _, d_pairs = ctx.unit_pairs(self.settings.rho)
        if pairs.shape[0]:
            np.minimum.at(clearance, pairs[:, 0], d_pairs)
            np.minimum.at(clearance, pairs[:, 1], d_pairs)
        return clearance


def build_step(scenario: Scenario, positions: NDArray[np.float64], time: float,
               settings: ControllerSettings | None = None) -> StepProblem:
    """One step problem (see :class:`StepBuilder`; use it directly in a loop).

    Args:
        scenario: The scenario.
        positions: ``(n, 3)`` [m].
        time: Time [s].
        settings: Controller settings (gains, ranges); default: the scenario's own.
    """
    return StepBuilder(scenario, settings).build(positions, time)
