"""The smooth law: rate limits (closed-form projection onto two balls, dual Newton, every
solver), repulsion that cannot overshoot in one step, continuous shadow field, and the
smoothness of closed-loop commands (formulations/smooth_commands.md)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from cases import law_excess

import capswarm_qp as cq
from capswarm_qp.backends.balls import (
    CIRCLE,
    INSIDE,
    RATE,
    SPEED,
    VelocitySets,
    flat_sets,
    project,
    subsets,
)
from capswarm_qp.backends.pinv import solve_pinv
from capswarm_qp.settings import ShadowSettings
from capswarm_qp.sim.smoothness import smoothness
from capswarm_qp.step.context import ONE_STEP_ETA
from capswarm_qp.step.fields.repulsion import repulsion_magnitude
from capswarm_qp.testing import Family


def two_ball_dykstra(y: np.ndarray, r: float, c: np.ndarray, s: float,
                     iters: int = 200000) -> np.ndarray:
    """Projection of one point onto {|x| <= r} n {|x - c| <= s} (Dykstra; independent)."""
    x, p, q = y.copy(), np.zeros(3), np.zeros(3)
    for _ in range(iters):
        z = x + p
        a = z * min(1.0, r / max(np.linalg.norm(z), 1e-300))
        p = z - a
        w = a + q - c
        b = c + w * min(1.0, s / max(np.linalg.norm(w), 1e-300))
        q = a + q - b
        if np.abs(b - x).max() < 1e-15:
            return b
        x = b
    return x


def random_sets(rng: np.random.Generator, n: int) -> tuple[np.ndarray, VelocitySets]:
    r = rng.uniform(0.2, 1.5, n)
    c = rng.normal(size=(n, 3))
    c *= (rng.uniform(0.0, 1.0, n) * r / np.linalg.norm(c, axis=1))[:, None]  # inside B
    s = rng.uniform(0.01, 1.0, n)
    y = rng.normal(size=(n, 3)) * rng.uniform(0.1, 3.0, n)[:, None]
    return y, VelocitySets(r, c, s)


def test_two_ball_projection_equals_dykstra(rng: np.random.Generator) -> None:
    y, sets = random_sets(rng, 300)
    proj = project(y, sets)
    assert sets.center is not None and sets.rate is not None
    for i in range(300):
        ref = two_ball_dykstra(y[i], sets.radius[i], sets.center[i], sets.rate[i])
        assert np.abs(proj.x[i] - ref).max() <= 1e-8, (i, proj.case[i])
    assert sets.excess(proj.x) <= 1e-12
    # every case occurs in the sample
    assert set(np.unique(proj.case)) == {INSIDE, SPEED, RATE, CIRCLE}


def test_two_ball_jacobian_equals_finite_differences(rng: np.random.Generator) -> None:
    y, sets = random_sets(rng, 400)
    proj = project(y, sets, jacobian=True)
    h, checked = 1e-7, 0
    for i in range(400):
        one = VelocitySets(sets.radius[i:i + 1], sets.center[i:i + 1], sets.rate[i:i + 1])
        fd = np.zeros((3, 3))
        same_case = True
        for a in range(3):
            e = np.zeros((1, 3))
            e[0, a] = h
            pp, pm = project(y[i:i + 1] + e, one), project(y[i:i + 1] - e, one)
            same_case &= bool(pp.case[0] == pm.case[0] == proj.case[i])
            fd[:, a] = (pp.x[0] - pm.x[0]) / (2 * h)
        if not same_case:  # at a boundary between cases the projection is not smooth
            continue
        D = proj.k[i] * (np.eye(3) - np.outer(proj.a[i], proj.a[i])
                         - np.outer(proj.b[i], proj.b[i]))
        np.testing.assert_allclose(D, fd, atol=1e-6)
        checked += 1
    assert checked > 350


def test_subsets_of_batched_sets_project_like_fresh_sets(rng: np.random.Generator) -> None:
    """The sets that subsets/flat_sets take from a batch (views and gathers, in any order
    of the two) give what sets built afresh from the same rows give, bit for bit, and so
    does any memory layout of y and of the centres (the projection's circle cache, which
    these once handed on, is gone with the numpy closed form)."""
    B, n = 60, 5
    y, flat = random_sets(rng, B * n)
    assert flat.center is not None and flat.rate is not None
    batch = VelocitySets(flat.radius.reshape(B, n), flat.center.reshape(B, n, 3),
                         flat.rate.reshape(B, n))

    def fresh(rows: np.ndarray) -> tuple[np.ndarray, VelocitySets]:
        units = (rows[:, None] * n + np.arange(n)).reshape(-1)
        assert flat.center is not None and flat.rate is not None
        return y[units], VelocitySets(flat.radius[units].copy(), flat.center[units].copy(),
                                      flat.rate[units].copy())

    def assert_same(a: object, b: object) -> None:
        for f in ("x", "case", "k", "a", "b"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)

    rows = rng.permutation(B)[:40]
    sub_before = subsets(batch, rows)  # taken before flat_sets(batch)
    assert_same(project(y, flat_sets(batch), jacobian=True), project(y, flat, jacobian=True))
    sub = subsets(batch, rows)  # taken after
    inner = rng.permutation(40)[:25]
    for sets, which in ((sub_before, rows), (sub, rows), (subsets(sub, inner), rows[inner])):
        yy, ref = fresh(which)
        assert_same(project(yy, flat_sets(sets), jacobian=True), project(yy, ref, jacobian=True))
        assert set(np.unique(project(yy, ref).case)) == {INSIDE, SPEED, RATE, CIRCLE}
    yf = np.asfortranarray(y)
    cf = VelocitySets(flat.radius, np.asfortranarray(flat.center), flat.rate)
    assert_same(project(yf, cf, jacobian=True), project(y, flat, jacobian=True))


def test_dual_newton_with_rate_balls_equals_clarabel(binding_family: Family,
                                                      rng: np.random.Generator) -> None:
    """Rate balls that hold a point x1 meeting the task within the speed balls but not
    the answer without them, x0 (x1 halfway between x0 and the least-norm solution of the
    task when that lies in the speed balls; each ball centred near x1 with half its
    distance to x0 as radius), so that the dual Newton
    method solves the problem itself (stage 2) with binding rate balls, and is compared
    with Clarabel on every problem."""
    worst, compared, binding = 0.0, 0, 0
    opts = {"closed_form_shortcut": False, "distance_constraints": False}
    for sc, shared in binding_family[:40]:
        x0 = cq.Controller(sc, "qp", solver="dual-newton", **opts).solve(shared).qdot
        J = shared.J
        xc = (J.T @ np.linalg.solve(J @ J.T, shared.task)).reshape(-1, 3)  # J xc = task
        if np.any(np.linalg.norm(xc, axis=1) > shared.max_speed):
            continue  # x1 below would leave a speed ball
        x1 = 0.5 * (x0 + xc)  # meets the task inside every speed ball (convexity)
        gap = np.linalg.norm(x1 - x0, axis=1)
        radius = np.maximum(0.5 * gap, 1e-3 * shared.max_speed)
        away = rng.normal(size=(shared.n, 3))
        away *= (0.2 * radius / np.linalg.norm(away, axis=1))[:, None]
        prob = dataclasses.replace(shared, rate=(x1 + away, radius))
        dn = cq.Controller(sc, "qp", solver="dual-newton", **opts).solve(prob)
        cl = cq.Controller(sc, "qp", solver="clarabel", tolerance=1e-11, **opts).solve(prob)
        assert cl.solver == "clarabel"  # the reference is the interior-point method
        assert dn.stage == cl.stage == "stage2" and dn.solver == "dual-newton"
        assert prob.sets.excess(dn.qdot) <= 1e-12
        scale = max(1.0, float(np.abs(cl.qdot).max()))
        worst = max(worst, float(np.abs(dn.qdot - cl.qdot).max()) / scale)
        # never a worse objective than the interior-point answer
        f = [float(np.sum((s.qdot - prob.u) ** 2)) for s in (dn, cl)]
        assert f[0] <= f[1] * (1 + 1e-10)
        compared += 1
        step = np.linalg.norm(dn.qdot - (x1 + away), axis=1)
        binding += int(np.any(step >= radius * (1 - 1e-6)))
    assert compared >= 20 and binding >= 0.5 * compared  # rate balls bind in most
    assert worst <= 1e-5


def test_pinv_commands_stay_in_both_balls(binding_family: Family,
                                          rng: np.random.Generator) -> None:
    for sc, shared in binding_family[:60]:
        prob = dataclasses.replace(shared, rate=(
            np.zeros((shared.n, 3)), shared.max_speed * rng.uniform(0.05, 1.0, shared.n)))
        sol = solve_pinv(prob, sc.controller)
        assert prob.sets.excess(sol.qdot) <= 1e-12


@pytest.mark.parametrize(("backend", "opts"), [
    ("pinv", {}), ("qp", {"solver": "dual-newton"}), ("qp", {"solver": "clarabel"}),
    ("qp", {"solver": "osqp"}), ("qp", {"solver": "dual-newton", "formulation": "weighted"}),
])
def test_closed_loop_commands_respect_the_rate_limit(backend: str,
                                                     opts: dict[str, object]) -> None:
    sc = cq.random_scenario(20, 4, 2, seed=0)
    res = cq.simulate(sc, backend, duration=3.0, **opts)
    a_max = sc.max_acceleration
    v = np.concatenate([np.zeros((1, sc.n_units, 3)), res.velocities])  # from rest
    acc = np.linalg.norm(np.diff(v, axis=0), axis=2) / sc.dt
    assert np.all(acc <= a_max[None, :] * (1 + 1e-9) + 1e-12)
    assert np.all(np.linalg.norm(res.velocities, axis=2) <= sc.max_speed * (1 + 1e-9))
    assert law_excess(res) <= 1e-6 * sc.max_speed.max()  # the law's sets, not the clip
    # the limit is reached (it binds), so the test is not vacuous
    assert acc.max() >= 0.99 * a_max.max()


def test_repulsion_cannot_overshoot_in_one_step() -> None:
    """Two units pressed together by a push p: with the smooth law's cap the distance map
    d -> d + 2 dt (K F(d) - p) is monotone in d (no sign alternation) for any p."""
    dt, K, rho = 0.01, 1000.0, 0.5
    slope = ONE_STEP_ETA / (2.0 * dt * K)
    d = np.linspace(0.05, 0.55, 200001)
    capped = K * repulsion_magnitude(d, rho, slope)
    paper = K * repulsion_magnitude(d, rho)
    derivative = np.gradient(d + 2 * dt * capped, d)
    assert derivative.min() >= -1e-6
    assert np.gradient(d + 2 * dt * paper, d).min() < -1.0  # the paper's field overshoots
    assert np.all(capped <= paper + 1e-12) and capped[d < rho].min() >= 0.0


@pytest.mark.parametrize("blend", [0.0, 0.05])
def test_shadow_field_is_continuous_under_the_smooth_law(blend: float) -> None:
    cyl = cq.geometry.VerticalCylinders(np.array([[0.0, 0.0]]), np.array([0.5]))
    model = cyl.shadow_model(np.array([[-3.0, 0.0, 1.0]]),
                             ShadowSettings(widening=0.1, offset=0.05, blend=blend))
    # a line through the shadow's front face and across its split direction alpha_o
    s = np.linspace(0.0, 1.0, 20001)
    line = np.column_stack([-1.2 + 2.4 * s, 0.9 - 1.8 * s, np.ones_like(s)])
    v, mask = model.field(line)
    assert mask.any() and not mask.all()
    jump = float(np.linalg.norm(np.diff(v, axis=0), axis=1).max())
    if blend > 0:
        assert jump < 1e-3  # continuous: steps of 1.3e-4 m change v by little
    else:
        assert jump > 1e-3  # the paper's field jumps at the front and at alpha_o


def test_smoothness_metric_on_known_histories() -> None:
    t = np.arange(100)
    flip = np.zeros((100, 2, 3))
    flip[:, 0, 0] = np.where(t % 2 == 0, 1.0, -1.0)  # one component flipping every step
    s = smoothness(flip, 0.01)
    assert s.sign_changes == pytest.approx(1.0)  # the only nonzero component flips
    assert s.accel_max == pytest.approx(200.0) and s.jerk_max == pytest.approx(4e4)
    ramp = np.zeros((100, 1, 3))
    ramp[:, 0, 1] = 0.01 * t
    s = smoothness(ramp, 0.01)
    assert s.sign_changes == 0.0 and s.accel_max == pytest.approx(1.0)
    assert s.jerk_max == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("backend", ["pinv", "qp"])
def test_twenty_units_do_not_chatter(backend: str) -> None:
    sc = cq.random_scenario(20, 4, 2, seed=0)
    opts = {"solver": "dual-newton"} if backend == "qp" else {}
    smooth = smoothness(cq.simulate(sc, backend, duration=20.0, **opts).velocities, sc.dt)
    paper = smoothness(cq.simulate(sc, backend, duration=20.0, law="paper",
                                   **opts).velocities, sc.dt)
    assert smooth.sign_changes < 0.005 and smooth.accel_max <= 2.0 * (1 + 1e-9)
    assert paper.sign_changes > 0.05 and paper.accel_p99 > 40.0  # the table
