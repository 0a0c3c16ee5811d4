"""Secondary fields (eq. 7, 8) and geometry against brute-force and closed-form references."""

from __future__ import annotations

import numpy as np
import pytest

from capswarm_qp.geometry import Obstacles, VerticalCylinders, min_pair_distance, neighbour_pairs
from capswarm_qp.geometry.shadows import line_of_sight
from capswarm_qp.settings import ShadowSettings
from capswarm_qp.step.fields.repulsion import point_repulsion, surface_repulsion, unit_repulsion


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def shadow_field(P: np.ndarray, O: np.ndarray, cyl: VerticalCylinders, widening: float,
                 offset: float) -> tuple[np.ndarray, np.ndarray]:
    return cyl.shadow_model(O, ShadowSettings(widening=widening, offset=offset)).field(P)


def test_unit_repulsion_matches_brute_force(rng: np.random.Generator) -> None:
    P = rng.uniform(0, 2.0, (60, 3))
    rho = 0.5
    v, pairs, _ = unit_repulsion(P, rho)
    ref = np.zeros_like(P)
    count = 0
    for i in range(len(P)):
        for j in range(len(P)):
            d = np.linalg.norm(P[i] - P[j])
            if i != j and d < rho:  # ERRATA item 3: active below rho
                ref[i] += (1 / d - 1 / rho) ** 2 * (P[i] - P[j]) / d
                count += 1
    assert count == 2 * len(pairs) > 0
    np.testing.assert_allclose(v, ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("n", [5, 32, 80])  # vectorised small-n path and KD-tree path
def test_neighbour_pairs_and_min_distance(rng: np.random.Generator, n: int) -> None:
    P = rng.uniform(0, 3.0 * (n / 80) ** (1 / 3), (n, 3))
    found = {tuple(p) for p in neighbour_pairs(P, 0.7).tolist()}
    D = np.linalg.norm(P[:, None] - P[None], axis=2)
    ref = {(i, j) for i in range(n) for j in range(i + 1, n) if D[i, j] < 0.7}
    assert found == ref and len(ref) > 0
    assert min_pair_distance(P) == D[np.triu_indices(n, 1)].min()


def test_coincident_units_get_finite_opposite_pushes() -> None:
    P = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]])
    v, _, _ = unit_repulsion(P, 0.5)
    assert np.all(np.isfinite(v)) and np.linalg.norm(v[0]) > 0
    np.testing.assert_allclose(v[0], -v[1])


def test_cylinder_distance_closed_form(rng: np.random.Generator) -> None:
    cyl = VerticalCylinders(np.array([[3.0, 2.0], [-1.0, 0.5]]), np.array([0.5, 1.2]))
    P = rng.uniform(-4, 6, (200, 3))
    d, normal = cyl.surface_distance(P)
    for c in range(2):
        r = np.hypot(P[:, 0] - cyl.centers[c, 0], P[:, 1] - cyl.centers[c, 1])
        np.testing.assert_allclose(d[:, c], r - cyl.radii[c], atol=1e-14)
    # the normal is horizontal, of unit length, and points from the axis to the point
    assert np.all(normal[..., 2] == 0.0)
    np.testing.assert_allclose(np.linalg.norm(normal, axis=2), 1.0)
    moved = P + 1e-6 * normal[:, 0, :]
    assert np.all(cyl.surface_distance(moved)[0][:, 0] > d[:, 0])


def test_obstacle_repulsion_range_and_direction() -> None:
    cyl = VerticalCylinders(np.array([[0.0, 0.0]]), np.array([0.5]))
    P = np.array([[0.7, 0.0, 3.0], [0.0, 1.2, -1.0]])  # 0.2 and 0.7 from the surface
    d, normal = cyl.surface_distance(P)
    v = surface_repulsion(d, normal, 0.5)
    np.testing.assert_allclose(d[:, 0], [0.2, 0.7])
    np.testing.assert_allclose(v[0], [(1 / 0.2 - 2.0) ** 2, 0, 0])
    np.testing.assert_allclose(v[1], 0.0)


def test_objective_repulsion() -> None:
    O = np.array([[0.0, 0.0, 0.0]])
    P = np.array([[0.0, 0.0, 0.25], [2.0, 0.0, 0.0]])
    diff = P[None] - O[:, None]
    v = point_repulsion(diff, np.linalg.norm(diff, axis=2), 0.5)
    np.testing.assert_allclose(v, [[0, 0, (4.0 - 2.0) ** 2], [0, 0, 0]])


