"""Extension points: a toy solver, secondary field, obstacle shape and formulation, each
written here as the one file it would be in the package and registered with one line
(``with REGISTRY.registered(cls)``, for the test's duration), then used through the public
API unchanged."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any, ClassVar

import fcl
import numpy as np
import pytest

import capswarm_qp as cq
from capswarm_qp.backends.qp.assembly import assemble
from capswarm_qp.backends.qp.closed_form import ClosedForm
from capswarm_qp.backends.qp.formulations import FORMULATIONS, QPFormulation
from capswarm_qp.backends.qp.formulations.base import Chain
from capswarm_qp.backends.qp.residuals import QPSolution
from capswarm_qp.backends.qp.solvers import SOLVERS, SolverAdapter
from capswarm_qp.backends.qp.solvers.base import Declined
from capswarm_qp.enums import ProgramKind, Stage
from capswarm_qp.geometry import SHAPES, ObstacleShape
from capswarm_qp.step import StepBuilder
from capswarm_qp.step.fields import FIELDS, SecondaryField
from capswarm_qp.testing import Family, dykstra, make_doc


# -- a solver: Dykstra's projection as an adapter ----------------------------------------
class DykstraAdapter(SolverAdapter):
    """Strict stage 2 without rows by alternating projection (exact, slow)."""

    name = "toy-dykstra"
    module: ClassVar[str] = "numpy"
    exact_cones: ClassVar[bool] = True
    settable_tolerance: ClassVar[bool] = False
    kinds: ClassVar[frozenset[ProgramKind]] = frozenset({ProgramKind.STAGE2})

    def solve(self, prog: Any, x0: Any) -> QPSolution:
        if prog.rows.count or prog.after_stage1:
            raise Declined("rows are not modelled")
        return QPSolution(dykstra(prog.J, prog.task, prog.u, prog.vmax), self.name)


@pytest.fixture
def toy_dykstra() -> Iterator[None]:
    with SOLVERS.registered(DykstraAdapter):
        yield
    assert "toy-dykstra" not in SOLVERS  # unregistered after the block


def test_a_new_solver_is_one_class_and_one_registry_line(
        toy_dykstra: None, binding_family: Family) -> None:
    assert "toy-dykstra" in cq.available_solvers()
    for sc, prob in binding_family[:10]:
        toy = cq.Controller(sc, "qp", solver="toy-dykstra", closed_form_shortcut=False,
                            distance_constraints=False).solve(prob)
        ref = cq.Controller(sc, "qp", solver="dual-newton", closed_form_shortcut=False,
                            distance_constraints=False).solve(prob)
        assert toy.solver == "toy-dykstra" and toy.fallbacks == 0
        np.testing.assert_allclose(toy.qdot, ref.qdot, atol=1e-8)


# -- a secondary field: keep off the ground -------------------------------------------------
class GroundRepulsion(SecondaryField):
    """(1/z - 1/rho)^2 upwards for units lower than rho above z = 0 [1/m^2]."""

    name: ClassVar[str] = "toy_ground"
    avoidance: ClassVar[bool] = True
    order: ClassVar[int] = 35

    @classmethod
    def create(cls, scenario: Any, settings: Any) -> GroundRepulsion:
        return cls()

    def value(self, ctx: Any) -> np.ndarray:
        return self.push(ctx.positions)

    @staticmethod
    def push(positions: np.ndarray) -> np.ndarray:
        z = positions[..., 2]
        v = np.zeros_like(positions)
        v[..., 2] = np.where(z < 0.5, (1.0 / np.maximum(z, 1e-6) - 2.0) ** 2, 0.0)
        return v


class BatchedGround(GroundRepulsion):
    """The same push, evaluated for B swarms at once."""

    name: ClassVar[str] = "toy_ground_batched"
    batched: ClassVar[bool] = True

    @classmethod
    def value_batch(cls, fields: Any, ctx: Any) -> np.ndarray:
        return cls.push(ctx.positions)


class EarlyGround(BatchedGround):
    """The same, summed between the unit and the obstacle repulsion (order 15)."""

    name: ClassVar[str] = "toy_ground_early"
    order: ClassVar[int] = 15


class BatchedLift(BatchedGround):
    """The same, as a field that is not collision avoidance (summed with the shadows')."""

    name: ClassVar[str] = "toy_lift_batched"
    avoidance: ClassVar[bool] = False


def test_a_new_field_is_one_class_and_one_registration() -> None:
    P = np.array([[0.0, 0.0, 0.25], [3.0, 0.0, 2.0]])
    sc = cq.scenario_from_dict(make_doc(P, np.array([[1.5, 2.0, 1.0]]), 0.5))
    # the field alone: the smooth law's sidestep also answers an avoidance push that
    # opposes the task (it does here: tests/test_liveness.py checks it term by term)
    alone = sc.controller.updated(sidestep=0.0)
    before = cq.build_step(sc, P, 0.0, settings=alone)
    with FIELDS.registered(GroundRepulsion):
        # summed by its order (35): after the objective repulsion, before line of sight
        assert list(FIELDS)[2:5] == ["objective_repulsion", "toy_ground", "line_of_sight"]
        after = cq.build_step(sc, P, 0.0, settings=alone)
    gain = StepBuilder(sc).K_R  # an avoidance field: the repulsion gain
    push = gain * (1 / 0.25 - 2.0) ** 2
    np.testing.assert_allclose(after.u - before.u, [[0, 0, push], [0, 0, 0]], rtol=1e-12)
    np.testing.assert_allclose(after.u_avoid - before.u_avoid, after.u - before.u)


class Breeze(SecondaryField):
    """A constant push along x, not collision avoidance [rad^3 like the shadow field]."""

    name: ClassVar[str] = "toy_breeze"
    avoidance: ClassVar[bool] = False
    order: ClassVar[int] = 45
    batched: ClassVar[bool] = True

    @classmethod
    def create(cls, scenario: Any, settings: Any) -> Breeze:
        return cls()

    def value(self, ctx: Any) -> np.ndarray:
        out = np.zeros_like(ctx.positions)
        out[..., 0] = 2e-5
        return out

    @classmethod
    def value_batch(cls, fields: Any, ctx: Any) -> np.ndarray:
        return cls().value(ctx)


def test_a_batched_field_beside_the_shadows_leaves_the_sight_priority_its_own_field(
        ) -> None:
    """Swarms with a cylinder, whose blind units the sight priority weighs: with a
    batched field that is not avoidance registered, the batch gives each swarm what it
    gets alone (1e-12) and the priority weighs the same units (it reads the shadow field
    alone, not the sum with the new field)."""
    from cases import varied

    scenarios = [varied("cylinder", s, duration=1.0) for s in range(3)]
    with FIELDS.registered(Breeze):
        results = cq.simulate_batch(scenarios, "pinv")
        alones = [cq.simulate(sc, "pinv") for sc in scenarios]
    assert [r.meta.get("batch") for r in results] == [3, 3, 3]
    for res, alone in zip(results, alones, strict=True):
        np.testing.assert_allclose(res.positions, alone.positions, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(res.diagnostics["prioritised"],
                                      alone.diagnostics["prioritised"])
    assert sum(int(r.diagnostics["prioritised"].sum()) for r in alones) > 0  # it acts


@pytest.mark.parametrize("backend", ["pinv", "qp"])
def test_a_new_field_acts_in_batched_runs_too(backend: str) -> None:
    """A registered field that evaluates a batch (batched = True) is batched: the swarms
    of simulate_batch get what simulate gives each (1e-12), as avoidance and as another
    field; one that does not keeps every scenario out of a batch (run alone, the same
    bit for bit); unregistered, the same scenarios batch and the field's push is gone."""
    starts = [np.array([[0.0, 0.0, 0.25 + 0.01 * s], [3.0, 0.0, 2.0]]) for s in range(3)]
    scenarios = [cq.scenario_from_dict(make_doc(P, np.array([[1.5, 2.0, 1.0]]), 0.5,
                                                sim={"duration": 0.5})) for P in starts]
    plain = cq.simulate_batch(scenarios, backend)
    assert [r.meta.get("batch") for r in plain] == [3, 3, 3]
    for field, batch in ((BatchedGround, 3), (EarlyGround, 3), (BatchedLift, 3),
                         (GroundRepulsion, None)):
        with FIELDS.registered(field):
            results = cq.simulate_batch(scenarios, backend)
            alones = [cq.simulate(sc, backend) for sc in scenarios]
        assert [r.meta.get("batch") for r in results] == [batch] * 3, field.name
        for res, ref, alone in zip(results, plain, alones, strict=True):
            if batch is None or field is EarlyGround:  # summed in order: the same bits
                np.testing.assert_array_equal(res.positions, alone.positions)
            else:
                np.testing.assert_allclose(res.positions, alone.positions, rtol=0,
                                           atol=1e-12)
                np.testing.assert_allclose(res.velocities, alone.velocities, rtol=0,
                                           atol=1e-12)
            assert float(np.abs(res.positions - ref.positions).max()) > 1e-3  # it acts
    assert [r.meta.get("batch") for r in cq.simulate_batch(scenarios, backend)] == [3, 3, 3]


# -- an obstacle shape: the ground as a half-space --------------------------------------
class _NoShadow:
    def __init__(self, n_objectives: int, count: int) -> None:
        self.shape = (n_objectives, count)

    def field(self, positions: np.ndarray, weight: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros((len(positions), 3)), np.zeros((len(positions),) + self.shape, bool)

    def visibility(self, positions: np.ndarray) -> None:
        return None  # nothing hides behind a floor


class Floor(ObstacleShape):
    """Half-spaces z <= height (no shadows: nothing hides behind a floor)."""

    type_name: ClassVar[str] = "toy_floor"
    keys: ClassVar[frozenset[str]] = frozenset({"type", "height"})

    def __init__(self, heights: np.ndarray) -> None:
        self.heights = heights

    @classmethod
    def parse(cls, reader: Any, table: dict[str, Any], path: str) -> dict[str, Any]:
        return {"height": reader.number(table, "height", path)}

    @classmethod
    def from_members(cls, members: list[dict[str, Any]]) -> Floor:
        return cls(np.array([m["height"] for m in members]))

    def to_tables(self) -> list[dict[str, Any]]:
        return [{"type": self.type_name, "height": float(h)} for h in self.heights]

    @property
    def count(self) -> int:
        return len(self.heights)

    def surface_distance(self, points: np.ndarray, within: float | None = None
                         ) -> tuple[np.ndarray, np.ndarray]:
        d = points[:, 2:3] - self.heights[None, :]
        normal = np.zeros(d.shape + (3,))
        normal[..., 2] = 1.0
        return d, normal

    def blocks_segment(self, a: np.ndarray, b: np.ndarray, widen: float = 0.0) -> np.ndarray:
        low = np.minimum(np.asarray(a)[..., 2], np.asarray(b)[..., 2])
        return low[..., None] < self.heights + widen

    def fcl_objects(self) -> list[Any]:
        return [fcl.CollisionObject(fcl.Halfspace(np.array([0.0, 0.0, 1.0]), float(h)))
                for h in self.heights]

    def shadow_model(self, objectives: np.ndarray, settings: Any) -> _NoShadow:
        return _NoShadow(len(objectives), self.count)

    def shadow_edges(self, objectives: np.ndarray, length: float) -> list[np.ndarray]:
        return []

    def draw_top(self, ax: Any) -> None:
        pass

    def draw_3d(self, ax: Any, z_top: float) -> None:
        pass

    def extent_xy(self) -> np.ndarray:
        return np.zeros((0, 2))


@pytest.fixture
def toy_floor() -> Iterator[None]:
    with SHAPES.registered(Floor):
        yield


def test_a_new_shape_is_one_class_and_one_registration(toy_floor: None) -> None:
    # a unit descends to an objective 0.15 m above a floor at z = 0: the floor repels it
    P = np.array([[0.0, 0.0, 2.0], [2.0, 2.0, 2.0]])
    doc = make_doc(P, np.array([[0.0, 0.0, 0.15]]), 1.0, sim={"duration": 6.0},
                   obstacles=[{"type": "toy_floor", "height": 0.0},
                              {"type": "cylinder", "center": [5.0, 5.0], "radius": 0.5}])
    sc = cq.scenario_from_dict(doc)
    assert repr(sc.obstacles) == "Obstacles(1 toy_floor, 1 cylinder)"
    assert cq.scenario_from_dict(sc.to_dict()) == sc
    for backend in ("pinv", "qp"):
        res = cq.simulate(sc, backend)
        low = res.positions[:, :, 2].min() - sc.radius.max()
        assert low > (sc.safety.d_safe - 1e-9 if backend == "qp" else 0.0), backend
    with pytest.raises(cq.ScenarioError, match="obstacles.0..height: expected a number"):
        cq.scenario_from_dict({**doc, "obstacles": [{"type": "toy_floor", "height": "x"}]})


# -- a formulation: Tikhonov-damped weighted ----------------------------------------------
class Damped(QPFormulation):
    """min w |J x - task|^2 + |x - u|^2 + lam |x|^2 (lam = 0.5)."""

    name: ClassVar[str] = "toy-damped"
    stage: ClassVar[Stage] = Stage.WEIGHTED
    lam: ClassVar[float] = 0.5

    def closed_form(self, problem: Any, row_space: Any) -> ClosedForm:
        J, u, w = problem.J, problem.u.reshape(-1), self.opts.weight
        H = (1 + self.lam) * np.eye(J.shape[1]) + w * J.T @ J  # toy: dense is fine here
        return ClosedForm(np.linalg.solve(H, u + w * J.T @ problem.task).reshape(-1, 3), True)

    def solve(self, chain: Chain, problem: Any, rows: Any, sol: Any, x0: Any) -> QPSolution:
        sol.stage = self.stage
        prog = assemble(problem, rows, ProgramKind.WEIGHTED, self.opts, problem.task,
                        (2.0 * (1 + self.lam), True), 2.0 * self.opts.weight,
                        weight=self.opts.weight)
        return chain(lambda adapter: prog, sol, x0)


@pytest.fixture
def toy_damped() -> Iterator[None]:
    with FORMULATIONS.registered(Damped):
        yield


def test_a_new_formulation_is_one_class_and_one_registration(
        toy_damped: None, free_family: Family) -> None:
    for sc, prob in free_family[:10]:
        opts = {"formulation": "toy-damped", "weight": 1e3, "distance_constraints": False}
        cf = cq.Controller(sc, "qp", **opts).solve(prob)
        assert cf.stage == "closed_form"
        sol = cq.Controller(sc, "qp", solver="dual-newton", closed_form_shortcut=False,
                            **opts).solve(prob)
        # dual-newton models |x - u|^2 only: it declines by the program's structure and
        # Clarabel (next in the chain) answers
        assert sol.solver == "clarabel" and any("costs differ" in e for e in sol.events)
        np.testing.assert_allclose(sol.qdot, cf.qdot, atol=1e-7)
