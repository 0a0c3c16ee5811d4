"""Families of step problems and reference methods for tests of backends and solvers.

The families (nothing active, binding speed cones, unattainable task, large binding,
a packed start among obstacles) are what the project's test-suite and solver conformance
suite run on; a new solver adapter can be checked against them the same way. Every
family is deterministic in its seed. The references are independent of the package's
solvers: numpy's SVD pseudoinverse and Dykstra's alternating projection.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .backends.row_space import RowSpace
from .jit import jit
from .scenario.generate import random_scenario
from .scenario.loader import scenario_from_dict
from .scenario.record import Scenario
from .step.builder import StepBuilder
from .step.problem import StepProblem

#: A problem family: (scenario, step problem) pairs.
Family = list[tuple[Scenario, StepProblem]]


def make_doc(positions: NDArray[np.float64], objectives: NDArray[np.float64],
             desired: Any = 1.0, **sections: Any) -> dict[str, Any]:
    """A scenario document with the given unit and objective positions [m]; ``desired``
    is one value for every objective or a list; ``sections`` are added as tables. The
    step problems of these documents live in free space: unless ``sections`` gives a
    ``workspace``, the ground is put 1 km below the lowest point (no plane acts)."""
    if not isinstance(desired, list):
        desired = [desired] * len(objectives)
    lowest = min(float(np.min(positions[:, 2])), float(np.min(objectives[:, 2])))
    doc: dict[str, Any] = {
        "units": [{"position": [float(x) for x in p]} for p in positions],
        "objectives": [{"position": [float(x) for x in o], "desired": d}
                       for o, d in zip(objectives, desired, strict=True)],
        "workspace": {"ground": lowest - 1000.0},
    }
    doc.update(sections)
    return doc


def random_positions(rng: np.random.Generator, n: int, scale: float = 3.0,
                     min_sep: float = 0.3) -> NDArray[np.float64]:
    """n points in the cube [-scale, scale]^3, at least ``min_sep`` apart [m]."""
    pts: list[NDArray[np.float64]] = []
    while len(pts) < n:
        p = rng.uniform(-scale, scale, 3)
        if all(np.linalg.norm(p - q) >= min_sep for q in pts):
            pts.append(p)
    return np.array(pts)


def bind_cones(prob: StepProblem, rng: np.random.Generator, push: float) -> None:
    """Make the speed cones bind on a feasible problem (in place): x0 = J^+ task meets
    the task with every |x0_i| strictly below its new limit, and a secondary vector
    ``push`` times the largest |x0_i| drives the paper's command over the limits."""
    x0 = (np.linalg.pinv(prob.J) @ prob.task).reshape(prob.n, 3)
    s0 = np.linalg.norm(x0, axis=1)
    prob.max_speed = 1.1 * s0 + 0.1 * s0.max()
    prob.u = rng.normal(size=(prob.n, 3)) * push * s0.max()


def _family(count: int, seed: int, units: tuple[int, int], objectives: tuple[int, int],
            scale: float, make: Any) -> Family:
    """``count`` problems from random layouts: ``n`` units and ``m`` objectives drawn from
    the half-open ranges, every unit-objective pair at least 1.4 m apart; ``make(rng, P, O)``
    turns a layout into a (scenario, problem) pair."""
    rng = np.random.default_rng(seed)
    out: Family = []
    while len(out) < count:
        n, m = int(rng.integers(*units)), int(rng.integers(*objectives))
        P = random_positions(rng, n, scale=scale, min_sep=1.4)
        O = rng.uniform(-scale, scale, (m, 3))
        if np.linalg.norm(P[:, None] - O[None], axis=2).min() >= 1.4:
            out.append(make(rng, P, O))
    return out


def free_problems(count: int, seed: int = 7) -> Family:
    """Nothing active: limits far above the demand, no pair within the detection
    distance; a random secondary vector exercises the null space."""
    def make(rng: np.random.Generator, P: NDArray[np.float64], O: NDArray[np.float64]
             ) -> tuple[Scenario, StepProblem]:
        # limits far above the demand (|qdot| ~ 4 m/s at most), low enough for the
        # distance rows' one-step check (2 x 40 m/s x 0.01 s < detection - d_safe)
        doc = make_doc(P, O, [float(v) for v in rng.uniform(0.2, 1.5, len(O))],
                       defaults={"max_speed": 40.0}, controller={"rate_limit": False},
                       safety={"detection": 1.0})
        sc = scenario_from_dict(doc)
        prob = StepBuilder(sc, distance_rows=True).build(P, 0.0)
        assert prob.rows is not None and prob.rows.count == 0
        prob.u = rng.normal(size=(len(P), 3))
        return sc, prob

    return _family(count, seed, (2, 8), (1, 4), 4.0, make)


