"""Batched stepping (issue 14): ``simulate_batch`` of B swarms of one shape against
``simulate`` of each alone, the shared kernels with and without a batch axis, the memory
split and the isolation of a failing swarm."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest
from cases import assert_same, varied

import capswarm_qp as cq
from capswarm_qp.backends.row_space import RowSpace
from capswarm_qp.sim import batch as batch_module
from capswarm_qp.step.batch import BatchBuilder


@pytest.mark.parametrize("kind", ["free", "cylinder", "large"])
def test_batch_equals_one_by_one(kind: str) -> None:
    scenarios = [varied(kind, seed) for seed in range(64)]
    results = cq.simulate_batch(scenarios)
    assert [r.meta["batch"] for r in results] == [64] * 64  # one batch, not a fallback
    for sc, res in zip(scenarios, results, strict=True):
        assert_same(res, cq.simulate(sc))
    iterations = np.array([r.diagnostics["iterations"] for r in results])
    # the cases exercise what they claim: speed corrections of different lengths within
    # one step (the default nearest-command correction takes 1-6 Newton steps: at least
    # three different counts), and (with the cylinder) shadows that push units
    assert (iterations > 0).mean() > 0.1
    assert len(set(iterations[:, 10].tolist())) >= 3
    if kind == "cylinder":
        builder = BatchBuilder(scenarios, [sc.controller for sc in scenarios], 0.01)
        shadowed = np.zeros(64, dtype=bool)
        for s in (0, 15, 30):
            q = np.stack([r.positions[s] for r in results])
            shadowed |= builder.build(q, 0.0).in_shadow.any(axis=(1, 2, 3))
        assert shadowed.sum() >= 3


def test_paper_law_and_options_batch_alike() -> None:
    scenarios = [varied("cylinder", seed) for seed in range(8)]
    options = {"law": "paper", "max_iterations": 50, "promote_distance": 0.6}
    results = cq.simulate_batch(scenarios, **options)
    for sc, res in zip(scenarios, results, strict=True):
        assert_same(res, cq.simulate(sc, **options))
        assert res.meta["options"] == options


def _convoy(seed: int) -> cq.Scenario:
    """A fast unit 0.45 m behind a slow one on the way to one objective: the pair's
    repulsion opposes the follower's pull, so the sidestep acts."""
    rng = np.random.default_rng(seed)
    doc = {"sim": {"dt": 0.01, "duration": 3.0},
           "controller": {"K": float(rng.uniform(0.3, 0.6))},
           "defaults": {"radius": 0.15, "max_speed": 1.0},
           "units": [{"position": [-4.0, float(rng.uniform(-0.05, 0.05)), 1.0],
                      "max_speed": 0.5},
                     {"position": [-4.45, 0.0, 1.0]}],
           "objectives": [{"position": [4.0, 0.0, 1.0], "desired": 1.5}]}
    return cq.scenario_from_dict(doc)


def test_sidestep_batches_alike() -> None:
    """The smooth law's sidestep acts in a batch as alone, and acts in these runs: with it
    off, every trajectory differs."""
    scenarios = [_convoy(seed) for seed in range(8)]
    results = cq.simulate_batch(scenarios)
    assert [r.meta["batch"] for r in results] == [8] * 8
    for sc, res in zip(scenarios, results, strict=True):
        assert_same(res, cq.simulate(sc))
    off = cq.simulate_batch(scenarios, sidestep=0.0)
    moved = [float(np.abs(a.positions - b.positions).max())
             for a, b in zip(results, off, strict=True)]
    assert min(moved) > 5e-5, moved


@pytest.mark.parametrize("law", ["smooth", "paper"])
def test_promotion_batches_alike(law: str) -> None:
    # a wide promotion band: in some steps some swarms promote units and others do not
    # (the obstacle repulsion over its whole obstacle_rho, as the paper's law has it, so
    # that the cylinder's repulsion acts in these 0.3 s)
    options = {"law": law, "promote_distance": 3.0, "promote_ratio": 0.99,
               "obstacle_reach": 1.0}
    scenarios = [cq.random_scenario(4, 2, 1, seed=seed, sim={"duration": 0.3})
                 for seed in range(16)]
    results = cq.simulate_batch(scenarios, **options)
    alone = [cq.simulate(sc, **options) for sc in scenarios]
    for res, ref in zip(results, alone, strict=True):
        assert_same(res, ref)
    promoted = np.array([r.diagnostics["promoted"] for r in alone])
    mixed = (promoted > 0).any(axis=0) & (promoted == 0).any(axis=0)
    assert mixed.sum() >= 10 and (promoted.sum(axis=1) > 0).sum() >= 3


