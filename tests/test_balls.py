"""The velocity sets' projection and its helpers (``capswarm_qp/backends/balls.py``) at the
unit level: the cases a mutation run left unchecked (half-given rate balls, shape errors,
the batch helpers), each against an independent reference."""

from __future__ import annotations

import numpy as np
import pytest

from capswarm_qp.backends.balls import (
    INSIDE,
    VelocitySets,
    flat_sets,
    outside,
    project,
    subsets,
)


def _speed_only(y: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The projection onto the speed balls written out: y scaled onto |x| <= r."""
    norm = np.linalg.norm(y, axis=1)
    return y * np.minimum(1.0, r / np.maximum(norm, 1e-300))[:, None]


def test_a_centre_without_a_rate_is_the_speed_ball_alone() -> None:
    """Rate balls need both their centres and their radii: with the centres alone the
    projection is the speed balls' (not a rate ball of radius 0 or of garbage)."""
    rng = np.random.default_rng(3)
    y = rng.normal(size=(7, 3)) * 2.0
    r = rng.uniform(0.2, 1.5, 7)
    centre = rng.normal(size=(7, 3))
    half = project(y, VelocitySets(r, centre, None))
    np.testing.assert_array_equal(half.x, project(y, VelocitySets(r)).x)
    np.testing.assert_allclose(half.x, _speed_only(y, r), rtol=1e-15, atol=1e-15)
    assert half.case.dtype == np.int8
    assert set(half.case.tolist()) <= {INSIDE, 1}  # inside or on the speed sphere only


@pytest.mark.parametrize(("make", "message"), [
    (lambda n: (np.zeros((n, 2)), VelocitySets(np.ones(n))),
     "y: shape (4, 2), expected (4, 3) (n = 4 units)"),
    (lambda n: (np.zeros((n, 3)), VelocitySets(np.ones(1))),
     "sets.radius: shape (1,), expected (4,) (n = 4 units)"),
    (lambda n: (np.zeros((n, 3)), VelocitySets(np.ones(n), np.zeros((n - 1, 3)), np.ones(n))),
     "sets.center: shape (3, 3), expected (4, 3) (n = 4 units)"),
    (lambda n: (np.zeros((n, 3)), VelocitySets(np.ones(n), np.zeros((n, 3)), np.ones(1))),
     "sets.rate: shape (1,), expected (4,) (n = 4 units)"),
])
def test_a_mis_shaped_set_is_refused_naming_it(make: object, message: str) -> None:
    """The compiled kernel reads without bounds checks: each mis-shaped input is refused
    before it, with its name, its shape and the shape expected."""
    y, sets = make(4)  # type: ignore[operator]
    with pytest.raises(ValueError) as err:
        project(y, sets)
    assert str(err.value) == message


def test_outside_flags_the_units_beyond_either_ball_by_more_than_the_tolerance() -> None:
    r = np.array([1.0, 1.0, 1.0, 1.0])
    c = np.array([[0.9, 0, 0], [0.0, 0, 0], [0.9, 0, 0], [0.0, 0, 0]])
    s = np.array([0.5, 0.5, 0.5, 0.5])
    q = np.array([[1.0 + 5e-7, 0, 0],  # over the speed ball by 5e-7 relative
                  [0.0, 0.5 + 2e-6, 0],  # over the rate ball by 4e-6 relative
                  [1.0, 0, 0],  # on the speed sphere, 0.1 from the rate centre
                  [0.0, 0, 0.3]])  # inside both
    sets = VelocitySets(r, c, s)
    assert outside(q, sets, 1e-6).tolist() == [False, True, False, False]
    assert outside(q, sets, 1e-7).tolist() == [True, True, False, False]
    # without rate balls only the speed ball counts (centres without radii too)
    assert outside(q, VelocitySets(r), 1e-7).tolist() == [True, False, False, False]
    assert outside(q, VelocitySets(r, c, None), 1e-7).tolist() == [True, False, False, False]
    # on a sphere is not outside, at any tolerance; within half the tolerance neither
    edge = np.array([[1.0, 0, 0], [0.0, 0.5, 0], [1.0 + 5e-7, 0, 0], [0.0, 0.5 + 2.5e-7, 0]])
    zero = np.zeros((4, 3))
    zero[[0, 2]] = [0.9, 0.0, 0.0]
    assert outside(edge, VelocitySets(r, zero, s), 0.0).tolist() == [False, False, True, True]
    assert not outside(edge, VelocitySets(r, zero, s), 1e-6).any()
    # a batch (B, n, 3): the same per swarm
    both = outside(np.stack([q, q]), VelocitySets(np.stack([r, r]), np.stack([c, c]),
                                                  np.stack([s, s])), 1e-7)
    assert both.tolist() == [[True, True, False, False]] * 2


def test_subsets_and_flat_sets_keep_each_swarms_units() -> None:
    B, n = 3, 4
    r = np.arange(B * n, dtype=float).reshape(B, n) + 1.0
    c = np.arange(B * n * 3, dtype=float).reshape(B, n, 3)
    s = r / 10.0
    sets = VelocitySets(r, c, s)
    for index in (np.array([2, 0]), np.array([True, False, True])):
        sub = subsets(sets, index)
        rows = np.flatnonzero(index) if index.dtype == bool else index
        np.testing.assert_array_equal(sub.radius, r[rows])
        np.testing.assert_array_equal(sub.center, c[rows])
        np.testing.assert_array_equal(sub.rate, s[rows])
    flat = flat_sets(sets)
    assert flat.center is not None and flat.rate is not None
    assert flat.radius.shape == (B * n,) and flat.center.shape == (B * n, 3)
    np.testing.assert_array_equal(flat.radius, r.ravel())
    np.testing.assert_array_equal(flat.center, c.reshape(-1, 3))
    np.testing.assert_array_equal(flat.rate, s.ravel())
    bare = VelocitySets(r)
    assert subsets(bare, np.array([1])).center is None and flat_sets(bare).rate is None
