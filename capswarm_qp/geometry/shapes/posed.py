"""Shared machinery of the posed primitives (sphere, box, capsule, finite cylinder).

Formulation document: ``formulations/secondary_fields.md`` (section "Obstacle shapes").

A posed primitive set holds per member a centre ``(c, 3)`` [m], a rotation ``(c, 3, 3)``
(local axes as columns) and the table it was read from (written back unchanged). A
subclass gives the local signed distance, the local segment test, points whose convex
hull covers each member (for the shadow's angular box), a triangulated surface for the
figures and the python-fcl geometry; everything else (world frame, shadows, drawing,
plot extent) is here, vectorised over (point, member).
"""

from __future__ import annotations

from abc import abstractmethod
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from .angular import AngularExtents, AngularShadow, extents_from_points
from .base import ObstacleShape
from .kernels import axis_matrix, quaternion_matrix, to_local, to_world, yaw_matrix

if TYPE_CHECKING:  # pragma: no cover - typing only
    import fcl
    from matplotlib.axes import Axes

    from ...document import DocumentReader
    from ...settings import ShadowSettings

Array = NDArray[np.float64]

#: Keys of an optional rotation.
ROTATION_KEYS = frozenset({"yaw", "quaternion"})


def read_rotation(reader: DocumentReader, table: dict[str, Any], path: str
                  ) -> tuple[Array, dict[str, Any]]:
    """A rotation from ``yaw`` [degrees about +z] or a unit ``quaternion`` (w, x, y, z)
    (neither: none), and the keys to write back."""
    if "yaw" in table and "quaternion" in table:
        raise reader.fail(f"{path}.quaternion", "give either yaw or quaternion, not both")
    if "yaw" in table:
        yaw = reader.number(table, "yaw", path)
        return yaw_matrix(np.array(yaw)), {"yaw": yaw}
    if "quaternion" in table:
        q = reader.vector(table, "quaternion", path, 4)
        big = float(np.max(np.abs(q)))
        norm = big * float(np.linalg.norm(q / big)) if big > 0.0 else 0.0
        if abs(norm - 1.0) > 1e-6:
            raise reader.fail(f"{path}.quaternion", f"expected a unit quaternion (w, x, y, "
                                                    f"z), got norm {norm:.6g}")
        return quaternion_matrix(q), {"quaternion": [float(v) for v in q]}
    return np.eye(3), {}


def read_axis_pose(reader: DocumentReader, table: dict[str, Any], path: str
                   ) -> tuple[Array, Array, float, dict[str, Any]]:
    """Centre, rotation (local z along the axis), half length and the keys to write back
    of a capsule or finite cylinder: ``center = [x, y]`` with ``z_min`` and ``z_max``
    (vertical), or ``center = [x, y, z]`` with ``height`` and an optional ``axis``."""
    vertical = "z_min" in table or "z_max" in table
    if vertical:
        for key in ("height", "axis"):
            if key in table:
                raise reader.fail(f"{path}.{key}", "not allowed with z_min/z_max (give "
                                  "center = [x, y] with z_min and z_max, or center = "
                                  "[x, y, z] with height and axis)")
        xy = reader.vector(table, "center", path, 2)
        lo = reader.number(table, "z_min", path)
        hi = reader.number(table, "z_max", path)
        if not hi > lo:
            raise reader.fail(f"{path}.z_max", f"must be > z_min ({lo:g}), got {hi:g}")
        center = np.array([xy[0], xy[1], 0.5 * (lo + hi)])
        vkeys = {"center": [float(v) for v in xy], "z_min": lo, "z_max": hi}
        return center, np.eye(3), 0.5 * (hi - lo), vkeys
    center = reader.vector(table, "center", path, 3)
    height = reader.number(table, "height", path, positive=True)
    keys: dict[str, Any] = {"center": [float(v) for v in center], "height": height}
    rot = np.eye(3)
    if "axis" in table:
        axis = reader.vector(table, "axis", path, 3)
        if not np.any(axis != 0.0):
            raise reader.fail(f"{path}.axis", "expected a nonzero direction, got [0, 0, 0]")
        rot = axis_matrix(axis)
        keys["axis"] = [float(v) for v in axis]
    return center, rot, 0.5 * height, keys