def _geometry(rng: np.random.Generator):
    cyl = VerticalCylinders(np.array([[3.0, 2.0]]), np.array([0.5]))
    O = np.array([[1.0, 0.0, 0.0], [4.0, -2.0, 4.0]])
    P = np.column_stack([rng.uniform(-4, 9, 4000), rng.uniform(-6, 10, 4000),
                         rng.uniform(0, 5, 4000)])
    return cyl, O, P


def test_shadow_mask_equals_segment_through_widened_disk(rng: np.random.Generator) -> None:
    cyl, O, P = _geometry(rng)
    widening = 0.1
    _, mask = shadow_field(P, O, cyl, widening, 0.05)
    for j in range(2):
        D = np.hypot(*(cyl.centers[0] - O[j, :2]))
        r_w = D * np.sin(np.arcsin(0.5 / D) + widening)  # equivalent widened radius
        ref = cyl.blocks_segment(P, O[j], widen=r_w - 0.5)[:, 0]
        assert ref.sum() > 50  # the sample does reach into the shadow
        # an independent formula (closest point on the segment); exclude boundary ties
        assert np.mean(mask[:, j, 0] == ref) > 0.999


def test_shadow_field_pushes_out_of_the_shadow(rng: np.random.Generator) -> None:
    cyl, O, P = _geometry(rng)
    widening, offset = 0.1, 0.05
    for j in range(2):
        v, mask = shadow_field(P, O[j:j + 1], cyl, widening, offset)
        inside = mask[:, 0, 0]
        assert inside.sum() > 50
        oc = cyl.centers[0] - O[j, :2]
        a_c = np.arctan2(oc[1], oc[0])
        beta = np.arcsin(0.5 / np.hypot(*oc)) + widening

        def edge_gap(Q: np.ndarray, o=O[j], a_c=a_c, beta=beta) -> np.ndarray:
            delta = _wrap(np.arctan2(Q[:, 1] - o[1], Q[:, 0] - o[0]) - a_c)
            return np.where(delta <= offset, delta + beta, beta - delta)

        gap = edge_gap(P[inside])
        # (the field computes delta from dot and cross products, the test from two atan2
        # angles: near an edge, gap = delta + beta cancels, so allow round-off of 1e-9)
        np.testing.assert_allclose(np.linalg.norm(v[inside], axis=1), gap**3, rtol=1e-9)
        step = P[inside] + 1e-5 * v[inside] / np.linalg.norm(v[inside], axis=1)[:, None]
        assert np.all(edge_gap(step) < gap)  # every push shrinks the angle to the edge
        assert np.all(v[inside, 2] == 0.0) and np.all(v[~inside] == 0.0)


def test_line_of_sight() -> None:
    cyl = VerticalCylinders(np.array([[0.0, 0.0]]), np.array([1.0]))
    O = np.array([[-3.0, 0.0, 0.0]])
    P = np.array([[3.0, 0.0, 5.0], [3.0, 3.0, 0.0], [-2.0, 0.0, 0.0]])
    assert line_of_sight(P, O, Obstacles([cyl]))[:, 0].tolist() == [False, True, True]


@pytest.mark.parametrize("blend", [0.0, 0.1])
def test_batched_shadow_field_equals_each_swarm_bit_for_bit(rng: np.random.Generator,
                                                            blend: float) -> None:
    """Eq. 8 for B swarms at once (objective-major planes, flat indices) gives each swarm
    the field and mask of its own evaluation exactly, with several triples per unit."""
    B, n, m, c = 16, 12, 3, 3
    O = rng.uniform(-3.0, 3.0, (B, m, 3))
    centers, radii = rng.uniform(-1.5, 1.5, (B, c, 2)), rng.uniform(0.3, 0.8, (B, c))
    P = rng.uniform(-5.0, 5.0, (B, n, 3))
    settings = ShadowSettings(widening=0.2, offset=0.05, blend=blend)
    v, mask = VerticalCylinders(centers, radii).shadow_model(O, settings).field(P)
    assert mask.shape == (B, n, m, c) and (mask.sum(axis=(2, 3)) > 1).any()
    for b in range(B):
        v_b, mask_b = VerticalCylinders(centers[b], radii[b]).shadow_model(
            O[b], settings).field(P[b])
        assert np.array_equal(v[b], v_b) and np.array_equal(mask[b], mask_b)
