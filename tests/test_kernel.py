"""The compiled dual Newton kernel (capswarm_qp/backends/qp/dual_newton/kernel.py): its
ball projection against the vectorised one of capswarm_qp/backends/balls.py (written
independently, case by case), the independence of a swarm's answer from its batch, and
the deadline."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest

from capswarm_qp.backends.balls import CIRCLE, INSIDE, RATE, SPEED, VelocitySets, project
from capswarm_qp.backends.qp.dual_newton import kernel
from capswarm_qp.backends.qp.dual_newton.batch import solve_dual_newton_batch


def units(rng: np.random.Generator, n: int) -> tuple[np.ndarray, VelocitySets]:
    """Random points and rate-limited sets, with the degenerate units mixed in: y on the
    circle's axis, y at the rate ball's centre, a centre at the origin, balls that do
    not meet, points on the spheres."""
    y = rng.normal(size=(n, 3)) * rng.choice([0.1, 1.0, 3.0, 30.0], (n, 1))
    r = rng.uniform(0.3, 2.0, n)
    c = rng.normal(size=(n, 3)) * rng.uniform(0.0, 1.5, (n, 1))
    s = rng.uniform(0.02, 1.0, n)
    q = n // 8
    y[:q] = c[:q] * rng.uniform(-3.0, 3.0, (q, 1))  # on the axis e = c / |c|
    y[q:2 * q] = c[q:2 * q]  # at the rate ball's centre
    c[2 * q:3 * q] = 0.0  # the rate ball around the origin
    c[3 * q:4 * q] *= (r[3 * q:4 * q] + s[3 * q:4 * q] + 0.5)[:, None] / np.maximum(
        np.linalg.norm(c[3 * q:4 * q], axis=1), 1e-9)[:, None]  # balls apart
    y[4 * q:5 * q] *= (r[4 * q:5 * q] / np.linalg.norm(y[4 * q:5 * q], axis=1))[:, None]
    return y, VelocitySets(r, c, s)


@pytest.mark.parametrize("rate", [False, True])
def test_projection_equals_the_vectorised_one(rate: bool) -> None:
    rng = np.random.default_rng(5)
    y, sets = units(rng, 4000)
    if not rate:
        sets = VelocitySets(sets.radius)
    ref = project(y, sets, jacobian=True)
    n = y.shape[0]
    x, k, a, b = (np.empty((n, 3)), np.empty(n), np.empty((n, 3)), np.empty((n, 3)))
    case = np.empty(n, dtype=np.int8)
    c = sets.center if rate else np.zeros((n, 3))
    s = sets.rate if rate else np.zeros(n)
    kernel._project(y, sets.radius, c, s, rate, x, k, a, b, case)
    seen = set(np.unique(case).tolist())
    assert seen == ({INSIDE, SPEED, RATE, CIRCLE} if rate else {INSIDE, SPEED})
    # the same case, except for ties: a unit on its speed sphere to the last bit (the sums
    # of squares round in another order), where the two cases give the same x
    tie = case != ref.case
    ny = np.linalg.norm(y, axis=1)
    assert tie.sum() <= 0.01 * n
    assert np.all(np.abs(ny[tie] / sets.radius[tie] - 1.0) <= 4e-16)
    np.testing.assert_allclose(x, ref.x, rtol=0, atol=1e-13)
    same = ~tie
    for mine, theirs in ((k, ref.k), (a, ref.a), (b, ref.b)):
        np.testing.assert_allclose(mine[same], theirs[same], rtol=0, atol=1e-13)


def problems(B: int, seed: int) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    n, m = 5, 3
    J = rng.normal(size=(B, m, 3 * n))
    u = rng.normal(size=(B, n, 3))
    task = (J @ u.reshape(B, -1, 1))[..., 0] * rng.uniform(0.3, 3.0, (B, 1))
    sets = VelocitySets(rng.uniform(0.5, 2.0, (B, n)), rng.normal(size=(B, n, 3)) * 0.7,
                        rng.uniform(0.05, 0.5, (B, n)))
    return {"J": J, "task": task, "u": u, "sets": sets,
            "penalised": rng.random(B) < 0.5, "max_iter": rng.choice([3, 60], B)}


def test_a_swarm_gets_the_same_bits_alone_and_in_any_batch() -> None:
    p = problems(64, 2)
    full = solve_dual_newton_batch(p["J"], p["task"], p["u"], p["sets"],
                                   metric_weight=1e4, penalised=p["penalised"],
                                   max_iter=p["max_iter"])
    assert full.converged.any() and (~full.converged).any()  # caps bind on some
    order = np.random.default_rng(0).permutation(64)[:20]
    for i in order:
        sets = p["sets"]
        one = VelocitySets(sets.radius[i:i + 1], sets.center[i:i + 1],
                           sets.rate[i:i + 1])
        alone = solve_dual_newton_batch(
            p["J"][i:i + 1], p["task"][i:i + 1], p["u"][i:i + 1], one,
            metric_weight=1e4, penalised=p["penalised"][i:i + 1],
            max_iter=p["max_iter"][i:i + 1])
        for field in ("x", "lam", "iterations", "converged", "infeasible", "evaluations"):
            np.testing.assert_array_equal(getattr(alone, field)[0], getattr(full, field)[i])


def test_deadline_stops_every_swarm_between_newton_steps() -> None:
    p = problems(32, 3)
    args = (p["J"], p["task"], p["u"], p["sets"])
    free = solve_dual_newton_batch(*args)
    assert free.iterations.max() >= 2
    past = solve_dual_newton_batch(*args, deadline=time.perf_counter() - 1.0)
    np.testing.assert_array_equal(past.iterations, 0)
    assert not past.converged.any()
    far = solve_dual_newton_batch(*args, deadline=time.perf_counter() + 60.0)
    for field in ("x", "lam", "iterations", "converged", "infeasible"):
        np.testing.assert_array_equal(getattr(far, field), getattr(free, field))


def test_one_compiled_variant_whatever_the_arguments() -> None:
    """numba compiles a variant per argument layout and read-only flag (~15 s each on
    first use): every kind of call (int or per-swarm caps, read-only or strided inputs,
    with and without rate limits, R or reg) must reach the same one."""
    p = problems(8, 4)
    J = np.asfortranarray(p["J"])
    ro = p["u"].copy()
    ro.flags.writeable = False
    cap = p["max_iter"].copy()
    cap.flags.writeable = False
    speed = VelocitySets(np.broadcast_to(1.5, (8, 5)))
    for kw in ({}, {"max_iter": cap}, {"metric_weight": 1e4, "penalised": p["penalised"]},
               {"weight": 10.0, "weighted_rows": 2}, {"metric_weight": 1e4}):
        for sets in (p["sets"], speed):
            solve_dual_newton_batch(J, p["task"][:, ::1], ro, sets, **kw)
    assert len(kernel.newton_steps.signatures) == 1