def test_rank_loss_in_one_swarm_batches_alike() -> None:
    scenarios = [varied("free", seed) for seed in range(4)]
    far = scenarios[1]  # 3 km away: the coverage gradient underflows to zero (rank 0)
    scenarios[1] = far.replace(initial_positions=far.initial_positions + [3000.0, 0, 0])
    results = cq.simulate_batch(scenarios)
    for sc, res in zip(scenarios, results, strict=True):
        assert_same(res, cq.simulate(sc))
    assert (results[1].diagnostics["rank"] == 0).all()
    assert all((r.diagnostics["rank"] == 2).all() for i, r in enumerate(results) if i != 1)


def test_memory_budget_splits_without_changing_results() -> None:
    scenarios = [varied("free", seed) for seed in range(6)]
    whole = cq.simulate_batch(scenarios)
    per = batch_module.batch_bytes(4, 2, 0)
    split = cq.simulate_batch(scenarios, max_bytes=2.5 * per)  # batches of 2
    assert [r.meta["batch"] for r in split] == [2] * 6
    for a, b in zip(whole, split, strict=True):
        np.testing.assert_array_equal(a.positions, b.positions)


def test_mixed_shapes_are_grouped_and_unbatchable_ones_run_alone() -> None:
    free = [varied("free", seed) for seed in range(3)]
    large = [varied("large", seed) for seed in range(2)]
    ramp = free[0].replace(desired_profiles=[[[0.0, 0.2], [0.3, 0.6]]] * 2)
    mixed = [free[0], large[0], ramp, free[1], large[1], free[2]]
    results = cq.simulate_batch(mixed)
    assert [r.meta.get("batch") for r in results] == [3, 2, None, 3, 2, 3]
    for sc, res in zip(mixed, results, strict=True):
        assert_same(res, cq.simulate(sc))


def test_empty_batch() -> None:
    assert cq.simulate_batch([]) == []


def test_bad_option_is_refused_before_running() -> None:
    with pytest.raises(cq.OptionError, match="unknown option 'gain'"):
        cq.simulate_batch([varied("free", 0)], gain=2.0)


@pytest.mark.parametrize(("call", "match"), [
    (lambda sc: cq.simulate_batch(None), "scenarios: expected a sequence of Scenario, got "
     "NoneType"),
    (lambda sc: cq.simulate_batch(sc), "got Scenario"),
    (lambda sc: cq.simulate_batch([sc, "x.toml"]), r"scenarios\[1\]: expected a Scenario"),
    (lambda sc: cq.simulate_batch([sc], max_bytes=float("nan")), "max_bytes: expected a "
     "finite number"),
    (lambda sc: cq.simulate_batch([sc], max_bytes=0), "max_bytes"),
    # ten runs of 1 GB each (each alone within the 8 GB of a run, not together)
    (lambda sc: cq.simulate_batch([sc] * 10, duration=36000.0), r"10 runs would hold "
     r"1\d\.\d GB of results together"),
])
def test_bad_batches_are_refused_before_anything_runs(call: Any, match: str) -> None:
    sc = varied("free", 0)
    t0 = time.perf_counter()
    with pytest.raises(cq.OptionError, match=match):
        call(sc)
    assert time.perf_counter() - t0 < 1.0


