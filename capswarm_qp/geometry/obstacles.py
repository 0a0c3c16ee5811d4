"""The obstacles of a scenario: any mix of registered shape types, in file order.

Formulation document: ``formulations/secondary_fields.md`` (section "Obstacle shapes").

:class:`Obstacles` groups the scenario's ``[[obstacles]]`` tables by type into one
:class:`~capswarm_qp.geometry.shapes.base.ObstacleShape` set per type and answers every
query in the scenario's own obstacle order (column ``c`` of every ``(n, c)`` array is
``obstacles[c]`` of the file), each set vectorised over its members.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ..errors import CapswarmError
from .shapes import SHAPES, ObstacleShape, ShadowModel

if TYPE_CHECKING:  # pragma: no cover - typing only
    import fcl

    from ..document import DocumentReader
    from ..settings import ShadowSettings


class Obstacles:
    """Obstacles of several shape types in a fixed global order.

    Args:
        groups: One shape set per type (no type twice).
        columns: For each group, the global indices of its members; default: the groups
            one after the other.
    """

    def __init__(self, groups: Sequence[ObstacleShape] = (),
                 columns: Sequence[NDArray[np.intp]] | None = None) -> None:
        self.groups = tuple(g for g in groups if g.count)
        if columns is None:
            starts = np.cumsum([0] + [g.count for g in self.groups])
            columns = [np.arange(s, s + g.count) for s, g in zip(starts, self.groups,
                                                                 strict=False)]
        else:
            columns = [np.asarray(c, dtype=np.intp)
                       for c, g in zip(columns, groups, strict=True) if g.count]
        self.columns = tuple(columns)
        self.count = int(sum(g.count for g in self.groups))
        order = np.concatenate(self.columns) if self.columns else np.zeros(0, np.intp)
        if not np.array_equal(np.sort(order), np.arange(self.count)):
            raise CapswarmError("obstacle columns must be a permutation of 0..count-1")
        #: whether the single group is already in global order (no scatter needed)
        self._identity = len(self.groups) == 1 and bool(
            np.array_equal(self.columns[0], np.arange(self.count)))

    @staticmethod
    def empty() -> Obstacles:
        return Obstacles()

    # -- schema ------------------------------------------------------------------
    @staticmethod
    def parse(reader: DocumentReader, tables: list[dict[str, Any]]) -> Obstacles:
        """Validate ``[[obstacles]]`` tables (``type`` selects the shape's parser)."""
        members: dict[type[ObstacleShape], list[dict[str, Any]]] = {}
        index: dict[type[ObstacleShape], list[int]] = {}
        for c, table in enumerate(tables):
            path = f"obstacles[{c}]"
            if "type" not in table:
                raise reader.fail(f"{path}.type", "missing required key")
            kind = table["type"]
            if not isinstance(kind, str) or kind not in SHAPES:
                shown = repr(kind) if isinstance(kind, str) else f"of type {type(kind).__name__}"
                raise reader.fail(f"{path}.type", f"unknown obstacle type {shown} (expected "
                                                  f"one of: {', '.join(sorted(SHAPES))})")
            shape = SHAPES[kind].resolve(table)
            reader.keys(table, set(shape.keys), path)
            members.setdefault(shape, []).append(shape.parse(reader, table, path))
            index.setdefault(shape, []).append(c)
        groups = [shape.from_members(ms) for shape, ms in members.items()]
        return Obstacles(groups, [np.array(index[kind], dtype=np.intp) for kind in members])

    def to_tables(self) -> list[dict[str, Any]]:
        """The ``[[obstacles]]`` tables, in global order."""
        out: list[dict[str, Any]] = [{} for _ in range(self.count)]
        for g, cols in zip(self.groups, self.columns, strict=True):
            for c, table in zip(cols.tolist(), g.to_tables(), strict=True):
                out[c] = table
        return out

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Obstacles):
            return NotImplemented
        return self.to_tables() == other.to_tables()

    def describe(self) -> str:
        """What the obstacles are, e.g. ``"8 box"`` or ``"9 sphere, 10 capsule"``."""
        return ", ".join(f"{g.count} {g.type_name}" for g in self.groups) or "none"

    def kind_of(self, column: int) -> str:
        """The ``type`` of obstacle ``column`` (global order)."""
        for g, cols in zip(self.groups, self.columns, strict=True):
            if column in cols:
                return g.type_name
        raise CapswarmError(f"no obstacle {column} (there are {self.count})")

    def __repr__(self) -> str:
        return f"Obstacles({self.describe()})"

    # -- queries in global order -------------------------------------------------
    def _scatter(self, parts: list[NDArray[Any]], lead: tuple[int, ...],
                 tail: tuple[int, ...], dtype: Any) -> NDArray[Any]:
        if self._identity:
            return parts[0]
        out = np.empty(lead + (self.count,) + tail, dtype=dtype)
        for part, cols in zip(parts, self.columns, strict=True):
            out[(slice(None),) * len(lead) + (cols,)] = part
        return out

    def surface_distance(self, points: NDArray[np.float64], within: float | None = None
                         ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Signed surface distance ``(n, c)`` [m] (negative inside) and outward unit
        normals ``(n, c, 3)`` from points ``(n, 3)``; exact wherever below ``within``
        (None: everywhere; see ``ObstacleShape.surface_distance``)."""
        n = points.shape[0]
        if self.count == 0:
            return np.zeros((n, 0)), np.zeros((n, 0, 3))
        res = [g.surface_distance(points, within) for g in self.groups]
        d = self._scatter([r[0] for r in res], (n,), (), float)
        normal = self._scatter([r[1] for r in res], (n,), (3,), float)
        return d, normal

    def blocks_segment(self, a: NDArray[np.float64], b: NDArray[np.float64],
                       widen: float = 0.0) -> NDArray[np.bool_]:
        """Whether each segment a-b ``(..., 3)`` passes through each obstacle:
        ``(..., c)``."""
        lead = np.broadcast_shapes(np.shape(a)[:-1], np.shape(b)[:-1])
        if self.count == 0:
            return np.zeros(lead + (0,), dtype=bool)
        parts = [g.blocks_segment(a, b, widen) for g in self.groups]
        return self._scatter(parts, lead, (), bool)

    def fcl_objects(self) -> list[fcl.CollisionObject]:
        """python-fcl objects in global order."""
        out: list[Any] = [None] * self.count
        for g, cols in zip(self.groups, self.columns, strict=True):
            for c, obj in zip(cols.tolist(), g.fcl_objects(), strict=True):
                out[c] = obj
        return out

    def shadow_models(self, objectives: NDArray[np.float64], settings: ShadowSettings
                      ) -> list[tuple[ShadowModel, NDArray[np.intp]]]:
        """Each group's shadow model with the global columns of its members."""
        return [(g.shadow_model(objectives, settings), cols)
                for g, cols in zip(self.groups, self.columns, strict=True)]

    def extent_xy(self) -> NDArray[np.float64]:
        parts = [g.extent_xy() for g in self.groups]
        return np.concatenate(parts) if parts else np.zeros((0, 2))
