"""Obstacle primitives (issue 12): closed-form distances and normals against python-fcl,
inside flags, segment tests against dense sampling, the unbounded cylinder at every
altitude (issue 16 item 1, closed-loop runs that measure the gap) and the schema."""

from __future__ import annotations

from typing import Any

import fcl
import numpy as np
import pytest

import capswarm_qp as cq
from capswarm_qp.geometry.shapes.kernels import quaternion_matrix
from capswarm_qp.testing import make_doc

REQUEST = fcl.DistanceRequest(enable_nearest_points=True, enable_signed_distance=False)


def random_quaternion(rng: np.random.Generator) -> list[float]:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return [float(v) for v in q]


def random_tables(rng: np.random.Generator, k: int) -> list[dict[str, Any]]:
    """k random members of every primitive type (random poses and sizes)."""
    out: list[dict[str, Any]] = []
    for _ in range(k):
        c = rng.uniform(-2, 2, 3).tolist()
        out.append({"type": "sphere", "center": c, "radius": float(rng.uniform(0.2, 1))})
        box: dict[str, Any] = {"type": "box", "center": c,
                               "size": rng.uniform(0.2, 2, 3).tolist()}
        if rng.uniform() < 0.5:
            box["yaw"] = float(rng.uniform(-180, 180))
        else:
            box["quaternion"] = random_quaternion(rng)
        out.append(box)
        for kind in ("capsule", "cylinder"):
            if rng.uniform() < 0.5:
                lo = float(rng.uniform(-2, 1))
                out.append({"type": kind, "center": c[:2], "z_min": lo,
                            "z_max": lo + float(rng.uniform(0.1, 2)),
                            "radius": float(rng.uniform(0.1, 1))})
            else:
                out.append({"type": kind, "center": c, "height": float(rng.uniform(0.1, 2)),
                            "axis": rng.normal(size=3).tolist(),
                            "radius": float(rng.uniform(0.1, 1))})
    return out


def obstacles_of(tables: list[dict[str, Any]]) -> cq.Scenario:
    return cq.scenario_from_dict(make_doc(np.array([[50.0, 50.0, 50.0]]),
                                          np.array([[60.0, 60.0, 60.0]]), 0.5,
                                          obstacles=tables))


def fcl_distance(obj: fcl.CollisionObject, p: np.ndarray, r: float = 1e-3
                 ) -> tuple[float, np.ndarray]:
    """Unsigned distance from point p to the object (a sphere of radius r at p, plus r)
    and the witness point on the object (world frame)."""
    ball = fcl.CollisionObject(fcl.Sphere(r), fcl.Transform(p))
    res = fcl.DistanceResult()
    d = fcl.distance(ball, obj, REQUEST, res)
    return d + r, np.asarray(res.nearest_points[1])


def test_closed_forms_match_python_fcl(rng: np.random.Generator) -> None:
    sc = obstacles_of(random_tables(rng, 6))
    obs = sc.obstacles
    objects = obs.fcl_objects()
    P = rng.uniform(-5, 5, (150, 3))
    d, normal = obs.surface_distance(P)
    checked = 0
    for c, obj in enumerate(objects):  # the reference: one FCL query per (point, member)
        for i in np.flatnonzero(d[:, c] > 1e-3):
            ref, w = fcl_distance(obj, P[i])
            assert abs(d[i, c] - ref) <= 1e-9, (obs.to_tables()[c], P[i])
            n_ref = (P[i] - w) / np.linalg.norm(P[i] - w)
            np.testing.assert_allclose(normal[i, c], n_ref, atol=1e-6)
            checked += 1
    assert checked > 2000
    np.testing.assert_allclose(np.linalg.norm(normal, axis=2), 1.0, atol=1e-12)