def circle(k: int, radius: Array, outer: bool = True) -> Array:
    """``k`` points ``(c, k, 2)`` of circles of ``radius`` ``(c,)``; ``outer``: on the
    circumscribed polygon's vertices (its hull covers the circle)."""
    a = np.linspace(0.0, 2.0 * np.pi, k, endpoint=False)
    scale = 1.0 / np.cos(np.pi / k) if outer else 1.0
    return (radius[:, None, None] * scale) * np.stack([np.cos(a), np.sin(a)], axis=-1)


class PosedShapes(ObstacleShape):
    """Primitives with a centre and a rotation; see the module docstring."""

    def __init__(self, center: Array, rot: Array, tables: list[dict[str, Any]]) -> None:
        self.center = np.asarray(center, dtype=float).reshape(-1, 3)
        self.rot = np.asarray(rot, dtype=float).reshape(-1, 3, 3)
        self.tables = [dict(t) for t in tables]

    @property
    def count(self) -> int:
        return int(self.center.shape[0])

    def to_tables(self) -> list[dict[str, Any]]:
        return [{"type": self.type_name, **t} for t in self.tables]

    # -- what a subclass gives -----------------------------------------------------
    @abstractmethod
    def local_sdf(self, q: Array) -> tuple[Array, Array]:
        """Signed distance ``(..., c)`` and outward local normal of local points
        ``(..., c, 3)``."""

    @abstractmethod
    def local_blocks(self, a: Array, d: Array, widen: float) -> NDArray[np.bool_]:
        """Whether local segments a + t d, t in [0, 1] (``(..., c, 3)``), pass through
        each member grown by ``widen`` [m] (touching does not block)."""

    @abstractmethod
    def hull_points(self) -> Array:
        """Points ``(c, k, 3)`` [m] (world) whose convex hull covers each member."""

    @abstractmethod
    def surface(self, index: int) -> tuple[Array, NDArray[np.intp]]:
        """Member ``index`` as a triangulated surface (vertices ``(v, 3)``, faces
        ``(f, 3)``), world frame, for the figures."""

    # -- the protocol ----------------------------------------------------------------
    def surface_distance(self, points: Array, within: float | None = None
                         ) -> tuple[Array, Array]:
        d, n_local = self.local_sdf(to_local(points, self.center, self.rot))
        return d, to_world(n_local, self.rot)

    def blocks_segment(self, a: Array, b: Array, widen: float = 0.0) -> NDArray[np.bool_]:
        a_l = to_local(np.asarray(a, dtype=float), self.center, self.rot)
        b_l = to_local(np.asarray(b, dtype=float), self.center, self.rot)
        a_l, b_l = np.broadcast_arrays(a_l, b_l)
        return self.local_blocks(a_l, b_l - a_l, widen)

    def angular_extents(self, objectives: Array) -> AngularExtents:
        """The angular box of every member from the objectives (``angular.py``)."""
        return extents_from_points(objectives, self.center, self.hull_points())

    def shadow_model(self, objectives: Array, settings: ShadowSettings) -> AngularShadow:
        return AngularShadow(objectives, self.angular_extents(objectives), settings.widening,
                             settings.offset, settings.blend or 0.0,
                             settings.escape == "tangent")

    def shadow_edges(self, objectives: Array, length: float) -> list[Array]:
        return AngularShadow(objectives, self.angular_extents(objectives), 0.0,
                             0.0).edges(length)

    def shadow_tops(self, objectives: Array, length: float) -> list[Array]:
        return AngularShadow(objectives, self.angular_extents(objectives), 0.0,
                             0.0).top_edges(length)

    def draw_top(self, ax: Axes) -> None:
        from scipy.spatial import ConvexHull

        for index in range(self.count):
            xy = self.surface(index)[0][:, :2]
            hull = ConvexHull(xy)
            ax.fill(xy[hull.vertices, 0], xy[hull.vertices, 1], color="0.7")

    def draw_3d(self, ax: Any, z_top: float) -> None:
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection

        for index in range(self.count):
            verts, faces = self.surface(index)
            ax.add_collection3d(Poly3DCollection(verts[faces], facecolor="0.7", alpha=0.35,
                                                 edgecolor="0.45", linewidth=0.2))

    def extent_xy(self) -> Array:
        return self.hull_points()[..., :2].reshape(-1, 2)

    def fcl_transforms(self) -> list[fcl.Transform]:
        import fcl

        return [fcl.Transform(R, c) for R, c in zip(self.rot, self.center, strict=True)]
