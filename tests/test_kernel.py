"""The compiled kernels: the ball projection (capswarm_qp/backends/balls.py,
``project_units``) against its optimality conditions and its Jacobian against finite
differences; the dual Newton iteration (capswarm_qp/backends/compiled.py):
a swarm's answer independent of its batch, the deadline, one compiled variant."""

from __future__ import annotations

import time

import numpy as np
import pytest

from capswarm_qp.backends import compiled as kernel
from capswarm_qp.backends.balls import (
    CIRCLE,
    INSIDE,
    RATE,
    SPEED,
    VelocitySets,
    project,
    project_units,
)
from capswarm_qp.backends.qp.dual_newton.batch import BatchDualNewton, solve_dual_newton_batch
from capswarm_qp.testing import dual_problems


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


def _project(y: np.ndarray, sets: VelocitySets) -> tuple[np.ndarray, ...]:
    n = y.shape[0]
    x, k, a, b = (np.empty((n, 3)), np.empty(n), np.empty((n, 3)), np.empty((n, 3)))
    case = np.empty(n, dtype=np.int8)
    rate = sets.rate_limited
    c = sets.center if rate else np.zeros((1, 3))
    s = sets.rate if rate else np.zeros(1)
    project_units(y, sets.radius, c, s, rate, x, k, a, b, case)
    return x, k, a, b, case


@pytest.mark.parametrize("rate", [False, True])
def test_projection_meets_its_optimality_conditions(rate: bool) -> None:
    """x = Proj(y) onto {|x| <= r} n {|x - c| <= s} iff x is in both balls and
    y - x = mu1 x + mu2 (x - c) with mu >= 0 and mu_k = 0 where ball k is not tight (the
    KKT conditions: an optimality certificate, independent of the closed form). Where
    the balls do not meet, the rate ball is dropped (the speed clip)."""
    rng = np.random.default_rng(5)
    y, sets = units(rng, 4000)
    if not rate:
        sets = VelocitySets(sets.radius)
    x, _, _, _, case = _project(y, sets)
    np.testing.assert_array_equal(project(y, sets).x, x)  # the array interface
    r = sets.radius
    c = sets.center if rate else np.zeros_like(y)
    s = sets.rate if rate else np.full(len(y), np.inf)
    meet = np.linalg.norm(c, axis=1) <= r + s
    seen = set(np.unique(case).tolist())
    assert seen == ({INSIDE, SPEED, RATE, CIRCLE} if rate else {INSIDE, SPEED})
    apart = ~meet
    clip = y * np.minimum(1.0, r / np.linalg.norm(y, axis=1))[:, None]
    np.testing.assert_allclose(x[apart], clip[apart], rtol=0, atol=1e-14)
    nx, nw = np.linalg.norm(x, axis=1), np.linalg.norm(x - c, axis=1)
    assert np.all(nx[meet] <= r[meet] * (1 + 1e-12))
    assert np.all(nw[meet] <= s[meet] * (1 + 1e-12))
    # the multipliers by least squares on the tight constraints
    t1 = nx >= r * (1 - 1e-9)
    t2 = (nw >= s * (1 - 1e-9)) & meet
    G = np.stack([x * t1[:, None], (x - c) * t2[:, None]], axis=2)  # (n, 3, 2)
    rhs = y - x
    loose = ~np.stack([t1, t2], axis=1)  # (their columns are zero: 1 on the diagonal)
    A = np.swapaxes(G, 1, 2) @ G + loose[:, :, None] * np.eye(2)
    mu = np.linalg.solve(A, np.swapaxes(G, 1, 2) @ rhs[..., None])
    res = rhs - (G @ mu)[..., 0]
    scale = 1.0 + np.linalg.norm(y, axis=1)
    assert np.all(np.linalg.norm(res[meet], axis=1) <= 1e-9 * scale[meet])
    assert np.all(mu[meet][..., 0] >= -1e-9 * scale[meet, None])