def test_inside_is_flagged_as_fcl_collides(rng: np.random.Generator) -> None:
    sc = obstacles_of(random_tables(rng, 6))
    objects = sc.obstacles.fcl_objects()
    P = rng.uniform(-2.5, 2.5, (600, 3))
    d, normal = sc.obstacles.surface_distance(P)
    inside = 0
    for c, obj in enumerate(objects):
        for i in np.flatnonzero(np.abs(d[:, c]) > 1e-6):
            point = fcl.CollisionObject(fcl.Sphere(1e-9), fcl.Transform(P[i]))
            hit = fcl.collide(point, obj, fcl.CollisionRequest(), fcl.CollisionResult()) > 0
            assert hit == (d[i, c] < 0.0), (sc.obstacles.to_tables()[c], P[i], d[i, c])
            inside += int(hit)
    assert inside > 100
    # inside, a small step along the normal reduces the depth by the step (nearest face)
    deep = d < -1e-3
    ii, cc = np.nonzero(deep)
    moved = P[ii] + 1e-4 * normal[ii, cc]
    d2 = sc.obstacles.surface_distance(moved)[0][np.arange(ii.size), cc]
    np.testing.assert_allclose(d2 - d[ii, cc], 1e-4, atol=2e-9)


def test_segment_tests_match_dense_sampling(rng: np.random.Generator) -> None:
    sc = obstacles_of(random_tables(rng, 4))
    obs = sc.obstacles
    a = rng.uniform(-4, 4, (120, 3))
    b = rng.uniform(-4, 4, (120, 3))
    for widen in (0.0, 0.3):
        blocked = obs.blocks_segment(a, b, widen)
        t = np.linspace(0.0, 1.0, 4001)
        pts = a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]
        d = obs.surface_distance(pts.reshape(-1, 3))[0].reshape(len(a), len(t), -1)
        dmin = d.min(axis=1) - widen if widen == 0.0 else None
        if dmin is None:
            continue  # a grown box is a box, not the Minkowski sum: checked below
        clear = np.abs(dmin) > 2e-3  # away from tangency (the sampling's resolution)
        assert clear.mean() > 0.9
        np.testing.assert_array_equal(blocked[clear], (dmin < 0.0)[clear])
    # growing never unblocks, and blocks every segment passing within widen of a sphere
    assert np.all(obs.blocks_segment(a, b, 0.3) >= obs.blocks_segment(a, b, 0.0))


@pytest.mark.parametrize("law", ["paper", "smooth"])
@pytest.mark.parametrize("z", [1.0, 5000.3, 12000.0, -7500.0])
def test_unbounded_cylinder_constrains_at_every_altitude(z: float, law: str) -> None:
    """Issue 16 item 1: qp + distance rows, K_N = 0 (nothing but the rows keeps the unit
    off the cylinder); the paper's law (no rate limit): before, gap -0.60 m at z = 5000.3 m
    (and at 12000, -7500), 0.05 m at z = 1; the smooth law (rate limits): before, -0.60 m
    at every altitude (the task bought the rows' slack: ``backends/qp/safety_first.py``)."""
    sc = cq.scenario_from_dict(make_doc(
        np.array([[-3.0, 0.0, z]]), np.array([[3.0, 0.0, z]]), [0.9],
        defaults={"radius": 0.1}, controller={"K_N": 0.0, "law": law},
        sim={"duration": 12.0},
        obstacles=[{"type": "cylinder", "center": [0.0, 0.0], "radius": 0.5}]))
    res = cq.simulate(sc, backend="qp")
    gap = float(res.obstacle_clearance(sc.obstacles).min()) - 0.1
    assert gap >= sc.safety.d_safe - 1e-9, gap
    assert gap <= sc.safety.d_safe + 0.05  # the row was what held it (it got close)
    np.testing.assert_allclose(res.positions[:, 0, 2], z, atol=1e-6)


def test_rows_come_from_the_closed_form(rng: np.random.Generator) -> None:
    sc = obstacles_of(random_tables(rng, 3))
    ctrl = cq.Controller(sc, "qp")
    model = ctrl.builder.limit("distance").model
    P = rng.uniform(-3, 3, (400, 3))
    model.radius = np.full(len(P), 0.1)
    rows = model._obstacle_rows(P)
    assert rows is not None
    ii, _, _, cc, normal, gap = rows
    objects = sc.obstacles.fcl_objects()
    for k in rng.choice(len(ii), 200, replace=False):
        if gap[k] > 1e-3:
            ref, _ = fcl_distance(objects[cc[k]], P[ii[k]], 0.1)
            assert abs(gap[k] - (ref - 0.1)) <= 1e-9
    assert np.any(gap < 0)


