"""The closed-form kernels of ``geometry/shapes/kernels.py`` against references that do
not share their algebra: the segment distance as the least of the interior stationary
point and the four edge distances, the slab interval against dense sampling of the line,
and the cylinder's normals against finite differences of its distance."""

from __future__ import annotations

import numpy as np
import pytest

from capswarm_qp.geometry import VerticalCylinders
from capswarm_qp.geometry.shapes.kernels import (
    box_sdf,
    cylinder_sdf,
    segment_point_distance,
    segment_segment_distance,
    slab_interval,
)
from capswarm_qp.geometry.shapes.vertical_cylinder import CylinderShadow


def _edge_reference(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray
                    ) -> float:
    """min over (s, t) in [0, 1]^2 of |p1 + s d1 - p2 - t d2|: the stationary point of the
    convex quadratic when it lies in the square, else the least edge minimum (an endpoint
    to the other segment, by the point distance sampled densely and then refined)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    best = np.inf
    A = np.array([[d1 @ d1, -(d1 @ d2)], [-(d1 @ d2), d2 @ d2]])
    if abs(np.linalg.det(A)) > 1e-12 * max(1.0, float(np.trace(A))) ** 2:
        s, t = np.linalg.solve(A, [-(d1 @ r), d2 @ r])
        if 0.0 <= s <= 1.0 and 0.0 <= t <= 1.0:
            best = float(np.linalg.norm(r + s * d1 - t * d2))
    grid = np.linspace(0.0, 1.0, 20001)
    for point, a, d in ((p1, p2, d2), (q1, p2, d2), (p2, p1, d1), (q2, p1, d1)):
        gaps = np.linalg.norm(a[None, :] + grid[:, None] * d[None, :] - point[None, :], axis=1)
        k = int(np.argmin(gaps))
        dd = float(d @ d)  # refine on the sampled cell by the 1-D closed form
        t = float(np.clip((point - a) @ d / dd, grid[max(k - 1, 0)],
                          grid[min(k + 1, grid.size - 1)])) if dd > 0.0 else 0.0
        best = min(best, float(np.linalg.norm(a + t * d - point)), float(gaps[k]))
    return best


def test_segment_distance_equals_the_edge_and_interior_reference() -> None:
    rng = np.random.default_rng(5)
    cases = [rng.normal(size=(4, 3)) for _ in range(300)]
    base = rng.normal(size=(4, 3))
    cases += [
        np.array([base[0], base[1], base[0] + 0.3, base[1] + 0.3]),  # parallel, offset
        np.array([base[0], base[1], base[0], base[1]]),  # the same segment
        np.array([base[0], base[1], base[2], base[2]]),  # a point and a segment
        np.array([base[0], base[0], base[2], base[3]]),  # a segment and a point
        np.array([base[0], base[0], base[2], base[2]]),  # two points
        np.array([[0, 0, 0], [2, 0, 0], [1, 0, 0], [3, 0, 0]], float),  # collinear overlap
        np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], float),  # collinear apart
        np.array([[0, 0, 0], [1, 0, 0], [0.5, -1, 1], [0.5, 1, 1]], float),  # crossing
    ]
    P = np.array(cases)
    got = segment_segment_distance(P[:, 0], P[:, 1], P[:, 2], P[:, 3])
    ref = np.array([_edge_reference(*c) for c in P])
    np.testing.assert_allclose(got, ref, rtol=0.0, atol=1e-9)
    assert got.shape == (len(cases),)
    # the special cases' values in closed form
    np.testing.assert_allclose(got[-8:][[1, 5, 6, 7]], [0.0, 0.0, 1.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(got[-4], np.linalg.norm(base[0] - base[2]), atol=1e-15)


def test_segment_point_distance_equals_dense_sampling() -> None:
    rng = np.random.default_rng(6)
    a, b, p = (rng.normal(size=(200, 3)) for _ in range(3))
    b[:5] = a[:5]  # degenerate segments: the distance to the point a
    t = np.linspace(0.0, 1.0, 100001)
    ref = np.array([np.linalg.norm(a[i] + t[:, None] * (b[i] - a[i]) - p[i], axis=1).min()
                    for i in range(len(a))])
    got = segment_point_distance(a, b, p)
    assert np.all(got <= ref + 1e-12) and np.all(ref - got <= 1e-8)


def _sampled_interval(a: np.ndarray, d: np.ndarray, half: np.ndarray, t: np.ndarray
                      ) -> tuple[float, float] | None:
    """The first and last sample t with a + t d strictly inside every slab, or None."""
    x = a[None, :] + t[:, None] * d[None, :]
    inside = np.all(np.abs(x) < half[None, :], axis=1)
    if not inside.any():
        return None
    return float(t[inside][0]), float(t[inside][-1])


def test_slab_interval_equals_dense_sampling_of_the_line() -> None:
    rng = np.random.default_rng(8)
    half = np.array([1.0, 0.5, 2.0])
    t = np.linspace(-20.0, 20.0, 400001)
    step = t[1] - t[0]
    a = rng.uniform(-1.5, 1.5, (150, 3))
    d = rng.normal(size=(150, 3))
    d[:30, 1] = 0.0  # parallel to one pair of faces
    d[30:40] = [1.0, 0.0, 0.0]  # along an axis, exactly
    a[40:45, 1] = 0.5  # in the plane of a face and parallel to it: never inside
    d[40:45, 1] = 0.0
    lo, hi = slab_interval(a, d, half)
    checked = 0
    for i in range(len(a)):
        sampled = _sampled_interval(a[i], d[i], half, t)
        if sampled is None:
            assert not lo[i] < hi[i] - 2 * step, (i, lo[i], hi[i])
            continue
        assert abs(lo[i] - sampled[0]) <= step and abs(hi[i] - sampled[1]) <= step, i
        checked += 1
    assert checked >= 60
    assert not np.any(lo[40:45] < hi[40:45])  # open slabs: a face's plane is outside


def test_slab_interval_of_a_parallel_line_is_everything_or_nothing() -> None:
    half = np.array([1.0, 1.0])
    a = np.array([[0.2, 0.0], [0.2, 1.5], [0.2, 1.0], [0.2, -1.0]])
    d = np.array([[1.0, 0.0]] * 4)
    lo, hi = slab_interval(a, d, half)
    np.testing.assert_array_equal(lo, [-1.2, np.inf, np.inf, np.inf])
    np.testing.assert_array_equal(hi, [0.8, -np.inf, -np.inf, -np.inf])


def test_cylinder_normals_are_unit_and_the_gradient_of_the_distance() -> None:
    rng = np.random.default_rng(9)
    radius, half = np.array([0.7]), np.array([2.0])
    q = rng.uniform(-3.0, 3.0, (400, 1, 3))
    q[:10, :, :2] = 0.0  # on the axis, deep inside and beyond the caps
    q[:5, :, 2] = rng.uniform(-1.0, 1.0, (5, 1))
    d, n = cylinder_sdf(q, radius, half)
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_array_equal(n[:5, 0, 2], 0.0)  # the side is nearest on the axis
    h = 1e-6
    fd = np.stack([(cylinder_sdf(q + h * e, radius, half)[0]
                    - cylinder_sdf(q - h * e, radius, half)[0]) / (2 * h)
                   for e in np.eye(3)], axis=-1)
    # away from the edges and the axis, where the distance is smooth
    r = np.linalg.norm(q[..., :2], axis=-1)
    smooth = (np.abs(r - radius) > 1e-3) & (np.abs(np.abs(q[..., 2]) - half) > 1e-3) & (r > 1e-3)
    inner = (r < radius) & (np.abs(q[..., 2]) < half)
    er, ez = r - radius, np.abs(q[..., 2]) - half
    smooth &= ~inner | (np.abs(er - ez) > 1e-3)  # not on the medial surface
    assert smooth.sum() >= 300
    np.testing.assert_allclose(n[smooth], fd[smooth], atol=1e-6)


def test_box_distance_and_normal_on_inside_and_outside_the_faces() -> None:
    """A point on a face has distance 0 and that face's outward normal; just outside and
    just inside, the same normal; the distance outside is the clamped point's."""
    half = np.array([[1.0, 0.5, 2.0]])
    faces = np.array([[1.0, 0.1, 0.3], [-1.0, 0.2, -1.0], [0.3, 0.5, 0.0], [0.1, -0.5, 1.5],
                      [0.2, 0.1, 2.0], [-0.4, 0.0, -2.0]])
    normals = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
                       float)
    for shift in (0.0, 1e-3, -1e-3):
        d, n = box_sdf((faces + shift * normals)[:, None, :], half)
        np.testing.assert_allclose(d[:, 0], shift, atol=1e-15)
        np.testing.assert_array_equal(n[:, 0], normals)
    rng = np.random.default_rng(10)
    q = rng.uniform(-4.0, 4.0, (500, 1, 3))
    d, n = box_sdf(q, half)
    clamped = np.clip(q[:, 0], -half[0], half[0])
    out = d[:, 0] > 0.0
    assert out.sum() > 400
    np.testing.assert_allclose(d[out, 0], np.linalg.norm(q[out, 0] - clamped[out], axis=1),
                               rtol=1e-13)
    np.testing.assert_allclose(n[out, 0], (q[out, 0] - clamped[out]) / d[out, 0][:, None],
                               atol=1e-13)


