"""The smooth law's shadow terms shared by every shadow model: the shallowest-first
combination of a unit's pushes and the smooth visibility of occlusion-aware coverage
(``formulations/secondary_fields.md``, "Settling where it can see" and "Occlusion in the
coverage")."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def _smoothstep(x: Array) -> Array:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


#: Depth scale of the shallowest-first combination of a unit's shadow pushes [rad].
ESCAPE_TAU = 0.1
#: Head start of a counterclockwise escape in the shallowest-first combination [-]
#: (a multiple of ESCAPE_TAU: at a tie the clockwise push counts exp(-2) as much).
CCW_BIAS = 2.0
#: How much deeper a triple in the widening band only counts in that choice [rad].
BAND_PENALTY = 1.0


def shallowest_first(unit: NDArray[np.intp], depth: Array, units: int,
                     ccw: Array | None = None, widening: float = 0.0) -> Array:
    """Per (unit, objective, obstacle) triple, the factor of its push: omega =
    exp(-(d~ - d~_min) / ESCAPE_TAU), d~ the effective depth below and d~_min the unit's
    smallest. A unit in several shadows follows the one it is nearest to leaving (the
    others' pushes fade with e^(-difference / tau)), so that
    opposite escapes of two shadows (a unit on the mirror line of two objectives behind
    one building) do not cancel into a standstill or into a drift away from both
    (``formulations/secondary_fields.md``, "Settling where it can see").

    Args:
        unit: Flat unit index of each triple ``(t,)``.
        depth: Angular depth of each triple behind its nearest edge ``(t,)`` [rad].
        units: Number of flat units.
        ccw: How much each triple's escape turns counterclockwise about its objective
            (1: the high-azimuth side, 0: the low side, blended between): such an
            escape counts ``CCW_BIAS * ESCAPE_TAU`` shallower, a fixed sense of turning
            like the Crazyflie firmware's sidestep rule, so that two shadows that are
            equally deep never cancel exactly.
        widening: The shadows' widening w [rad]. A triple less than w deep is in the
            band only (the unit sees the objective past the real edge): it counts
            BAND_PENALTY (1 - S(depth / w)) deeper (S the smoothstep), so that a unit
            that sees one objective from its band follows the shadow of one it does
            not see; continuous in the depth.
    """
    eff = depth
    if widening > 0.0:
        eff = eff + BAND_PENALTY * (1.0 - _smoothstep(depth / widening))
    if ccw is not None:
        eff = eff - (CCW_BIAS * ESCAPE_TAU) * ccw
    d_min = np.full(units, np.inf)
    np.minimum.at(d_min, unit, eff)
    out: Array = np.exp(-(eff - d_min[unit]) / ESCAPE_TAU)
    return out


def triple_visibility(r: Array, delta: Array, sin_d: Array, cos_d: Array, D: Array,
                      r_w: Array, beta: Array, widening: float, ray: Array,
                      elevation: tuple[Array, Array, Array, Array] | None
                      ) -> tuple[Array, Array]:
    """Visibility of an objective past one obstacle for units inside its widened
    shadow's cone, and its gradient (``formulations/secondary_fields.md``, "Occlusion
    in the coverage"): per triple ``(t,)`` and ``(t, 3)`` [1/m].

        vis = 1 - S(e / w) S(g),   S(x) = smoothstep(x) = 3x^2 - 2x^3 on [0, 1]

    with e the angular depth inside the widened edge (beta - |delta| in azimuth; the
    top and bottom elevation edges where the shadow has them: the smallest), w the
    widening, so that vis = 0 once the unit is past the real edge and 1 on the widened
    one, and g = (r - D cos delta) / h + 2 the depth of the unit behind a front one half
    chord before the entry into the widened disk of radius r_w (h = sqrt(r_w^2 - D^2
    sin^2 delta) the half chord): the ramp is over before the disk begins, so a unit
    behind any part of it counts as blind, and one in front of it fades in over a half
    chord. With w = 0 the edge is a step (no gradient).

    Args:
        r: Horizontal range from the objective [m]; ``delta`` the azimuth from the
            shadow's axis [rad] (``sin_d``, ``cos_d`` its sine and cosine).
        D: Horizontal objective-obstacle distance [m]; ``r_w`` the widened radius [m];
            ``beta`` the widened half-angle [rad].
        widening: w [rad].
        ray: The unit's horizontal direction from the objective ``(t, 2)``.
        elevation: ``(eps, top, bottom, dz)``: the unit's elevation [rad], the widened
            top and bottom edges [rad] (+-inf: none) and its height above the
            objective [m]; None for a shadow unbounded in elevation.
    """
    t = r.shape[0]
    tang = np.column_stack([-ray[:, 1], ray[:, 0]])  # counterclockwise about the objective
    e = beta - np.abs(delta)
    grad_e = np.zeros((t, 3))
    grad_e[:, :2] = (-np.sign(delta) / r)[:, None] * tang
    if elevation is not None:
        eps, top, bottom, dz = elevation
        R2 = r * r + dz * dz
        grad_eps = np.zeros((t, 3))
        grad_eps[:, :2] = (-dz / R2)[:, None] * ray
        grad_eps[:, 2] = r / R2
        for edge, sign in ((top - eps, -1.0), (eps - bottom, 1.0)):
            nearer = edge < e
            e = np.where(nearer, edge, e)
            grad_e[nearer] = sign * grad_eps[nearer]
    if widening > 0.0:
        x = np.clip(e / widening, 0.0, 1.0)
        s_e = x * x * (3.0 - 2.0 * x)
        ds_e = np.where((x > 0.0) & (x < 1.0), 6.0 * x * (1.0 - x) / widening, 0.0)
    else:
        s_e, ds_e = (e > 0.0).astype(float), np.zeros(t)
    hc = np.maximum(np.sqrt(np.maximum(r_w * r_w - (D * sin_d) ** 2, 0.0)), 1e-12 * D)
    front = r - D * cos_d
    g = front / hc + 2.0
    dhc = -D * D * sin_d * cos_d / hc  # d h / d delta
    dg_delta = D * sin_d / hc - front * dhc / (hc * hc)
    grad_g = np.zeros((t, 3))
    grad_g[:, :2] = (1.0 / hc)[:, None] * ray + (dg_delta / r)[:, None] * tang
    y = np.clip(g, 0.0, 1.0)
    s_g = y * y * (3.0 - 2.0 * y)
    ds_g = np.where((g > 0.0) & (g < 1.0), 6.0 * y * (1.0 - y), 0.0)
    vis = 1.0 - s_e * s_g
    grad = -(ds_e * s_g)[:, None] * grad_e - (s_e * ds_g)[:, None] * grad_g
    return vis, grad


def combine_visibility(index: NDArray[np.intp], vis_t: Array, grad_t: Array, size: int
                       ) -> tuple[Array, Array]:
    """vis_ij = prod_c vis_ijc and its gradient by the product rule, from the triples'
    flat (objective, unit) ``index`` ``(t,)``, values ``(t,)`` and gradients ``(t, 3)``:
    ``(size,)`` and ``(size, 3)`` (1 and 0 where no triple is). A pair with two
    triples at 0 has a zero gradient; no division by a zero factor is made."""
    zero = vis_t <= 0.0
    prod = np.ones(size)
    np.multiply.at(prod, index[~zero], vis_t[~zero])
    zeros = np.bincount(index[zero], minlength=size)
    vis = np.where(zeros > 0, 0.0, prod)
    z = zeros[index]
    others = np.where(zero, np.where(z == 1, prod[index], 0.0),
                      np.where(z == 0, prod[index] / np.where(zero, 1.0, vis_t), 0.0))
    grad = np.zeros((size, 3))
    for axis in range(3):
        grad[:, axis] = np.bincount(index, weights=others * grad_t[:, axis], minlength=size)
    return vis, grad