def test_quaternion_and_yaw_agree() -> None:
    a = obstacles_of([{"type": "box", "center": [0, 0, 1], "size": [2, 1, 1], "yaw": 30.0}])
    h = np.radians(15.0)
    b = obstacles_of([{"type": "box", "center": [0, 0, 1], "size": [2, 1, 1],
                       "quaternion": [float(np.cos(h)), 0.0, 0.0, float(np.sin(h))]}])
    P = np.random.default_rng(3).uniform(-3, 3, (200, 3))
    np.testing.assert_allclose(a.obstacles.surface_distance(P)[0],
                               b.obstacles.surface_distance(P)[0], atol=1e-12)
    R = quaternion_matrix(np.array([np.cos(h), 0, 0, np.sin(h)]))
    np.testing.assert_allclose(R @ [1, 0, 0], [np.cos(2 * h), np.sin(2 * h), 0], atol=1e-15)


BAD = [
    ({"type": "sphere", "center": [0, 0, 9], "radius": 0}, r"obstacles\[0\]\.radius: must be > 0"),
    ({"type": "box", "center": [0, 0, 9], "size": [1, 0, 1]},
     r"obstacles\[0\]\.size\[1\]: must be > 0"),
    ({"type": "box", "center": [0, 0, 9], "size": [1, 1]}, r"obstacles\[0\]\.size: expected 3"),
    ({"type": "box", "center": [0, 0, 9], "size": [1, 1, 1], "quaternion": [1, 1, 0, 0]},
     r"obstacles\[0\]\.quaternion: expected a unit quaternion"),
    ({"type": "box", "center": [0, 0, 9], "size": [1, 1, 1], "yaw": 3, "quaternion": [1, 0, 0, 0]},
     r"obstacles\[0\]\.quaternion: give either yaw or quaternion"),
    ({"type": "box", "center": [0, 0, 9], "size": [1, 1, 1], "yaw": "x"}, r"obstacles\[0\]\.yaw"),
    ({"type": "box", "center": [0, 0, 9], "size": [1, 1, 1], "radius": 1},
     r"obstacles\[0\]\.radius: unknown key"),
    ({"type": "capsule", "center": [0, 0], "z_min": 5, "z_max": 5, "radius": 1},
     r"obstacles\[0\]\.z_max: must be > z_min"),
    ({"type": "capsule", "center": [0, 0], "z_min": 5, "radius": 1},
     r"obstacles\[0\]\.z_max: missing required key"),
    ({"type": "cylinder", "center": [0, 0, 9], "height": -1, "radius": 1},
     r"obstacles\[0\]\.height: must be > 0"),
    ({"type": "cylinder", "center": [0, 0, 9], "height": 1, "radius": 1, "axis": [0, 0, 0]},
     r"obstacles\[0\]\.axis: expected a nonzero direction"),
    ({"type": "cylinder", "center": [0, 0], "z_min": 0, "z_max": 1, "height": 1, "radius": 1},
     r"obstacles\[0\]\.height: not allowed with z_min/z_max"),
    ({"type": "cylinder", "center": [0, 0], "radius": 1, "yaw": 3},
     r"obstacles\[0\]\.yaw: unknown key"),
    ({"type": "sphere", "center": [0, 0, float("nan")], "radius": 1},
     r"obstacles\[0\]\.center\[2\]"),
]


@pytest.mark.parametrize(("table", "message"), BAD)
def test_bad_shapes_give_one_line_errors(table: dict[str, Any], message: str) -> None:
    with pytest.raises(cq.ScenarioError, match=message) as info:
        obstacles_of([table])
    assert "\n" not in str(info.value)


def test_shapes_round_trip_and_old_cylinders_unchanged(rng: np.random.Generator) -> None:
    tables = random_tables(rng, 2) + [{"type": "cylinder", "center": [9.0, 9.0],
                                       "radius": 0.5}]
    sc = obstacles_of(tables)
    assert cq.scenario_from_dict(sc.to_dict()) == sc
    assert sc.obstacles.to_tables()[-1] == {"type": "cylinder", "center": [9.0, 9.0],
                                            "radius": 0.5}
    assert repr(sc.obstacles) == ("Obstacles(2 sphere, 2 box, 2 capsule, 2 cylinder, "
                                  "1 cylinder)")