def binding_problems(count: int, seed: int = 11) -> Family:
    """Feasible problems whose paper command qdot^d exceeds the limits."""
    def make(rng: np.random.Generator, P: NDArray[np.float64], O: NDArray[np.float64]
             ) -> tuple[Scenario, StepProblem]:
        sc = scenario_from_dict(make_doc(P, O, [float(v) for v in
                                                rng.uniform(0.2, 1.5, len(O))]))
        prob = StepBuilder(sc).build(P, 0.0)
        bind_cones(prob, rng, 5.0)
        return sc, prob

    return _family(count, seed, (4, 10), (1, 4), 3.0, make)


def large_binding_problems(count: int, seed: int = 21) -> Family:
    """Binding problems of 100, 150 and 200 units (random scenarios)."""
    rng = np.random.default_rng(seed)
    out: Family = []
    for k in range(count):
        n = [100, 150, 200][k % 3]
        sc = random_scenario(n, int(rng.integers(3, 12)), 0, seed=seed + k)
        prob = StepBuilder(sc).build(sc.initial_positions, 0.0)
        bind_cones(prob, rng, 3.0)
        out.append((sc, prob))
    return out


def infeasible_problems(count: int, seed: int = 3) -> Family:
    """Problems whose task (Vd = 3 per objective at 0.01 m/s) cannot be met."""
    def make(rng: np.random.Generator, P: NDArray[np.float64], O: NDArray[np.float64]
             ) -> tuple[Scenario, StepProblem]:
        sc = scenario_from_dict(make_doc(P, O, [3.0] * len(O), defaults={"max_speed": 0.01}))
        return sc, StepBuilder(sc).build(P, 0.0)

    return _family(count, seed, (3, 7), (1, 3), 3.0, make)


def dense_start(duration: float = 8.0) -> Scenario:
    """20 units packed 0.255 m apart (surface gaps 0.055 m, just outside d_safe = 0.05)
    beside a cylinder, objectives beyond it. The pinv law's fields let gaps fall to
    0.039 m from this start; the distance rows must not."""
    sp = 0.255
    xs, ys, zs = np.meshgrid(-1.0 - sp * np.arange(4), sp * (np.arange(5) - 2), [1.0],
                             indexing="ij")
    P = np.column_stack([xs.ravel(), ys.ravel(), zs.ravel()])
    O = np.array([[3.0, 1.0, 1.0], [3.0, -1.0, 1.0]])
    doc = make_doc(P, O, [2.0, 2.0], sim={"duration": duration},
                   obstacles=[{"type": "cylinder", "center": [-0.3, 0.0], "radius": 0.5}])
    return scenario_from_dict(doc)


def paper_command(prob: StepProblem) -> NDArray[np.float64]:
    """Eq. 9 before any correction, J^+ task + N u, flat ``(3n,)`` [m/s]."""
    row_space = RowSpace(prob.J)
    return row_space.pinv(prob.task) + row_space.project(prob.u.reshape(-1))


def dense_reference(prob: StepProblem) -> NDArray[np.float64]:
    """J^+ task + (I - J^+ J) u with numpy's SVD pseudoinverse ``(n, 3)`` (tests only:
    forms the 3n x 3n projector)."""
    J = prob.J
    Jp = np.linalg.pinv(J)
    u = prob.u.reshape(-1)
    return (Jp @ prob.task + (np.eye(J.shape[1]) - Jp @ J) @ u).reshape(-1, 3)


def dykstra(J: NDArray[np.float64], task: NDArray[np.float64], v: NDArray[np.float64],
            radius: NDArray[np.float64], iters: int = 200000) -> NDArray[np.float64]:
    """Euclidean projection of v ``(3n,)`` onto {J x = task} intersected with the balls
    of ``radius`` ``(n,)`` (Dykstra's alternating projection, an independent exact
    method: numpy's SVD pseudoinverse for the affine set, the radial clip for the balls;
    compiled, since it needs thousands of sweeps). It stops when a sweep moves x by less
    than 1e-15 (after 10), or after ``iters``."""
    J = np.ascontiguousarray(J, dtype=float)
    return _dykstra_sweeps(np.array(v, dtype=float), np.ascontiguousarray(radius, dtype=float),
                           np.ascontiguousarray(np.linalg.pinv(J)), J,
                           np.ascontiguousarray(task, dtype=float), iters)


