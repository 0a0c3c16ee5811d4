"""Several capability modalities: the stacked model against finite differences, the
single-modality path bit for bit, the schema's errors and warnings, and closed-loop runs of
``scenarios/multimodal.toml`` with both backends."""

from __future__ import annotations

import copy
import tomllib
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from cases import MODAL, MODAL_VALID

import capswarm_qp as cq
from capswarm_qp.model.coverage import evaluate_coverage
from capswarm_qp.model.modalities import ModalityModel
from capswarm_qp.testing import random_positions

EXAMPLES = ("example_1", "example_2", "example_3a", "example_3b", "example_4")


def random_model(rng: np.random.Generator, n: int, m: int, K: int) -> ModalityModel:
    """Random parameters, mixed ownership (every unit carries a random subset, possibly
    empty) and a random non-empty set of asked pairs per objective."""
    carries = rng.random((K, n)) < 0.5
    carries[rng.integers(K), 0] = True  # at least one carrier
    pairs = [(j, mu) for j in range(m) for mu in range(K)
             if rng.random() < 0.6 or mu == j % K]
    po, pm = (np.array(v, dtype=np.intp) for v in zip(*pairs, strict=True))
    return ModalityModel(G=rng.uniform(0.5, 2.0, (K, n)), A=rng.uniform(0.1, 1.0, (K, n)),
                         k=rng.uniform(0.5, 2.0, (K, n)),
                         M=rng.choice([1.0, 2.0, 3.0, 4.0], K), carries=carries,
                         pair_objective=po, pair_modality=pm)


def test_stacked_jacobian_equals_central_differences(rng: np.random.Generator) -> None:
    worst, checked = 0.0, 0
    for _ in range(100):
        n, m, K = int(rng.integers(2, 9)), int(rng.integers(1, 5)), int(rng.integers(2, 4))
        model = random_model(rng, n, m, K)
        P = random_positions(rng, n, scale=2.5, min_sep=0.2)
        O = rng.uniform(-2.5, 2.5, (m, 3))
        ev = model.evaluate(P, O)
        assert ev.V.shape == (model.n_pairs,) and ev.J.shape == (model.n_pairs, n, 3)
        h = 1e-6
        fd = np.zeros_like(ev.J)
        for i in range(n):  # the reference: one coordinate at a time
            for a in range(3):
                step = np.zeros_like(P)
                step[i, a] = h
                fd[:, i, a] = (model.evaluate(P + step, O).V
                               - model.evaluate(P - step, O).V) / (2 * h)
        worst = max(worst, float(np.abs(ev.J - fd).max()))
        # a unit contributes only to the modalities it carries: exactly zero columns
        lacking = ~model.carries[model.pair_modality]  # (P, n)
        assert np.all(ev.J[lacking] == 0.0) and np.all(ev.f[lacking] == 0.0)
        checked += int(lacking.any() and (~lacking).any())
        # V from an independent per-pair sum of eq. 1, 2
        for p, (j, mu) in enumerate(zip(model.pair_objective, model.pair_modality,
                                        strict=True)):
            d = np.linalg.norm(P - O[j], axis=1)
            f = evaluate_coverage(P[model.carries[mu]], O[j:j + 1], model.G[mu][model.carries[mu]],
                                  model.A[mu][model.carries[mu]],
                                  model.k[mu][model.carries[mu]], float(model.M[mu])).V
            assert ev.V[p] == pytest.approx(float(f[0]) if f.size else 0.0, rel=1e-12,
                                            abs=1e-15)
            assert ev.dist[j] == pytest.approx(d)
    assert worst <= 1e-6
    assert checked > 50  # most draws mix carriers and non-carriers in one row


def test_loaded_multimodal_jacobian_equals_central_differences(scenarios_dir: Path,
                                                               rng: np.random.Generator
                                                               ) -> None:
    sc = cq.load_scenario(scenarios_dir / "multimodal.toml")
    for _ in range(10):
        P = sc.initial_positions + rng.normal(0.0, 1.0, sc.initial_positions.shape)
        V, J = cq.coverage(sc, P)
        assert V.shape == (sc.n_task,) == (4,)
        fd = np.zeros_like(J)
        for i in range(sc.n_units):
            for a in range(3):
                step = np.zeros_like(P)
                step[i, a] = 1e-6
                fd[:, i, a] = (cq.coverage(sc, P + step)[0] - cq.coverage(sc, P - step)[0]) / 2e-6
        assert np.abs(J - fd).max() <= 1e-6


