"""The paper's obstacle: vertical cylinders of unbounded height (``type = "cylinder"``).

Formulation document: ``formulations/secondary_fields.md`` (eq. 7 for the distance,
eq. 8 for the shadow). The vehicles may not fly over the paper's obstacle (ERRATA:
settings not stated), so distances, line of sight and shadows are planar: the same at
every height. Everything is vectorised over points and cylinders.

Shadow (eq. 8). For objective j and cylinder c, seen from the objective, the cylinder
subtends the angles alpha_c +- beta with beta = asin(R / D) (D the horizontal
objective-axis distance). The shadow is widened by ``widening`` [rad] on each side ("so
robots can see around the obstacle"): its edges are alpha_L = alpha_c - beta_w and
alpha_H = alpha_c + beta_w, beta_w = beta + widening. A unit is in the shadow when its
horizontal segment to the objective crosses the disk of the equivalent widened radius
D sin(beta_w) (it is behind the obstacle, inside the cone). The split direction
alpha_o = alpha_c + ``offset`` [rad] lies slightly to one side of the exact centre, as
the paper prescribes, to break the symmetry at the centre line.

    alpha_E = alpha_R - alpha_L, alpha_d = alpha_o - pi/2   when alpha_R <= alpha_o
    alpha_E = alpha_H - alpha_R, alpha_d = alpha_o + pi/2   when alpha_R >  alpha_o
    v_LOS   = alpha_E^3 [cos alpha_d, sin alpha_d, 0]

summed over every (unit, objective, cylinder) triple, vectorised over ``(m, c, n)`` planes.
With ``blend`` b > 0 (the smooth law) the field is made continuous where the paper's
switches: the two pushes are mixed by the smoothstep of (alpha_R - alpha_o + b) / (2 b)
within b of alpha_o, and the push ramps in (smoothstep of the depth behind the entry
into the widened disk, over half its chord) instead of starting at full strength on the
shadow's front (``formulations/smooth_commands.md``); b = 0 is the paper's field.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from .angular import AngularExtents
from .base import ObstacleShape, register
from .cone_hits import cone_hits
from .shadow_terms import combine_visibility, shallowest_first, triple_visibility

if TYPE_CHECKING:  # pragma: no cover - typing only
    import fcl
    from matplotlib.axes import Axes

    from ...document import DocumentReader
    from ...settings import ShadowSettings

#: Height of the python-fcl cylinder standing in for the unbounded one [m] (centred at
#: z = 0).
FCL_HEIGHT = 1.0e4


@register
@dataclass(frozen=True)
class VerticalCylinders(ObstacleShape):
    """Vertical cylinders of unbounded height.

    Attributes:
        centers: Axis positions (x, y), shape ``(c, 2)`` [m].
        radii: Radii, shape ``(c,)`` [m].
    """

    type_name: ClassVar[str] = "cylinder"
    keys: ClassVar[frozenset[str]] = frozenset({"type", "center", "radius"})

    centers: NDArray[np.float64]
    radii: NDArray[np.float64]

    @staticmethod
    def empty() -> VerticalCylinders:
        return VerticalCylinders(np.zeros((0, 2)), np.zeros(0))

    @property
    def count(self) -> int:
        return int(self.radii.shape[0])

    # -- schema ------------------------------------------------------------------
    @classmethod
    def resolve(cls, table: dict[str, Any]) -> type[ObstacleShape]:
        """A ``cylinder`` with ``z_min``, ``z_max``, ``height`` or ``axis`` is finite."""
        from .primitives import FiniteCylinders

        if any(key in table for key in ("z_min", "z_max", "height", "axis")):
            return FiniteCylinders
        return cls

    @classmethod
    def parse(cls, reader: DocumentReader, table: dict[str, Any], path: str
              ) -> dict[str, Any]:
        return {"center": reader.vector(table, "center", path, 2),
                "radius": reader.number(table, "radius", path, positive=True)}

    @classmethod
    def from_members(cls, members: list[dict[str, Any]]) -> VerticalCylinders:
        return cls(np.array([m["center"] for m in members], dtype=float).reshape(-1, 2),
                   np.array([m["radius"] for m in members], dtype=float))

    def to_tables(self) -> list[dict[str, Any]]:
        return [{"type": self.type_name, "center": [float(v) for v in c], "radius": float(r)}
                for c, r in zip(self.centers, self.radii, strict=True)]

    # -- distances ---------------------------------------------------------------
    def surface_distance(self, points: NDArray[np.float64], within: float | None = None
                         ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Signed distance [m] ``(n, c)`` (negative inside) and the horizontal outward
        unit normal ``(n, c, 3)`` (a fixed horizontal direction for a point exactly on
        the axis); exact at every altitude (the distance rows use it too). Leading axes
        broadcast: a batch of swarms passes points ``(B, n, 3)`` with a set whose centres
        are ``(B, c, 2)`` and radii ``(B, c)``."""
        # per component (inner loops along the units and cylinders, not along x, y)
        rx = points[..., :, None, 0] - self.centers[..., None, :, 0]
        ry = points[..., :, None, 1] - self.centers[..., None, :, 1]
        r = np.sqrt(rx * rx + ry * ry)
        d = r - self.radii[..., None, :]
        normal = np.zeros(r.shape + (3,))
        on_axis = r <= 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            normal[..., 0] = rx / r
            normal[..., 1] = ry / r
        if on_axis.any():
            normal[on_axis] = (1.0, 0.0, 0.0)
        return d, normal

    def blocks_segment(self, a: NDArray[np.float64], b: NDArray[np.float64],
                       widen: float = 0.0) -> NDArray[np.bool_]:
        """The 2-D test of the projected segment against each disk (radius + widen)."""
        a2 = np.asarray(a)[..., None, :2]
        b2 = np.asarray(b)[..., None, :2]
        ab = b2 - a2
        ac = self.centers - a2
        den = np.einsum("...a,...a->...", ab, ab)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(den > 0.0, np.einsum("...a,...a->...", ac, ab) / den, 0.0)
        t = np.clip(t, 0.0, 1.0)
        closest = a2 + t[..., None] * ab - self.centers
        dist = np.sqrt(np.einsum("...a,...a->...", closest, closest))
        return dist < (self.radii + widen)

    def angular_extents(self, objectives: NDArray[np.float64]) -> AngularExtents:
        """The cylinder as an angular box (``angular.py``): azimuths alpha_c +- asin(R/D),
        no top and no bottom; :class:`AngularShadow` of it is eq. (8) (tested)."""
        oc = self.centers[None, :, :] - objectives[:, None, :2]
        D = np.sqrt(np.einsum("mca,mca->mc", oc, oc))
        half = np.arcsin(np.minimum(self.radii[None, :] / np.maximum(D, 1e-300), 1.0))
        inf = np.full(D.shape, np.inf)
        return AngularExtents(np.arctan2(oc[..., 1], oc[..., 0]), D, half, half, -inf, inf)

    def fcl_objects(self) -> list[fcl.CollisionObject]:
        """Stand-ins of height ``FCL_HEIGHT`` centred at z = 0, for cross-checks near the
        ground only: the step uses the closed form, which holds at every altitude."""
        import fcl

        return [fcl.CollisionObject(fcl.Cylinder(float(r), FCL_HEIGHT),
                                    fcl.Transform(np.array([c[0], c[1], 0.0])))
                for c, r in zip(self.centers, self.radii, strict=True)]

    # -- shadows -----------------------------------------------------------------
    def shadow_model(self, objectives: NDArray[np.float64], settings: ShadowSettings
                     ) -> CylinderShadow:
        return CylinderShadow(objectives, self, settings.widening, settings.offset,
                              settings.blend or 0.0, settings.escape == "tangent")

    def shadow_edges(self, objectives: NDArray[np.float64], length: float
                     ) -> list[NDArray[np.float64]]:
        """Each edge starts at the tangent point and runs ``length`` away from the
        objective."""
        out = []
        for o in objectives:
            for c, r in zip(self.centers, self.radii, strict=True):
                oc = c - o[:2]
                D = float(np.hypot(*oc))
                if D <= r:
                    continue
                a_c, beta = np.arctan2(oc[1], oc[0]), np.arcsin(r / D)
                tangent = np.sqrt(D * D - r * r)
                for a in (a_c - beta, a_c + beta):
                    e = np.array([np.cos(a), np.sin(a)])
                    out.append(np.array([o[:2] + tangent * e, o[:2] + (tangent + length) * e]))
        return out

    # -- drawing -----------------------------------------------------------------
    def _circles(self) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
        a = np.linspace(0.0, 2.0 * np.pi, 100)
        return [(c[0] + r * np.cos(a), c[1] + r * np.sin(a))
                for c, r in zip(self.centers, self.radii, strict=True)]

    def draw_top(self, ax: Axes) -> None:
        for x, y in self._circles():
            ax.fill(x, y, color="0.7")

    def draw_3d(self, ax: Any, z_top: float) -> None:
        for x, y in self._circles():
            for z in (0.0, z_top):
                ax.plot(x, y, np.full_like(x, z), c="0.4", lw=0.8)

    def extent_xy(self) -> NDArray[np.float64]:
        return self.centers


