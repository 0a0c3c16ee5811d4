"""The 3-D shadow field of a general obstacle (eq. 8 generalised): :class:`AngularShadow`.

Formulation document: ``formulations/secondary_fields.md`` (section "Shadows in 3-D").

Seen from objective j, obstacle c blocks a set of directions. The model describes it by
its angular box: azimuths from ``alpha_c - beta_lo`` to ``alpha_c + beta_hi`` and
elevations from ``eps_bot`` to ``eps_top`` (an unbounded vertical cylinder: ``beta_lo =
beta_hi = asin(R / D)``, ``eps_top = +inf``, ``eps_bot = -inf``). Each edge is widened by
``widening`` [rad]. With the mid azimuth alpha_m = alpha_c + (beta_hi - beta_lo) / 2 and
the widened half width beta_w = (beta_lo + beta_hi) / 2 + widening (at most pi/2), the
azimuthal part is eq. (8) verbatim (the equivalent disk of radius D sin beta_w at the
objective-centre distance D decides "behind"); a unit is in the shadow when, in addition,
its elevation eps_R from the objective lies strictly between the widened bottom and top
edges. The escape goes to the nearer of the chosen azimuth edge (depth delta + beta_w or
beta_w - delta, side chosen by the paper's offset) and the top edge (depth
eps_top + widening - eps_R): climbing over a low obstacle is an allowed escape, pushing
along the upward tangent of the unit's direction, [-sin eps cos az, -sin eps sin az,
cos eps], with magnitude depth^3 [rad^3]. Escape under an obstacle is not offered (there
is no ground model, and under is usually the ground). With ``blend`` b > 0 the azimuth
push and the climb are mixed by the smoothstep of (depth_az - depth_top + b) / (2 b).
With eps_top = +inf (no top) the field is eq. (8) to the last bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .shadow_terms import combine_visibility, shallowest_first, triple_visibility

Array = NDArray[np.float64]


@dataclass(frozen=True)
class AngularExtents:
    """Per (objective, member) angular box of a shape set, all ``(m, c)``.

    Attributes:
        alpha_c: Reference azimuth [rad]; ``D`` horizontal distance of the reference
            centre [m]; ``beta_lo``, ``beta_hi`` azimuthal extents below and above alpha_c
            [rad] (>= 0); ``eps_bot``, ``eps_top`` elevation extents [rad] (+-inf: none).
    """

    alpha_c: Array
    D: Array
    beta_lo: Array
    beta_hi: Array
    eps_bot: Array
    eps_top: Array


def extents_from_points(objectives: Array, centers: Array, points: Array) -> AngularExtents:
    """The angular box of points ``(c, k, 3)`` whose convex hull covers each member, from
    objectives ``(m, 3)``, with reference centres ``(c, 3)`` [m].

    Azimuths are exact for polytopes given their vertices (a tangent from outside touches a
    vertex); elevations are exact at the points given (sample edges densely for a close
    bound). An objective whose horizontal position is surrounded by the points gets the
    largest half width (pi/2).
    """
    oc = centers[None, :, :2] - objectives[:, None, :2]  # (m, c, 2)
    D = np.sqrt(np.einsum("mca,mca->mc", oc, oc))
    alpha_c = np.arctan2(oc[..., 1], oc[..., 0])
    rel = points[None, :, :, :] - objectives[:, None, None, :]  # (m, c, k, 3)
    az = np.arctan2(rel[..., 1], rel[..., 0])
    dev = np.angle(np.exp(1j * (az - alpha_c[..., None])))  # wrapped to (-pi, pi]
    beta_lo = np.maximum(-dev.min(axis=-1), 0.0)
    beta_hi = np.maximum(dev.max(axis=-1), 0.0)
    around = beta_lo + beta_hi >= np.pi - 1e-9
    beta_lo = np.where(around, 0.5 * np.pi, beta_lo)
    beta_hi = np.where(around, 0.5 * np.pi, beta_hi)
    horiz = np.sqrt(rel[..., 0] ** 2 + rel[..., 1] ** 2)
    eps = np.arctan2(rel[..., 2], horiz)
    return AngularExtents(alpha_c, D, beta_lo, beta_hi, eps.min(axis=-1), eps.max(axis=-1))


def _smoothstep(x: Array) -> Array:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


class AngularShadow:
    """The static part of the 3-D shadow field for one shape set (module docstring).

    Args:
        objectives: ``(m, 3)`` [m].
        ext: The angular boxes ``(m, c)``.
        widening: The shadow's widening [rad].
        offset: The shadow's offset [rad].
        blend: The switch's blend [rad] (0: the paper's switch).
        tangent: Push around the objective, across the unit's own ray, instead of across
            the shadow's mid axis (``ShadowSettings.escape``).
    """

    def __init__(self, objectives: Array, ext: AngularExtents, widening: float,
                 offset: float, blend: float = 0.0, tangent: bool = False) -> None:
        self.tangent = tangent
        self.objectives = objectives.copy()
        self.objectives_xy = objectives[:, :2].copy()
        self.offset, self.blend, self.widening = offset, blend, widening
        self.n_objectives, self.n_obstacles = ext.D.shape
        self.D = ext.D
        self.alpha_c = ext.alpha_c + 0.5 * (ext.beta_hi - ext.beta_lo)
        half = 0.5 * (ext.beta_lo + ext.beta_hi)
        self.beta = np.minimum(half + widening, 0.5 * np.pi)
        self.r_w = self.D * np.sin(self.beta)
        a_lo = self.alpha_c + offset - 0.5 * np.pi
        a_hi = self.alpha_c + offset + 0.5 * np.pi
        self.dir_lo = np.stack([np.cos(a_lo), np.sin(a_lo)], axis=-1)
        self.dir_hi = np.stack([np.cos(a_hi), np.sin(a_hi)], axis=-1)
        self.axis = np.stack([np.cos(self.alpha_c), np.sin(self.alpha_c)], axis=-1)
        self.cos_beta = np.cos(self.beta)
        self.top = ext.eps_top + widening
        self.bottom = ext.eps_bot - widening
        self.bounded = bool(np.isfinite(self.top).any() or np.isfinite(self.bottom).any())

    def field(self, positions: Array, weight: Array | None = None
              ) -> tuple[Array, NDArray[np.bool_]]:
        """v_LOS ``(n, 3)`` [rad^3] and the in-shadow mask ``(n, m, c)``; ``weight``
        ``(m, n)`` scales the push of each (objective, unit) (None: 1)."""
        n = positions.shape[0]
        m, c = self.n_objectives, self.n_obstacles
        if c == 0 or m == 0:
            return np.zeros((n, 3)), np.zeros((n, m, c), dtype=bool)
        op = positions[:, None, :2] - self.objectives_xy[None, :, :]  # (n, m, 2)
        rng = np.sqrt(np.einsum("nma,nma->nm", op, op))
        along = op[:, :, None, 0] * self.axis[None, :, :, 0] + op[:, :, None, 1] * self.axis[
            None, :, :, 1]  # (n, m, c)
        in_shadow = along > rng[:, :, None] * self.cos_beta[None]
        idx = np.nonzero(in_shadow)
        v = np.zeros((n, 3))
        if idx[0].size == 0:
            return v, in_shadow
        i, j, k = idx
        a = along[idx]
        ax = self.axis[j, k]
        b = op[i, j, 1] * ax[:, 0] - op[i, j, 0] * ax[:, 1]
        r = rng[i, j]
        D, r_w = self.D[j, k], self.r_w[j, k]
        cos_d, sin_d = a / r, b / r
        half_chord = np.sqrt(np.maximum(r_w**2 - (D * sin_d) ** 2, 0.0))
        t_enter = D * cos_d - half_chord
        behind = (r > t_enter) & (r > 0.0)
        eps = None
        if self.bounded:
            dz = positions[i, 2] - self.objectives[j, 2]
            with np.errstate(invalid="ignore"):
                eps = np.arctan2(dz, r)
                behind &= (eps < self.top[j, k]) & (eps > self.bottom[j, k])
        in_shadow[i[~behind], j[~behind], k[~behind]] = False
        i, j, k, a, b = i[behind], j[behind], k[behind], a[behind], b[behind]
        ramp = None
        if self.blend > 0.0:
            depth = (r - t_enter)[behind] / np.maximum(half_chord[behind], 1e-300)
            ramp = _smoothstep(depth)
        delta = np.arctan2(b, a)
        beta = self.beta[j, k]
        if self.tangent:
            # across the unit's own ray, toward decreasing (lo) or increasing (hi) azimuth
            ray = op[i, j] / r[behind][:, None]
            dir_lo = np.column_stack([ray[:, 1], -ray[:, 0]])  # toward the low edge
            dir_hi = -dir_lo
        else:
            dir_lo, dir_hi = self.dir_lo[j, k], self.dir_hi[j, k]
        if self.blend > 0.0:
            w = np.clip((delta - self.offset + self.blend) / (2.0 * self.blend), 0.0, 1.0)
            w = w * w * (3.0 - 2.0 * w)
            push = (((1.0 - w) * (delta + beta) ** 3)[:, None] * dir_lo
                    + (w * (beta - delta) ** 3)[:, None] * dir_hi)
            depth_az = np.minimum(delta + beta, beta - delta)
        else:
            low = delta <= self.offset
            depth_az = np.where(low, delta + beta, beta - delta)
            mag = depth_az ** 3
            push = mag[:, None] * np.where(low[:, None], dir_lo, dir_hi)
        push3 = np.zeros((push.shape[0], 3))
        push3[:, :2] = push
        if eps is not None:
            push3 = self._climb(push3, eps[behind], depth_az, op[i, j], r[behind], j, k)
        if ramp is not None:
            push3 = push3 * ramp[:, None]
        if weight is not None:
            push3 = push3 * weight[j, i][:, None]
        if self.tangent:
            depth = depth_az
            if eps is not None:
                top = self.top[j, k]
                depth = np.minimum(depth, np.where(np.isfinite(top), top - eps[behind],
                                                   np.inf))
            ccw = w if self.blend > 0.0 else (~low).astype(float)
            push3 = push3 * shallowest_first(i, depth, n, ccw, self.widening)[:, None]
        for axis in range(3):
            v[:, axis] = np.bincount(i, weights=push3[:, axis], minlength=n)
        return v, in_shadow

    def visibility(self, positions: Array) -> tuple[Array, Array] | None:
        """The smooth visibility vis_ij ``(m, n)`` and its gradient ``(m, n, 3)`` [1/m]
        (:func:`triple_visibility`, elevation edges included); None when no unit is in
        a widened shadow."""
        n = positions.shape[0]
        m, c = self.n_objectives, self.n_obstacles
        if c == 0 or m == 0:
            return None
        op = positions[:, None, :2] - self.objectives_xy[None, :, :]  # (n, m, 2)
        rng = np.sqrt(np.einsum("nma,nma->nm", op, op))
        along = op[:, :, None, 0] * self.axis[None, :, :, 0] + op[:, :, None, 1] * self.axis[
            None, :, :, 1]  # (n, m, c)
        i, j, k = np.nonzero(along > rng[:, :, None] * self.cos_beta[None])
        r = rng[i, j]
        keep = r > 0.0
        i, j, k, r = i[keep], j[keep], k[keep], r[keep]
        if i.size == 0:
            return None
        a = along[i, j, k]
        ax = self.axis[j, k]
        b = op[i, j, 1] * ax[:, 0] - op[i, j, 0] * ax[:, 1]
        elevation = None
        if self.bounded:
            dz = positions[i, 2] - self.objectives[j, 2]
            elevation = (np.arctan2(dz, r), self.top[j, k], self.bottom[j, k], dz)
        vis_t, grad_t = triple_visibility(
            r, np.arctan2(b, a), b / r, a / r, self.D[j, k], self.r_w[j, k],
            self.beta[j, k], self.widening, op[i, j] / r[:, None], elevation)
        vis, grad = combine_visibility(j * n + i, vis_t, grad_t, m * n)
        return vis.reshape(m, n), grad.reshape(m, n, 3)

    def _climb(self, push: Array, eps: Array, depth_az: Array, op: Array, r: Array,
               j: NDArray[np.intp], k: NDArray[np.intp]) -> Array:
        """Replace (or blend) the azimuth push by the climb where the top edge is nearer."""
        top = self.top[j, k]
        finite = np.isfinite(top)
        if not finite.any():
            return push
        depth_top = np.where(finite, top - eps, np.inf)
        if self.blend > 0.0:
            w_up = np.where(finite, _smoothstep(
                (depth_az - np.where(finite, depth_top, 0.0) + self.blend)
                / (2.0 * self.blend)), 0.0)
        else:
            w_up = (finite & (depth_top < depth_az)).astype(float)
        sel = w_up > 0.0
        if not sel.any():
            return push
        u = op[sel] / r[sel][:, None]
        e = eps[sel]
        up = np.column_stack([-np.sin(e) * u[:, 0], -np.sin(e) * u[:, 1], np.cos(e)])
        ws = w_up[sel][:, None]
        push = push.copy()
        push[sel] = (1.0 - ws) * push[sel] + ws * (depth_top[sel] ** 3)[:, None] * up
        return push

    def top_edges(self, length: float) -> list[Array]:
        """The unwidened top edges as ``(2, 3)`` segments [m] (drawing): each azimuth edge
        raised to the top elevation eps_top, from the obstacle outward over ``length``
        horizontal metres; only for members with a finite top and an azimuth edge."""
        out = []
        half = self.beta - self.widening
        top = self.top - self.widening
        for j in range(self.n_objectives):
            for k in range(self.n_obstacles):
                D, h, e_top = float(self.D[j, k]), float(half[j, k]), float(top[j, k])
                if D <= 0.0 or h >= 0.5 * np.pi - 1e-9 or not np.isfinite(e_top):
                    continue
                start = D * np.cos(h)
                for a in (self.alpha_c[j, k] - h, self.alpha_c[j, k] + h):
                    rise = np.tan(e_top)
                    ray = np.array([np.cos(a), np.sin(a), rise])
                    o = self.objectives[j]
                    out.append(np.array([o + start * ray, o + (start + length) * ray]))
        return out

    def edges(self, length: float) -> list[Array]:
        """The unwidened azimuth edges as ``(2, 2)`` xy segments [m] (drawing)."""
        out = []
        half = self.beta - self.widening
        for j in range(self.n_objectives):
            for k in range(self.n_obstacles):
                D, h = float(self.D[j, k]), float(half[j, k])
                if D <= 0.0 or h >= 0.5 * np.pi - 1e-9:
                    continue
                start = D * np.cos(h)
                for a in (self.alpha_c[j, k] - h, self.alpha_c[j, k] + h):
                    e = np.array([np.cos(a), np.sin(a)])
                    o = self.objectives_xy[j]
                    out.append(np.array([o + start * e, o + (start + length) * e]))
        return out
