"""Closed-form obstacle primitives: spheres, boxes, capsules and finite cylinders.

Formulation document: ``formulations/secondary_fields.md`` (section "Obstacle shapes").

Schema (one ``[[obstacles]]`` table per member; lengths in m, angles in degrees):

- ``type = "sphere"``: ``center = [x, y, z]``, ``radius``.
- ``type = "box"``: ``center = [x, y, z]``, ``size = [sx, sy, sz]`` (full side lengths),
  optional ``yaw`` (about +z) or ``quaternion = [w, x, y, z]`` (unit norm).
- ``type = "capsule"``: ``radius`` and the axis segment, either ``center = [x, y]`` with
  ``z_min``, ``z_max`` (vertical; the caps reach ``radius`` beyond), or
  ``center = [x, y, z]``, ``height`` (segment length) and an optional ``axis``.
- ``type = "cylinder"`` with ``z_min``/``z_max`` or ``height``: a finite cylinder (same
  pose keys as the capsule; the flat ends at the segment's ends). Without them it is the
  paper's unbounded vertical cylinder (``vertical_cylinder.py``).

Distances and normals are exact closed forms (``kernels.py``); inside, the distance is
minus the depth to the nearest surface and the normal points out through it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from .angular import AngularExtents
from .base import register
from .kernels import (
    box_sdf,
    capsule_sdf,
    cylinder_sdf,
    segment_point_distance,
    segment_segment_distance,
    slab_interval,
)
from .posed import ROTATION_KEYS, PosedShapes, circle, read_axis_pose, read_rotation

if TYPE_CHECKING:  # pragma: no cover - typing only
    import fcl

    from ...document import DocumentReader

Array = NDArray[np.float64]
_AXIS_KEYS = frozenset({"center", "z_min", "z_max", "height", "axis"})


def _sphere_mesh(k: int = 12) -> tuple[Array, NDArray[np.intp]]:
    """A unit UV sphere: vertices ``(v, 3)``, faces ``(f, 3)``."""
    th = np.linspace(0.0, np.pi, k + 1)
    ph = np.linspace(0.0, 2.0 * np.pi, 2 * k, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    verts = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1)
    verts = verts.reshape(-1, 3)
    w = 2 * k
    faces = []
    for a in range(k):
        for b in range(w):
            p, q = a * w + b, a * w + (b + 1) % w
            faces += [[p, q, q + w], [p, q + w, p + w]]
    return verts, np.array(faces, dtype=np.intp)


@register
class Spheres(PosedShapes):
    """Spheres (centre, radius)."""

    type_name: ClassVar[str] = "sphere"
    keys: ClassVar[frozenset[str]] = frozenset({"type", "center", "radius"})

    def __init__(self, center: Array, radius: Array, tables: list[dict[str, Any]]) -> None:
        super().__init__(center, np.broadcast_to(np.eye(3), (len(radius), 3, 3)), tables)
        self.radius = np.asarray(radius, dtype=float)

    @classmethod
    def parse(cls, reader: DocumentReader, table: dict[str, Any], path: str
              ) -> dict[str, Any]:
        center = reader.vector(table, "center", path, 3)
        radius = reader.number(table, "radius", path, positive=True)
        return {"center": center, "radius": radius,
                "table": {"center": [float(v) for v in center], "radius": radius}}

    @classmethod
    def from_members(cls, members: list[dict[str, Any]]) -> Spheres:
        return cls(np.array([m["center"] for m in members]).reshape(-1, 3),
                   np.array([m["radius"] for m in members], dtype=float),
                   [m["table"] for m in members])

    def local_sdf(self, q: Array) -> tuple[Array, Array]:
        return capsule_sdf(q, self.radius, np.zeros_like(self.radius))

    def local_blocks(self, a: Array, d: Array, widen: float) -> NDArray[np.bool_]:
        return segment_point_distance(a, a + d, np.zeros(3)) < self.radius + widen

    def hull_points(self) -> Array:
        v, _ = _sphere_mesh(8)
        return self.center[:, None, :] + (self.radius[:, None, None] / np.cos(np.pi / 8)) * v

    def angular_extents(self, objectives: Array) -> AngularExtents:
        """Closed form: azimuths +- asin(R / D_h), elevations eps_c +- asin(R / D)."""
        oc = self.center[None, :, :] - objectives[:, None, :]
        Dh = np.sqrt(oc[..., 0] ** 2 + oc[..., 1] ** 2)
        D3 = np.sqrt(Dh * Dh + oc[..., 2] ** 2)
        R = self.radius[None, :]
        beta = np.arcsin(np.minimum(R / np.maximum(Dh, 1e-300), 1.0))
        beta = np.where(Dh > R, beta, 0.5 * np.pi)
        half = np.arcsin(np.minimum(R / np.maximum(D3, 1e-300), 1.0))
        eps_c = np.arctan2(oc[..., 2], Dh)
        return AngularExtents(np.arctan2(oc[..., 1], oc[..., 0]), Dh, beta, beta,
                              eps_c - half, np.minimum(eps_c + half, 0.5 * np.pi))

    def surface(self, index: int) -> tuple[Array, NDArray[np.intp]]:
        v, f = _sphere_mesh()
        return self.center[index] + self.radius[index] * v, f

    def fcl_objects(self) -> list[fcl.CollisionObject]:
        import fcl

        return [fcl.CollisionObject(fcl.Sphere(float(r)), t)
                for r, t in zip(self.radius, self.fcl_transforms(), strict=True)]


@register
class Boxes(PosedShapes):
    """Boxes (centre, full side lengths, optional yaw or quaternion)."""

    type_name: ClassVar[str] = "box"
    keys: ClassVar[frozenset[str]] = frozenset({"type", "center", "size"}) | ROTATION_KEYS

    def __init__(self, center: Array, rot: Array, size: Array,
                 tables: list[dict[str, Any]]) -> None:
        super().__init__(center, rot, tables)
        self.size = np.asarray(size, dtype=float).reshape(-1, 3)
        self.half = 0.5 * self.size

    @classmethod
    def parse(cls, reader: DocumentReader, table: dict[str, Any], path: str
              ) -> dict[str, Any]:
        center = reader.vector(table, "center", path, 3)
        size = reader.vector(table, "size", path, 3)
        for a, s in enumerate(size):
            if not s > 0.0:
                raise reader.fail(f"{path}.size[{a}]", f"must be > 0, got {s:g}")
        rot, keys = read_rotation(reader, table, path)
        return {"center": center, "size": size, "rot": rot,
                "table": {"center": [float(v) for v in center],
                          "size": [float(v) for v in size], **keys}}

    @classmethod
    def from_members(cls, members: list[dict[str, Any]]) -> Boxes:
        return cls(np.array([m["center"] for m in members]).reshape(-1, 3),
                   np.array([m["rot"] for m in members]).reshape(-1, 3, 3),
                   np.array([m["size"] for m in members]), [m["table"] for m in members])

    def local_sdf(self, q: Array) -> tuple[Array, Array]:
        return box_sdf(q, self.half)

    def local_blocks(self, a: Array, d: Array, widen: float) -> NDArray[np.bool_]:
        t0, t1 = slab_interval(a, d, self.half + widen)
        return (np.maximum(t0, 0.0) < np.minimum(t1, 1.0))

    def _corners(self) -> Array:
        signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)],
                         dtype=float)
        local = signs[None, :, :] * self.half[:, None, :]  # (c, 8, 3)
        return self.center[:, None, :] + np.einsum("cab,ckb->cka", self.rot, local)

    def hull_points(self) -> Array:
        corners = self._corners()
        edges = [(a, b) for a in range(8) for b in range(a + 1, 8)
                 if bin(a ^ b).count("1") == 1]
        t = np.linspace(0.0, 1.0, 9)[1:-1]
        pts = [corners]
        for a, b in edges:  # edge samples: elevations peak inside an edge
            pts.append(corners[:, a, None, :] + t[None, :, None]
                       * (corners[:, b] - corners[:, a])[:, None, :])
        return np.concatenate(pts, axis=1)

    def surface(self, index: int) -> tuple[Array, NDArray[np.intp]]:
        faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                          [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
        return self._corners()[index], faces

    def fcl_objects(self) -> list[fcl.CollisionObject]:
        import fcl

        return [fcl.CollisionObject(fcl.Box(*(float(v) for v in s)), t)
                for s, t in zip(self.size, self.fcl_transforms(), strict=True)]


class _AxisShapes(PosedShapes):
    """Capsules and finite cylinders: a radius around a local z segment."""

    def __init__(self, center: Array, rot: Array, radius: Array, half: Array,
                 tables: list[dict[str, Any]]) -> None:
        super().__init__(center, rot, tables)
        self.radius = np.asarray(radius, dtype=float)
        self.half_length = np.asarray(half, dtype=float)

    @classmethod
    def parse(cls, reader: DocumentReader, table: dict[str, Any], path: str
              ) -> dict[str, Any]:
        radius = reader.number(table, "radius", path, positive=True)
        center, rot, half, keys = read_axis_pose(reader, table, path)
        return {"center": center, "rot": rot, "radius": radius, "half": half,
                "table": {**keys, "radius": radius}}

    @classmethod
    def from_members(cls, members: list[dict[str, Any]]) -> _AxisShapes:
        return cls(np.array([m["center"] for m in members]).reshape(-1, 3),
                   np.array([m["rot"] for m in members]).reshape(-1, 3, 3),
                   np.array([m["radius"] for m in members], dtype=float),
                   np.array([m["half"] for m in members], dtype=float),
                   [m["table"] for m in members])

    def _ends(self) -> tuple[Array, Array]:
        axis = self.rot[:, :, 2]
        return (self.center - self.half_length[:, None] * axis,
                self.center + self.half_length[:, None] * axis)


@register
class Capsules(_AxisShapes):
    """Capsules: every point within ``radius`` of the axis segment."""

    type_name: ClassVar[str] = "capsule"
    keys: ClassVar[frozenset[str]] = frozenset({"type", "radius"}) | _AXIS_KEYS

    def local_sdf(self, q: Array) -> tuple[Array, Array]:
        return capsule_sdf(q, self.radius, self.half_length)

    def local_blocks(self, a: Array, d: Array, widen: float) -> NDArray[np.bool_]:
        top = np.zeros(self.half_length.shape + (3,))
        top[:, 2] = self.half_length
        return segment_segment_distance(a, a + d, -top, top) < self.radius + widen

    def hull_points(self) -> Array:
        v, _ = _sphere_mesh(8)
        lo, hi = self._ends()
        r = (self.radius / np.cos(np.pi / 8))[:, None, None]
        return np.concatenate([lo[:, None, :] + r * v, hi[:, None, :] + r * v], axis=1)

    def surface(self, index: int) -> tuple[Array, NDArray[np.intp]]:
        v, f = _sphere_mesh()
        v = v.copy()
        v[:, 2] += np.where(v[:, 2] >= 0.0, 1.0, -1.0) * self.half_length[index] / max(
            self.radius[index], 1e-12)
        return self.center[index] + self.radius[index] * v @ self.rot[index].T, f

    def fcl_objects(self) -> list[fcl.CollisionObject]:
        import fcl

        return [fcl.CollisionObject(fcl.Capsule(float(r), float(2 * h)), t)
                for r, h, t in zip(self.radius, self.half_length, self.fcl_transforms(),
                                   strict=True)]


class FiniteCylinders(_AxisShapes):
    """Finite cylinders (``type = "cylinder"`` with a height; chosen by
    :meth:`VerticalCylinders.resolve`)."""

    type_name: ClassVar[str] = "cylinder"
    keys: ClassVar[frozenset[str]] = frozenset({"type", "radius"}) | _AXIS_KEYS

    def local_sdf(self, q: Array) -> tuple[Array, Array]:
        return cylinder_sdf(q, self.radius, self.half_length)

    def local_blocks(self, a: Array, d: Array, widen: float) -> NDArray[np.bool_]:
        h = self.half_length + widen
        t0, t1 = slab_interval(a[..., 2:], d[..., 2:], h[:, None])
        t0, t1 = np.maximum(t0, 0.0), np.minimum(t1, 1.0)
        ok = t0 < t1
        t0, t1 = np.where(ok, t0, 0.0), np.where(ok, t1, 0.0)
        p = a[..., :2] + t0[..., None] * d[..., :2]
        q = a[..., :2] + t1[..., None] * d[..., :2]
        near = segment_point_distance(p, q, np.zeros(2))
        return ok & (near < self.radius + widen)

    def hull_points(self) -> Array:
        ring = circle(32, self.radius)
        ring3 = np.concatenate([ring, np.zeros(ring.shape[:-1] + (1,))], axis=-1)
        lo, hi = self._ends()
        world = np.einsum("cab,ckb->cka", self.rot, ring3)
        return np.concatenate([lo[:, None, :] + world, hi[:, None, :] + world], axis=1)

    def surface(self, index: int) -> tuple[Array, NDArray[np.intp]]:
        k = 24
        ring = circle(k, self.radius[index:index + 1], outer=False)[0]
        h = self.half_length[index]
        local = np.concatenate([np.column_stack([ring, np.full(k, -h)]),
                                np.column_stack([ring, np.full(k, h)]),
                                [[0.0, 0.0, -h], [0.0, 0.0, h]]])
        faces = []
        for a in range(k):
            b = (a + 1) % k
            faces += [[a, b, k + b], [a, k + b, k + a], [2 * k, b, a],
                      [2 * k + 1, k + a, k + b]]
        return (self.center[index] + local @ self.rot[index].T,
                np.array(faces, dtype=np.intp))

    def fcl_objects(self) -> list[fcl.CollisionObject]:
        import fcl

        return [fcl.CollisionObject(fcl.Cylinder(float(r), float(2 * h)), t)
                for r, h, t in zip(self.radius, self.half_length, self.fcl_transforms(),
                                   strict=True)]