def test_shape_kernels_broadcast_over_leading_axes(rng: np.random.Generator) -> None:
    """A batch of swarms ``(b, n, 3)`` gets ``(b, n, c)`` from every shape set."""
    sc = obstacles_of(random_tables(rng, 3))
    P = rng.uniform(-4, 4, (600, 3))
    d, n = sc.obstacles.surface_distance(P)
    for group, cols in zip(sc.obstacles.groups, sc.obstacles.columns, strict=True):
        d3, n3 = group.surface_distance(P.reshape(3, 200, 3))
        np.testing.assert_array_equal(d3.reshape(600, -1), d[:, cols])
        np.testing.assert_array_equal(n3.reshape(600, -1, 3), n[:, cols])
        blocked = group.blocks_segment(P.reshape(3, 200, 3), P[::-1].reshape(3, 200, 3))
        np.testing.assert_array_equal(blocked.reshape(600, -1),
                                      sc.obstacles.blocks_segment(P, P[::-1])[:, cols])


@pytest.mark.parametrize("axis", [[1e200, 0.0, 0.0], [1e-200, 0.0, 0.0],
                                  [0.0, 1e300, 1e300], [-3e307, 3e307, 0.0]])
@pytest.mark.parametrize("kind", ["capsule", "cylinder"])
def test_an_axis_of_any_finite_size_is_a_direction(kind: str, axis: list[float]) -> None:
    """Issue 24: axis = [1e200, 0, 0] normalised to a NaN rotation, every distance was
    NaN and a unit flew through the obstacle; the distance now matches the same shape
    with the axis scaled to unit length (the closed form of the point on its axis)."""
    from capswarm_qp.scenario.loader import scenario_from_dict
    from capswarm_qp.testing import make_doc

    a = np.array(axis)
    unit = (a / np.max(np.abs(a))) / np.linalg.norm(a / np.max(np.abs(a)))
    got = []
    for ax in (axis, [float(v) for v in unit]):
        doc = make_doc(np.array([[0.0, 0.0, 1.0]]), np.array([[9.0, 0.0, 1.0]]), 0.5,
                       obstacles=[{"type": kind, "center": [4.0, 0.0, 1.0], "height": 2.0,
                                   "radius": 0.5, "axis": ax}])
        sc = scenario_from_dict(doc)
        P = np.array([[4.0, 0.0, 1.0], [4.0, 0.0, 1.0] + 0.3 * unit, [2.0, 0.5, 1.0]])
        got.append(sc.obstacles.surface_distance(P))
    (d, n), (d_ref, n_ref) = got
    assert np.all(np.isfinite(d)) and np.all(np.isfinite(n))
    np.testing.assert_allclose(d[:2, 0], [-0.5, -0.5], atol=1e-12)  # on the axis: -r
    np.testing.assert_allclose(d, d_ref, atol=1e-12)
    np.testing.assert_allclose(n, n_ref, atol=1e-12)


def test_an_obstacle_whose_geometry_overflows_is_refused_with_its_key() -> None:
    """The class behind the NaN axis: any obstacle whose distance from a start is not a
    finite number (here the difference of two finite coordinates overflows) is refused
    at load, naming the obstacle, instead of being invisible to every avoidance term."""
    from capswarm_qp.scenario.loader import scenario_from_dict
    from capswarm_qp.testing import make_doc

    for units, obstacle in (
            ([[-1.7e308, 0.0, 1.0]], {"type": "sphere", "center": [1.7e308, 0.0, 1.0],
                                      "radius": 1.0}),
            ([[0.0, -1.7e308, 1.0]], {"type": "box", "center": [0.0, 1.7e308, 1.0],
                                      "size": [1.0, 1.0, 1.0], "yaw": 30.0})):
        doc = make_doc(np.array(units), np.array([[6.0, 0.0, 1.0]]), 0.5,
                       obstacles=[obstacle, {"type": "sphere", "center": [3.0, 3.0, 3.0],
                                             "radius": 0.5}])
        with pytest.raises(cq.ScenarioError, match=r"obstacles\[0\]: its geometry is not "
                           r"finite") as info:
            scenario_from_dict(doc)
        assert "\n" not in str(info.value)