def as_one_declared_modality(sc: cq.Scenario) -> dict[str, Any]:
    """The scenario's document with its single capability declared as a modality that
    every unit carries with its own G, A, k (the general path, not the fast one)."""
    doc = copy.deepcopy(sc.to_dict())
    doc["modalities"] = [{"name": "sensor", "M": sc.M}]
    for u in doc["units"]:
        u["capabilities"] = {"sensor": {key: u.pop(key) for key in ("G", "A", "k")}}
    for o in doc["objectives"]:
        o["desired"] = {"sensor": o["desired"]}
    return doc


@pytest.mark.parametrize("example", EXAMPLES)
def test_single_modality_is_bit_identical(example: str, scenarios_dir: Path) -> None:
    sc = cq.load_scenario(scenarios_dir / f"{example}.toml")
    assert sc.modalities is None and sc.task_pairs == ((0, ""), (1, ""))
    P = sc.initial_positions
    ref = evaluate_coverage(P, sc.objective_positions, sc.G, sc.A, sc.k, sc.M)
    for ev in (sc.capability_model.evaluate(P, sc.objective_positions),
               cq.scenario_from_dict(as_one_declared_modality(sc)).capability_model.evaluate(
                   P, sc.objective_positions)):
        for name in ("V", "J", "f", "diff", "dist"):
            np.testing.assert_array_equal(getattr(ev, name), getattr(ref, name))
    # the general (masked, per-modality) path gives the same closed loop bit for bit
    # (runs of three examples: no obstacle, a cylinder with shadows, a scattered start)
    if example not in ("example_1", "example_3a", "example_4"):
        return
    declared = cq.scenario_from_dict(as_one_declared_modality(sc))
    for backend in ("pinv", "qp"):
        a = cq.simulate(sc, backend, duration=1.0)
        b = cq.simulate(declared, backend, duration=1.0)
        np.testing.assert_array_equal(a.positions, b.positions)
        assert b.coverage.shape == a.coverage.shape + (1,) and b.modalities == ("sensor",)
        np.testing.assert_array_equal(b.coverage[..., 0], a.coverage)


@pytest.mark.parametrize(("case", "text", "key", "message"), MODAL, ids=[c[0] for c in MODAL])
def test_rejected(tmp_path: Path, case: str, text: str, key: str, message: str) -> None:
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(cq.ScenarioError) as info:
        cq.load_scenario(path)
    assert info.value.key == key and message in str(info.value)
    assert "\n" not in str(info.value)


def modal_doc(**changes: Any) -> dict[str, Any]:
    doc: dict[str, Any] = {
        "modalities": [{"name": "camera"}, {"name": "thermal", "G": 0.5, "k": 1.5}],
        "units": [{"position": [0.0, 3.0, 1.0], "capabilities": {"camera": {}}},
                  {"position": [2.0, 3.0, 1.0], "capabilities": {"camera": {"G": 2.0}}}],
        "objectives": [{"position": [1.0, 0.0, 1.0], "desired": {"camera": 1.0}},
                       {"position": [4.0, 0.0, 1.0],
                        "desired": {"camera": 0.5, "thermal": 0.4}}]}
    doc.update(changes)
    return doc


def test_unreachable_modality_warns_naming_the_pair() -> None:
    with pytest.warns(cq.CapswarmWarning) as record:
        sc = cq.scenario_from_dict(modal_doc())
    messages = [str(w.message) for w in record]
    assert any("objectives[1].desired.thermal: no unit carries 'thermal': unreachable" in m
               for m in messages), messages
    assert sc.task_pairs == ((0, "camera"), (1, "camera"), (1, "thermal"))
    assert sc.pair_key(2) == "objectives[1].desired.thermal"
    doc = modal_doc()
    doc["objectives"][0]["desired"] = {"camera": 3.5}  # sum of the carriers' G = 3
    doc["units"][0]["capabilities"]["thermal"] = {}
    with pytest.warns(cq.CapswarmWarning, match=r"objectives\[0\]\.desired\.camera: 3\.5 exceeds "
                      r"the total capability of the units carrying 'camera', sum\(G\) = 3"):
        cq.scenario_from_dict(doc)
    doc["objectives"][0]["desired"] = {"camera": 2.5}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cq.scenario_from_dict(doc)  # every pair reachable: no warning


