"""Issue 23's acceptance: where every run leaves every unit (marked ``acceptance``; run by
``.ci/run`` as a step of its own: ``pytest -m acceptance``).

Both backends, the default (smooth) law, 60 s, on the shipped scenes with obstacles, the
paper's five examples and eleven random layouts with 3-6 cylinders (seeds 1-11: ten that
meet every criterion in 60 s and seed 7, in KNOWN, which needs 180 s). Each run must meet:

- |V - Vd| <= 1e-3 at the end;
- every unit at rest (<= 0.02 m/s) at the end;
- no unit farther from its nearest objective than the farthest start was, plus 2 m;
- no body below the ground at any sample;
- every unit holding >= 5 % of an objective's coverage sees that objective;
- command sign changes <= 0.5 %, |a| <= a_max;
- qp: every gap >= d_safe; pinv: no body inside an obstacle or another body.

The runs that do not meet every criterion yet are listed in KNOWN with the criteria they
miss, as strict expected failures: such a run fails the suite when it starts to pass
(then the entry goes), and every other run must pass.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import capswarm_qp as cq
from capswarm_qp.geometry.neighbours import neighbour_pairs
from capswarm_qp.geometry.shadows import line_of_sight
from capswarm_qp.sim.outcome import outcome
from capswarm_qp.sim.smoothness import smoothness

pytestmark = pytest.mark.acceptance

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
SCENES = ("orchard", "urban", "site_mesh", "swarm_100", "example_1", "example_2",
          "example_3a", "example_3b", "example_4")
#: seeds of the random layouts: 8 units, 3 objectives, 3-6 cylinders (drawn from the seed)
SEEDS = tuple(range(1, 12))

#: (scene, backend) -> the criteria the run misses today (see the module docstring)
KNOWN: dict[tuple[str, str], str] = {
    **{("random7", b): "2 units blind at 60 s: no free cell is outside the shadows "
       "widened by 0.1 rad, the cells outside those widened by 0.05 rad lie 2.6 m of "
       "path from unit 4's start, 45 s at its 0.058 m/s before the escape's ramp; "
       "every criterion holds at 180 s (test_random7_settles_where_it_can_see_in_180_s)"
       for b in ("pinv", "qp")},
}


def scene(name: str) -> cq.Scenario:
    if name.startswith("random"):
        seed = int(name[len("random"):])
        cylinders = int(np.random.default_rng(seed).integers(3, 7))
        return cq.random_scenario(8, 3, cylinders, seed=seed)
    return cq.load_scenario(SCENARIOS / f"{name}.toml")


def misses(sc: cq.Scenario, res: cq.Result, backend: str) -> list[str]:
    """The acceptance criteria the run ``res`` of ``sc`` misses, each with its figure."""
    out: list[str] = []
    V, Vd, _ = res.task_series()
    err = float(np.nanmax(np.abs(V[-1] - Vd[-1])))
    if err > 1e-3:
        out.append(f"|V - Vd| = {err:.2e}")
    where = outcome(res, sc)
    if where.moving.size:
        out.append(f"{where.moving.size} moving (fastest {where.final_speed.max():.3f} m/s)")
    if where.final_farthest > where.start_farthest + 2.0:
        out.append(f"farthest {where.final_farthest:.1f} m > {where.start_farthest:.1f} + 2")
    if where.below_ground > 0.0:
        out.append(f"{where.below_ground:.3f} m below the ground")
    f = sc.capability_model.evaluate(res.positions[-1], sc.objective_positions).f
    holds = f >= 0.05 * f.sum(axis=1, keepdims=True)  # (P, n)
    los = line_of_sight(res.positions[-1], sc.objective_positions, sc.obstacles)
    blind = holds.T & ~los[:, sc.capability_model.pair_objective]
    if blind.any():
        out.append(f"{int(blind.any(axis=1).sum())} units blind to what they hold")
    sm = smoothness(res.velocities, sc.dt)
    if sm.sign_changes > 0.005:
        out.append(f"sign changes {100 * sm.sign_changes:.2f} %")
    acc = np.linalg.norm(np.diff(res.velocities, axis=0), axis=2) / sc.dt
    if (acc > sc.max_acceleration[None, :] * (1 + 1e-6)).any():
        out.append(f"|a| {acc.max():.3g} > a_max")
    if sc.obstacles.count:
        T1, n, _ = res.positions.shape
        d, _ = sc.obstacles.surface_distance(res.positions.reshape(-1, 3))
        gap = float((d.reshape(T1, n, -1) - sc.radius[None, :, None]).min())
        floor = sc.safety.d_safe - 1e-9 if backend == "qp" else 0.0
        if gap < floor:
            out.append(f"obstacle gap {gap:.3f} m < {floor:.3f}")
    if sc.n_units > 1:  # qp: every gap >= d_safe; pinv: no two bodies overlap
        reach = 2.0 * float(sc.radius.max()) + sc.safety.d_safe
        worst = np.inf
        for p in res.positions:  # samples, not pairs: the pairs come from a KD-tree
            pairs = neighbour_pairs(p, reach)
            if pairs.shape[0]:
                d = np.linalg.norm(p[pairs[:, 0]] - p[pairs[:, 1]], axis=1)
                gap = d - sc.radius[pairs[:, 0]] - sc.radius[pairs[:, 1]]
                worst = min(worst, float(gap.min()))
        floor = sc.safety.d_safe - 1e-9 if backend == "qp" else 0.0
        if worst < floor:
            out.append(f"unit gap {worst:.3f} m < {floor:.3f}")
    return out


CASES = [(name, backend) for name in SCENES + tuple(f"random{s}" for s in SEEDS)
         for backend in ("pinv", "qp")]


@pytest.mark.parametrize(("name", "backend"), [
    pytest.param(name, backend, marks=pytest.mark.xfail(
        reason=KNOWN[(name, backend)], strict=True)) if (name, backend) in KNOWN
    else (name, backend) for name, backend in CASES])
def test_every_unit_settles_where_it_can_see(name: str, backend: str) -> None:
    sc = scene(name)
    res = cq.simulate(sc, backend, duration=60.0)
    missed = misses(sc, res, backend)
    assert not missed, f"{name} / {backend}: " + "; ".join(missed)


@pytest.mark.parametrize("backend", ["pinv", "qp"])
def test_random7_settles_where_it_can_see_in_180_s(backend: str) -> None:
    """The KNOWN run of seed 7, given the time its slowest unit needs: every criterion."""
    sc = scene("random7")
    res = cq.simulate(sc, backend, duration=180.0)
    missed = misses(sc, res, backend)
    assert not missed, f"random7 / {backend}, 180 s: " + "; ".join(missed)
