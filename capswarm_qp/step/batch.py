"""The step problems of B swarms of one shape at once: :class:`BatchBuilder`.

Formulation documents: ``formulations/pinv.md`` (task, secondary vector) and
``formulations/secondary_fields.md`` (the fields). The builder stacks the static data of
B scenarios that share the number of units, task rows and (vertical-cylinder) obstacles
and the structural settings (law, rate limits, promotion, shadows, ...; see
:func:`batch_key`), while every value may differ per swarm (positions, limits, gains,
capability parameters, desired values, obstacle centres and radii). Each step calls the
same kernels as :class:`~capswarm_qp.step.builder.StepBuilder` with a leading batch axis
(coverage eq. 3-5, repulsion eq. 7, shadows eq. 8; :data:`BATCHED_FIELDS` and
:data:`BATCHED_LIMITS`), and each other registered field that evaluates a batch itself
(``batched = True``: :meth:`~capswarm_qp.step.fields.base.SecondaryField.value_batch`);
with any other field or limit registered, :func:`batch_key` keeps every scenario out of a
batch. Swarm b of the batch gets the step problem it gets alone:

    task = K (Vd - V)                                   [1/s]   (constant Vd)
    u    = K_N (v_r + v_c + v_o + v_LOS)                [m/s]   (law = "paper")
    u    = K_R (v_r + v_c + v_o) + clip_i(K_N v_LOS)    [m/s]   (law = "smooth")

Unit pairs are found among every candidate pair of the n(n-1)/2, as the single step does
for n <= 32 units (a KD-tree beyond); only the pairs within range are pushed, as pairs of
the batch's B n units in the single step's order: memory grows as B n^2 for the
candidates, B n m for coverage and Jacobian.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ..geometry.shadows import serving_weight
from ..geometry.shapes.base import ShadowModel
from ..geometry.shapes.vertical_cylinder import VerticalCylinders
from ..geometry.sight import SightPool, scenario_pool
from ..model.coverage import evaluate_coverage
from ..settings import (
    ControllerSettings,
    obstacle_range,
    repulsion_gain,
    resolved_shadows,
    sidestep_gain,
)
from .area import AreaBraking, keep_in_area
from .context import ONE_STEP_ETA
from .fields.base import FIELDS, BatchContext, SecondaryField
from .fields.repulsion import pair_repulsion, point_repulsion, slide_along, surface_repulsion
from .leash import leash_radius
from .occlusion import occlude
from .plant_model import PlantModel
from .problem import StepProblem
from .secondary import ordered_sum, secondary_velocity
from .shaping import Shaping

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ..scenario.record import Scenario

#: The secondary fields and limits the batched step implements (with a leading batch
#: axis); a scenario stepped while any other is registered runs alone.
BATCHED_FIELDS = frozenset({"unit_repulsion", "obstacle_repulsion", "objective_repulsion",
                            "line_of_sight"})
BATCHED_LIMITS = frozenset({"speed", "rate", "distance"})

#: Controller settings that must be equal across a batch (the others are per swarm).
SHARED_SETTINGS = ("law", "rate_limit", "promote", "promote_distance", "promote_ratio",
                   "max_iterations", "speed_tolerance", "rcond", "feed_forward")


def batch_key(scenario: Scenario, settings: ControllerSettings, dt: float, steps: int,
              plant: str) -> tuple[Any, ...] | None:
    """What swarms stepped together must share (None: the scenario cannot be batched:
    modalities, time-varying desired values, obstacles other than vertical cylinders, a
    plant other than the ideal single integrator, a registered secondary field or limit
    that the batched step does not implement)."""
    if scenario.modalities is not None or plant != "single_integrator":
        return None
    if not registered_terms_batched():
        return None
    if not all(p.constant for p in scenario.desired_profiles):
        return None
    groups = scenario.obstacles.groups
    if any(not isinstance(g, VerticalCylinders) for g in groups):
        return None
    sh = resolved_shadows(scenario.shadows, settings)
    shadows = ((sh.widening, sh.offset, sh.blend, sh.escape, sh.serving_share, sh.occlusion,
                sh.priority)
               if sh.enabled and scenario.obstacles.count else None)
    shared = tuple(getattr(settings, k) for k in SHARED_SETTINGS)
    gain = repulsion_gain(settings)
    return (scenario.n_units, scenario.n_objectives, scenario.obstacles.count, shadows,
            shared, settings.K_R is None, gain > 0.0, float(dt), int(steps),
            scenario.work_area.names)


def registered_terms_batched() -> bool:
    """Whether every secondary field and limit the single step builds
    (:data:`~capswarm_qp.step.builder.FIELDS`, :data:`~capswarm_qp.step.builder.LIMITS`,
    read now: a field registered later counts) is one the batched step implements."""
    from . import builder

    return (all(name in BATCHED_FIELDS or cls.batched for name, cls in builder.FIELDS.items())
            and set(builder.LIMITS) <= BATCHED_LIMITS)


def _triu(n: int) -> NDArray[np.intp]:
    return np.column_stack(np.triu_indices(n, 1)).astype(np.intp)


class BatchBuilder:
    """Builds the step problems of B scenarios of one :func:`batch_key`.

    Args:
        scenarios: The B scenarios.
        settings: Each scenario's controller settings (overrides applied).
        dt: The closed loop's time step [s] (shared).
    """

    def __init__(self, scenarios: Sequence[Scenario],
                 settings: Sequence[ControllerSettings], dt: float) -> None:
        first, s0 = scenarios[0], settings[0]
        self.B, self.n, self.m = len(scenarios), first.n_units, first.n_objectives
        self.c = first.obstacles.count
        self.dt = float(dt)
        self.settings = s0
        self.paper_sum = s0.law == "paper" and s0.K_R is None
        self.clip_shadow = s0.law == "smooth"
        self.one_step = s0.law == "smooth"
        self.rate_limited = s0.rate_limited

        def per_swarm(get: Any) -> NDArray[np.float64]:
            return np.array([get(sc, st) for sc, st in zip(scenarios, settings, strict=True)],
                            dtype=float)

        self.K = per_swarm(lambda sc, st: st.K)[:, None]
        self.K_N = per_swarm(lambda sc, st: st.K_N)[:, None, None]
        self.K_R = per_swarm(lambda sc, st: repulsion_gain(st))[:, None, None]
        self.rho = per_swarm(lambda sc, st: st.rho)
        # the obstacle repulsion's range per unit (B, n, 1) (the smooth law shortens it)
        self.obstacle_rho = per_swarm(lambda sc, st: np.broadcast_to(obstacle_range(
            st, sc.radius, sc.safety.d_safe), (sc.n_units, 1)))
        self.objective_rho = per_swarm(lambda sc, st: st.objective_rho)[:, None, None]
        self.G = per_swarm(lambda sc, st: sc.G)[:, None, :]
        self.A = per_swarm(lambda sc, st: sc.A)[:, None, :]
        self.k = per_swarm(lambda sc, st: sc.k)[:, None, :]
        self.M = per_swarm(lambda sc, st: sc.M)[:, None, None]
        self.objectives = per_swarm(lambda sc, st: sc.objective_positions)
        # coverage's static operands at their full (B, m, n) shape: one inner loop each
        full = (self.B, self.m, self.n)
        self._G, self._A, self._k = (np.ascontiguousarray(np.broadcast_to(x, full))
                                     for x in (self.G, self.A, self.k))
        self._tiled = np.ascontiguousarray(
            np.broadcast_to(self.objectives[:, :, None, :], full + (3,)))
        self.max_speed = per_swarm(lambda sc, st: sc.max_speed)
        self.rate_radius = per_swarm(lambda sc, st: sc.max_acceleration) * self.dt
        self.desired = per_swarm(lambda sc, st: sc.desired(0.0))
        self.initial = per_swarm(lambda sc, st: sc.initial_positions)
        self.radius = per_swarm(lambda sc, st: sc.radius)
        # the work area's planes (the same set in every swarm of a batch_key)
        area = first.work_area
        self.area_body = np.array([name == "ground" for name in area.names], dtype=bool)
        self.area_normals: NDArray[np.float64] | None = None
        self.area_offsets = np.zeros((self.B, 1, 0))
        # the guard's braking floor (the batch flies the ideal plant)
        self.area_braking = AreaBraking(
            PlantModel("single_integrator", self.dt,
                       per_swarm(lambda sc, st: sc.max_acceleration), self.max_speed),
            self.rate_limited, per_swarm(lambda sc, st: sc.safety.brake_share)[:, None],
            per_swarm(lambda sc, st: sc.safety.gamma)[:, None, None])
        if area.count:
            self.area_normals = area.planes()[0]
            self.area_offsets = per_swarm(lambda sc, st: sc.work_area.planes()[1])[:, None, :]
        self.pairs = _triu(self.n)
        # the candidate pairs' coordinates as flat indices into a swarm's (3 n,) positions
        xyz = np.arange(3, dtype=np.intp)
        self._flat0 = (3 * self.pairs[:, :1] + xyz).reshape(-1)
        self._flat1 = (3 * self.pairs[:, 1:] + xyz).reshape(-1)
        # the candidate pairs' working arrays, reused every step (B P 3 values: fresh
        # arrays of this size were fresh pages, page faults included, at every step)
        P = self.pairs.shape[0]
        self._take0, self._take1 = np.empty((self.B, 3 * P)), np.empty((self.B, 3 * P))
        self._sq = np.empty((self.B, P))
        self.cylinders: VerticalCylinders | None = None
        self.shadows: ShadowModel | None = None
        self.serving_share = 0.0
        self.occlusion = False
        self.slide = False
        self.sight: SightPool | None = None
        priority = 0.0
        if self.c:
            self.cylinders = VerticalCylinders(
                per_swarm(lambda sc, st: sc.obstacles.groups[0].centers),
                per_swarm(lambda sc, st: sc.obstacles.groups[0].radii))
            sh = resolved_shadows(first.shadows, s0)
            if sh.enabled:  # the shape's own shadow model, as the single step builds it
                self.shadows = self.cylinders.shadow_model(self.objectives, sh)
                self.serving_share = float(sh.serving_share or 0.0)
                self.occlusion = bool(sh.occlusion)
                self.slide = sh.escape in ("tangent", "geodesic")
                priority = float(sh.priority or 0.0)
                if sh.escape == "geodesic":
                    self.sight = scenario_pool(
                        scenarios, [sh] * self.B,
                        [float(self.obstacle_rho[b].max()) for b in range(self.B)])
        # the leash radius per swarm (B, 1) [m] (inf: off)
        radii = [leash_radius(st, sc.initial_positions, sc.objective_positions)
                 for sc, st in zip(scenarios, settings, strict=True)]
        #: the sidestep, the leash and the sight priority (:mod:`.shaping`), per swarm
        self.shaping = Shaping(
            K=self.K, K_N=self.K_N, K_R=self.K_R, max_speed=self.max_speed,
            sidestep=per_swarm(lambda sc, st: sidestep_gain(st))[:, None],
            leash=(np.array([np.inf if r is None else r for r in radii])[:, None]
                   if any(r is not None for r in radii) else None),
            priority=priority, rcond=s0.rcond)
        self._no_shadow = np.zeros((self.B, self.n, self.m, self.c), dtype=bool)
        #: the registered fields beyond the built-in ones (each evaluates a batch), with
        #: each swarm's instance, in the order of the sum
        self.scenarios, self.swarm_settings = list(scenarios), list(settings)
        self.extra: list[tuple[type[SecondaryField], list[SecondaryField | None]]] = []
        #: the sum's order of the built-in terms: unit, obstacle and objective repulsion,
        #: the shadow field
        self._orders = tuple(FIELDS[name].order for name in (
            "unit_repulsion", "obstacle_repulsion", "objective_repulsion", "line_of_sight"))
        for cls in FIELDS.values():
            if cls.name not in BATCHED_FIELDS:
                made = [cls.create(sc, st) for sc, st in zip(scenarios, settings, strict=True)]
                if any(f is not None for f in made):
                    self.extra.append((cls, made))
        self._slope1, self._slope2 = self.slope(1.0), self.slope(2.0)  # static per batch
        self._rho2 = (self.rho * self.rho)[:, None]
        self._no_push = np.zeros((self.B, self.n, 3))

    def slope(self, movers: float) -> NDArray[np.float64] | None:
        """The one-step cap of a repulsion field per swarm ``(B, 1, 1)`` [1/m^3]
        (:meth:`~capswarm_qp.step.context.StepContext.repulsion_slope`)."""
        if not self.one_step or not float(self.K_R.min()) > 0.0:
            return None
        return ONE_STEP_ETA / (movers * self.dt * self.K_R)

    def surface_geometry(self, positions: NDArray[np.float64]
                         ) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """Signed centre distances ``(B, n, c + w)`` [m] and outward normals
        ``(B, n, c + w, 3)`` to the cylinders and the work area's planes (the single
        step's ``StepContext.obstacle_geometry``); None without either."""
        parts = []
        if self.cylinders is not None:
            parts.append(self.cylinders.surface_distance(positions))
        if self.area_normals is not None:
            d = positions @ self.area_normals.T - self.area_offsets
            parts.append((d, np.broadcast_to(self.area_normals, d.shape + (3,))))
        if not parts:
            return None
        if len(parts) == 1:
            return parts[0]
        return (np.concatenate([p[0] for p in parts], axis=-1),
                np.concatenate([p[1] for p in parts], axis=-2))

    def keep_in_area(self, positions: NDArray[np.float64], qdot: NDArray[np.float64],
                     velocity: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """The work area's last guard on the commands ``(B, n, 3)`` [m/s], for the
        previous commands ``velocity`` ``(B, n, 3)`` [m/s] (the ideal plant's velocities
        and the rate balls' centres; None: at rest)
        (:func:`~capswarm_qp.step.area.keep_in_area`)."""
        if self.area_normals is None:
            return qdot
        rate = None
        if self.rate_limited and velocity is not None:  # the previous commands
            rate = (velocity, self.rate_radius)
        return keep_in_area(positions, qdot, self.area_normals, self.area_offsets,
                            self.area_body, self.radius, self.max_speed, self.dt,
                            self.area_braking, velocity, rate)

    def coverage_of(self, positions: NDArray[np.float64]) -> NDArray[np.float64]:
        """Coverage V ``(B, m)`` at positions ``(B, n, 3)`` [m]."""
        return self._coverage(positions)[0].V

    def _coverage(self, positions: NDArray[np.float64]) -> tuple[Any, NDArray[np.float64]]:
        """The (occluded, when the coverage is occlusion-aware) coverage and each unit's
        capability before occlusion ``(B, m, n)``."""
        cov = evaluate_coverage(positions, self.objectives, self._G, self._A, self._k,
                                self.M, tiled=self._tiled)
        if self.occlusion and self.shadows is not None:
            return occlude(cov, self.shadows.visibility(positions)), cov.f
        return cov, cov.f

    def build(self, positions: NDArray[np.float64], time: float,
              reference: NDArray[np.float64] | None = None) -> StepProblem:
        """The batch's step problem at positions ``(B, n, 3)`` [m] (a
        :class:`StepProblem` with a leading axis); ``reference`` ``(B, n, 3)`` [m/s] is
        the previous command of every swarm (the centre of the rate balls)."""
        B, n, m = self.B, self.n, self.m
        cov, capability = self._coverage(positions)
        task = self.K * (self.desired - cov.V)
        slope1, slope2 = self._slope1, self._slope2
        # the candidate pairs within range, swarm by swarm in pair order (the pairs the
        # single step keeps), as pairs of the batch's B n units
        p0, p1 = self.pairs[:, 0], self.pairs[:, 1]
        P = self.pairs.shape[0]
        # p_i - p_j of every candidate pair, C-ordered (B, P, 3), in the builder's buffers
        # (np.take's out is unbuffered in "wrap" mode; a fancy index in the middle axis
        # would give a transposed layout)
        coords = positions.reshape(B, 3 * n)
        np.take(coords, self._flat0, axis=1, mode="wrap", out=self._take0)
        np.take(coords, self._flat1, axis=1, mode="wrap", out=self._take1)
        diff = np.subtract(self._take0, self._take1, out=self._take0).reshape(B, P, 3)
        sq = np.einsum("bpa,bpa->bp", diff, diff, out=self._sq)
        close = np.flatnonzero(sq < self._rho2)
        if close.size:
            swarm, k = np.divmod(close, max(P, 1))
            pairs = np.stack([swarm * n + p0[k], swarm * n + p1[k]], axis=1)
            d = np.sqrt(sq.reshape(-1)[close])
            v_avoid = pair_repulsion(B * n, pairs, diff.reshape(-1, 3)[close], d,
                                     self.rho[swarm],
                                     None if slope2 is None else slope2[swarm, 0, 0]
                                     ).reshape(B, n, 3)
        else:  # no pair in range (v_avoid is added to, never written in place)
            v_avoid = self._no_push
        v_pairs = v_avoid
        geometry = self.surface_geometry(positions)
        # the avoidance terms and the others, each summed in the fields' order as the
        # single step sums them (the registered batched fields at their places)
        avoid: list[tuple[int, NDArray[np.float64]]] = [(self._orders[0], v_pairs)]
        if geometry is not None:
            avoid.append((self._orders[1], surface_repulsion(geometry[0], geometry[1],
                                                             self.obstacle_rho, slope1)))
        avoid.append((self._orders[2], point_repulsion(cov.diff, cov.dist,
                                                       self.objective_rho, slope1)))
        other: list[tuple[int, NDArray[np.float64]]] = []
        v_sight, in_shadow = None, self._no_shadow
        if self.shadows is not None:
            weight = serving_weight(capability, self.serving_share)
            v_sight, in_shadow = self.shadows.field(positions, weight)
            if self.sight is not None:  # [m/s] / K_N: the law multiplies by K_N
                u = self.sight.escape(positions, weight, self.max_speed)
                v_sight = np.divide(u, self.K_N, out=np.zeros_like(u),
                                    where=self.K_N > 0.0)
            if self.slide and geometry is not None:
                v_sight = slide_along(v_sight, geometry[0], geometry[1], self.obstacle_rho)
            other.append((self._orders[3], v_sight))
        if self.extra:
            ctx = BatchContext(positions, float(time), cov, capability, reference, self.dt,
                               self.scenarios, self.swarm_settings)
            for cls, made in self.extra:
                (avoid if cls.avoidance else other).append(
                    (cls.order, cls.value_batch(made, ctx)))
        v_avoid = ordered_sum(avoid)
        v_other = ordered_sum(other) if other else None
        u_avoid, u = secondary_velocity(v_avoid, v_other, self.paper_sum, self.K_N, self.K_R,
                                        self.max_speed if self.clip_shadow else None)
        u, weighed = self.shaping.apply(u_avoid, u, cov.J, task, cov.f, cov.diff, cov.dist,
                                        v_sight, v_pairs)

        clearance = _min_over_objectives(cov.dist)
        if geometry is not None:
            clearance = np.minimum(clearance, geometry[0].min(axis=-1))
        if close.size:
            flat = clearance.reshape(-1)
            np.minimum.at(flat, pairs[:, 0], d)
            np.minimum.at(flat, pairs[:, 1], d)
        rate = None
        if self.rate_limited and reference is not None:
            rate = (reference, self.rate_radius)
        return StepProblem(
            time=float(time), positions=positions, J=cov.J.reshape(B, m, 3 * n), V=cov.V,
            desired=self.desired, task=task, u=u, u_avoid=u_avoid, max_speed=self.max_speed,
            clearance=clearance, f=cov.f, in_shadow=in_shadow, rate=rate,
            prioritised=weighed)



def _min_over_objectives(dist: NDArray[np.float64]) -> NDArray[np.float64]:
    """``dist.min(axis=-2)`` ``(B, n)``; for a few objectives as elementwise minima (the
    reduction over a short middle axis runs one inner loop per unit)."""
    m = dist.shape[-2]
    if m == 0 or m > 8:
        return dist.min(axis=-2)
    out = dist[..., 0, :].copy()
    for j in range(1, m):
        np.minimum(out, dist[..., j, :], out=out)
    return out


def take(problem: StepProblem, index: NDArray[np.intp]) -> StepProblem:
    """The swarms ``index`` of a batch's step problem."""
    rate = None if problem.rate is None else (problem.rate[0][index], problem.rate[1][index])
    return StepProblem(
        time=problem.time, positions=problem.positions[index], J=problem.J[index],
        V=problem.V[index], desired=problem.desired[index], task=problem.task[index],
        u=problem.u[index], u_avoid=problem.u_avoid[index],
        max_speed=problem.max_speed[index], clearance=problem.clearance[index],
        f=problem.f[index], in_shadow=problem.in_shadow[index], rate=rate,
        prioritised=None if problem.prioritised is None else problem.prioritised[index])