def test_the_implicit_modality_is_carried_by_every_unit(scenarios_dir: Path) -> None:
    """Without ``[[modalities]]`` every unit carries the one modality: the total capability
    of each objective is sum(G) over all units, so a desired value at that sum loads
    without a warning and one above it warns with the sum."""
    sc = cq.load_scenario(scenarios_dir / "example_1.toml")
    mdl = sc.capability_model
    assert mdl.single and mdl.carries.shape == (1, sc.n_units) and mdl.carries.all()
    np.testing.assert_array_equal(mdl.total_capability(), np.full(2, sc.G.sum()))
    doc = sc.to_dict()
    total = float(sc.G.sum())
    doc["objectives"][0]["desired"] = total
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cq.scenario_from_dict(doc)
    doc["objectives"][0]["desired"] = 1.01 * total
    with pytest.warns(cq.CapswarmWarning, match=r"objectives\[0\]\.desired: [0-9.]+ exceeds "
                      rf"the swarm's total capability sum\(G\) = {total:g}"):
        cq.scenario_from_dict(doc)


def test_record_round_trips_and_replace_validates(scenarios_dir: Path) -> None:
    sc = cq.load_scenario(scenarios_dir / "multimodal.toml")
    assert sc.n_units >= 8 and sc.n_objectives == 3 and sc.obstacles.count == 1
    kinds = {tuple(sc.modalities.model.carries[:, i]) for i in range(sc.n_units)}
    assert kinds == {(True, False), (False, True), (True, True)}
    assert len({tuple(name for j, name in sc.task_pairs if j == o) for o in range(3)}) == 3
    assert cq.scenario_from_dict(sc.to_dict()) == sc
    assert np.all(np.isnan(sc.G))  # the per-unit values live per modality
    ramp = tuple(cq.scenario.DesiredProfile(np.array([0.0, 4.0]), np.array([0.5, v]))
                 for v in (1.0, 1.1, 1.2, 1.3))
    changed = sc.replace(desired_profiles=ramp, max_speed=2.0)
    assert changed != sc and changed.desired_profiles == ramp
    assert cq.scenario_from_dict(changed.to_dict()) == changed
    np.testing.assert_array_equal(changed.desired(4.0), [1.0, 1.1, 1.2, 1.3])
    for changes, key, message in (
            ({"desired_profiles": ramp[:2]}, "desired_profiles", "expected 4 values"),
            ({"G": 2.0}, "units[0].G", "per modality"),
            ({"modalities": sc.modalities}, "modalities", "not changed by replace()")):
        with pytest.raises(cq.ScenarioError) as info:
            sc.replace(**changes)
        assert info.value.key == key and message in str(info.value)


def test_the_coverage_grid_is_nan_exactly_where_a_pair_is_not_asked() -> None:
    """Two objectives, camera and thermal asked of the first, camera only of the second:
    the (T, m, K) grid of the run's per-pair series holds each pair's value in its cell
    and NaN (a float) in the one pair not asked."""
    text = (MODAL_VALID
            + "[[objectives]]\nposition = [3.0, 0.0, 0.0]\ndesired = { camera = 0.7 }\n")
    sc = cq.scenario_from_dict(tomllib.loads(text))
    model = sc.capability_model
    series = np.arange(2.0 * model.pair_objective.size).reshape(2, -1) + 1.0  # (T, P)
    grid = model.grid(series, sc.n_objectives)
    assert grid.shape == (2, 2, 2) and grid.dtype == np.float64
    want = np.full((2, 2, 2), np.nan)
    for p, (j, k) in enumerate(zip(model.pair_objective, model.pair_modality, strict=True)):
        want[:, j, k] = series[:, p]
    np.testing.assert_array_equal(grid, want)
    assert np.isnan(grid[:, 1, 1]).all() and np.isfinite(grid[:, 0]).all()
    # one sample (P,) and a stack of runs (R, T, P): the leading axes stay as they are
    np.testing.assert_array_equal(model.grid(series[0], sc.n_objectives), want[0])
    stack = np.stack([series, 2 * series])
    np.testing.assert_array_equal(model.grid(stack, sc.n_objectives),
                                  np.stack([want, 2 * want]))