@jit
def _dykstra_sweeps(v, radius, Jp, J, task, iters):  # type: ignore[no-untyped-def]
    """:func:`dykstra`'s sweeps, with Jp = J^+ ``(3n, m)``."""
    N, m = v.shape[0], J.shape[0]
    x, p, q = v.copy(), np.zeros(N), np.zeros(N)
    z, r = np.empty(N), np.empty(m)
    for k in range(iters):
        for i in range(N // 3):  # y = the clip of x + p onto the balls; p += x - y
            s = 0.0
            for a in range(3 * i, 3 * i + 3):
                s += (x[a] + p[a]) ** 2
            s = np.sqrt(s)
            f = radius[i] / (s if s > radius[i] else radius[i])
            for a in range(3 * i, 3 * i + 3):
                w = x[a] + p[a]
                p[a] = w - w * f
                z[a] = w * f + q[a]  # z = y + q
        for j in range(m):  # x' = z - J^+ (J z - task); q = z - x'
            acc = -task[j]
            for c in range(N):
                acc += J[j, c] * z[c]
            r[j] = acc
        move = 0.0
        for c in range(N):
            acc = z[c]
            for j in range(m):
                acc -= Jp[c, j] * r[j]
            q[c] = z[c] - acc
            move = max(move, abs(acc - x[c]))
            x[c] = acc
        if k > 10 and move < 1e-15:
            break
    return x


def parallel_rows(rng: np.random.Generator, B: int, n: int, consistent: bool
                  ) -> tuple[NDArray[np.float64], ...]:
    """Strict duals whose two rows are parallel (J J^T singular), every unit well inside
    its speed ball: the task is met (``consistent``) or the rows contradict each other
    (the qp backend's task row against a distance row along the same axis)."""
    e = rng.normal(size=(B, 3 * n))
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    a = rng.uniform(0.1, 2.0, B)
    J = np.stack([a[:, None] * e, -e], axis=1)
    x = 0.3 * rng.uniform(-1, 1, (B, 3 * n)) / np.sqrt(n)
    task = (J @ x[..., None])[..., 0]
    if not consistent:
        task[:, 1] += rng.uniform(0.05, 0.3, B) * rng.choice([-1.0, 1.0], B)
    u = np.zeros((B, n, 3))
    return J, task, u, np.ones((B, n))


def simulate_failing(scenario: Scenario, backend: str = "pinv", *, fail_K: float,
                     fail_speed: float, **options: Any) -> Any:
    """:func:`capswarm_qp.simulate`, except that it raises ``RuntimeError`` for a
    scenario with ``controller.K == fail_K`` and unit 0 limited to ``fail_speed`` [m/s]:
    a run that raises, for the sweep tests (importable on Dask workers)."""
    from .sim.simulate import simulate

    if scenario.controller.K == fail_K and scenario.max_speed[0] == fail_speed:
        raise RuntimeError(f"injected failure at K = {fail_K}")
    return simulate(scenario, backend, **options)


def simulate_briefly(scenario: Scenario, backend: str = "pinv", *, duration: float,
                     **options: Any) -> Any:
    """:func:`capswarm_qp.simulate` for at most 0.1 s of the asked ``duration``: a stub
    run for the sweep tests that check which runs a sweep makes or resumes, not their
    figures (importable on Dask workers)."""
    from .sim.simulate import simulate

    return simulate(scenario, backend, duration=min(duration, 0.1), **options)


def dual_problems(B: int, seed: int) -> dict[str, Any]:
    """B random dual Newton problems of (n, m) = (5, 3) with rate-limited sets, half of
    them penalised and caps of 3 or 60 Newton steps (keyword arguments of
    :func:`~capswarm_qp.backends.qp.dual_newton.batch.solve_dual_newton_batch`, plus
    ``penalised`` and ``max_iter``)."""
    from .step.velocity_sets import VelocitySets

    rng = np.random.default_rng(seed)
    n, m = 5, 3
    J = rng.normal(size=(B, m, 3 * n))
    u = rng.normal(size=(B, n, 3))
    task = (J @ u.reshape(B, -1, 1))[..., 0] * rng.uniform(0.3, 3.0, (B, 1))
    sets = VelocitySets(rng.uniform(0.5, 2.0, (B, n)), rng.normal(size=(B, n, 3)) * 0.7,
                        rng.uniform(0.05, 0.5, (B, n)))
    return {"J": J, "task": task, "u": u, "sets": sets,
            "penalised": rng.random(B) < 0.5, "max_iter": rng.choice([3, 60], B)}