def _triples_reference(sh: CylinderShadow, positions: np.ndarray) -> tuple[np.ndarray, ...]:
    """The cone test and the in-cone geometry as numpy array expressions over every
    (objective, cylinder, unit) triple: in-cone flat indices, along, cross, range, half
    chord, entry, behind, and the mask cleared where not behind."""
    n = positions.shape[-2]
    c = sh.n_obstacles
    opx = positions[..., None, :, 0] - sh.objectives_xy[..., :, 0:1]
    opy = positions[..., None, :, 1] - sh.objectives_xy[..., :, 1:2]
    rng = np.sqrt(opx * opx + opy * opy)
    along = (opx[..., :, None, :] * sh.axis[..., 0, None]
             + opy[..., :, None, :] * sh.axis[..., 1, None])
    mask = along > rng[..., :, None, :] * sh.cos_beta[..., None]
    hit = np.flatnonzero(mask)
    ij = (hit // (c * n)) * n + hit % n
    jk = hit // n
    a = along.reshape(-1)[hit]
    b = (opy.reshape(-1)[ij] * sh.axis[..., 0].reshape(-1)[jk]
         - opx.reshape(-1)[ij] * sh.axis[..., 1].reshape(-1)[jk])
    r = rng.reshape(-1)[ij]
    D, r_w = sh.D.reshape(-1)[jk], sh.r_w.reshape(-1)[jk]
    half = np.sqrt(np.maximum(r_w**2 - (D * (b / r)) ** 2, 0.0))
    t_enter = D * (a / r) - half
    behind = (r > t_enter) & (r > 0.0)
    mask.reshape(-1)[hit[~behind]] = False
    return hit, jk, ij, a, b, r, half, t_enter, behind, mask


@pytest.mark.parametrize("batched", [False, True])
def test_the_compiled_cone_test_equals_the_array_expressions(rng: np.random.Generator,
                                                             batched: bool) -> None:
    """CylinderShadow's compiled cone test (``cone_hits``) against the same arithmetic
    as numpy array expressions, bit for bit, one swarm and a batch of swarms with
    objectives and cylinders of their own; no triple in a cone gives None."""
    lead = (3,) if batched else ()
    O = rng.uniform(-5, 5, lead + (4, 3))
    cyl = VerticalCylinders(rng.uniform(-3, 3, lead + (5, 2)),
                            rng.uniform(0.2, 0.9, lead + (5,)))
    P = rng.uniform(-9, 9, lead + (700, 3))
    P[..., :3, :2] = O[..., :1, :2]  # units on an objective: range 0
    for widening, offset in ((0.1, 0.05), (0.0, -0.2)):
        sh = CylinderShadow(O, cyl, widening, offset, 0.05)
        got = sh._triples(P)
        ref = _triples_reference(sh, P)
        assert got is not None and ref[0].size > 200 and 0 < ref[8].sum() < ref[0].size
        hit, jk, ij, a, b, r, half, t_enter, behind, _, _, mask = got
        for x, y in zip((hit, jk, ij, a, b, r, half, t_enter, behind, mask), ref,
                        strict=True):
            np.testing.assert_array_equal(x, y)
    # one objective, one cylinder east of it, units west: no triple in the cone
    one = CylinderShadow(np.zeros(lead + (1, 3)), VerticalCylinders(
        np.full(lead + (1, 2), [3.0, 0.0]), np.full(lead + (1,), 0.5)), 0.1, 0.0)
    west = rng.uniform([-9.0, -9.0, 0.0], [-0.1, 9.0, 3.0], lead + (50, 3))
    assert _triples_reference(one, west)[0].size == 0 and one._triples(west) is None
    assert one._triples(-west) is not None
    # no objective or no cylinder: no triple, and the field is zero
    for m, c in ((0, 2), (2, 0)):
        empty = CylinderShadow(np.zeros(lead + (m, 3)), VerticalCylinders(
            np.zeros(lead + (c, 2)), np.full(lead + (c,), 0.5)), 0.1, 0.0)
        assert empty._triples(west) is None
        v, mask = empty.field(west)
        assert not v.any() and mask.shape == lead + (50, m, c)
