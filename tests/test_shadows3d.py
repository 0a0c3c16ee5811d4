"""The 3-D shadow field (issue 12): it is eq. (8) for the unbounded cylinder, covers every
blocked direction, pushes out (around the sides or over the top), and units that start in
a box's shadow leave it in closed loop."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import capswarm_qp as cq
from capswarm_qp.geometry.shadows import line_of_sight
from capswarm_qp.geometry.shapes import VerticalCylinders
from capswarm_qp.geometry.shapes.angular import AngularShadow
from capswarm_qp.geometry.shapes.vertical_cylinder import CylinderShadow
from capswarm_qp.settings import ShadowSettings
from capswarm_qp.testing import make_doc


@pytest.mark.parametrize("blend", [0.0, 0.05])
def test_angular_shadow_is_eq8_for_the_unbounded_cylinder(rng: np.random.Generator,
                                                          blend: float) -> None:
    cyl = VerticalCylinders(rng.uniform(-4, 4, (6, 2)), rng.uniform(0.2, 1.0, 6))
    O = np.column_stack([rng.uniform(-6, 6, (5, 2)), rng.uniform(-2, 3, 5)])
    P = np.column_stack([rng.uniform(-9, 9, (4000, 2)), rng.uniform(-50, 50, 4000)])
    for widening, offset in ((0.1, 0.05), (0.0, -0.2), (0.3, 0.0)):
        ref = CylinderShadow(O, cyl, widening, offset, blend)
        gen = AngularShadow(O, cyl.angular_extents(O), widening, offset, blend)
        v_ref, m_ref = ref.field(P)
        v_gen, m_gen = gen.field(P)
        assert m_ref.sum() > 500
        np.testing.assert_array_equal(m_gen, m_ref)
        np.testing.assert_allclose(v_gen, v_ref, rtol=0, atol=1e-12)
        assert np.all(v_gen[:, 2] == 0.0)


def scenario(obstacles: list[dict[str, Any]], P: np.ndarray, O: np.ndarray,
             **extra: Any) -> cq.Scenario:
    return cq.scenario_from_dict(make_doc(P, O, 0.5, obstacles=obstacles, **extra))


SHAPES = [
    {"type": "sphere", "center": [0.0, 0.0, 2.0], "radius": 1.0},
    {"type": "box", "center": [0.0, 0.0, 1.5], "size": [1.5, 2.0, 3.0], "yaw": 25.0},
    {"type": "box", "center": [0.0, 0.0, 1.5], "size": [1.5, 2.0, 3.0],
     "quaternion": [0.9238795325112867, 0.3826834323650898, 0.0, 0.0]},
    {"type": "capsule", "center": [0.0, 0.0], "z_min": 0.5, "z_max": 3.0, "radius": 0.6},
    {"type": "cylinder", "center": [0.0, 0.0, 1.5], "height": 2.0, "radius": 0.7,
     "axis": [1.0, 0.5, 0.3]},
]


@pytest.mark.parametrize("table", SHAPES, ids=lambda t: t["type"])
def test_blocked_units_are_in_the_widened_shadow(rng: np.random.Generator,
                                                 table: dict[str, Any]) -> None:
    O = np.array([[-4.0, 0.3, 1.0], [3.0, -4.0, 2.5]])
    sc = scenario([table], np.array([[20.0, 20.0, 1.0]]), O)
    P = np.column_stack([rng.uniform(-8, 8, (6000, 2)), rng.uniform(-1, 6, 6000)])
    P = P[sc.obstacles.surface_distance(P)[0][:, 0] > 0.05]
    model = sc.obstacles.shadow_models(O, ShadowSettings())[0][0]
    v, mask = model.field(P)
    blocked = ~line_of_sight(P, O, sc.obstacles)
    assert blocked.sum() > 300
    assert np.all(mask[:, :, 0][blocked])  # every blocked direction is in the shadow
    # and the shadow is not everything: most units that see the objective are not in it
    assert mask[:, :, 0][~blocked].mean() < 0.5


@pytest.mark.parametrize("table", SHAPES, ids=lambda t: t["type"])
def test_the_field_pushes_out(rng: np.random.Generator, table: dict[str, Any]) -> None:
    O = np.array([[-4.0, 0.3, 1.0]])
    sc = scenario([table], np.array([[20.0, 20.0, 1.0]]), O)
    model = sc.obstacles.shadow_models(O, ShadowSettings())[0][0]
    P = np.column_stack([rng.uniform(-1, 8, (6000, 2)), rng.uniform(-1, 6, 6000)])
    v, mask = model.field(P)
    inside = np.flatnonzero(mask[:, 0, 0] & (np.linalg.norm(v, axis=1) > 1e-6))
    assert inside.size > 200
    h = 1e-5
    step = P[inside] + h * v[inside] / np.linalg.norm(v[inside], axis=1)[:, None]
    v2, mask2 = model.field(step)
    shrinks = (np.linalg.norm(v2, axis=1) < np.linalg.norm(v[inside], axis=1)) | ~mask2[:, 0, 0]
    # the escape depth shrinks along the push, except where the step crosses the split
    # line alpha_o or the azimuth/top tie (a set of measure zero; h is tiny)
    assert shrinks.mean() > 0.995, shrinks.mean()


def test_a_low_box_is_climbed_and_a_tall_one_is_flown_around() -> None:
    O = np.array([[-4.0, 0.0, 1.0]])
    P = np.array([[3.0, 0.0, 1.0]])
    low = scenario([{"type": "box", "center": [0, 0.3, 0.6], "size": [1, 4, 1.2]}], P, O)
    tall = scenario([{"type": "box", "center": [0, 0.3, 5.0], "size": [1, 1.5, 10]}], P, O)
    v_low = low.obstacles.shadow_models(O, ShadowSettings())[0][0].field(P)[0][0]
    v_tall = tall.obstacles.shadow_models(O, ShadowSettings())[0][0].field(P)[0][0]
    assert v_low[2] > 0 and abs(v_low[2]) > 10 * np.hypot(*v_low[:2])  # over the top
    assert v_tall[2] == 0.0 and np.hypot(*v_tall[:2]) > 0  # around a side


def leave_times(res: cq.Result, sc: cq.Scenario) -> dict[tuple[int, int], float]:
    """For every (unit, objective) without line of sight at the start, the first time it
    has it (inf: never)."""
    los = np.stack([line_of_sight(p, sc.objective_positions, sc.obstacles)
                    for p in res.positions])  # (T+1, n, m)
    out = {}
    for i, j in zip(*np.nonzero(~los[0]), strict=True):
        seen = np.flatnonzero(los[:, i, j])
        out[(int(i), int(j))] = float(res.t[seen[0]]) if seen.size else np.inf
    return out


@pytest.mark.parametrize("backend", ["pinv", "qp"])
def test_units_starting_in_a_box_shadow_leave_it(backend: str) -> None:
    """Three units behind a building (box 2 x 3 x 8 m) from an objective in the street."""
    P = np.array([[2.5, -0.4, 1.0], [2.5, 0.3, 1.2], [3.5, 0.0, 0.8]])
    O = np.array([[-4.0, 0.0, 1.0]])
    sc = scenario([{"type": "box", "center": [0.0, 0.0, 4.0], "size": [2.0, 3.0, 8.0]}],
                  P, O, sim={"duration": 15.0})
    res = cq.simulate(sc, backend)
    times = leave_times(res, sc)
    assert set(times) == {(0, 0), (1, 0), (2, 0)}  # all three start without sight
    for (i, j), t in sorted(times.items()):
        print(f"{backend}: unit {i} sees objective {j} from t = {t:.2f} s")
        assert t < 10.0, f"unit {i} never left the shadow of obstacles[0] for objective {j}"
    assert float(res.obstacle_clearance(sc.obstacles).min()) > float(sc.radius.max())
    final = line_of_sight(res.positions[-1], O, sc.obstacles)
    assert final.any()


@pytest.mark.parametrize("backend", ["pinv", "qp"])
def test_a_unit_behind_a_low_wall_climbs_over_it(backend: str) -> None:
    """A long low wall (1.2 m high, 12 m long) between a unit and its objective: the
    nearer shadow edge is the top, and the unit rises over the wall to see it."""
    P = np.array([[3.0, 0.2, 0.8]])
    O = np.array([[-3.0, 0.0, 0.8]])
    sc = scenario([{"type": "box", "center": [0.0, 0.0, 0.6], "size": [0.4, 12.0, 1.2]}],
                  P, O, sim={"duration": 10.0})
    res = cq.simulate(sc, backend)
    times = leave_times(res, sc)
    assert times[(0, 0)] < 8.0, times
    k = int(np.searchsorted(res.t, times[(0, 0)]))
    assert res.positions[k, 0, 2] > 1.2  # it sees the objective over the top
    assert abs(res.positions[k, 0, 1]) < 6.0  # not around an end of the wall
    assert float(res.obstacle_clearance(sc.obstacles).min()) > float(sc.radius.max())
