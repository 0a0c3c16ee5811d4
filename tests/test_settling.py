"""Issue 23: the swarm settles where it can see. Occlusion-aware coverage (its gradient
against finite differences, its values against the segment test), the shadow push that
serves (tangent, serving weight, the shallowest shadow first), the work area (checks,
fields, rows and the last guard), a fresh controller that starts from rest, and the
outcome figures of a run."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pytest

import capswarm_qp as cq
from capswarm_qp.errors import ScenarioError
from capswarm_qp.geometry.shadows import ShadowField, line_of_sight, serving_weight
from capswarm_qp.geometry.shapes.shadow_terms import combine_visibility
from capswarm_qp.geometry.shapes.vertical_cylinder import VerticalCylinders
from capswarm_qp.interfaces.report import format_summary, summarize
from capswarm_qp.settings import WorkspaceSettings, resolved_shadows
from capswarm_qp.sim.outcome import outcome
from capswarm_qp.step.area import AreaBraking, keep_in_area
from capswarm_qp.step.occlusion import coverage_in_force
from capswarm_qp.step.plant_model import PlantModel

SHAPE_SCENES = ("example_3a", "urban", "orchard", "site_mesh")


def _field(sc: cq.Scenario) -> ShadowField:
    sh = resolved_shadows(sc.shadows, dataclasses.replace(sc.controller, law="smooth"))
    return ShadowField(sc.objective_positions, sc.obstacles, sh)


def _points(sc: cq.Scenario, rng: np.random.Generator, k: int) -> np.ndarray:
    lo = sc.objective_positions.min(axis=0) - 8.0
    hi = sc.objective_positions.max(axis=0) + 8.0
    lo[2], hi[2] = 0.2, 5.0
    P = rng.uniform(lo, hi, size=(k, 3))
    d, _ = sc.obstacles.surface_distance(P)
    return P[d.min(axis=1) > 0.05]


@pytest.mark.parametrize("name", SHAPE_SCENES)
def test_visibility_gradient_is_the_derivative(name: str, rng: np.random.Generator,
                                               example: Callable[[str], cq.Scenario]
                                               ) -> None:
    """d vis / dp against central differences on random points around every shape kind
    (cylinder, boxes, spheres and capsules, a mesh), most of them in a shadow band."""
    F = _field(example(name))
    P = _points(example(name), rng, 2000)
    got = F.visibility(P)
    assert got is not None
    vis, grad = got
    partial = (vis > 0.0) & (vis < 1.0)
    assert partial.sum() >= 40, "too few points in a band for the test to mean anything"
    h = 1e-6
    for a in range(3):
        e = np.zeros(3)
        e[a] = h
        plus, minus = F.visibility(P + e), F.visibility(P - e)
        assert plus is not None and minus is not None
        fd = (plus[0] - minus[0]) / (2.0 * h)
        err = np.abs(fd - grad[..., a])
        # kinks (the nearer of two edges changing) are a set of measure zero
        assert np.quantile(err, 0.999) < 1e-6
        assert (err > 1e-4).sum() <= 2


@pytest.mark.parametrize("name", SHAPE_SCENES)
def test_a_blocked_unit_sees_nothing(name: str, rng: np.random.Generator,
                                     example: Callable[[str], cq.Scenario]) -> None:
    """Against the independent segment test: a unit whose segment to the objective
    meets an obstacle has vis <= 0.05 (the convex-hull box can only over-cover), and
    every unit outside every widened shadow has vis = 1."""
    sc = example(name)
    P = _points(sc, rng, 3000)
    got = _field(sc).visibility(P)
    assert got is not None
    vis = got[0].T  # (n, m)
    blocked = ~line_of_sight(P, sc.objective_positions, sc.obstacles)
    assert blocked.sum() > 50
    assert vis[blocked].max() <= 0.05
    assert (vis[blocked] == 0.0).mean() > 0.99


def test_batched_cylinder_visibility_equals_one_by_one(rng: np.random.Generator,
                                                      example: Callable[[str], cq.Scenario]
                                                      ) -> None:
    """The cylinders' visibility over a batch axis (as the batched step evaluates it),
    each swarm with objectives and cylinders of its own, equals each swarm's alone."""
    sc = example("example_3a")
    sh = resolved_shadows(sc.shadows, sc.controller)
    B, m = 5, sc.n_objectives
    objectives = sc.objective_positions + rng.normal(0.0, 0.5, (B, m, 3))
    centers = rng.uniform(1.0, 4.0, (B, 3, 2))
    radii = rng.uniform(0.3, 0.8, (B, 3))
    batch_model = VerticalCylinders(centers, radii).shadow_model(objectives, sh)
    P = rng.uniform([-4, -4, 0.5], [10, 10, 3], size=(B, 400, 3))
    batch = batch_model.visibility(P)
    assert batch is not None
    for b in range(B):
        one = VerticalCylinders(centers[b], radii[b]).shadow_model(
            objectives[b], sh).visibility(P[b])
        assert one is not None
        assert ((one[0] > 0) & (one[0] < 1)).sum() > 5
        np.testing.assert_array_equal(batch[0][b], one[0])
        np.testing.assert_array_equal(batch[1][b], one[1])