class CylinderShadow:
    """The static part of eq. (8) for vertical cylinders: per (objective, cylinder)
    pair, computed once.

    Attributes (all ``(m, c)``): ``D`` horizontal objective-axis distance [m], ``alpha_c``
    direction of the cylinder from the objective [rad], ``beta`` widened half-angle
    [rad], ``r_w`` equivalent widened radius [m], and the push directions of both sides.
    """

    def __init__(self, objectives: NDArray[np.float64], cylinders: VerticalCylinders,
                 widening: float, offset: float, blend: float = 0.0,
                 tangent: bool = False) -> None:
        #: push around the objective (across the unit's own ray) instead of across the
        #: shadow's mid axis (``ShadowSettings.escape``)
        self.tangent = tangent
        self.widening = widening
        # leading axes: a batch of swarms, objectives (B, m, 3) and centres (B, c, 2)
        self.objectives_xy = objectives[..., :2].copy()
        self.offset = offset
        self.blend = blend
        # (the last axis: a batch's cylinders are (B, c), whose count is B)
        self.n_objectives, self.n_obstacles = objectives.shape[-2], cylinders.radii.shape[-1]
        oc = cylinders.centers[..., None, :, :] - self.objectives_xy[..., :, None, :]
        self.D = np.sqrt(np.einsum("...mca,...mca->...mc", oc, oc))  # (m, c)
        self.alpha_c = np.arctan2(oc[..., 1], oc[..., 0])
        half = np.arcsin(np.minimum(cylinders.radii[..., None, :]
                                    / np.maximum(self.D, 1e-300), 1.0))
        self.beta = np.minimum(half + widening, 0.5 * np.pi)
        self.r_w = self.D * np.sin(self.beta)
        a_lo = self.alpha_c + offset - 0.5 * np.pi  # alpha_d when alpha_R <= alpha_o
        a_hi = self.alpha_c + offset + 0.5 * np.pi  # alpha_d when alpha_R >  alpha_o
        self.dir_lo = np.stack([np.cos(a_lo), np.sin(a_lo)], axis=-1)  # (m, c, 2)
        self.dir_hi = np.stack([np.cos(a_hi), np.sin(a_hi)], axis=-1)
        self.axis = np.stack([np.cos(self.alpha_c), np.sin(self.alpha_c)], axis=-1)
        self.cos_beta = np.cos(self.beta)
        # the objective-major layout of :meth:`field`: (m, 1) columns, and the
        # per-(objective, cylinder) values as flat rows
        self._ox = self.objectives_xy[..., :, 0:1].copy()
        self._oy = self.objectives_xy[..., :, 1:2].copy()
        # the cone test's (L, m, c) planes (:func:`cone_hits`)
        lead = int(np.prod(self.D.shape[:-2], dtype=np.int64))  # (-1 fails on m or c = 0)
        self._planes = tuple(np.ascontiguousarray(v.reshape((lead,) + v.shape[-2:]))
                             for v in (self.axis[..., 0], self.axis[..., 1], self.cos_beta,
                                       self.D, self.r_w))
        self._lo_x, self._lo_y = (self.dir_lo[..., a].reshape(-1) for a in range(2))
        self._hi_x, self._hi_y = (self.dir_hi[..., a].reshape(-1) for a in range(2))
        self._beta_flat = self.beta.reshape(-1)

    def _triples(self, positions: NDArray[np.float64]) -> tuple[Any, ...] | None:
        """The (objective, cylinder, unit) triples inside a widened shadow's cone, as
        flat indices, and their planar geometry (None: no triple in a cone). The
        ``behind`` mask marks those past the front (the entry into the widened disk);
        the returned in-cone mask ``(m, c, n)`` is cleared where they are not."""
        n = positions.shape[-2]
        m, c = self.n_objectives, self.n_obstacles
        if c == 0 or m == 0:
            return None
        opx = positions[..., None, :, 0] - self._ox  # (m, n): p_i - o_j along x, y
        opy = positions[..., None, :, 1] - self._oy
        rng = np.sqrt(opx * opx + opy * opy)
        L = int(np.prod(opx.shape[:-2], dtype=np.int64))
        planes = [p if p.shape[0] == L else np.ascontiguousarray(np.broadcast_to(
            p, (L,) + p.shape[1:])) for p in self._planes]
        out = cone_hits(*(np.ascontiguousarray(v).reshape(L, m, n) for v in (opx, opy, rng)),
                        *planes)
        if out is None:
            return None
        hit, a, b, r, half_chord, t_enter, behind, inside = out
        i = hit % n
        jk = hit // n  # flat (batch, objective, cylinder)
        ij = (hit // (c * n)) * n + i  # flat (batch, objective, unit)
        shadow_t = inside.reshape(opx.shape[:-1] + (c, n))
        return hit, jk, ij, a, b, r, half_chord, t_enter, behind, opx, opy, shadow_t

    def visibility(self, positions: NDArray[np.float64]
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """The smooth visibility vis_ij ``(m, n)`` of each objective from each unit and
        its gradient ``(m, n, 3)`` [1/m] (leading batch axes as :meth:`field`); None
        when no unit is in a widened shadow (every vis_ij = 1). See
        :func:`~capswarm_qp.geometry.shapes.angular.triple_visibility`."""
        t = self._triples(positions)
        if t is None:
            return None
        lead, n = positions.shape[:-2], positions.shape[-2]
        (hit, jk, ij, a, b, r, half_chord, t_enter, behind, opx, opy, _) = t
        ahead = r > 0.0  # in front of the disk too: the ramp starts a half chord before
        hit, jk, ij, a, b, r = (x[ahead] for x in (hit, jk, ij, a, b, r))
        if hit.size == 0:
            return None
        ray = np.stack([opx.reshape(-1)[ij], opy.reshape(-1)[ij]], axis=-1) / r[:, None]
        vis_t, grad_t = triple_visibility(
            r, np.arctan2(b, a), b / r, a / r, self._planes[3].reshape(-1)[jk],
            self._planes[4].reshape(-1)[jk], self._beta_flat[jk], self.widening, ray, None)
        size = int(np.prod(lead, dtype=np.int64)) * self.n_objectives * n
        vis, grad = combine_visibility(ij, vis_t, grad_t, size)
        return (vis.reshape(lead + (self.n_objectives, n)),
                grad.reshape(lead + (self.n_objectives, n, 3)))

    def field(self, positions: NDArray[np.float64],
              weight: NDArray[np.float64] | None = None
              ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """v_LOS ``(n, 3)`` [rad^3] and the in-shadow mask ``(n, m, c)`` (with a batch
        axis, ``(B, n, 3)`` and ``(B, n, m, c)`` from positions ``(B, n, 3)``);
        ``weight`` ``(m, n)`` (``(B, m, n)``) scales the push of each (objective, unit)
        (:func:`~capswarm_qp.geometry.shadows.serving_weight`; None: 1).

        The cone test runs on dot and cross products for every triple (no trigonometry);
        angles are computed only for the triples found inside a shadow. The planes are
        laid out objective-major, ``(m, n)`` and ``(m, c, n)``, so that every array
        operation runs along the units (the per-element arithmetic is that of the
        unit-major eq. 8); selected triples are addressed by flat indices.
        """
        lead, n = positions.shape[:-2], positions.shape[-2]
        m, c = self.n_objectives, self.n_obstacles
        t = self._triples(positions)
        v = np.zeros(lead + (n, 3))
        if t is None:
            return v, np.zeros(lead + (n, m, c), dtype=bool)
        (hit, jk, ij, a, b, r, half_chord, t_enter, behind, opx, opy, shadow_t) = t
        in_shadow = np.moveaxis(shadow_t, -1, -3)  # (n, m, c), a view
        hit, jk, a, b = hit[behind], jk[behind], a[behind], b[behind]
        if self.blend > 0.0:
            # smooth law: the push ramps in from the shadow's front (the entry into the
            # widened disk) to the chord's midpoint, so it is continuous there too
            depth = (r - t_enter)[behind] / np.maximum(half_chord[behind], 1e-300)
            ramp = np.clip(depth, 0.0, 1.0)
            ramp = ramp * ramp * (3.0 - 2.0 * ramp)
        else:
            ramp = None
        delta = np.arctan2(b, a)
        beta = self._beta_flat[jk]
        if self.tangent:
            # across the unit's own ray, toward decreasing (lo) or increasing (hi) azimuth
            rr = r[behind]
            ux, uy = opx.reshape(-1)[ij[behind]] / rr, opy.reshape(-1)[ij[behind]] / rr
            lo_x, lo_y = uy, -ux  # around the objective, toward the low edge
            hi_x, hi_y = -uy, ux
        else:
            lo_x, lo_y, hi_x, hi_y = self._lo_x[jk], self._lo_y[jk], self._hi_x[jk], \
                self._hi_y[jk]
        if self.blend > 0.0:
            w = np.clip((delta - self.offset + self.blend) / (2.0 * self.blend), 0.0, 1.0)
            w = w * w * (3.0 - 2.0 * w)  # smoothstep: 0 on the low side, 1 on the high
            lo, hi = (1.0 - w) * (delta + beta) ** 3, w * (beta - delta) ** 3
            push = [lo * lo_x + hi * hi_x, lo * lo_y + hi * hi_y]
        else:
            low = delta <= self.offset
            mag = np.where(low, delta + beta, beta - delta) ** 3
            push = [mag * np.where(low, lo_x, hi_x), mag * np.where(low, lo_y, hi_y)]
        if ramp is not None:
            push = [p * ramp for p in push]
        if weight is not None:
            wij = weight.reshape(-1)[ij[behind]]
            push = [p * wij for p in push]
        # flat (batch, unit); each unit's triples in (objective, cylinder) order
        unit = (hit // (m * c * n)) * n + hit % n
        if self.tangent:
            ccw = w if self.blend > 0.0 else (~low).astype(float)
            first = shallowest_first(unit, np.minimum(delta + beta, beta - delta),
                                     v.reshape(-1, 3).shape[0], ccw, self.widening)
            push = [p * first for p in push]
        flat = v.reshape(-1, 3)
        for axis_ in range(2):
            flat[:, axis_] = np.bincount(unit, weights=push[axis_], minlength=flat.shape[0])
        return v, in_shadow
