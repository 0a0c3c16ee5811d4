"""Where a unit sees what it serves: the geodesic sight escape (``shadows.escape =
"geodesic"``, the smooth law's default).

Formulation document: ``formulations/secondary_fields.md`` ("The geodesic sight escape").

For each swarm a grid covers the region of its starts and objectives (a margin of
``MARGIN_FRACTION`` of their extent, at least ``MARGIN`` m, grown over the obstacles that
reach into it, inside the work area) with at most ``CELLS`` cells. A cell is FREE when its
surface distance to every obstacle exceeds the clearance (the obstacle repulsion's range:
nearer, the repulsion is a wall that no push gets past), BLOCKED within the largest body
plus d_safe, BAND between; and *lit* for objective j when it lies in no widened shadow of
j (the shadow model of each shape: the test of the in-shadow mask of eq. 8). For a set S
of objectives a unit serves, phi_S is the path length through free and band cells
(Dijkstra over the 26-neighbour graph, a metre of band counting ``BAND_COST``) to the
nearest free cell lit for every j in S. When no free cell is lit for all of S, the
shadows are narrowed (their widening times each of ``NARROWER`` in turn, down to a
quarter of it: still past the real edge) and the first narrowing with such a cell is
taken; when none has one, phi_S leads to the free cells lit for the most of S at the
full widening. Inside blocked cells phi_S continues as the nearest
known cell's value plus the straight distance to it, so that its gradient points out.

A unit that serves objectives (serving weight w_ij > ``SERVES``, a share of V_j of 2.5 %
or more) moves down phi_S, S the set it serves:

    u_i = -v_max,i S(phi_S / L) w_i grad phi_S     [m/s]

with S the smoothstep, L = ``LENGTH`` and w_i its largest serving weight in S (|grad phi|
is 1 in free space, BAND_COST in the band; the law clips at v_max): with w_i = 1 the
gradient of the bounded potential sum_i v_max,i L Psi(phi_S,i / L), Psi' = S, whose minimum
(0) is the lit set, so the unit stops where it sees, and the null-space projection of the
law keeps a descent direction of it. The escape
acts on every serving unit, not only inside a widened shadow: phi_S already vanishes
where the unit sees, and a switch at the shadow's edge made units chatter there.

phi_S is computed once per (swarm, S), when a unit first serves S, and read by trilinear
interpolation of phi and of its central-difference gradient. A swarm's grid depends on
its own scenario only (a batch gives its swarms' results one by one); every step is
vectorised over the units and swarms, with one dictionary look-up per distinct
(swarm, S).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from functools import partial
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .shadows import ShadowField

Array = NDArray[np.float64]

#: Most grid cells per swarm.
CELLS = 120_000
#: Smallest margin of the grid around the starts and objectives [m].
MARGIN = 3.0
#: Margin of the grid as a fraction of the largest extent of the starts and objectives.
MARGIN_FRACTION = 0.5
#: Path distance over which the escape ramps up to the speed limit [m].
LENGTH = 1.0
#: Serving weight above which a unit counts as serving an objective [-]: 1/2 is a share
#: of 2.5 % of V_j at the smooth law's serving share of 5 %. (At 0.1, a share of about
#: 1 %, the share from which the run summary counts a unit that does not see as blind,
#: one unit of swarm_100.toml was still moving at 60 s, with 2.2 % command sign changes.)
SERVES = 0.5
#: Cost per metre of a path through the band near an obstacle, where its repulsion acts
#: (a unit pressed there by the task still slides along the obstacle toward sight) [-].
BAND_COST = 3.0
#: Fractions of the shadows' widening tried in turn when no free cell is lit for every
#: objective a unit serves (``random_scenario(8, 3, 6, seed=7)``: none at the widening
#: 0.1 rad, 1,066 of 109,839 free cells at 0.05 rad) [-].
NARROWER = (0.5, 0.25)
#: Kinds of cell.
FREE, BAND, BLOCKED = 0, 1, 2

_OFFSETS = np.array([(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1)
                     for dz in (-1, 0, 1) if (dx, dy, dz) > (0, 0, 0)], dtype=np.intp)


#: the offsets of a cell's 8 corners ``(8, 3)``
CORNERS = np.array([[(c >> 2) & 1, (c >> 1) & 1, c & 1] for c in range(8)], dtype=np.intp)


def grid_dims(extent: Array, cells: int) -> NDArray[np.intp]:
    """Points per axis ``(3,)`` of a grid over a box of ``extent`` ``(3,)`` [m] with at most
    about ``cells`` points, spaced alike on every axis."""
    extent = np.maximum(extent, 1e-6)
    h = (float(np.prod(extent)) / cells) ** (1.0 / 3.0)
    dims: NDArray[np.intp] = np.maximum(np.floor(extent / h).astype(np.intp) + 1, 2)
    return dims


class _Swarm:
    """One swarm's grid: origin, spacing, free and lit masks (built on first use)."""

    def __init__(self, lo: Array, hi: Array, dims: NDArray[np.intp]) -> None:
        self.lo = lo
        self.h = (hi - lo) / (dims - 1)
        self.dims = dims
        self.kind: NDArray[np.int8] | None = None  # FREE, BAND or BLOCKED per cell
        #: per narrowing level, the lit mask ``(cells, m)`` (built when first asked for)
        self.lit: dict[int, NDArray[np.bool_]] = {}

    def points(self) -> Array:
        axes = [self.lo[a] + self.h[a] * np.arange(self.dims[a]) for a in range(3)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


class SightPool:
    """The geodesic sight escape of B swarms of equal (n, m) (B = 1: one swarm).

    Args:
        regions: Per swarm ``(lo (3,), hi (3,))`` of its grid [m].
        masks: Per swarm its :class:`SightMasks` (or an object with the same ``levels``,
            ``kind(points)`` and ``lit(points, level)``).
        n_objectives: m.
        cells: Most cells per swarm.
    """

    def __init__(self, regions: Sequence[tuple[Array, Array]], masks: Sequence[Any],
                 n_objectives: int, cells: int = CELLS) -> None:
        self.m = n_objectives
        self.swarms = [_Swarm(np.asarray(lo, float), np.asarray(hi, float),
                              grid_dims(np.asarray(hi, float) - np.asarray(lo, float), cells))
                       for lo, hi in regions]
        self.masks = list(masks)
        self.lo = np.array([s.lo for s in self.swarms])  # (B, 3)
        self.h = np.array([s.h for s in self.swarms])  # (B, 3)
        self.dims = np.array([s.dims for s in self.swarms])  # (B, 3): each swarm its own
        #: phi of every built (swarm, served set), flat, one after the other
        self.grids: list[Array] = []
        #: per built grid, phi and its central differences (one-sided on the border)
        #: ``(cells, 4)``: the trilinear look-up reads 8 rows, not 56 values
        self._tables: list[Array] = []
        self._flat: Array | None = None
        self._start = np.zeros(0, dtype=np.intp)
        self._index: dict[bytes, int] = {}
        #: the last call of :meth:`_entries`: its rows and its answer
        self._last: tuple[NDArray[np.intp], NDArray[np.bool_], NDArray[np.intp]] | None = None

    # -- construction ------------------------------------------------------------
    def _masks(self, b: int) -> _Swarm:
        sw = self.swarms[b]
        if sw.kind is None:
            sw.kind = np.asarray(self.masks[b].kind(sw.points()), dtype=np.int8)
        return sw

    def _lit(self, b: int, level: int) -> NDArray[np.bool_]:
        """Swarm b's lit mask ``(cells, m)`` at narrowing ``level`` (0: the widening)."""
        sw = self.swarms[b]
        got = sw.lit.get(level)
        if got is None:
            got = sw.lit[level] = np.asarray(self.masks[b].lit(sw.points(), level),
                                             dtype=bool)
        return got

    def _graph(self, sw: _Swarm) -> Any:
        """The 26-neighbour graph of the cells a unit may cross: edge length times the
        mean cost of its two cells (1 free, BAND_COST in the band), none into BLOCKED."""
        from scipy.sparse import coo_matrix

        dims = tuple(int(d) for d in sw.dims)
        idx = np.arange(int(np.prod(dims))).reshape(dims)
        assert sw.kind is not None
        cost = np.where(sw.kind == FREE, 1.0, BAND_COST)
        open_ = sw.kind != BLOCKED
        rows, cols, weights = [], [], []
        for off in _OFFSETS:
            a = idx[tuple(slice(max(0, -o), d - max(0, o)) for o, d in zip(off, dims, strict=True))]
            b = idx[tuple(slice(max(0, o), d - max(0, -o)) for o, d in zip(off, dims, strict=True))]
            a, b = a.ravel(), b.ravel()
            ok = open_[a] & open_[b]
            a, b = a[ok], b[ok]
            rows.append(a)
            cols.append(b)
            weights.append(float(np.linalg.norm(off * sw.h)) * 0.5 * (cost[a] + cost[b]))
        size = idx.size
        return coo_matrix((np.concatenate(weights), (np.concatenate(rows),
                                                     np.concatenate(cols))),
                          shape=(size, size)).tocsr()

    def _build(self, b: int, served: NDArray[np.bool_]) -> Array:
        """phi_S ``(cells,)`` [m] of swarm b for the served set ``served`` ``(m,)``."""
        from scipy.ndimage import distance_transform_edt
        from scipy.sparse.csgraph import dijkstra

        sw = self._masks(b)
        assert sw.kind is not None
        dims = tuple(int(d) for d in sw.dims)
        free = sw.kind == FREE
        blind = (~self._lit(b, 0)[:, served]).sum(axis=1)
        if free.any() and blind[free].min() > 0:  # no free cell sees all: narrow
            for level in range(1, self.masks[b].levels):
                narrow = (~self._lit(b, level)[:, served]).sum(axis=1)
                if narrow[free].min() == 0:
                    blind = narrow
                    break
        phi = np.full(blind.shape[0], np.inf)
        if free.any():
            best = int(blind[free].min())
            sources = np.flatnonzero(free & (blind == best))
            phi = dijkstra(self._graph(sw), directed=False, indices=sources, min_only=True)
        known = np.isfinite(phi) & (sw.kind != BLOCKED)
        if not known.any():  # nothing reachable: no escape anywhere
            return np.zeros(blind.shape[0])
        gap, nearest = distance_transform_edt(~known.reshape(dims), sampling=sw.h,
                                              return_indices=True)
        flat = np.ravel_multi_index(tuple(nearest), dims).ravel()
        out: Array = np.where(known, phi, phi[flat] + gap.ravel())
        return out

    def _entries(self, b: NDArray[np.intp], served: NDArray[np.bool_]) -> NDArray[np.intp]:
        """Pool index of each (swarm, served set) row ``b`` ``(k,)``, ``served`` ``(k, m)``,
        building the new ones (a dictionary look-up per distinct row, not per unit; the
        last answer again when the rows are the last call's, as on most steps)."""
        last = self._last
        if (last is not None and last[0].shape == b.shape and last[1].shape == served.shape
                and np.array_equal(last[0], b) and np.array_equal(last[1], served)):
            return last[2]
        rows = np.column_stack([b.astype(np.int64).view(np.uint8).reshape(b.size, -1),
                                np.packbits(served, axis=1)])
        uniq, first, inverse = np.unique(rows, axis=0, return_index=True,
                                         return_inverse=True)
        ids = np.empty(uniq.shape[0], dtype=np.intp)
        for u, (row, r) in enumerate(zip(uniq, first, strict=True)):
            key = row.tobytes()
            got = self._index.get(key)
            if got is None:
                got = len(self.grids)
                self.grids.append(self._build(int(b[r]), served[r]))
                self._tables.append(self._table(int(b[r]), self.grids[-1]))
                self._index[key] = got
                self._flat = None
            ids[u] = got
        out: NDArray[np.intp] = ids[inverse.reshape(-1)]
        self._last = (b.copy(), served.copy(), out)
        return out

    def _table(self, b: int, phi: Array) -> Array:
        """phi ``(cells,)`` of swarm ``b`` with its gradient by central differences
        (one-sided on the border): ``(cells, 4)``."""
        dims = tuple(int(d) for d in self.dims[b])
        grid = phi.reshape(dims)
        out = np.empty((phi.size, 4))
        out[:, 0] = phi
        for a in range(3):
            out[:, 1 + a] = np.gradient(grid, float(self.h[b, a]), axis=a,
                                        edge_order=1).ravel()
        return out

    # -- evaluation --------------------------------------------------------------
    def _lookup(self, entry: NDArray[np.intp], b: NDArray[np.intp], p: Array
                ) -> tuple[Array, Array]:
        """phi ``(k,)`` and its gradient ``(k, 3)`` at points ``p`` ``(k, 3)`` of swarms
        ``b`` on pool entries ``entry`` (trilinear; outside the grid, continued by the
        distance to its box)."""
        if self._flat is None:
            self._flat = np.concatenate(self._tables)
            self._start = np.cumsum([0] + [g.size for g in self.grids[:-1]]).astype(np.intp)
        grid, dims = self._flat, self.dims[b]  # (k, 3) per point: its swarm's grid
        stride = np.stack([dims[:, 1] * dims[:, 2], dims[:, 2], np.ones_like(dims[:, 2])],
                          axis=1)
        base = self._start[entry]
        x = (p - self.lo[b]) / self.h[b]
        inside = np.all((x >= 0.0) & (x <= dims - 1), axis=1)
        i0 = np.clip(np.floor(x).astype(np.intp), 0, dims - 2)
        t = np.clip(x - i0, 0.0, 1.0)
        # outside the grid: phi at the nearest point of its box plus the straight distance
        # to it, so that a unit that left the region is led back (the gradient of that
        # distance on the clamped axes, of phi on the others)
        clamped = np.clip(x, 0.0, dims - 1.0)
        away = (x - clamped) * self.h[b]  # (k, 3) [m]
        gone = np.sqrt(np.einsum("ka,ka->k", away, away))
        # the 8 corners at once: weights (k, 8), rows of the table (k, 8)
        w = np.prod(np.where(CORNERS[None] == 1, t[:, None, :], 1.0 - t[:, None, :]), axis=2)
        cell = base[:, None] + np.einsum("kca,ka->kc", i0[:, None, :] + CORNERS[None], stride)
        both = np.einsum("kc,kcv->kv", w, grid[cell])  # phi and its gradient, trilinear
        phi, grad = both[:, 0].copy(), both[:, 1:].copy()
        out = ~inside
        if out.any():
            phi[out] += gone[out]
            off = away[out] != 0.0
            grad[out] = np.where(off, away[out] / gone[out][:, None], grad[out])
        return phi, grad

    def escape(self, positions: Array, weight: Array | None, max_speed: Array) -> Array:
        """u ``(B, n, 3)`` [m/s] (module docstring) of units ``(B, n, 3)``; ``weight``
        ``(B, m, n)`` the serving weights (None: 1), ``max_speed`` ``(B, n)``."""
        B, n, _ = positions.shape
        w = np.ones((B, n, self.m)) if weight is None else np.moveaxis(weight, -2, -1)
        served = w > SERVES  # (B, n, m)
        bb, ii = np.nonzero(served.any(axis=-1))
        out = np.zeros((B, n, 3))
        if bb.size == 0:
            return out
        entry = self._entries(bb, served[bb, ii])
        phi, grad = self._lookup(entry, bb, positions[bb, ii])
        x = np.clip(phi / LENGTH, 0.0, 1.0)
        ramp = x * x * (3.0 - 2.0 * x)
        gain = np.max(np.where(served[bb, ii], w[bb, ii], 0.0), axis=-1)
        speed = max_speed[bb, ii] * ramp * gain
        out[bb, ii] = -grad * speed[:, None]
        return out


def sight_region(starts: Array, objectives: Array, obstacles_xy: Array, ground: float,
                 ceiling: float, box: tuple[float, float, float, float], radius: float
                 ) -> tuple[Array, Array]:
    """The grid's box ``(lo, hi)`` [m] (module docstring): the starts and objectives with
    the margin, grown to hold with the margin the obstacles' plan points ``(k, 2)`` (a
    way around an obstacle's far end) that lie within twice the margin, inside the
    fence, above the ground by ``radius`` and below the ceiling."""
    pts = np.vstack([starts, objectives])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    margin = max(MARGIN, MARGIN_FRACTION * float(np.max(hi - lo)))
    lo, hi = lo - margin, hi + margin
    if obstacles_xy.size:  # the obstacles' plan points within twice the margin
        meets = np.all((obstacles_xy >= lo[:2] - margin) & (obstacles_xy <= hi[:2] + margin),
                       axis=1)
        if meets.any():
            lo[:2] = np.minimum(lo[:2], obstacles_xy[meets].min(axis=0) - margin)
            hi[:2] = np.maximum(hi[:2], obstacles_xy[meets].max(axis=0) + margin)
    bounds_lo = np.array([box[0], box[2], ground + radius])
    bounds_hi = np.array([box[1], box[3], ceiling])
    lo = np.where(np.isfinite(bounds_lo), np.maximum(lo, bounds_lo), lo)
    hi = np.where(np.isfinite(bounds_hi), np.minimum(hi, bounds_hi), hi)
    hi = np.maximum(hi, lo + 1e-3)
    return lo, hi


class SightMasks:
    """The masks of one swarm for :class:`SightPool`: a cell is FREE where every obstacle
    is farther than ``clearance`` [m] (exact distances only near them), BLOCKED within
    ``body`` [m] (a unit's radius and margin), BAND between; lit at level l where no shadow
    of the objective holds the point, ``shadow_fields[l]`` the shadow model at level l
    (:class:`~capswarm_qp.geometry.shadows.ShadowField` or a shape's model; level 0 the
    scenario's widening, the others narrower), or a function that makes it, called when
    the level is first asked for (most swarms never need a narrower level)."""

    def __init__(self, obstacles: Any, shadow_fields: Sequence[Any], clearance: float,
                 body: float) -> None:
        self.obstacles = obstacles
        self.fields = list(shadow_fields)
        self.levels = len(self.fields)
        self.clearance = clearance
        self.body = body

    def kind(self, points: Array) -> NDArray[np.int8]:
        """FREE, BAND or BLOCKED ``(k,)`` of ``points`` ``(k, 3)``."""
        kind = np.full(points.shape[0], FREE, dtype=np.int8)
        if self.obstacles.count:
            d, _ = self.obstacles.surface_distance(points, within=self.clearance + 1e-9)
            near = d.min(axis=1)
            kind[near <= self.clearance] = BAND
            kind[near <= self.body] = BLOCKED
        return kind

    def lit(self, points: Array, level: int) -> NDArray[np.bool_]:
        """Whether each point lies in no shadow of each objective at ``level``: ``(k, m)``."""
        model = self.fields[level]
        if callable(model):  # built on first use
            model = self.fields[level] = model()
        _, in_shadow = model.field(points)
        out: NDArray[np.bool_] = ~in_shadow.any(axis=-1)
        return out


def scenario_pool(scenarios: Sequence[Any], shadows: Sequence[Any],
                  clearances: Sequence[float]) -> SightPool:
    """The :class:`SightPool` of scenarios (one per swarm) with their resolved shadow
    settings (:class:`~capswarm_qp.settings.ShadowSettings`) and free clearances [m] (the
    largest obstacle-repulsion range of their units); the narrower shadows of
    ``NARROWER`` are built and evaluated only when a served set needs them."""
    regions, masks = [], []
    for sc, sh, clearance in zip(scenarios, shadows, clearances, strict=True):
        area = sc.work_area
        regions.append(sight_region(sc.initial_positions, sc.objective_positions,
                                    sc.obstacles.extent_xy(), area.ground,
                                    area.ceiling, area.box, float(sc.radius.max())))
        fractions = (1.0,) + (NARROWER if sh.widening > 0.0 else ())
        fields = [ShadowField(sc.objective_positions, sc.obstacles, sh)] + [
            partial(ShadowField, sc.objective_positions, sc.obstacles,
                    replace(sh, widening=sh.widening * f)) for f in fractions[1:]]
        masks.append(SightMasks(sc.obstacles, fields, float(clearance),
                                float(sc.radius.max()) + sc.safety.d_safe))
    return SightPool(regions, masks, scenarios[0].n_objectives)