def test_product_of_visibilities_and_its_gradient() -> None:
    """combine_visibility against the product and the product rule written out, with
    zeros (one zero factor keeps the other's gradient, two give none)."""
    index = np.array([0, 0, 1, 1, 2, 3, 3])
    vis_t = np.array([0.5, 0.25, 0.0, 0.8, 0.0, 0.0, 0.0])
    grad_t = np.arange(21, dtype=float).reshape(7, 3)
    vis, grad = combine_visibility(index, vis_t, grad_t, 5)
    np.testing.assert_allclose(vis, [0.125, 0.0, 0.0, 0.0, 1.0])
    np.testing.assert_allclose(grad[0], 0.25 * grad_t[0] + 0.5 * grad_t[1])
    np.testing.assert_allclose(grad[1], 0.8 * grad_t[2])
    np.testing.assert_allclose(grad[2], grad_t[4])
    np.testing.assert_allclose(grad[3], 0.0)
    np.testing.assert_allclose(grad[4], 0.0)


def test_occluded_coverage_and_jacobian(rng: np.random.Generator,
                                        example: Callable[[str], cq.Scenario]) -> None:
    """V = sum vis f, and J its derivative (central differences of V itself)."""
    sc = example("urban")
    sc = sc.replace(controller=dataclasses.replace(sc.controller, law="smooth"),
                    shadows=dataclasses.replace(sc.shadows, occlusion=True))
    P = sc.initial_positions + rng.normal(0.0, 2.0, sc.initial_positions.shape)
    P[:, 2] = np.abs(P[:, 2]) + 0.5
    cov = coverage_in_force(sc, P)
    raw = sc.capability_model.evaluate(P, sc.objective_positions)
    vis = _field(sc).visibility(P)
    assert vis is not None
    np.testing.assert_allclose(cov.V, (vis[0] * raw.f).sum(axis=1), rtol=1e-12)
    h = 1e-6
    for i in range(sc.n_units):
        for a in range(3):
            e = np.zeros_like(P)
            e[i, a] = h
            fd = (coverage_in_force(sc, P + e).V - coverage_in_force(sc, P - e).V) / (2 * h)
            np.testing.assert_allclose(cov.J[:, i, a], fd, atol=2e-7)


@pytest.mark.parametrize("law", ["paper", "smooth"])
def test_coverage_is_occluded_only_when_asked(law: str,
                                              example: Callable[[str], cq.Scenario]) -> None:
    sc = example("urban")
    sc = sc.replace(controller=dataclasses.replace(sc.controller, law=law))
    raw = sc.capability_model.evaluate(sc.initial_positions, sc.objective_positions)
    np.testing.assert_array_equal(coverage_in_force(sc, sc.initial_positions).V, raw.V)
    asked = sc.replace(shadows=dataclasses.replace(sc.shadows, occlusion=True))
    assert (coverage_in_force(asked, asked.initial_positions).V < raw.V - 0.1).all()


def test_serving_weight() -> None:
    f = np.array([[1.0, 0.04, 0.0], [0.2, 0.2, 0.2]])
    w = serving_weight(f, 0.05)
    assert w is not None
    s = 0.04 / 1.04 / 0.05
    np.testing.assert_allclose(w[0], [1.0, s * s * (3 - 2 * s), 0.0])
    np.testing.assert_allclose(w[1], 1.0)
    assert serving_weight(f, 0.0) is None


@pytest.mark.parametrize("name", ["example_3a", "urban"])
def test_tangent_push_keeps_the_distance_to_its_objective(
        name: str, rng: np.random.Generator, example: Callable[[str], cq.Scenario]) -> None:
    """With one objective, the tangential escape is perpendicular to the unit's
    horizontal ray from the objective (the distance is kept, to first order)."""
    sc = example(name)
    sh = resolved_shadows(dataclasses.replace(sc.shadows, escape="tangent"),
                          dataclasses.replace(sc.controller, law="smooth"))
    P = _points(sc, rng, 3000)
    v, mask = ShadowField(sc.objective_positions[:1], sc.obstacles, sh).field(P)
    inside = mask.any(axis=(1, 2)) & (np.linalg.norm(v, axis=1) > 1e-9)
    assert inside.sum() > 30
    ray = P[inside, :2] - sc.objective_positions[0, :2]
    cos = np.einsum("na,na->n", v[inside, :2], ray) / (
        np.linalg.norm(v[inside, :2], axis=1) * np.linalg.norm(ray, axis=1))
    climbing = np.abs(v[inside, 2]) > 1e-12  # the climb tilts the push up and in
    assert np.abs(cos[~climbing]).max() < 1e-12


