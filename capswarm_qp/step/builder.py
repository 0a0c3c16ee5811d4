"""Building the step problem: :class:`StepBuilder` and :func:`build_step`.

Formulation document: ``formulations/pinv.md`` (the task and the secondary vector).

The builder only assembles, like mink's ``solve_ik``: the coverage task (eq. 3-6), a loop
over the registered secondary fields (:data:`~capswarm_qp.step.fields.FIELDS`, eq. 7, 8)
and a loop over the registered limits (:data:`~capswarm_qp.step.limits.LIMITS`). Static
parts (shadow geometry, python-fcl objects, constant desired values) are built once per
scenario.

    task = K (Vd - V) + dVd/dt                          [1/s]
    u    = K_N (v_r + v_c + v_o + v_LOS)                [m/s]   (law = "paper")
    u    = K_R (v_r + v_c + v_o) + clip_i(K_N v_LOS) + s + l  [m/s] (law = "smooth")

with clip_i the radial clip of each unit's shadow push to its speed limit, K_R the
repulsion gain (``formulations/smooth_commands.md``), s the sidestep (:mod:`.sidestep`)
and l the leash (:mod:`.leash`); when a unit is blind to what it serves, u then becomes
the task's nearest command in the sight-priority metric (:mod:`.sight_priority`). The three
terms are :class:`~.shaping.Shaping`'s, which the batched step shares.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ..errors import OptionError
from ..settings import ControllerSettings, repulsion_gain, resolved_shadows, sidestep_gain
from ..values import real_array, real_number
from .context import StepContext
from .fields import FIELDS, SecondaryField
from .fields.line_of_sight import LineOfSight
from .fields.unit_repulsion import UnitRepulsion
from .leash import leash_radius
from .limits import LIMITS, Limit
from .occlusion import occlude
from .plant_model import PlantModel
from .problem import StepProblem
from .secondary import secondary_velocity
from .shaping import Shaping

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ..scenario.record import Scenario


class StepBuilder:
    """Builds the step problems of one scenario.

    Args:
        scenario: The scenario.
        settings: Controller settings (gains, ranges); default: the scenario's own.
        distance_rows: Whether the distance rows are computed (qp backend).
        dt: The closed loop's time step [s]; default: the scenario's.
        plant: The controller's model of the units' dynamics; default: the ideal single
            integrator.
    """

    def __init__(self, scenario: Scenario, settings: ControllerSettings | None = None,
                 distance_rows: bool = False, dt: float | None = None,
                 plant: PlantModel | None = None) -> None:
        self.scenario = scenario
        self.settings = settings if settings is not None else scenario.controller
        self.dt = float(dt if dt is not None else scenario.dt)
        self.plant = plant if plant is not None else PlantModel(
            "single_integrator", self.dt, scenario.max_acceleration, scenario.max_speed)
        #: The paper's sum K_N (v_avoid + v_LOS), bit for bit, when nothing overrides it.
        self.paper_sum = self.settings.law == "paper" and self.settings.K_R is None
        self.clip_shadow = self.settings.law == "smooth"
        self.K_R = repulsion_gain(self.settings)
        made_fields = [f.create(scenario, self.settings) for f in FIELDS.values()]
        self.fields: list[SecondaryField] = [f for f in made_fields if f is not None]
        self.distance_rows = distance_rows
        self.limits: list[Limit] = self._limits()
        #: the shadow geometry that occludes the coverage (None: occlusion off)
        self.occlusion = None
        shadows = resolved_shadows(scenario.shadows, self.settings)
        if shadows.occlusion:
            for f in self.fields:
                if isinstance(f, LineOfSight):
                    self.occlusion = f
        #: the sidestep, the leash and the sight priority (:mod:`.shaping`)
        self.shaping = Shaping(
            K=self.settings.K, K_N=self.settings.K_N, K_R=self.K_R,
            max_speed=scenario.max_speed, sidestep=sidestep_gain(self.settings),
            leash=leash_radius(self.settings, scenario.initial_positions,
                               scenario.objective_positions),
            priority=float(shadows.priority or 0.0) if any(
                isinstance(f, LineOfSight) for f in self.fields) else 0.0,
            rcond=self.settings.rcond)
        constant = all(p.constant for p in scenario.desired_profiles)
        self._desired = scenario.desired(0.0) if constant else None
        self._no_shadow = np.zeros((scenario.n_units, scenario.n_objectives,
                                    scenario.obstacles.count), dtype=bool)

    def _limits(self) -> list[Limit]:
        """The registered limits for the plant in force (the distance rows' detection
        range depends on its dt) and the centre distance below which obstacle distances
        must be exact (:attr:`obstacle_within`)."""
        made = [lim.create(self.scenario, self.settings, self.distance_rows, self.plant)
                for lim in LIMITS.values()]
        limits = [lim for lim in made if lim is not None]
        #: centre distance below which obstacle distances must be exact [m] (repulsion
        #: range, detection range of the rows plus the largest body)
        self.obstacle_within = max([float(self.settings.obstacle_rho)]
                                   + [float(getattr(lim, "obstacle_range", 0.0))
                                      for lim in limits])
        return limits

    def retime(self, dt: float, plant: PlantModel) -> None:
        """Build the next steps for the time step ``dt`` [s] and ``plant`` (the same
        model at that step): the rate balls, the repulsion's one-step cap and the
        distance rows' braking barrier and detection range.

        Raises:
            ScenarioError: the distance rows cannot hold at this step (``safety.gamma``
                or ``safety.detection`` named, as at construction).
        """
        previous = (self.dt, self.plant, self.limits, self.obstacle_within)
        self.dt, self.plant = float(dt), plant
        try:
            self.limits = self._limits()
        except Exception:
            self.dt, self.plant, self.limits, self.obstacle_within = previous
            raise

    def limit(self, name: str) -> Any:
        """The limit called ``name`` (e.g. ``"distance"``)."""
        for lim in self.limits:
            if lim.name == name:
                return lim
        raise OptionError(f"no limit {name!r} in this step (active: "
                          f"{', '.join(lim.name for lim in self.limits)})")

    def task(self, V: NDArray[np.float64], time: float
             ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Desired coverage Vd(t) ``(P,)`` and the task K (Vd - V) + dVd/dt [1/s] of the
        task rows (objectives, or asked (objective, modality) pairs)."""
        sc, K = self.scenario, self.settings.K
        if self._desired is not None:
            return self._desired, K * (self._desired - V)
        desired = sc.desired(time)
        task = K * (desired - V)
        if self.settings.feed_forward:
            task = task + sc.desired_rate(time)
        return desired, task

    def build(self, positions: NDArray[np.float64], time: float,
              reference: NDArray[np.float64] | None = None,
              velocity: NDArray[np.float64] | None = None) -> StepProblem:
        """Evaluate coverage, Jacobian, secondary fields and limits at ``positions``
        ``(n, 3)`` [m] and time ``time`` [s]; ``reference`` is the previous command
        ``(n, 3)`` [m/s] (the rate limit acts only with one), ``velocity`` the plant's
        velocities ``(n, 3)`` [m/s] (default: the reference, as on the ideal plant)."""
        sc, settings = self.scenario, self.settings
        n = sc.n_units
        positions = real_array(positions, (n, 3), "positions")
        time = real_number(time, "time")
        cov = sc.capability_model.evaluate(positions, sc.objective_positions)
        capability = cov.f
        if self.occlusion is not None:
            cov = occlude(cov, self.occlusion.shadows.visibility(positions),
                          self.occlusion.row_objective)
        desired, task = self.task(cov.V, time)
        if velocity is None:
            velocity = reference
        ctx = StepContext(positions, time, sc, settings, cov, reference, self.dt, self.K_R,
                          one_step=settings.law == "smooth", velocity=velocity,
                          plant=self.plant, obstacle_within=self.obstacle_within,
                          capability=capability)

        v_avoid: NDArray[np.float64] | None = None
        v_other: NDArray[np.float64] | None = None
        v_sight: NDArray[np.float64] | None = None
        v_pairs: NDArray[np.float64] | None = None
        for f in self.fields:
            v = f.value(ctx)
            if isinstance(f, LineOfSight):
                v_sight = v
            elif isinstance(f, UnitRepulsion):
                v_pairs = v
            if f.avoidance:
                v_avoid = v if v_avoid is None else v_avoid + v
            else:
                v_other = v if v_other is None else v_other + v
        if v_avoid is None:
            v_avoid = np.zeros((n, 3))
        u_avoid, u = secondary_velocity(
            v_avoid, v_other, self.paper_sum, settings.K_N, self.K_R,
            self.scenario.max_speed if self.clip_shadow else None)
        u, weighed = self.shaping.apply(u_avoid, u, cov.J, task, cov.f, cov.diff, cov.dist,
                                        v_sight, v_pairs)

        limits: dict[str, Any] = {lim.target: lim.compute(ctx) for lim in self.limits}
        return StepProblem(
            time=float(time), positions=positions, J=cov.J.reshape(cov.J.shape[0], 3 * n),
            V=cov.V, desired=desired, task=task, u=u, u_avoid=u_avoid,
            clearance=self.clearance(ctx), f=cov.f,
            in_shadow=ctx.outputs.get("in_shadow", self._no_shadow), prioritised=weighed,
            **limits,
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
               settings: ControllerSettings | None = None, dt: float | None = None
               ) -> StepProblem:
    """One step problem (see :class:`StepBuilder`; use it directly in a loop).

    Args:
        scenario: The scenario.
        positions: ``(n, 3)`` [m].
        time: Time [s].
        settings: Controller settings (gains, ranges); default: the scenario's own.
        dt: Time step of the loop [s]; default: the scenario's.
    """
    return StepBuilder(scenario, settings, dt=dt).build(positions, time)