def test_failing_swarm_is_isolated(monkeypatch: pytest.MonkeyPatch) -> None:
    scenarios = [varied("cylinder", seed) for seed in range(5)]
    bad = 2
    marker = 0.777  # the failing swarm's first speed limit
    speeds = scenarios[bad].max_speed.copy()
    speeds[0] = marker
    scenarios[bad] = scenarios[bad].replace(max_speed=speeds)
    real = batch_module.solve_pinv_batch
    calls = {"batched": 0}

    def faulty(problem: Any, settings: Any, lam0: Any = None) -> Any:
        if problem.time >= 0.2 and bool(np.any(problem.max_speed[:, 0] == marker)):
            raise np.linalg.LinAlgError("injected fault")
        calls["batched"] += 1
        return real(problem, settings, lam0)

    monkeypatch.setattr(batch_module, "solve_pinv_batch", faulty)
    results = cq.simulate_batch(scenarios)
    monkeypatch.undo()
    for b, (sc, res) in enumerate(zip(scenarios, results, strict=True)):
        if b != bad:
            assert_same(res, cq.simulate(sc))
            assert "faults" not in res.meta
    res = results[bad]
    faults = res.meta["faults"]
    assert [f["step"] for f in faults] == list(range(20, 30))
    assert all("injected fault" in f["error"] for f in faults)
    alone = cq.simulate(scenarios[bad], duration=0.2)
    np.testing.assert_allclose(res.positions[:21], alone.positions, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(res.velocities[20:], 0.0)  # held position
    np.testing.assert_array_equal(res.positions[20:],
                                  np.broadcast_to(res.positions[20], (11, 4, 3)))
    assert not res.diagnostics["converged"][20:].any()


def test_degenerate_swarm_holds_position_and_others_go_on() -> None:
    scenarios = [varied("free", seed) for seed in range(3)]
    builder = BatchBuilder(scenarios, [sc.controller for sc in scenarios], 0.01)
    q = builder.initial.copy()
    q[1, 0, 0] = np.nan  # a degenerate state: non-finite position of one unit
    with np.errstate(invalid="ignore"):
        problem = builder.build(q, 0.0, np.zeros_like(q))
    sol = batch_module._solve(problem, builder.settings, 0, [[], [], []], None)
    assert sol.finite.tolist() == [True, False, True]
    np.testing.assert_array_equal(sol.qdot[1], 0.0)
    alone = BatchBuilder(scenarios[2:], [scenarios[2].controller], 0.01)
    ref = batch_module.solve_pinv_batch(alone.build(q[2:], 0.0, np.zeros_like(q[2:])),
                                        builder.settings)
    np.testing.assert_allclose(sol.qdot[2], ref.qdot[0], rtol=0, atol=1e-15)


def test_row_space_batch_decides_each_swarm_alone(rng: np.random.Generator) -> None:
    J = rng.normal(size=(5, 3, 6))
    J[1] = 0.0  # no coverage gradient: rank 0
    J[2, 2] = J[2, 0]  # rank loss: truncated
    J[3, 1] = 1e-9 * J[3, 0] + J[3, 1] * 1e-300  # tiny: truncated
    batched = RowSpace(J)
    v = rng.normal(size=(5, 6))
    b = rng.normal(size=(5, 3))
    for i in range(5):
        one = RowSpace(J[i])
        assert batched.ranks[i] == one.rank
        assert bool(batched.cholesky[i]) == (one.method == "cholesky")
        np.testing.assert_allclose(batched.project(v)[i], one.project(v[i]), atol=1e-12)
        np.testing.assert_allclose(batched.pinv(b)[i], one.pinv(b[i]), atol=1e-9)
    # against numpy's pseudoinverse (an independent reference) where well conditioned
    np.testing.assert_allclose(batched.pinv(b)[0], np.linalg.pinv(J[0]) @ b[0], atol=1e-10)
    assert batched.ranks.tolist()[:3] == [3, 0, 2]


SWEEP = """
name = "batched"
scenario = "{scenario}"
[run]
duration = 0.2
[[axes]]
key = "units[0,1].max_speed"
values = [0.3, 1.0]
[[axes]]
key = "controller.K"
values = [0.2, 0.6]
[[axes]]
key = "backend"
values = ["pinv", "qp"]
"""


def test_sweep_chunk_batches_runs_of_one_shape(tmp_path: Any, scenarios_dir: Any,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    from capswarm_qp.study import expand, load_sweep
    from capswarm_qp.study.metrics import TIMING
    from capswarm_qp.study.runner import run_chunk, run_one, shape_order

    path = tmp_path / "batched.toml"
    path.write_text(SWEEP.format(scenario=scenarios_dir / "example_3b.toml"))
    specs = sorted(expand(load_sweep(path)).runs, key=shape_order)
    assert [s.backend for s in specs] == ["pinv"] * 4 + ["qp"] * 4  # grouped
    sizes: list[int] = []
    real = batch_module._run_batch

    def counted(scenarios: Any, *args: Any) -> Any:
        sizes.append(len(scenarios))
        return real(scenarios, *args)

    monkeypatch.setattr(batch_module, "_run_batch", counted)
    batched = run_chunk(specs)
    assert sizes == [4, 4]  # the pinv runs as one batch, the qp runs as another
    alone = [run_one(s) for s in specs]
    for a, b in zip(batched, alone, strict=True):
        assert a.row.keys() == b.row.keys()
        for key, value in b.row.items():
            if key in TIMING or key in ("started_at", "finished_at"):
                continue
            if isinstance(value, float):
                assert a.row[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
            else:
                assert a.row[key] == value, key


def test_bench_batch_smoke(tmp_path: Any) -> None:
    import json
    import subprocess
    import sys

    out = tmp_path / "bench"
    p = subprocess.run([sys.executable, "-m", "capswarm_qp", "bench", "--sizes", "4x2",
                        "--backends", "pinv,qp",
                        "--batch", "1,3", "--steps", "3", "--out", str(out), "--no-progress"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    res = json.loads((out / "batch.json").read_text())
    assert [(r["backend"], r["n"], r["m"], r["B"]) for r in res["rows"]] == [
        ("pinv", 4, 2, 1), ("pinv", 4, 2, 3), ("qp", 4, 2, 1), ("qp", 4, 2, 3)]
    assert all(r["us_per_run_step"] > 0 and r["batches"] == [r["B"]] for r in res["rows"])
    assert sum(res["rows"][3]["stage_shares"].values()) == pytest.approx(1.0)
    assert "| 4 | 2 | 3 | qp |" in (out / "batch.md").read_text()
    bad = subprocess.run([sys.executable, "-m", "capswarm_qp", "bench", "--batch", "0,x",
                          "--out", str(out)], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2
    assert "--batch" in bad.stderr and "Traceback" not in bad.stderr