# -- the work area ---------------------------------------------------------------------

def _one_unit(z: float, objective_z: float, **workspace: float) -> cq.Scenario:
    """Two units at height z, 2-3 m from an objective at height objective_z whose
    desired coverage needs both near their peak distance k = 0.6 m."""
    doc = {
        "sim": {"dt": 0.01, "duration": 8.0},
        "controller": {"K": 1.0},
        "capability": {"G": 1.0, "A": 0.3, "k": 0.6},
        "defaults": {"radius": 0.15, "max_speed": 1.0},
        "units": [{"position": [-2.0, 0.0, z]}, {"position": [3.0, 0.5, z]}],
        "objectives": [{"position": [0.0, 0.0, objective_z], "desired": 1.9}],
    }
    if workspace:
        doc["workspace"] = workspace
    return cq.scenario_from_dict(doc)


def test_default_ground_and_refused_starts() -> None:
    assert _one_unit(1.0, 0.5).work_area.ground == 0.0
    assert _one_unit(0.15, 0.5).work_area.ground == 0.0  # a body on the ground
    assert _one_unit(0.1, 0.5).work_area.ground == -np.inf  # a body starts below 0
    with pytest.raises(ScenarioError, match=r"units\[0\]\.position.*below the ground"):
        _one_unit(0.1, 0.5, ground=0.0)
    with pytest.raises(ScenarioError, match=r"objectives\[0\]\.position.*below the ground"):
        _one_unit(1.0, -0.5, ground=0.0)
    with pytest.raises(ScenarioError, match=r"units\[1\]\.position.*workspace\.x_max"):
        _one_unit(1.0, 0.5, x_max=2.0)
    with pytest.raises(ScenarioError, match=r"workspace\.ceiling.*must be > ground"):
        _one_unit(1.0, 0.5, ground=1.0, ceiling=0.5)


@pytest.mark.parametrize("backend", ["pinv", "qp"])
def test_the_ground_holds_when_the_task_pulls_through_it(backend: str) -> None:
    """An objective on the ground, units 0.2 m up: the straight way to the peak
    distance 0.6 m goes through the ground. No body goes below it (z - r >= 0 at every
    sample), and without it they do."""
    sc = _one_unit(0.2, 0.0, ground=0.0)
    res = cq.simulate(sc, backend=backend)
    low = (res.positions[..., 2] - sc.radius).min()
    assert low >= 0.0
    free = cq.simulate(sc.replace(workspace=WorkspaceSettings(ground=-10.0)),
                       backend=backend)
    assert (free.positions[..., 2] - sc.radius).min() < -0.05


@pytest.mark.parametrize("backend", ["pinv", "qp"])
def test_the_fence_and_ceiling_hold(backend: str) -> None:
    """Units start inside a box fence whose far side (and ceiling) the task wants them
    past."""
    sc = _one_unit(1.0, 1.0, x_min=-2.5, x_max=3.2, y_min=-1.0, y_max=1.0, ceiling=1.3)
    sc = sc.replace(objective_positions=np.array([[5.0, 0.0, 2.5]]))
    res = cq.simulate(sc, backend=backend, duration=6.0)
    assert res.positions[..., 0].max() <= 3.2
    assert res.positions[..., 2].max() <= 1.3
    assert res.positions[..., 0].max() > 3.0  # pressed against it
    assert outcome(res, sc).outside_fence == 0.0


def test_last_guard_never_crosses_a_plane(rng: np.random.Generator) -> None:
    """keep_in_area on random commands, 1,000 units above a ground and under a ceiling:
    after one step every body is above the ground, every centre under the ceiling,
    commands already safe are unchanged, and no speed exceeds its limit."""
    normals = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    offsets = np.array([0.0, -3.0])
    body = np.array([True, False])
    n, dt = 1000, 0.01
    radius, vmax = np.full(n, 0.1), rng.uniform(0.5, 2.0, n)
    P = rng.uniform([-1, -1, 0.1], [1, 1, 3.0], size=(n, 3))
    V = rng.normal(0.0, 1.0, (n, 3))
    V *= (vmax * rng.uniform(0.0, 1.0, n) / np.linalg.norm(V, axis=1))[:, None]
    out = keep_in_area(P, V, normals, offsets, body, radius, vmax, dt)
    nxt = P + dt * out
    assert (nxt[:, 2] - radius).min() >= 0.0
    assert nxt[:, 2].max() <= 3.0
    assert (np.linalg.norm(out, axis=1) <= vmax * (1 + 1e-12)).all()
    safe = ((P[:, 2] - radius + 0.5 * dt * V[:, 2] / 0.5 > 0.0)
            & (P[:, 2] - radius > dt * 2.0) & (3.0 - P[:, 2] > dt * 2.0))
    np.testing.assert_array_equal(out[safe], V[safe])
    assert (~safe).sum() > 10


