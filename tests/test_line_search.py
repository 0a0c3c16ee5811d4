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
    S, Q, B, kappa, vo, L = table[:, case, rows, np.arange(case.shape[1])]
    term = kappa * (B / 2) * (s - S) / np.sqrt(Q + B / 4 * (s - S) ** 2)
    out: np.ndarray = (model.const - s * model.lin  # type: ignore[attr-defined]
                       + (vo - s * L - term).sum(axis=1))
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
    and lies in (0, 1)."""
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


def test_model_finds_a_near_step_root_the_secant_search_cannot() -> None:
    """A long search line that passes its unit's rate ball at a distance ``miss`` from
    the centre makes phi' a near step: the rate sphere term s |V| cos(angle) turns from
    +s |V| to -s |V| within an s-width ~ miss / |V|. Regula falsi needs many evaluations
    to land within it; the model's root lands there at the second trial."""
    B = 12
    speed = np.logspace(2, 7, B)  # |V| = |J^T d|
    J = np.zeros((B, 1, 3))
    J[:, 0, 0] = speed  # one unit, one row, d = 1
    c = np.zeros((B, 1, 3))
    c[:, 0, 0] = 0.5  # the rate ball's centre (the previous command)
    u = c.copy()
    centre = np.linspace(0.25, 0.45, B)  # the line passes the centre at s = centre
    u[:, 0, 0] += centre * speed / 2
    u[:, 0, 1] = 0.15  # outside the rate ball (radius 0.1): the rate-sphere case
    sets = VelocitySets(np.full((B, 1), 1e9), c, np.full((B, 1), 0.1))
    lam, d = np.zeros((B, 1)), np.ones((B, 1))

    def evaluations(use_model: bool, monkeypatch: pytest.MonkeyPatch) -> tuple[int, float]:
        # phi' = |V| (0.1 cos(angle) - 0.05): the root where the angle is 60 degrees
        task = (J @ c.reshape(B, 3, 1))[..., 0] + 0.05 * speed[:, None]
        batch = dnb._Batch(J, task, u, sets, None, None)
        rows = [0]
        point = batch.point

        def counted(lam_: np.ndarray, which: np.ndarray | None = None) -> dnb._Point:
            rows[0] += lam_.shape[0]
            return point(lam_, which)

        monkeypatch.setattr(batch, "point", counted)
        if not use_model:
            monkeypatch.setattr(line.LineModel, "root",
                                lambda self, pos, case, lo, hi: (lo, np.zeros(pos.size, bool)))
        g = point(lam).g
        s, p = line.line_search(batch, lam, d, g, np.full(B, 1e-12), 0.1)
        monkeypatch.undo()
        slope = np.einsum("bm,bm->b", p.g, d)
        assert np.all(s < 1.0)  # every line searched
        return rows[0], float(np.max(np.abs(slope) / np.einsum("bm,bm->b", g, d)))

    with pytest.MonkeyPatch.context() as mp:
        with_model, worst = evaluations(True, mp)
    assert worst <= 0.1
    with pytest.MonkeyPatch.context() as mp:
        plain, _ = evaluations(False, mp)
    assert with_model <= 3 * B  # s = 1, the secant, the model's root
    assert plain >= 8 * B
