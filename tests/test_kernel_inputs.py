"""The compiled dual Newton kernel (capswarm_qp/backends/compiled.py) on
inputs it must refuse or report: non-finite tasks and rate balls end not converged (the
callers then fall back), arrays of the wrong shape raise before the kernel reads past
their end, a NaN is seen by the kernel's max-norm wherever it sits, and the package
imports where numba has nowhere to write its cache."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from capswarm_qp.backends import compiled as kernel
from capswarm_qp.backends.balls import VelocitySets
from capswarm_qp.backends.qp.dual_newton.batch import solve_dual_newton_batch
from capswarm_qp.testing import dual_problems


@pytest.mark.parametrize("p, want", [([np.nan, 1.0], np.nan), ([1.0, np.nan], np.nan),
                                     ([2.0, np.nan, -3.0], np.nan), ([np.inf, 1.0], np.inf),
                                     ([-3.0, 2.0], 3.0), ([], 0.0)])
def test_maxabs_sees_a_nan_anywhere(p: list[float], want: float) -> None:
    """(before: ``if not v <= out`` let a later finite entry replace a NaN, so a NaN in
    lam or g before the last entry passed the finite-multiplier test)"""
    got = kernel._maxabs(np.array(p, dtype=float))
    np.testing.assert_array_equal(got, want)
    assert got == np.abs(np.array(p)).max(initial=0.0) or np.isnan(want)


@pytest.mark.parametrize("kw", [{}, {"metric_weight": 1e4}, {"weight": 1e3}])
def test_non_finite_task_or_rate_ball_ends_not_converged(kw: dict[str, float]) -> None:
    """An infinite task had been reported converged (|g|_inf <= inf at step 0) and a NaN
    or infinite rate-ball centre, or a NaN rate, had dropped that unit's rate ball and
    converged; now those swarms stop at once, not converged, and the others get the bits
    of a clean batch."""
    p = dual_problems(32, 7)
    J, u, sets = p["J"], p["u"], p["sets"]
    task0 = 0.05 * p["task"]
    clean = solve_dual_newton_batch(J, task0, u, sets, **kw)
    hit = np.flatnonzero(clean.converged)[:5]  # swarms that converge when clean
    assert hit.size == 5
    task, center, rate = task0.copy(), sets.center.copy(), sets.rate.copy()
    task[hit[0], 1] = np.inf
    task[hit[1], 0] = -np.inf
    center[hit[2], 3, 0] = np.nan
    center[hit[3], 1, 2] = np.inf
    rate[hit[4], 2] = np.nan
    bad = np.isin(np.arange(32), hit)
    res = solve_dual_newton_batch(J, task, u, VelocitySets(sets.radius, center, rate), **kw)
    assert not res.converged[bad].any() and not res.infeasible[bad].any()
    np.testing.assert_array_equal(res.iterations[bad], 0)
    for field in ("x", "lam", "iterations", "converged", "infeasible", "residual",
                  "evaluations"):
        np.testing.assert_array_equal(getattr(res, field)[~bad], getattr(clean, field)[~bad])


def test_wrong_shapes_raise_naming_the_key() -> None:
    """The kernel has no bounds checks: sets without the leading batch axis had been read
    past their end (answers from whatever memory followed, reported converged)."""
    p = dual_problems(4, 8)
    J, task, u, s = p["J"], p["task"], p["u"], p["sets"]
    cases = {"sets.center": (J, task, VelocitySets(s.radius, s.center[:1], s.rate)),
             "sets.rate": (J, task, VelocitySets(s.radius, s.center, s.rate[:1])),
             "task": (J, task[:, :2], s), "J": (J[:, :, :-3], task, s)}
    for key, (Jk, tk, sk) in cases.items():
        with pytest.raises(ValueError, match=key.replace(".", r"\.") + ": shape"):
            solve_dual_newton_batch(Jk, tk, u, sk)


def test_imports_where_numba_cannot_cache() -> None:
    """A read-only install with no writable NUMBA_CACHE_DIR or user cache directory:
    numba raises at decoration time for cache=True; the kernels then compile per
    process instead of failing ``import capswarm_qp`` (simulated: no cache locator)."""
    code = ("import numba.core.caching as c\n"
            "c.CacheImpl._locator_classes = []\n"
            "import capswarm_qp\n"
            "from capswarm_qp.backends import compiled as kernel\n"
            "from numba.core.caching import NullCache\n"
            "assert isinstance(kernel.newton_steps._cache, NullCache)\n"
            "print('ok')\n")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, cwd=root, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "ok"


def test_integer_ridge_or_tolerance_use_the_one_compiled_variant() -> None:
    """ridge=0 or search_tolerance=1 (Python ints) or a Fortran-ordered lam0 had each
    compiled another variant of the kernel (4-9 s each, measured under load)."""
    p = dual_problems(4, 9)
    args = (p["J"], p["task"], p["u"], p["sets"])
    solve_dual_newton_batch(*args)
    zero = solve_dual_newton_batch(*args, ridge=0)
    np.testing.assert_array_equal(zero.x, solve_dual_newton_batch(*args, ridge=0.0).x)
    solve_dual_newton_batch(*args, search_tolerance=1)
    # a Fortran-ordered warm start (np.array keeps the order) had compiled an 'F' variant
    warm = np.asfortranarray(solve_dual_newton_batch(*args, max_iter=2).lam)
    solve_dual_newton_batch(*args, lam0=warm)
    assert len(kernel.newton_steps.signatures) == 1


def test_an_empty_batch_gives_empty_answers() -> None:
    J, task, u = np.zeros((0, 2, 12)), np.zeros((0, 2)), np.zeros((0, 4, 3))
    res = solve_dual_newton_batch(J, task, u, VelocitySets(np.zeros((0, 4))))
    assert res.x.shape == (0, 4, 3) and res.lam.shape == (0, 2)
    assert res.iterations.shape == res.converged.shape == res.residual.shape == (0,)


def test_projection_refuses_sets_shorter_than_its_points() -> None:
    """balls.project: a radius of shape (1,) for 6 units had been read past its end (the
    first unit clipped to 1, the others to whatever memory followed, e.g. 0), a (1, 3)
    centre likewise; now each raises naming the key."""
    from capswarm_qp.backends.balls import project
    y = np.full((6, 3), 3.0)
    one = np.ones(6)
    cases = {"sets.radius": VelocitySets(np.array([1.0])),
             "sets.center": VelocitySets(one, np.zeros((1, 3)), np.full(6, 0.5)),
             "sets.rate": VelocitySets(one, np.zeros((6, 3)), np.array([0.5])),
             "y": VelocitySets(np.ones(1))}
    for key, sets in cases.items():
        with pytest.raises(ValueError, match=key.replace(".", r"\.") + ": shape"):
            project(y.reshape(1, 18) if key == "y" else y, sets)
    np.testing.assert_allclose(np.linalg.norm(project(y, VelocitySets(one)).x, axis=1), 1.0)
    with pytest.raises(ValueError, match=r"sets\.radius: shape \(\)"):
        project(y, VelocitySets(1.0))  # type: ignore[arg-type]