@pytest.mark.parametrize("tau", [None, 0.05])
def test_the_braking_guard_stops_a_dive_at_the_rate_limit(tau: float | None) -> None:
    """One unit dives at its speed limit from 2 m, its command rate limited (a_max dt per
    step) toward straight down, through the guard's braking floor; the plant is ideal or a
    first-order lag (integrated here, exact discretisation). No body goes below the
    ground, no command moves more than a_max dt from the last, and the unit comes to rest
    on the ground. On the ideal plant the floor's closed form holds: riding it, the
    command slows by exactly q = brake_share a_max dt per step (S(U) - U = S(U - q))."""
    dt, a, vmax, r, share, gamma = 0.01, 2.0, 1.0, 0.1, 0.5, 5.0
    kind = "single_integrator" if tau is None else "first_order"
    plant = PlantModel(kind, dt, np.array([a]), np.array([vmax]),
                       None if tau is None else np.array([tau]))
    braking = AreaBraking(plant, True, share, gamma)
    normals, offsets, body = np.array([[0.0, 0.0, 1.0]]), np.array([0.0]), np.array([True])
    p, v, prev = np.array([[0.0, 0.0, 2.0]]), np.zeros((1, 3)), np.zeros((1, 3))
    want = np.array([[0.0, 0.0, -vmax]])
    beta = 0.0 if tau is None else float(np.exp(-dt / tau))
    eps = 0.0 if tau is None else tau * (1.0 - beta)
    commands, lowest = [], np.inf
    for _ in range(800):
        step = want - prev
        norm = float(np.linalg.norm(step))
        raw = prev + step * min(1.0, a * dt / max(norm, 1e-300))
        u = keep_in_area(p, raw, normals, offsets, body, np.array([r]), np.array([vmax]),
                         dt, braking, v)
        p = p + eps * v + (dt - eps) * u
        v = beta * v + (1.0 - beta) * u
        lowest = min(lowest, float(p[0, 2] - r))
        commands.append(u[0, 2])
        prev = u
    w = np.array(commands)
    assert lowest >= -1e-12
    assert np.abs(np.diff(w)).max() <= a * dt * (1 + 1e-9)
    assert w.min() <= -0.999 * vmax  # it dived at full speed
    assert abs(w[-1]) < 1e-3 and float(p[0, 2] - r) < 0.01  # at rest on the ground
    if tau is None:
        braking_steps = np.flatnonzero((np.diff(w) > 1e-12) & (w[1:] < -1e-9))
        assert braking_steps.size > 50
        np.testing.assert_allclose(np.diff(w)[braking_steps[:-1]], share * a * dt,
                                   rtol=1e-9)


