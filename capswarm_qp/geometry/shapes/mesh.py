"""Triangle-mesh obstacles (``type = "mesh"``): a file read with trimesh, python-fcl BVHs.

Formulation document: ``formulations/secondary_fields.md`` (section "Obstacle shapes").

Schema: ``file`` (OBJ, STL, PLY, OFF, GLB, glTF; a path relative to the scenario file
that stays in its folder tree, a regular file of bounded size and triangle count, read
with trimesh: ``mesh_files.py``),
optional ``scale`` (a number or three, > 0), ``yaw`` [degrees] or ``quaternion`` (w, x,
y, z) and ``translation = [x, y, z]`` [m], applied in that order to the file's vertices,
which must then lie within ``mesh_files.MAX_MESH_COORDINATE`` of the origin.
The mesh should be closed (watertight) for "inside" to mean anything; it is a triangle
soup to python-fcl.

- **Distance** (repulsion, distance rows, checks): a broad phase on the mesh's bounding
  box; only points whose box distance is below ``within`` are queried, one unsigned
  python-fcl distance each between a point-like sphere and the BVH (the witness point w
  on the mesh). Beyond ``within``, and beyond :data:`MESH_FAR` from the box (where
  python-fcl's arithmetic would overflow), the box distance stands in (a lower bound).
  The sign comes from a vectorised ray-parity test (a vertical ray, the triangles whose
  footprint boxes hold the point), run only for points inside the bounding box; a point
  whose ray grazes an edge or a vertex (a shared edge would count zero or two crossings)
  takes the generalised winding number instead, exact off the surface of a closed mesh; the
  normal is (p - w) / |p - w| outside and the opposite inside.
- **Line of sight**: a vectorised segment-triangle test (Moeller-Trumbore) on the
  triangles whose boxes meet the segment's box (python-fcl capsules when grown, of the
  segment's part within the grown box of the mesh).
- **Shadow**: the convex hull of the vertices stands in for the mesh (``angular.py``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from .angular import AngularExtents, AngularShadow, extents_from_points
from .base import ObstacleShape, register
from .kernels import axis_matrix
from .mesh_files import read_mesh
from .posed import ROTATION_KEYS

if TYPE_CHECKING:  # pragma: no cover - typing only
    import fcl
    from matplotlib.axes import Axes

    from ...document import DocumentReader
    from ...settings import ShadowSettings

Array = NDArray[np.float64]
#: Radius of the point-like sphere of the python-fcl queries [m] (added back).
PROBE = 1e-9
#: Most faces drawn per mesh in the 3-D figure.
DRAW_FACES = 3000
#: A vertical ray closer than this to a triangle's edge in plan, relative to the mesh's
#: size, decides the inside test by the winding number instead of the parity [-].
RAY_TOLERANCE = 1e-9
#: (point, triangle) pairs per chunk of the winding number.
WINDING_CHUNK = 200_000
#: Points farther than this from a mesh's bounding box are not queried in python-fcl
#: (which would overflow far away): the box distance stands in, within the box's
#: diagonal of the exact distance [m].
MESH_FAR = 1e50


class _Mesh:
    """One mesh: triangles, boxes, its BVH and convex hull (built once)."""

    def __init__(self, verts: Array, faces: NDArray[np.intp]) -> None:
        import fcl
        from scipy.spatial import ConvexHull

        self.verts, self.faces = verts, faces
        self.tri = verts[faces]  # (f, 3, 3)
        self.lo, self.hi = verts.min(axis=0), verts.max(axis=0)
        self.span = float(np.max(self.hi - self.lo))
        self.tri_lo, self.tri_hi = self.tri.min(axis=1), self.tri.max(axis=1)
        n = np.cross(self.tri[:, 1] - self.tri[:, 0], self.tri[:, 2] - self.tri[:, 0])
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        self.face_normal = np.where(norm > 0, n / np.maximum(norm, 1e-300), [0.0, 0.0, 1.0])
        bvh = fcl.BVHModel()
        bvh.beginModel(len(verts), len(faces))
        bvh.addSubModel(verts, faces)
        bvh.endModel()
        self.bvh = bvh
        self.object = fcl.CollisionObject(bvh, fcl.Transform())
        self.probe = fcl.CollisionObject(fcl.Sphere(PROBE), fcl.Transform())
        self.request = fcl.DistanceRequest(enable_nearest_points=True,
                                           enable_signed_distance=False)
        try:
            self.hull = verts[ConvexHull(verts).vertices]
        except Exception:  # flat or degenerate: every vertex covers it
            self.hull = verts

    def box_distance(self, p: Array) -> tuple[Array, Array]:
        q = np.maximum(np.maximum(self.lo - p, p - self.hi), 0.0)
        big = np.max(q, axis=1)  # the norm scaled by the largest part: no overflow far off
        with np.errstate(invalid="ignore", divide="ignore"):
            r = q / np.where(big > 0, big, 1.0)[:, None]
        d = big * np.sqrt(np.einsum("ka,ka->k", r, r))
        with np.errstate(invalid="ignore", divide="ignore"):
            n = np.where((d > 0)[:, None], q * np.sign(p - 0.5 * (self.lo + self.hi))
                         / d[:, None], [1.0, 0.0, 0.0])
        return d, n

    def exact(self, p: Array) -> tuple[Array, Array]:
        """Unsigned distance and (outward if outside) unit normal, one FCL query each."""
        import fcl

        d = np.empty(p.shape[0])
        n = np.empty((p.shape[0], 3))
        for k, point in enumerate(p):  # near points only (broad phase); no batch API
            self.probe.setTranslation(point)
            res = fcl.DistanceResult()
            dist = fcl.distance(self.probe, self.object, self.request, res)
            w = np.asarray(res.nearest_points[0])
            vec = point - w
            norm = float(np.sqrt(vec @ vec))
            if dist >= 0.0 and norm > 0.0:
                d[k], n[k] = dist + PROBE, vec / norm
            else:  # touching (within the probe): the face normal
                d[k], n[k] = 0.0, self.face_normal[max(int(res.b1), 0)]
        return d, n

    def inside(self, p: Array) -> NDArray[np.bool_]:
        """Inside test for points ``(k, 3)``: ray parity along +z (odd crossings: inside),
        and for a point whose ray passes within ``RAY_TOLERANCE`` of a triangle's edge or
        vertex as seen from above (a shared edge, e.g. a face diagonal, a vertex or a
        vertical wall: parity would count it zero or twice), the generalised winding
        number |w| > 1/2 (solid angles), exact for a closed mesh at any point off it."""
        out = np.zeros(p.shape[0], dtype=bool)
        cand = ((p[:, None, 0] >= self.tri_lo[None, :, 0]) & (p[:, None, 0] <= self.tri_hi[
            None, :, 0]) & (p[:, None, 1] >= self.tri_lo[None, :, 1]) & (
            p[:, None, 1] <= self.tri_hi[None, :, 1]) & (p[:, None, 2] <= self.tri_hi[None, :, 2]))
        ii, ff = np.nonzero(cand)
        if ii.size == 0:
            return out
        t = self.tri[ff]
        x, y = p[ii, 0], p[ii, 1]
        e = [(t[:, (a + 1) % 3, 0] - t[:, a, 0]) * (y - t[:, a, 1])
             - (t[:, (a + 1) % 3, 1] - t[:, a, 1]) * (x - t[:, a, 0]) for a in range(3)]
        # e[a] is twice the signed area of (edge a, point): |e[a]| / |edge a| is the point's
        # distance from the edge's line in the plane
        edge = [np.hypot(t[:, (a + 1) % 3, 0] - t[:, a, 0], t[:, (a + 1) % 3, 1] - t[:, a, 1])
                for a in range(3)]
        tol = RAY_TOLERANCE * self.span
        near = ((np.abs(e[0]) <= tol * edge[0]) | (np.abs(e[1]) <= tol * edge[1])
                | (np.abs(e[2]) <= tol * edge[2]))
        area = e[0] + e[1] + e[2]
        hit = ((e[0] > 0) & (e[1] > 0) & (e[2] > 0)) | ((e[0] < 0) & (e[1] < 0) & (e[2] < 0))
        with np.errstate(invalid="ignore", divide="ignore"):
            # barycentric weights: e[a] belongs to the vertex opposite edge a
            z = (e[1] * t[:, 0, 2] + e[2] * t[:, 1, 2] + e[0] * t[:, 2, 2]) / area
        above = hit & (z > p[ii, 2])
        counts = np.bincount(ii[above], minlength=p.shape[0])
        out = (counts % 2) == 1
        # only an edge the ray can meet above the point makes the parity ambiguous
        graze = near & (np.maximum.reduce([t[:, a, 2] for a in range(3)]) >= p[ii, 2])
        unsure = np.unique(ii[graze])
        if unsure.size:
            out[unsure] = np.abs(self.winding(p[unsure])) > 0.5
        return out

    def winding(self, p: Array) -> Array:
        """The generalised winding number at points ``(k, 3)`` (Van Oosterom and
        Strackee's solid angle of every triangle, summed over 4 pi): +-1 inside a closed
        mesh (the sign is the faces' orientation), 0 outside; in chunks of points."""
        out = np.empty(p.shape[0])
        step = max(1, WINDING_CHUNK // max(self.tri.shape[0], 1))
        for k in range(0, p.shape[0], step):
            q = p[k:k + step]
            a, b, c = (self.tri[None, :, v] - q[:, None] for v in range(3))
            la, lb, lc = (np.sqrt(np.einsum("pfa,pfa->pf", v, v)) for v in (a, b, c))
            num = np.einsum("pfa,pfa->pf", a, np.cross(b, c))
            den = (la * lb * lc + np.einsum("pfa,pfa->pf", a, b) * lc
                   + np.einsum("pfa,pfa->pf", b, c) * la + np.einsum("pfa,pfa->pf", c, a) * lb)
            out[k:k + step] = np.arctan2(num, den).sum(axis=1) / (2.0 * np.pi)
        return out

    def segment_hits(self, a: Array, b: Array) -> NDArray[np.bool_]:
        """Whether segments a-b ``(s, 3)`` cross a triangle (Moeller-Trumbore)."""
        out = np.zeros(a.shape[0], dtype=bool)
        s_lo, s_hi = np.minimum(a, b), np.maximum(a, b)
        near = np.all((s_hi >= self.lo) & (s_lo <= self.hi), axis=1)
        for s in np.flatnonzero(near):  # per segment, vectorised over its triangles
            cand = np.flatnonzero(np.all((self.tri_hi >= s_lo[s]) & (self.tri_lo <= s_hi[s]),
                                         axis=1))
            if cand.size == 0:
                continue
            t = self.tri[cand]
            d = b[s] - a[s]
            e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
            h = np.cross(d, e2)
            det = np.einsum("fa,fa->f", e1, h)
            ok = np.abs(det) > 1e-14
            inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
            sv = a[s] - t[:, 0]
            u = inv * np.einsum("fa,fa->f", sv, h)
            q = np.cross(sv, e1)
            v = inv * (q @ d)
            tt = inv * np.einsum("fa,fa->f", e2, q)
            out[s] = bool(np.any(ok & (u > 0) & (v > 0) & (u + v < 1) & (tt > 0) & (tt < 1)))
        return out


def _clip(a: Array, b: Array, lo: Array, hi: Array) -> tuple[Array, Array] | None:
    """The part of the segment a-b inside the box [lo, hi] (Liang-Barsky), or None."""
    t0, t1 = 0.0, 1.0
    d = b - a
    for k in range(3):
        if d[k] == 0.0:
            if not lo[k] <= a[k] <= hi[k]:
                return None
            continue
        with np.errstate(over="ignore"):
            u, v = (lo[k] - a[k]) / d[k], (hi[k] - a[k]) / d[k]
        t0, t1 = max(t0, min(u, v)), min(t1, max(u, v))
        if t0 > t1:
            return None
    return (a + t0 * d, a + t1 * d) if np.all(np.isfinite(d)) else (
        np.clip(a + t0 * (b - a), lo, hi), np.clip(a + t1 * (b - a), lo, hi))


@register
class Meshes(ObstacleShape):
    """Triangle meshes (module docstring)."""

    type_name: ClassVar[str] = "mesh"
    keys: ClassVar[frozenset[str]] = frozenset({"type", "file", "scale", "translation"}
                                               ) | ROTATION_KEYS

    def __init__(self, meshes: list[_Mesh], tables: list[dict[str, Any]]) -> None:
        self.meshes = meshes
        self.tables = [dict(t) for t in tables]

    @property
    def count(self) -> int:
        return len(self.meshes)

    @classmethod
    def parse(cls, reader: DocumentReader, table: dict[str, Any], path: str
              ) -> dict[str, Any]:
        verts, faces, keys = read_mesh(reader, table, path)
        return {"verts": verts, "faces": faces, "table": keys}

    @classmethod
    def from_members(cls, members: list[dict[str, Any]]) -> Meshes:
        return cls([_Mesh(m["verts"], m["faces"]) for m in members],
                   [m["table"] for m in members])

    def to_tables(self) -> list[dict[str, Any]]:
        return [{"type": self.type_name, **t} for t in self.tables]

    def surface_distance(self, points: Array, within: float | None = None
                         ) -> tuple[Array, Array]:
        lead = points.shape[:-1]
        p = points.reshape(-1, 3)
        d = np.empty((p.shape[0], self.count))
        normal = np.empty((p.shape[0], self.count, 3))
        for c, mesh in enumerate(self.meshes):  # few meshes, each vectorised over points
            d_box, n_box = mesh.box_distance(p)
            d[:, c], normal[:, c] = d_box, n_box
            near = np.flatnonzero((d_box < within if within is not None else True)
                                  & (d_box <= MESH_FAR))
            if near.size == 0:
                continue
            d_u, n_u = mesh.exact(p[near])
            inside = np.zeros(near.size, dtype=bool)
            boxed = d_box[near] <= 0.0
            if boxed.any():
                inside[boxed] = mesh.inside(p[near[boxed]])
            sign = np.where(inside, -1.0, 1.0)
            d[near, c] = sign * d_u
            normal[near, c] = sign[:, None] * n_u
        return d.reshape(lead + (self.count,)), normal.reshape(lead + (self.count, 3))

    def blocks_segment(self, a: Array, b: Array, widen: float = 0.0) -> NDArray[np.bool_]:
        a, b = np.broadcast_arrays(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
        lead = a.shape[:-1]
        A, B = a.reshape(-1, 3), b.reshape(-1, 3)
        out = np.empty((A.shape[0], self.count), dtype=bool)
        for c, mesh in enumerate(self.meshes):
            hit = mesh.segment_hits(A, B)
            # a segment wholly inside crosses no triangle
            hit |= mesh.inside(A) & (mesh.box_distance(A)[0] <= 0.0)
            if widen > 0.0:
                hit |= self._grown_hits(mesh, A, B, widen)
            out[:, c] = hit
        return out.reshape(lead + (self.count,))

    @staticmethod
    def _grown_hits(mesh: _Mesh, A: Array, B: Array, widen: float) -> NDArray[np.bool_]:
        import fcl

        out = np.zeros(A.shape[0], dtype=bool)
        # only the part of a segment within widen of the mesh's box can meet it: clipped
        # to that box, python-fcl sees no coordinates far beyond the mesh's
        lo, hi = mesh.lo - widen, mesh.hi + widen
        for s in range(A.shape[0]):  # rare (drawing and checks), one capsule each
            part = _clip(A[s], B[s], lo, hi)
            if part is None:
                continue
            a, b = part
            d = b - a
            length = float(np.linalg.norm(d))
            rot = axis_matrix(d[None] if length > 0 else np.array([[0.0, 0.0, 1.0]]))[0]
            capsule = fcl.CollisionObject(fcl.Capsule(widen, length),
                                          fcl.Transform(rot, 0.5 * (a + b)))
            out[s] = fcl.collide(capsule, mesh.object, fcl.CollisionRequest(),
                                 fcl.CollisionResult()) > 0
        return out

    def fcl_objects(self) -> list[fcl.CollisionObject]:
        import fcl

        return [fcl.CollisionObject(m.bvh, fcl.Transform()) for m in self.meshes]

    def shadow_model(self, objectives: Array, settings: ShadowSettings) -> AngularShadow:
        return AngularShadow(objectives, self._extents(objectives), settings.widening,
                             settings.offset, settings.blend or 0.0,
                             settings.escape == "tangent")

    def _extents(self, objectives: Array) -> AngularExtents:
        parts = [extents_from_points(objectives, 0.5 * (m.lo + m.hi)[None], m.hull[None])
                 for m in self.meshes]
        return AngularExtents(*(np.concatenate([getattr(p, f) for p in parts], axis=1)
                                for f in ("alpha_c", "D", "beta_lo", "beta_hi", "eps_bot",
                                          "eps_top")))

    def shadow_edges(self, objectives: Array, length: float) -> list[Array]:
        return AngularShadow(objectives, self._extents(objectives), 0.0, 0.0).edges(length)

    def shadow_tops(self, objectives: Array, length: float) -> list[Array]:
        return AngularShadow(objectives, self._extents(objectives), 0.0,
                             0.0).top_edges(length)

    def draw_top(self, ax: Axes) -> None:
        from scipy.spatial import ConvexHull

        for m in self.meshes:
            xy = m.verts[:, :2]
            try:
                idx = ConvexHull(xy).vertices
            except Exception:
                continue
            ax.fill(xy[idx, 0], xy[idx, 1], color="0.7")

    def draw_3d(self, ax: Any, z_top: float) -> None:
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection

        for m in self.meshes:
            step = max(1, int(np.ceil(len(m.faces) / DRAW_FACES)))
            ax.add_collection3d(Poly3DCollection(m.tri[::step], facecolor="0.65", alpha=0.4,
                                                 edgecolor="none"))

    def extent_xy(self) -> Array:
        return np.concatenate([np.array([m.lo[:2], m.hi[:2]]) for m in self.meshes]
                              ) if self.meshes else np.zeros((0, 2))