@pytest.mark.parametrize("rate", [False, True])
def test_the_jacobian_data_is_a_scaled_projector(rate: bool) -> None:
    """k >= 0 and a, b orthonormal or zero per case (inside: none; a sphere: a alone;
    the circle: both), so that P = I - a a^T - b b^T is a projector, P P = P: the dual
    Hessian kernel writes J_i P_i J_i^T as (J_i P_i)(J_i P_i)^T."""
    rng = np.random.default_rng(9)
    y, sets = units(rng, 4000)
    if not rate:
        sets = VelocitySets(sets.radius)
    _, k, a, b, case = _project(y, sets)
    assert np.all(k >= 0.0)
    na, nb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
    inside, circle = case == INSIDE, case == CIRCLE
    np.testing.assert_array_equal(na[inside], 0.0)
    np.testing.assert_allclose(na[~inside], 1.0, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(nb[~circle], 0.0)
    np.testing.assert_allclose(nb[circle], 1.0, rtol=0, atol=1e-14)
    np.testing.assert_allclose(np.einsum("ij,ij->i", a, b), 0.0, rtol=0, atol=1e-14)
    assert circle.any() == rate and (~inside).any()
    P = np.eye(3) - a[:, :, None] * a[:, None, :] - b[:, :, None] * b[:, None, :]
    np.testing.assert_allclose(P @ P, P, rtol=0, atol=1e-13)


@pytest.mark.parametrize("rate", [False, True])
def test_projection_jacobian_matches_finite_differences(rate: bool) -> None:
    """D = k (I - a a^T - b b^T) equals the central difference of the projection for
    units away from a change of case."""
    rng = np.random.default_rng(6)
    y, sets = units(rng, 3000)
    if not rate:
        sets = VelocitySets(sets.radius)
    x, k, a, b, case = _project(y, sets)
    D = k[:, None, None] * (np.eye(3) - a[:, :, None] * a[:, None, :]
                            - b[:, :, None] * b[:, None, :])
    h = 1e-6
    fd = np.empty_like(D)
    stable = np.ones(len(y), dtype=bool)
    for j in range(3):  # (the three coordinate directions)
        e = np.zeros(3)
        e[j] = h
        xp, *_, cp = _project(y + e, sets)
        xm, *_, cm = _project(y - e, sets)
        fd[:, :, j] = (xp - xm) / (2 * h)
        stable &= (cp == case) & (cm == case)
    assert stable.mean() > 0.8  # (an eighth of the units lie on their sphere by design)
    err = np.abs(fd - D).max(axis=(1, 2))[stable]
    assert np.all(err <= 1e-5 * (1.0 + np.abs(D).max(axis=(1, 2))[stable]))


def _residual(res: BatchDualNewton, J: np.ndarray, task: np.ndarray) -> np.ndarray:
    """|J x - task| per swarm, from the answer's x."""
    x = res.x
    return np.linalg.norm((J @ x.reshape(len(x), -1, 1))[..., 0] - task, axis=1)


def test_a_swarm_gets_the_same_bits_alone_and_in_any_batch() -> None:
    p = dual_problems(64, 2)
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
        for field in ("x", "lam", "iterations", "converged", "infeasible", "residual",
                  "evaluations"):
            np.testing.assert_array_equal(getattr(alone, field)[0], getattr(full, field)[i])


def test_deadline_stops_every_swarm_between_newton_steps() -> None:
    p = dual_problems(32, 3)
    args = (p["J"], p["task"], p["u"], p["sets"])
    free = solve_dual_newton_batch(*args)
    assert free.iterations.max() >= 2
    past = solve_dual_newton_batch(*args, deadline=time.perf_counter() - 1.0)
    np.testing.assert_array_equal(past.iterations, 0)
    assert not past.converged.any()  # (its answers written by the one call of no step)
    np.testing.assert_allclose(past.residual, _residual(past, p["J"], p["task"]),
                               rtol=1e-12, atol=1e-14)
    start = time.perf_counter()
    far = solve_dual_newton_batch(*args, deadline=start + 60.0)
    assert time.perf_counter() - start < 30.0  # it returns when every swarm is done
    # one Newton step per call, each starting from the point the last one left: the same
    # bits and the same evaluations as one call (the start point is not evaluated again)
    for field in ("x", "lam", "iterations", "converged", "infeasible", "residual",
                  "evaluations"):
        np.testing.assert_array_equal(getattr(far, field), getattr(free, field))


def test_one_compiled_variant_whatever_the_arguments() -> None:
    """numba compiles a variant per argument layout and read-only flag (~15 s each on
    first use): every kind of call (int or per-swarm caps, read-only or strided inputs,
    with and without rate limits, R or reg) must reach the same one."""
    p = dual_problems(8, 4)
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


@pytest.mark.parametrize("penalty", [False, True], ids=["strict", "penalised"])
@pytest.mark.parametrize("k", [0, 1, 4, 6])
def test_a_deadline_after_k_steps_answers_like_a_cap_of_k(
        k: int, penalty: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """A clock that passes the deadline after k one-step calls: the swarms still running
    get their answers (converged, residual: np.empty until the kernel writes them) from
    the last call of no step, the ones done earlier keep theirs; every field equals the
    free run capped at k Newton steps, and the residual is |J x - task|."""
    from capswarm_qp.backends.qp.dual_newton import batch

    p = dual_problems(32, 3)
    args = (p["J"], p["task"], p["u"], p["sets"])
    kw = {"metric_weight": 1e4, "penalised": p["penalised"]} if penalty else {}
    calls = []

    def clock() -> float:
        calls.append(None)
        return 0.0 if len(calls) <= k else 2.0

    capped = solve_dual_newton_batch(*args, max_iter=k, **kw)
    if k >= 4:  # swarms done before the deadline (converged or flagged) and still running
        assert (capped.iterations < k).any() and (capped.iterations == k).any()
    monkeypatch.setattr(batch, "time", type("T", (), {"perf_counter": staticmethod(clock)}))
    timed = solve_dual_newton_batch(*args, deadline=1.0, **kw)
    for field in ("x", "lam", "iterations", "converged", "infeasible", "residual",
                  "evaluations"):
        np.testing.assert_array_equal(getattr(timed, field), getattr(capped, field))
    np.testing.assert_allclose(timed.residual, _residual(timed, p["J"], p["task"]),
                               rtol=1e-12, atol=1e-14)


def _hessian_reference(J, kk, a, bb, case, R, has_R, reg, ridge):
    """(1/2) sum_i k_i J_i (I - a_i a_i^T - b_i b_i^T) J_i^T + R (or diag(reg)), plus
    ridge * max(trace / m, 1e-300) I when a unit is not inside its sets (numpy)."""
    m, n = J.shape[0], kk.shape[0]
    H = np.zeros((m, m))
    for i in range(n):
        Ji = J[:, 3 * i:3 * i + 3]
        D = kk[i] * (np.eye(3) - np.outer(a[i], a[i]) - np.outer(bb[i], bb[i]))
        H += 0.5 * Ji @ D @ Ji.T
    tr = np.trace(H)
    H += R if has_R else np.diag(reg)
    if np.any(case != kernel.INSIDE):
        H += ridge * max(tr / m, 1e-300) * np.eye(m)
    return H


@pytest.mark.parametrize("has_R", [False, True])
@pytest.mark.parametrize(("n", "m"), [(6, 4), (60, 8)])
def test_the_hessian_equals_its_closed_form(rng: np.random.Generator, has_R: bool, n: int,
                                            m: int) -> None:
    """The dual Hessian kernel against numpy, with and without units off their insides,
    a trace below 1 and a zero one (the floor of the ridge); in loops and through BLAS
    (3 n m^2 below and above ``GEMM_FROM``), exactly symmetric."""
    assert (3 * n * m * m >= kernel.GEMM_FROM) == (n == 60)
    checked = 0
    for scale, clipped in ((1.0, False), (1.0, True), (0.05, True), (0.0, True)):
        J = scale * rng.normal(size=(m, 3 * n))
        kk = rng.uniform(0.2, 1.0, n)
        a = rng.normal(size=(n, 3))
        a /= np.linalg.norm(a, axis=1, keepdims=True)
        bb = np.cross(a, rng.normal(size=(n, 3)))
        bb /= np.linalg.norm(bb, axis=1, keepdims=True)
        bb[::2] = 0.0  # sphere cases have one direction removed, circles two
        case = np.zeros(n, dtype=np.int64)
        if clipped:
            case[2] = kernel.SPEED
        R = np.diag(rng.uniform(0.0, 0.1, m))
        reg = rng.uniform(0.0, 0.1, m)
        H = np.empty((m, m))
        kernel._hessian(J, kk, a, bb, case, R, has_R, reg, 0.3, H, np.empty((m, 3 * n)))
        ref = _hessian_reference(J, kk, a, bb, case, R, has_R, reg, 0.3)
        # round-off of each entry is relative to the summands, not to the entry (an
        # off-diagonal sum can cancel): 1e-14 of the largest entry besides rtol
        np.testing.assert_allclose(H, ref, rtol=1e-13, atol=1e-14 * np.abs(ref).max())
        np.testing.assert_array_equal(H, H.T)
        checked += 1
    assert checked == 4


def test_the_linear_solve_equals_numpy_and_refuses_a_singular_matrix(
        rng: np.random.Generator) -> None:
    for m in (1, 2, 3, 5, 8):
        for H in (rng.normal(size=(m, m)) + m * np.eye(m), rng.normal(size=(m, m))):
            g = rng.normal(size=m)
            d = np.empty(m)
            assert kernel._solve(H, g, d, np.empty((m, m + 1)))
            np.testing.assert_allclose(d, np.linalg.solve(H, g), rtol=1e-9, atol=1e-12)
    # a zero on the diagonal that only a row exchange resolves, below the next row too
    for P in (np.array([[0.0, 1.0], [1.0, 0.0]]), np.eye(3)[[1, 2, 0]], np.eye(4)[[2, 0, 3, 1]]):
        g = np.arange(1.0, P.shape[0] + 1)
        d = np.empty(P.shape[0])
        assert kernel._solve(P, g, d, np.empty((P.shape[0], P.shape[0] + 1)))
        np.testing.assert_allclose(d, np.linalg.solve(P, g), rtol=1e-15)
    S = np.array([[1.0, 2.0, 0.0], [2.0, 4.0, 0.0], [0.0, 0.0, 1.0]])  # rank 2
    assert not kernel._solve(S, np.ones(3), np.empty(3), np.empty((3, 4)))
    assert not kernel._solve(np.zeros((2, 2)), np.ones(2), np.empty(2), np.empty((2, 3)))
    big = np.array([[1e-300, 0.0], [0.0, 1.0]])  # a finite system whose answer overflows
    assert not kernel._solve(big, np.array([1e10, 1.0]), np.empty(2), np.empty((2, 3)))


def test_dot_and_maxabs_equal_numpy(rng: np.random.Generator) -> None:
    for m in (1, 2, 7):
        p, q = rng.normal(size=m), rng.normal(size=m)
        assert kernel._dot(p, q) == pytest.approx(float(p @ q), rel=1e-14, abs=1e-15)
        assert kernel._maxabs(-np.abs(p)) == np.max(np.abs(p))
    assert np.isnan(kernel._maxabs(np.array([1.0, np.nan, 5.0])))
    assert kernel._maxabs(np.zeros(3)) == 0.0


def test_the_direction_is_newton_then_ridged_then_the_gradient(
        rng: np.random.Generator) -> None:
    """H d = g when that is an ascent direction (g.d >= ASCENT |g|^2 / trace H); else
    (H + mu I) d = g with mu = ridge * trace / m when that one is; else d = g."""
    m, ridge = 4, 0.3
    A, d = np.empty((m, m + 1)), np.empty(m)
    B = rng.normal(size=(m, m))
    H = B @ B.T + 0.5 * np.eye(m)
    g = rng.normal(size=m)
    kernel._direction(H, g, d, A, ridge)
    np.testing.assert_allclose(d, np.linalg.solve(H, g), rtol=1e-10)
    # singular: the ridged system
    S = np.outer(B[0], B[0]) + np.outer(B[1], B[1])
    mu = ridge * np.trace(S) / m
    kernel._direction(S, g, d, A, ridge)
    np.testing.assert_allclose(d, np.linalg.solve(S + mu * np.eye(m), g), rtol=1e-10)
    # nonsingular but not an ascent direction (H indefinite), the ridged one is
    w, V = np.linalg.eigh(H)
    g2 = V[:, 0] + 0.05 * V[:, 1]
    Hi = V @ np.diag(np.r_[-0.1 * w[0], w[1:]]) @ V.T  # negative along g2's main part
    tr = np.trace(Hi)
    newton = np.linalg.solve(Hi, g2)
    assert g2 @ newton * tr < kernel.ASCENT * (g2 @ g2)
    ridged = np.linalg.solve(Hi + ridge * tr / m * np.eye(m), g2)
    assert g2 @ ridged * (tr + ridge * tr) >= kernel.ASCENT * (g2 @ g2)
    kernel._direction(Hi, g2, d, A, ridge)
    np.testing.assert_allclose(d, ridged, rtol=1e-10)
    # neither: the gradient itself (too negative along g for the ridge to mend)
    Hn = V @ np.diag([-5.0, 3.0, 3.0, 3.0]) @ V.T
    kernel._direction(Hn, V[:, 0], d, A, ridge)
    np.testing.assert_array_equal(d, V[:, 0])


def _x_for_ratio(a: float, b: float, trace: float, y: float, t: float) -> float:
    """x with (x^2/a + y^2/b) trace / (x^2 + y^2) = t: the ascent ratio g.d trace / |g|^2
    of d = diag(a, b)^-1 g for g = (x, y), a < 0 < b (closed form in x^2)."""
    return float(np.sqrt(y * y * (t - trace / b) / (trace / a - t)))


@pytest.mark.parametrize("t", [2e-3, 0.5e-3])
def test_the_newton_direction_is_kept_exactly_when_its_ascent_ratio_reaches_ascent(
        t: float) -> None:
    """H = diag(-1, 3) and g with g.H^-1 g trace(H) / |g|^2 = t, on either side of ASCENT;
    |g|^2 ~ 1e4 and trace 2, so a threshold that divided by |g|^2 or by the trace would
    move to the other side."""
    ridge, H = 0.3, np.diag([-1.0, 3.0])
    g = np.array([_x_for_ratio(-1.0, 3.0, 2.0, 100.0, t), 100.0])
    newton = np.linalg.solve(H, g)
    assert g @ newton * 2.0 / (g @ g) == pytest.approx(t, rel=1e-9)
    d, A = np.empty(2), np.empty((2, 3))
    kernel._direction(H, g, d, A, ridge)
    if t >= kernel.ASCENT:
        np.testing.assert_allclose(d, newton, rtol=1e-12)
    else:
        Hr = H + ridge * 2.0 / 2 * np.eye(2)
        ridged = np.linalg.solve(Hr, g)
        ok = g @ ridged * np.trace(Hr) >= kernel.ASCENT * (g @ g)
        np.testing.assert_allclose(d, ridged if ok else g, rtol=1e-12)
        assert not np.allclose(d, newton)


@pytest.mark.parametrize("t", [1.5e-3, 0.5e-3])
def test_the_ridged_direction_is_kept_exactly_when_its_ascent_ratio_reaches_ascent(
        t: float) -> None:
    """A singular H = diag(0, -1, 3) has no Newton direction; the ridged H + mu I with
    mu = ridge trace(H) / m = 0.2 is diag(0.2, -0.8, 3.2), and g = (0, x, 100) puts its
    ratio g.d trace(H + mu I) / |g|^2 at t: kept at 1.5e-3, replaced by g at 0.5e-3."""
    ridge, H = 0.3, np.diag([0.0, -1.0, 3.0])
    g = np.array([0.0, _x_for_ratio(-0.8, 3.2, 2.6, 100.0, t), 100.0])
    Hr = np.diag([0.2, -0.8, 3.2])
    ridged = np.linalg.solve(Hr, g)
    assert g @ ridged * 2.6 / (g @ g) == pytest.approx(t, rel=1e-9)
    d, A = np.empty(3), np.empty((3, 4))
    kernel._direction(H, g, d, A, ridge)
    np.testing.assert_allclose(d, ridged if t >= kernel.ASCENT else g, rtol=1e-12)


@pytest.mark.parametrize("has_R", [False, True])
@pytest.mark.parametrize("rates", [False, True])
def test_the_primal_point_and_the_dual_gradient_equal_their_closed_form(
        rng: np.random.Generator, rates: bool, has_R: bool) -> None:
    """y = u - J^T lam / 2, x = Proj(y) and g = J x - task - R lam (or - reg lam): the
    projection in closed form, onto speed balls alone, or onto rate balls that lie inside
    far larger speed balls (x = c + s (y - c) / |y - c| outside them)."""
    n, m = 6, 3
    J, task, lam = rng.normal(size=(m, 3 * n)), rng.normal(size=m), rng.normal(size=m)
    u = 2.0 * rng.normal(size=(n, 3))
    c = 0.1 * rng.normal(size=(n, 3))
    B = rng.normal(size=(m, m))
    R, reg = B @ B.T, rng.uniform(0.1, 1.0, m)
    y_ref = u - 0.5 * (J.T @ lam).reshape(n, 3)
    centre = c if rates else np.zeros((n, 3))
    far = np.linalg.norm(y_ref - centre, axis=1)
    radius = far * np.tile([0.5, 2.0], n // 2)  # every other unit projected
    r, s = (np.full(n, 50.0), radius) if rates else (radius, np.full(n, 0.8))
    x_ref = centre + (y_ref - centre) * np.minimum(1.0, radius / far)[:, None]
    g_ref = J @ x_ref.ravel() - task - (R @ lam if has_R else reg * lam)
    y, x, a, bb = (np.empty((n, 3)) for _ in range(4))
    kk, case, g = np.empty(n), np.empty(n, dtype=np.int8), np.empty(m)
    kernel._point(J, task, u, r, c, s, rates, R, has_R, reg, lam, y, x, kk, a, bb, case, g)
    np.testing.assert_allclose(y, y_ref, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(x, x_ref, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(g, g_ref, rtol=1e-12, atol=1e-13)
    np.testing.assert_array_equal(case, np.tile([RATE if rates else SPEED, INSIDE], n // 2))


def test_the_linear_solve_eliminates_with_a_factor_of_one() -> None:
    """Equal entries in a pivot column give the elimination factor 1 exactly (common in a
    Hessian of units that serve the same objectives): that row is eliminated like any
    other (g is not a column of H, so a skipped elimination shows)."""
    for H in (np.array([[1.0, 1.0], [1.0, 2.0]]),
              np.array([[2.0, 2.0, 1.0], [2.0, 3.0, 1.0], [1.0, 1.0, 4.0]])):
        g = np.array([3.0, -1.0, 0.5])[:H.shape[0]]
        d = np.empty(H.shape[0])
        assert kernel._solve(H, g, d, np.empty((H.shape[0], H.shape[0] + 1)))
        np.testing.assert_allclose(d, np.linalg.solve(H, g), rtol=1e-14)