def test_the_braking_guard_keeps_a_sliding_unit_in_its_rate_ball() -> None:
    """A unit dives onto the ground while its command swings sideways at the full rate
    (+-0.8 m/s in x, flipping every 0.3 s): where the floor lifts it, the offset from
    the previous command across the normal is shortened, so every command stays within
    a_max dt of the last (without the rate ball: sqrt(1 + share^2) a_max dt), and no body
    goes below the ground."""
    dt, a, vmax, r, share = 0.01, 2.0, 1.5, 0.1, 0.5
    plant = PlantModel("single_integrator", dt, np.array([a]), np.array([vmax]))
    braking = AreaBraking(plant, True, share, 5.0)
    normals, offsets, body = np.array([[0.0, 0.0, 1.0]]), np.array([0.0]), np.array([True])

    def fly(with_ball: bool) -> tuple[float, float]:
        p, prev, worst, lowest = np.array([[0.0, 0.0, 1.0]]), np.zeros((1, 3)), 0.0, np.inf
        for k in range(600):
            want = np.array([[0.8 if (k // 30) % 2 == 0 else -0.8, 0.0, -1.2]])
            step = want - prev
            raw = prev + step * min(1.0, a * dt / float(np.linalg.norm(step)))
            ball = (prev, np.array([a * dt])) if with_ball else None
            u = keep_in_area(p, raw, normals, offsets, body, np.array([r]),
                             np.array([vmax]), dt, braking, prev, ball)
            worst = max(worst, float(np.linalg.norm(u - prev)) / (a * dt))
            p = p + dt * u
            lowest = min(lowest, float(p[0, 2] - r))
            prev = u
        return worst, lowest

    worst, lowest = fly(True)
    assert worst <= 1.0 + 1e-9 and lowest >= -1e-12
    unbounded, _ = fly(False)
    assert unbounded > 1.05  # the case is one the ball acts in


def test_the_braking_floor_is_continuous_across_the_plane() -> None:
    """On a first-order plant the floor at a fixed approach speed does not fall as the
    gap goes from just above the plane to just below (before, a gap of -0.1 mm asked
    0.0005 m/s where +1 mm asked 3.8 m/s: the guard let go as the lag carried the body
    through); it is non-increasing in the gap over +-1 cm."""
    plant = PlantModel("first_order", 0.01, np.array([2.0]), np.array([1.0]),
                       np.array([0.05]))
    braking = AreaBraking(plant, True, 0.5, 5.0)
    gaps = np.linspace(-0.01, 0.01, 401)[:, None, None]  # (k, n = 1, w = 1)
    falling = np.broadcast_to(np.array([0.0, 0.0, -0.5]), (401, 1, 3))
    floor = braking.floor(gaps, falling, np.array([[0.0, 0.0, 1.0]]))[:, 0, 0]
    assert (np.diff(floor) <= 1e-12).all()
    assert floor[gaps[:, 0, 0] < 0].min() >= floor[200]  # below: at least the floor at 0


def test_the_braking_guard_batches_alike(rng: np.random.Generator) -> None:
    """The floor on a batch ``(B, n, 3)`` with per-swarm a_max, brake share and gamma
    equals each swarm's floor alone."""
    B, n, dt = 3, 5, 0.01
    normals = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    P = rng.uniform([-0.2, -1, -0.05], [1, 1, 1.0], size=(B, n, 3))
    V = rng.uniform(-1.0, 1.0, (B, n, 3))
    acc, vmax = rng.uniform(1.0, 3.0, (B, n)), rng.uniform(0.5, 2.0, (B, n))
    share, gamma = np.array([0.3, 0.5, 1.0]), np.array([2.0, 5.0, 9.0])
    offsets = np.zeros((B, 1, 2))
    batch = AreaBraking(PlantModel("single_integrator", dt, acc, vmax), True,
                        share[:, None], gamma[:, None, None])
    out = keep_in_area(P, V, normals, offsets, np.array([True, False]), np.full((B, n), 0.1),
                       vmax, dt, batch, V)
    for b in range(B):
        one = AreaBraking(PlantModel("single_integrator", dt, acc[b], vmax[b]), True,
                          float(share[b]), float(gamma[b]))
        alone = keep_in_area(P[b], V[b], normals, np.zeros(2), np.array([True, False]),
                             np.full(n, 0.1), vmax[b], dt, one, V[b])
        np.testing.assert_array_equal(out[b], alone)
    assert not np.array_equal(out, V)  # the guard acted


# -- a fresh controller starts from rest ------------------------------------------------

@pytest.mark.parametrize("backend", ["pinv", "qp"])
def test_a_fresh_controller_respects_the_acceleration_limit(
        backend: str, example: Callable[[str], cq.Scenario]) -> None:
    sc = example("example_3a")
    ctrl = cq.Controller(sc, backend=backend)
    first = ctrl.step(sc.initial_positions, 0.0)
    assert (np.linalg.norm(first, axis=1) <= sc.max_acceleration * sc.dt * (1 + 1e-9)).all()
    assert np.linalg.norm(first, axis=1).max() > 0.5 * sc.max_acceleration[0] * sc.dt
    ctrl.reset(np.full((sc.n_units, 3), 0.3))  # measured velocities of a running swarm
    nxt = ctrl.step(sc.initial_positions, 0.0)
    assert (np.linalg.norm(nxt - 0.3, axis=1) <= sc.max_acceleration * sc.dt * (1 + 1e-9)).all()
    with pytest.raises(cq.CapswarmError, match="velocity"):
        ctrl.reset(np.zeros((sc.n_units + 1, 3)))


# -- outcome ---------------------------------------------------------------------------

def test_outcome_counts_every_unit(example: Callable[[str], cq.Scenario]) -> None:
    """A unit that flew far away and one that hides behind the cylinder while serving:
    the figures name them; a settled copy has none."""
    sc = example("example_3a")
    res = cq.simulate(sc, backend="pinv", duration=0.5)
    o = outcome(res, sc)
    assert o.below_ground == 0.0 and o.outside_fence == 0.0
    np.testing.assert_allclose(o.flown, np.linalg.norm(np.diff(res.positions, axis=0),
                                                       axis=2).sum(axis=0))
    moved = dataclasses.replace(res, positions=res.positions.copy(),
                                velocities=res.velocities.copy())
    moved.positions[-1, 0] = [80.0, 0.0, 1.0]
    moved.velocities[-1, 2] = [0.5, 0.0, 0.0]
    moved.positions[-1, 1, 2] = -0.5
    o = outcome(moved, sc)
    assert 2 in o.moving and o.final_farthest > 75.0
    assert o.below_ground == pytest.approx(0.5 + sc.radius[1])
    # unit 3 right behind the cylinder from objective 1, close enough to hold coverage
    # under the paper's (not occluded) coverage
    paper = sc.replace(controller=dataclasses.replace(sc.controller, law="paper"))
    hidden = dataclasses.replace(res, positions=res.positions.copy())
    o1 = sc.objective_positions[1]
    axis = np.array([3.0, 2.0, o1[2]]) - o1
    hidden.positions[-1, 3] = o1 + axis * (1.0 + 1.0 / np.linalg.norm(axis[:2]))
    o = outcome(hidden, paper)
    assert [3, 1] in o.blind.tolist()
    assert not line_of_sight(hidden.positions[-1], sc.objective_positions,
                             sc.obstacles)[3, 1]
    # the summary names the blind pair and the share it counts from
    line = [ln for ln in format_summary(summarize(hidden, paper)).splitlines()
            if ln.startswith("line of sight at the end")][0]
    assert f"serving pair(s) blind, holding >= {100 * o.serving_share:g} % of a row" in line
    assert "unit 3 -> objective 1" in line
    free = example("example_1")  # no obstacle: every unit sees every objective
    summary = format_summary(summarize(cq.simulate(free, "pinv", duration=0.1), free))
    assert "yes (every unit holding >= 1 % of a row sees its objective)" in summary


# -- the geodesic sight escape ------------------------------------------------------

def _blind_unit(obstacles: list[dict[str, object]], start: list[float],
                desired: float = 0.5) -> cq.Scenario:
    """One unit that the one objective at the origin needs (it holds all of V; V = V_d
    at 4.6 m), starting where an obstacle hides the objective, and a ground below."""
    doc = {
        "sim": {"dt": 0.01, "duration": 60.0},
        "controller": {"K": 0.5},
        "capability": {"G": 1.0, "A": 0.3, "k": 1.0},
        "defaults": {"radius": 0.15, "max_speed": 1.0},
        "units": [{"position": start}],
        "objectives": [{"position": [0.0, 0.0, 1.0], "desired": desired}],
        "obstacles": obstacles,
    }
    return cq.scenario_from_dict(doc)


def _ends_in_sight(sc: cq.Scenario, backend: str) -> None:
    assert not line_of_sight(sc.initial_positions, sc.objective_positions, sc.obstacles)[0, 0]
    res = cq.simulate(sc, backend, duration=60.0)
    end = res.positions[-1]
    assert line_of_sight(end, sc.objective_positions, sc.obstacles)[0, 0], end
    assert np.linalg.norm(res.velocities[-1]) <= 0.02
    V, Vd, _ = res.task_series()
    assert abs(V[-1, 0] - Vd[-1, 0]) <= 1e-3
    d, _ = sc.obstacles.surface_distance(res.positions.reshape(-1, 3))
    assert d.min() > sc.radius[0]  # never through the obstacle


@pytest.mark.parametrize("backend", ["pinv", "qp"])
def test_a_blind_unit_behind_a_box_reaches_sight_and_stops(backend: str) -> None:
    box = {"type": "box", "center": [3.0, 0.0, 5.0], "size": [1.0, 3.0, 10.0]}
    _ends_in_sight(_blind_unit([box], [5.0, 0.2, 1.0]), backend)


@pytest.mark.parametrize("backend", ["pinv", "qp"])
def test_a_blind_unit_in_an_l_shaped_courtyard_finds_the_way_out(backend: str) -> None:
    """Walls east and north of the unit, the objective west of the east wall: the only
    lit points are past the wall's south end, 4 m away; pushing north or around the
    objective at a constant distance runs into the corner."""
    east = {"type": "box", "center": [1.5, 0.5, 5.0], "size": [0.4, 7.0, 10.0]}
    north = {"type": "box", "center": [3.5, 3.8, 5.0], "size": [4.4, 0.4, 10.0]}
    _ends_in_sight(_blind_unit([east, north], [3.0, 2.5, 1.0]), backend)


def test_the_sight_distance_is_the_path_distance_to_the_lit_set() -> None:
    """phi against closed forms behind one vertical cylinder: where the straight way to
    the widened shadow's edge is clear, the path distance is the distance to the edge
    line, to within the 26-neighbour graph's metric (at most 8.3 % long: the planar
    8-neighbour bound 1 / cos(pi / 8) + ... , cos(22.5) + (sqrt 2 - 1) sin(22.5) = 1.082)
    and one cell of the lit set's boundary; lit points are at 0; and the escape points
    down phi."""
    cyl = {"type": "cylinder", "center": [3.0, 0.0], "radius": 0.5}
    sc = _blind_unit([cyl], [6.0, 0.0, 1.0])
    ctrl = cq.Controller(sc, backend="pinv")
    los = [f for f in ctrl.builder.fields if f.name == "line_of_sight"][0]
    pool = los.sight
    assert pool is not None
    sh = resolved_shadows(sc.shadows, sc.controller)
    beta = np.arcsin(0.5 / 3.0) + sh.widening  # the widened half-angle
    r = np.linspace(4.0, 7.0, 7)
    a = np.linspace(-0.6, 0.6, 9) * beta
    R, A = np.meshgrid(r, a)
    P = np.stack([R.ravel() * np.cos(A.ravel()), R.ravel() * np.sin(A.ravel()),
                  np.full(R.size, 1.0)], axis=1)
    pool.escape(P[None, :1], None, np.ones((1, 1)))  # builds the served set's grid
    entry = np.zeros(P.shape[0], dtype=np.intp)
    phi, grad = pool._lookup(entry, np.zeros(P.shape[0], dtype=np.intp), P)
    edge = R.ravel() * np.sin(beta - np.abs(A.ravel()))  # to the nearer edge line
    h = float(pool.h[0].max())
    assert np.all(phi >= edge - 2 * h) and np.all(phi <= 1.083 * edge + 2 * h)
    assert np.all(edge > h) and np.all(phi > 0.0)  # every point is inside the shadow
    lit = np.array([[4.0, 2.8, 1.0], [-2.0, 1.0, 1.0], [5.0, -2.8, 2.0]])  # in the grid
    assert np.all(pool._lookup(np.zeros(3, np.intp), np.zeros(3, np.intp), lit)[0] == 0.0)
    # beyond the grid: phi at the box plus the way back to it, the escape pointing back
    far = np.array([[pool.lo[0, 0] + (pool.dims[0, 0] - 1) * pool.h[0, 0] + 5.0, 0.5, 1.0]])
    phi_far, grad_far = pool._lookup(np.zeros(1, np.intp), np.zeros(1, np.intp), far)
    assert phi_far[0] >= 5.0 - 1e-9 and grad_far[0, 0] == 1.0
    u = pool.escape(P[None], None, np.ones((1, P.shape[0])))[0]
    assert np.all(np.einsum("ka,ka->k", u, grad) < 0)  # downhill
    side = np.sign(A.ravel())
    assert np.all(u[side != 0, 1] * side[side != 0] > 0)  # toward the nearer edge


class _Masks:
    """Masks of a 5 x 5 x 5 grid for SightPool: every cell FREE, objective 0 lit on
    x >= 3 at every level, objective 1 lit on x <= 1 at level 0 and on x <= 3 at level
    1 (its narrower shadow); counts the lit masks asked for."""

    levels = 2

    def __init__(self) -> None:
        self.asked: list[int] = []

    def kind(self, points: np.ndarray) -> np.ndarray:
        return np.zeros(points.shape[0], dtype=np.int8)

    def lit(self, points: np.ndarray, level: int) -> np.ndarray:
        self.asked.append(level)
        x = points[:, 0]
        return np.stack([x >= 3.0 - 1e-9, x <= (1.0 if level == 0 else 3.0) + 1e-9], axis=1)


def test_the_sight_distance_narrows_the_shadows_only_when_no_cell_sees_all() -> None:
    """Served {0, 1}: at the widening no cell is lit for both, so phi leads to the cells
    lit for both at the narrower level (the plane x = 3, phi = |x - 3| along x); served
    {0} alone: phi is the distance to x >= 3 at the widening, and the narrower mask is
    never evaluated."""
    from capswarm_qp.geometry.sight import SightPool

    axis = np.arange(5.0)
    P = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    for served, want_levels in (([True, False], [0]), ([True, True], [0, 1])):
        masks = _Masks()
        pool = SightPool([(np.zeros(3), np.full(3, 4.0))], [masks], 2, cells=64)
        assert pool.dims[0].tolist() == [5, 5, 5]
        entry = pool._entries(np.zeros(1, np.intp), np.array([served]))
        phi, _ = pool._lookup(np.repeat(entry, P.shape[0]), np.zeros(P.shape[0], np.intp), P)
        want = np.abs(P[:, 0] - 3.0) if all(served) else np.maximum(3.0 - P[:, 0], 0.0)
        np.testing.assert_allclose(phi, want, atol=1e-12)
        assert masks.asked == want_levels


def test_the_narrowed_sight_target_sees_every_served_objective() -> None:
    """random_scenario seed 7 (8 units, 3 objectives, 6 cylinders): no free cell lies
    outside every shadow widened by 0.1 rad, so the sight distance of a unit serving all
    three leads to the cells outside the shadows widened by 0.05 rad; each of those
    targets (phi = 0) sees all three past the real cylinders by the segment test."""
    from capswarm_qp.geometry import sight

    cylinders = int(np.random.default_rng(7).integers(3, 7))
    sc = cq.random_scenario(8, 3, cylinders, seed=7)
    ctrl = cq.Controller(sc, backend="pinv")
    pool = [f for f in ctrl.builder.fields if f.name == "line_of_sight"][0].sight
    assert pool is not None
    sw = pool._masks(0)
    free = sw.kind == sight.FREE
    assert not (free & pool._lit(0, 0).all(axis=1)).any()  # none at the widening
    served = np.ones((1, 3), dtype=bool)
    entry = pool._entries(np.zeros(1, np.intp), served)
    phi = pool.grids[int(entry[0])]
    target = free & (phi == 0.0)
    assert 0 < target.sum() < free.sum() // 20
    assert sorted(sw.lit) == [0, 1]
    pts = sw.points()[target]
    assert line_of_sight(pts, sc.objective_positions, sc.obstacles).all()


def test_the_sight_look_up_interpolates_phi_and_its_central_differences() -> None:
    """phi and its gradient at points inside the grid, against the definition written out
    point by point: trilinear weights of a cell's 8 corners, at each corner phi and its
    central differences (one-sided on the grid's border)."""
    cyl = {"type": "cylinder", "center": [3.0, 0.0], "radius": 0.5}
    sc = _blind_unit([cyl], [6.0, 0.0, 1.0])
    ctrl = cq.Controller(sc, backend="pinv")
    pool = [f for f in ctrl.builder.fields if f.name == "line_of_sight"][0].sight
    assert pool is not None
    pool.escape(sc.initial_positions[None], None, np.ones((1, 1)))  # builds the grid
    dims, lo, h = pool.dims[0], pool.lo[0], pool.h[0]
    grid = pool.grids[0].reshape(tuple(int(d) for d in dims))
    rng = np.random.default_rng(7)
    x = rng.uniform(0.0, 1.0, size=(40, 3)) * (dims - 1)
    # corners and faces of the grid (just inside: P = lo + x h rounds)
    x[:4] = np.array([[0, 0, 0], dims - 1, [0.5, dims[1] - 1, 0.0],
                      [dims[0] - 1.5, 0.25, 1.0]]) * (1 - 1e-12) + 1e-12
    P = lo + x * h
    phi, grad = pool._lookup(np.zeros(len(P), np.intp), np.zeros(len(P), np.intp), P)
    for k, xk in enumerate(x):
        i0 = np.minimum(np.floor(xk).astype(int), dims - 2)
        t = xk - i0
        want_phi, want_grad = 0.0, np.zeros(3)
        for o in np.ndindex(2, 2, 2):
            c = i0 + np.array(o)
            w = float(np.prod([t[a] if o[a] else 1.0 - t[a] for a in range(3)]))
            want_phi += w * grid[tuple(c)]
            for a in range(3):
                up, dn = c.copy(), c.copy()
                up[a], dn[a] = min(c[a] + 1, dims[a] - 1), max(c[a] - 1, 0)
                want_grad[a] += w * (grid[tuple(up)] - grid[tuple(dn)]) / (
                    (up[a] - dn[a]) * h[a])
        assert phi[k] == pytest.approx(want_phi, abs=1e-12)
        np.testing.assert_allclose(grad[k], want_grad, rtol=1e-12, atol=1e-12)
    assert np.abs(grad).max() > 0.1  # the points see the slope of phi, not a flat grid


@pytest.mark.parametrize("law", ["smooth", "paper"])
def test_the_obstacle_repulsion_range(law: str) -> None:
    """The smooth law shortens the obstacle repulsion per unit to r_i + d_safe + reach
    (0.1 m unless set), never past obstacle_rho; the paper's law keeps obstacle_rho."""
    from capswarm_qp.settings import obstacle_range

    sc = cq.random_scenario(4, 1, 2, seed=3)
    ctl = dataclasses.replace(sc.controller, law=law)
    got = obstacle_range(ctl, sc.radius, sc.safety.d_safe)
    if law == "paper":
        assert got == ctl.obstacle_rho
    else:
        np.testing.assert_array_equal(np.asarray(got)[:, 0], np.minimum(
            ctl.obstacle_rho, sc.radius + sc.safety.d_safe + 0.1))
    wide = dataclasses.replace(ctl, obstacle_reach=5.0)
    assert np.all(np.asarray(obstacle_range(wide, sc.radius, sc.safety.d_safe))
                  == ctl.obstacle_rho)
    # a unit 0.3 m from an obstacle's surface: repelled only under the paper's law
    d = np.array([[0.3]])
    normal = np.array([[[1.0, 0.0, 0.0]]])
    from capswarm_qp.step.fields.repulsion import surface_repulsion

    v = surface_repulsion(d, normal, np.asarray(obstacle_range(ctl, sc.radius[:1],
                                                                sc.safety.d_safe)))
    assert (np.linalg.norm(v) > 0) == (law == "paper")
