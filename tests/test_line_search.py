"""The dual Newton line search's model of phi'(s) (capswarm_qp/backends/qp/dual_newton/
line.py): along a search line it equals the directional derivative computed through the
projection itself wherever the units' cases are those the model was given, and its root
is a root of that derivative; the search built on it still ends where the derivative
test says."""

from __future__ import annotations

import numpy as np
import pytest

from capswarm_qp.backends.balls import VelocitySets, project
from capswarm_qp.backends.qp.dual_newton import batch as dnb
from capswarm_qp.backends.qp.dual_newton import line


def problem(seed: int, rate: bool, metric: bool
            ) -> tuple[dnb._Batch, np.ndarray, np.ndarray, np.ndarray]:
    """A batch of dual problems, multipliers and Newton-like directions."""
    rng = np.random.default_rng(seed)
    B, n, m = 200, 4, 2
    J = rng.normal(size=(B, m, 3 * n))
    u = rng.normal(size=(B, n, 3))
    task = (J @ u.reshape(B, -1, 1))[..., 0] * rng.uniform(0.5, 20.0, (B, 1))
    r = rng.uniform(0.3, 1.0, (B, n))
    c = rng.normal(size=(B, n, 3)) * 0.3
    s = rng.uniform(0.05, 0.4, (B, n))
    sets = VelocitySets(r, c if rate else None, s if rate else None)
    R = (J @ np.swapaxes(J, 1, 2)) / 2e4 if metric else None
    batch = dnb._Batch(J, task, u, sets, None, R)
    lam = rng.normal(size=(B, m)) * 3.0
    with np.errstate(all="ignore"):
        point = batch.point(lam)
        d = dnb._newton_direction(batch.hessian(point, 1e-12), point.g)  # as the method
    return batch, lam, d, np.arange(B)


def derivative(batch: dnb._Batch, lam: np.ndarray, d: np.ndarray, s: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """phi'(s) = grad(lam + s d) . d through the projection, and the units' cases."""
    with np.errstate(all="ignore"):
        p = batch.point(lam + s * d)
    rows = np.arange(lam.shape[0])
    return np.einsum("bm,bm->b", p.g, d), line._cases(batch, p, rows)


def model_value(model: object, case: np.ndarray, s: float) -> np.ndarray:
    table = model.table  # type: ignore[attr-defined]
    rows = np.arange(case.shape[0])[:, None]
    A, B, C, kappa, vo, L = table[:, case, rows, np.arange(case.shape[1])]
    Q = C - s * A + s * s * B / 4
    out: np.ndarray = (model.const - s * model.lin  # type: ignore[attr-defined]
                       + (vo - s * L + kappa * (A - s * B / 2) / np.sqrt(Q)).sum(axis=1))
    return out


@pytest.mark.parametrize("rate", [False, True])
@pytest.mark.parametrize("metric", [False, True])
def test_model_equals_the_projected_derivative(rate: bool, metric: bool) -> None:
    cases_seen: set[int] = set()
    for seed in range(4):
        batch, lam, d, rows = problem(seed, rate, metric)
        model = line._line_model(batch, rows, lam, d)
        for s in np.linspace(0.0, 1.5, 13):
            f, case = derivative(batch, lam, d, float(s))
            cases_seen |= set(np.unique(case).tolist())
            F = model_value(model, case, float(s))
            scale = np.abs(f) + np.linalg.norm(d, axis=1) * (1 + np.abs(batch.task).max())
            assert np.all(np.abs(F - f) <= 1e-10 * scale)
    # every case of the projection was met (inside, speed; with rates also rate, circle)
    assert cases_seen == ({0, 1, 2, 3} if rate else {0, 1})


def test_model_root_is_a_root_where_the_cases_hold() -> None:
    checked = 0
    for seed in range(6):
        batch, lam, d, rows = problem(seed, True, True)
        model = line._line_model(batch, rows, lam, d)
        f0, _ = derivative(batch, lam, d, 0.0)
        f1, case1 = derivative(batch, lam, d, 1.0)
        pos = np.flatnonzero((f0 > 0) & (f1 < 0))
        root, has = model.root(pos, case1[pos], np.zeros(pos.size), np.ones(pos.size))
        for i, b in enumerate(pos):
            if not has[i]:
                continue
            with np.errstate(all="ignore"):
                p = batch.point(lam[b:b + 1] + root[i] * d[b:b + 1], np.array([b]))
            if not np.array_equal(line._cases(batch, p, np.array([b]))[0], case1[b]):
                continue  # a unit changed case between the root and s = 1
            fr = float(np.dot(p.g[0], d[b]))
            assert abs(fr) <= 1e-6 * (abs(f0[b]) + abs(f1[b]))
            checked += 1
    assert checked >= 10


def test_search_ends_on_the_derivative_test() -> None:
    """Where the full step overshoots, the accepted step has |phi'(s)| <= tol phi'(0)
    (or the gradient is converged there) and lies in (0, 1)."""
    searched = 0
    for seed in range(6):
        batch, lam, d, rows = problem(seed, True, True)
        with np.errstate(all="ignore"):
            point = batch.point(lam)
            s, p = line.line_search(batch, lam, d, point.g, np.full(rows.size, 1e-12))
        slope0 = np.einsum("bm,bm->b", point.g, d)
        slope = np.einsum("bm,bm->b", p.g, d)
        inner = s < 1.0
        searched += int(inner.sum())
        tol = line.SEARCH_TOLERANCE * np.abs(slope0[inner])
        assert np.all((s[inner] > 0) & (np.abs(slope[inner]) <= tol))
        # the returned points are the points at lam + s d
        y = batch.u - 0.5 * (batch.JT @ (lam + s[:, None] * d)[..., None])[..., 0].reshape(
            rows.size, -1, 3)
        proj = project(y.reshape(-1, 3), VelocitySets(batch.sets.radius.reshape(-1),
                                                      batch.sets.center.reshape(-1, 3),
                                                      batch.sets.rate.reshape(-1)))
        np.testing.assert_allclose(p.x.reshape(-1, 3), proj.x, rtol=0, atol=1e-12)
    assert searched >= 10
