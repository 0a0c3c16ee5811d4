"""Closed-form geometry kernels shared by the primitive shapes.

Formulation document: ``formulations/secondary_fields.md`` (section "Obstacle shapes").

Every kernel broadcasts over leading axes (``...``) and over the members of a shape set
(the last axis before the coordinates, ``c``); none loops in Python over points or pairs.
Local frames: a member's rotation ``R`` ``(c, 3, 3)`` holds its local axes as columns, so
a world point p has local coordinates ``(p - center) @ R`` and a local vector n is
``R @ n`` in the world.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

Array = NDArray[np.float64]


def yaw_matrix(yaw_deg: Array) -> Array:
    """Rotations about +z by ``yaw_deg`` [degrees]: ``(c, 3, 3)``."""
    a = np.radians(np.asarray(yaw_deg, dtype=float))
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = c, -s, s, c
    out[..., 2, 2] = 1.0
    return out


def unit_vectors(v: Array) -> Array:
    """``v`` ``(..., k)`` divided by its length, scaled by its largest entry first so that
    no finite nonzero vector overflows or underflows (``[1e200, 0, 0]`` is ``[1, 0, 0]``,
    not NaN)."""
    big = np.max(np.abs(v), axis=-1, keepdims=True)
    w = v / np.where(big > 0.0, big, 1.0)
    out: Array = w / np.linalg.norm(w, axis=-1, keepdims=True)
    return out


def quaternion_matrix(q: Array) -> Array:
    """Rotations of unit quaternions ``(..., 4)`` in the order (w, x, y, z): ``(..., 3, 3)``
    (scipy's ``Rotation``, which takes them scalar last)."""
    q = np.asarray(q, dtype=float)
    flat = np.roll(q.reshape(-1, 4), -1, axis=-1)
    out: Array = Rotation.from_quat(flat).as_matrix().reshape(q.shape[:-1] + (3, 3))
    return out


def axis_matrix(axis: Array) -> Array:
    """A rotation ``(c, 3, 3)`` whose third column is the unit vector along ``axis``."""
    z = unit_vectors(np.asarray(axis, dtype=float))
    helper = np.where((np.abs(z[..., 0]) < 0.9)[..., None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


def to_local(points: Array, center: Array, rot: Array) -> Array:
    """Local coordinates ``(..., c, 3)`` of points ``(..., 3)`` in each member's frame."""
    rel = np.asarray(points)[..., None, :] - center
    return np.einsum("...ca,cab->...cb", rel, rot)


def to_world(vectors: Array, rot: Array) -> Array:
    """World components ``(..., c, 3)`` of local vectors ``(..., c, 3)``."""
    return np.einsum("cab,...cb->...ca", rot, vectors)


def _unit(v: Array, fallback: Array) -> tuple[Array, Array]:
    """v / |v| and |v| over the last axis; ``fallback`` where |v| = 0."""
    norm = np.sqrt(np.einsum("...a,...a->...", v, v))
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where((norm > 0.0)[..., None], v / norm[..., None], fallback)
    return u, norm


def box_sdf(q: Array, half: Array) -> tuple[Array, Array]:
    """Signed distance ``(..., c)`` and outward local normal ``(..., c, 3)`` of local points
    ``q`` to boxes of half sizes ``half`` ``(c, 3)`` (inside: the nearest face's axis)."""
    sign = np.where(q < 0.0, -1.0, 1.0)
    e = np.abs(q) - half
    out_part = np.maximum(e, 0.0)
    n_out, d_out = _unit(sign * out_part, np.array([1.0, 0.0, 0.0]))
    k = np.argmax(e, axis=-1)
    d_in = np.take_along_axis(e, k[..., None], axis=-1)[..., 0]
    n_in = np.zeros(q.shape)
    np.put_along_axis(n_in, k[..., None], np.take_along_axis(sign, k[..., None], -1), -1)
    outside = d_in > 0.0
    return np.where(outside, d_out, d_in), np.where(outside[..., None], n_out, n_in)


def cylinder_sdf(q: Array, radius: Array, half_height: Array) -> tuple[Array, Array]:
    """Signed distance and outward local normal of local points to finite cylinders along
    the local z axis (radius ``(c,)``, z from -half_height to +half_height)."""
    radial, r = _unit(q[..., :2], np.array([1.0, 0.0]))
    er = r - radius
    ez = np.abs(q[..., 2]) - half_height
    sz = np.where(q[..., 2] < 0.0, -1.0, 1.0)
    pr, pz = np.maximum(er, 0.0), np.maximum(ez, 0.0)
    d_out = np.sqrt(pr * pr + pz * pz)
    outside = d_out > 0.0
    with np.errstate(invalid="ignore", divide="ignore"):
        n_out = np.concatenate([radial * (pr / d_out)[..., None], (sz * pz / d_out)[..., None]],
                               axis=-1)
    side = er >= ez
    n_in = np.concatenate([radial * side[..., None], (sz * ~side)[..., None]], axis=-1)
    d = np.where(outside, d_out, np.maximum(er, ez))
    return d, np.where(outside[..., None], n_out, n_in.astype(float))


def capsule_sdf(q: Array, radius: Array, half_length: Array) -> tuple[Array, Array]:
    """Signed distance and outward local normal of local points to capsules around the
    local z segment from -half_length to +half_length."""
    t = np.clip(q[..., 2], -half_length, half_length)
    v = q.copy()
    v[..., 2] = q[..., 2] - t
    n, dist = _unit(v, np.array([1.0, 0.0, 0.0]))
    return dist - radius, n


def segment_point_distance(a: Array, b: Array, p: Array) -> Array:
    """Distance from segments a-b ``(..., 3)`` to points p (broadcast) [m]."""
    ab = b - a
    den = np.einsum("...a,...a->...", ab, ab)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(den > 0.0, np.einsum("...a,...a->...", p - a, ab) / den, 0.0)
    t = np.clip(t, 0.0, 1.0)
    closest = a + t[..., None] * ab - p
    return np.sqrt(np.einsum("...a,...a->...", closest, closest))


def segment_segment_distance(p1: Array, q1: Array, p2: Array, q2: Array) -> Array:
    """Distance between segments p1-q1 and p2-q2 (all ``(..., 3)``, broadcast) [m]
    (Ericson, Real-Time Collision Detection, 5.1.9, vectorised)."""
    d1, d2 = q1 - p1, q2 - p2
    r = p1 - p2
    a = np.einsum("...a,...a->...", d1, d1)
    e = np.einsum("...a,...a->...", d2, d2)
    f = np.einsum("...a,...a->...", d2, r)
    c = np.einsum("...a,...a->...", d1, r)
    b = np.einsum("...a,...a->...", d1, d2)
    den = a * e - b * b
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(den > 1e-300, np.clip((b * f - c * e) / den, 0.0, 1.0), 0.0)
        s = np.where(a > 0.0, s, 0.0)
        t = np.where(e > 0.0, (b * s + f) / e, 0.0)
        # t outside [0, 1]: clamp it and recompute s for the clamped t
        s_lo = np.where(a > 0.0, np.clip(-c / a, 0.0, 1.0), 0.0)
        s_hi = np.where(a > 0.0, np.clip((b - c) / a, 0.0, 1.0), 0.0)
    s = np.where((t < 0.0) | (e <= 0.0), s_lo, np.where(t > 1.0, s_hi, s))
    t = np.clip(t, 0.0, 1.0)
    gap = p1 + s[..., None] * d1 - (p2 + t[..., None] * d2)
    return np.sqrt(np.einsum("...a,...a->...", gap, gap))


def slab_interval(a: Array, d: Array, half: Array) -> tuple[Array, Array]:
    """Parameters [t0, t1] of the part of the lines a + t d (local, ``(..., c, k)`` per
    axis k) inside |x_k| < half_k for every axis k given (open slabs; empty: t0 >= t1)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        t_a = (-half - a) / d
        t_b = (half - a) / d
    parallel = d == 0.0
    inside = np.abs(a) < half
    lo = np.where(parallel, np.where(inside, -np.inf, np.inf), np.minimum(t_a, t_b))
    hi = np.where(parallel, np.where(inside, np.inf, -np.inf), np.maximum(t_a, t_b))
    return lo.max(axis=-1), hi.min(axis=-1)
