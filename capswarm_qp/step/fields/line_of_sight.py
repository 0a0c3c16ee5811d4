"""Line-of-sight (shadow) escape v_LOS (eq. 8), from every shape's shadow model."""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import numpy as np
from numpy.typing import NDArray

from ...geometry.shadows import ShadowField, serving_weight
from ...geometry.sight import SightPool, scenario_pool
from ...settings import obstacle_range, resolved_shadows
from .base import SecondaryField, register_field
from .repulsion import slide_along

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ...scenario.record import Scenario
    from ...settings import ControllerSettings
    from ..context import StepContext


@register_field
class LineOfSight(SecondaryField):
    """alpha_E^3 toward the nearest shadow edge for every unit inside a widened shadow
    [rad^3], each (objective, unit) push scaled by the unit's serving weight (the smooth
    law; :func:`~capswarm_qp.geometry.shadows.serving_weight`), or with ``shadows.escape
    = "geodesic"`` the sight escape of :mod:`~capswarm_qp.geometry.sight` [m/s] divided
    by K_N; records the ``in_shadow`` mask ``(n, m, c)`` in the step context."""

    name: ClassVar[str] = "line_of_sight"
    avoidance: ClassVar[bool] = False
    order: ClassVar[int] = 40

    def __init__(self, shadows: ShadowField, share: float = 0.0,
                 row_objective: NDArray[np.intp] | None = None, slide: bool = False,
                 sight: SightPool | None = None,
                 slide_range: float | NDArray[np.float64] | None = None) -> None:
        self.shadows = shadows
        #: the geodesic sight escape (``shadows.escape = "geodesic"``), else None
        self.sight = sight
        #: the obstacle repulsion's range the slide uses [m] (None: ``obstacle_rho``)
        self.slide_range = slide_range
        self.share = share
        #: slide the push along near surfaces instead of into them (the tangent escape)
        self.slide = slide
        #: objective of each task row when rows are (objective, modality) pairs
        self.row_objective = row_objective

    @classmethod
    def create(cls, scenario: Scenario, settings: ControllerSettings) -> LineOfSight | None:
        if not (scenario.shadows.enabled and scenario.obstacles.count):
            return None
        shadows = resolved_shadows(scenario.shadows, settings)
        model = scenario.capability_model
        rows = model.pair_objective
        plain = rows.shape[0] == scenario.n_objectives and bool(
            np.all(rows == np.arange(scenario.n_objectives)))
        field = ShadowField(scenario.objective_positions, scenario.obstacles, shadows)
        reach = obstacle_range(settings, scenario.radius, scenario.safety.d_safe)
        sight = None
        if shadows.escape == "geodesic":
            sight = scenario_pool([scenario], [shadows], [float(np.max(reach))])
        return cls(field, float(shadows.serving_share or 0.0), None if plain else rows,
                   shadows.escape in ("tangent", "geodesic"), sight, reach)

    def weight(self, f: NDArray[np.float64]) -> NDArray[np.float64] | None:
        """The serving weight ``(m, n)`` from the capabilities per task row ``(P, n)``
        (an objective asked in several modalities: its largest)."""
        w = serving_weight(f, self.share)
        if w is None or self.row_objective is None:
            return w
        out = np.zeros((self.shadows.n_objectives, w.shape[-1]))
        np.maximum.at(out, self.row_objective, w)
        return out

    def value(self, ctx: StepContext) -> NDArray[np.float64]:
        weight = self.weight(ctx.capability if ctx.capability is not None
                             else ctx.coverage.f)
        v, in_shadow = self.shadows.field(ctx.positions, weight)
        if self.sight is not None:
            u = self.sight.escape(ctx.positions[None], None if weight is None else weight[None],
                                  ctx.scenario.max_speed[None])
            # [m/s] / K_N: the law multiplies by K_N (K_N = 0: no secondary velocity)
            K_N = ctx.settings.K_N
            v = u[0] / K_N if K_N > 0.0 else np.zeros_like(u[0])
        if self.slide:
            geometry = ctx.obstacle_geometry
            if geometry is not None:
                rho = ctx.settings.obstacle_rho if self.slide_range is None else \
                    self.slide_range
                v = slide_along(v, geometry[0], geometry[1], rho)
        ctx.outputs["in_shadow"] = in_shadow
        return v
