"""The obstacle shape protocol and the registry of shape types.

Formulation document: ``formulations/secondary_fields.md`` (section "Obstacle shapes").

An :class:`ObstacleShape` is the set of all obstacles of one type in a scenario
(vectorised over its members, as the rest of the step is vectorised over units). It is
everything an obstacle does, behind one interface:

- **distance**: signed surface distance and outward normal from points (repulsion eq. 7,
  clearance, validation, distance rows of the qp backend);
- **line of sight**: whether segments pass through it (the run summary, plots);
- **python-fcl geometry** for the distance rows;
- **shadow model**: the line-of-sight escape field of eq. 8 seen from the objectives;
- **drawing** from above and in 3-D, with its shadow edges;
- **schema**: parsing one ``[[obstacles]]`` table and writing it back.

Adding a shape is one file with a subclass and a :func:`register` call; the loader picks
the parser by the table's ``type`` key (and :meth:`ObstacleShape.resolve`, when one key
covers several sets: ``cylinder`` with a height is :class:`FiniteCylinders`).

Shipped: ``vertical_cylinder.py`` (the paper's, unbounded), ``primitives.py`` (sphere,
box, capsule, finite cylinder: closed forms, on ``posed.py`` and ``kernels.py``),
``mesh.py`` (triangle meshes: python-fcl BVH). Their shadow models are eq. (8) for the
cylinder and the angular box of ``angular.py`` for the others. Kernels broadcast over
leading axes of the points (``(..., 3)`` -> ``(..., c)``), so a batch of swarms can be
queried at once.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, Any, ClassVar, Protocol

import numpy as np
from numpy.typing import NDArray

from ...registry import Registry

if TYPE_CHECKING:  # pragma: no cover - typing only
    import fcl
    from matplotlib.axes import Axes

    from ...document import DocumentReader
    from ...settings import ShadowSettings


class ShadowModel(Protocol):
    """The static part of the shadow field of one shape set seen from the objectives."""

    def field(self, positions: NDArray[np.float64],
              weight: NDArray[np.float64] | None = None
              ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Escape field ``(n, 3)`` [rad^3] and the in-shadow mask ``(n, m, c)``;
        ``weight`` ``(m, n)`` scales each (objective, unit) push (None: 1)."""
        ...

    def visibility(self, positions: NDArray[np.float64]
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """Smooth visibility ``(m, n)`` of each objective from each unit past these
        obstacles and its gradient ``(m, n, 3)`` [1/m]; None: all visible."""
        ...


class ObstacleShape(ABC):
    """All obstacles of one type in a scenario; members are indexed 0..count-1."""

    #: The ``type`` key of the scenario schema.
    type_name: ClassVar[str]
    #: Keys an ``[[obstacles]]`` table of this type may hold (``type`` included).
    keys: ClassVar[frozenset[str]]

    # -- schema ------------------------------------------------------------------
    @classmethod
    def resolve(cls, table: dict[str, Any]) -> type[ObstacleShape]:
        """The class that reads ``table`` (one ``type`` may cover several shape sets,
        e.g. ``cylinder`` with or without a height); default: this one."""
        return cls

    @classmethod
    @abstractmethod
    def parse(cls, reader: DocumentReader, table: dict[str, Any], path: str
              ) -> dict[str, Any]:
        """Validate one ``[[obstacles]]`` table (key path ``path``); its parameters."""

    @classmethod
    @abstractmethod
    def from_members(cls, members: list[dict[str, Any]]) -> ObstacleShape:
        """The set made of the parsed members, in order."""

    @abstractmethod
    def to_tables(self) -> list[dict[str, Any]]:
        """One scenario-document table per member (``parse`` reads them back)."""

    @property
    @abstractmethod
    def count(self) -> int:
        """Number of members."""

    # -- distances ---------------------------------------------------------------
    @abstractmethod
    def surface_distance(self, points: NDArray[np.float64], within: float | None = None
                         ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Signed distance to each member's surface and the outward unit normal.

        Exact at every point (closed forms) or at least wherever it is below ``within``
        [m] (a shape that needs a per-point query, e.g. a mesh, may return any value
        >= ``within`` from a bounding volume beyond it, with that volume's normal).

        Args:
            points: ``(n, 3)`` [m].
            within: The range that matters to the caller (None: everywhere).

        Returns:
            ``(d, normal)``: ``(n, c)`` [m], negative inside, and ``(n, c, 3)``.
        """

    @abstractmethod
    def blocks_segment(self, a: NDArray[np.float64], b: NDArray[np.float64],
                       widen: float = 0.0) -> NDArray[np.bool_]:
        """Whether each segment a-b passes through each member (grown by ``widen`` [m]).

        ``a`` and ``b`` are ``(..., 3)`` and broadcast; the result is ``(..., c)``.
        Touching the surface does not block.
        """

    @abstractmethod
    def fcl_objects(self) -> list[fcl.CollisionObject]:
        """One python-fcl collision object per member (own geometry instance each)."""

    # -- shadows -----------------------------------------------------------------
    @abstractmethod
    def shadow_model(self, objectives: NDArray[np.float64], settings: ShadowSettings
                     ) -> ShadowModel:
        """The shadow field's static geometry for objective points ``(m, 3)`` [m]."""

    @abstractmethod
    def shadow_edges(self, objectives: NDArray[np.float64], length: float
                     ) -> list[NDArray[np.float64]]:
        """Unwidened shadow edges as ``(2, 2)`` xy segments [m], for drawing."""

    def shadow_tops(self, objectives: NDArray[np.float64], length: float
                    ) -> list[NDArray[np.float64]]:
        """The top edges of the shadows of members with a finite height, as ``(2, 3)``
        segments [m] (the two azimuth edges at the top elevation: above them a unit sees
        over the member), for drawing; none for shapes without a top."""
        return []

    # -- drawing -----------------------------------------------------------------
    @abstractmethod
    def draw_top(self, ax: Axes) -> None:
        """Draw the footprints on a top-down axes."""

    @abstractmethod
    def draw_3d(self, ax: Any, z_top: float) -> None:
        """Draw the members on 3-D axes up to height ``z_top`` [m] when unbounded."""

    @abstractmethod
    def extent_xy(self) -> NDArray[np.float64]:
        """Points ``(k, 2)`` [m] whose bounding box covers the footprints (plot limits)."""


#: Shape types by their schema ``type`` key (entry points: ``capswarm_qp.shapes``).
SHAPES: Registry[type[ObstacleShape]] = Registry("obstacle type", "capswarm_qp.shapes",
                                                 key="type_name")


def register(cls: type[ObstacleShape]) -> type[ObstacleShape]:
    """Class decorator: make a shape type available to the scenario loader."""
    out: type[ObstacleShape] = SHAPES.register(cls)
    return out
