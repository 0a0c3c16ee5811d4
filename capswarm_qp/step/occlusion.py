"""Occlusion in the coverage: V_j = sum_i vis_ij f_ij (``formulations/secondary_fields.md``,
"Occlusion in the coverage").

A unit counts toward an objective only as far as it sees it. vis_ij is the product over
the obstacles of a smoothstep that is 1 on the widened shadow edge and 0 on the real one
(:func:`~capswarm_qp.geometry.shapes.angular.triple_visibility`), so that the coverage
stays C^1 and the task itself pulls a unit out of the band into sight when more coverage
is needed:

    V_j      = sum_i vis_ij f_ij
    dV_j/dp_i = vis_ij f'_ij + f_ij d vis_ij / dp_i          [1/m]

Evaluated over leading batch axes, so that one implementation serves the single and the
batched step.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ..geometry.shadows import ShadowField
from ..model.coverage import CoverageEval
from ..settings import ControllerSettings, resolved_shadows

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ..scenario.record import Scenario


def occlude(cov: CoverageEval,
            visibility: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
            row_objective: NDArray[np.intp] | None = None) -> CoverageEval:
    """The coverage ``cov`` seen through ``visibility``: vis ``(..., m_o, n)`` and its
    gradient ``(..., m_o, n, 3)`` [1/m] per objective (None: everything visible, ``cov``
    itself); ``row_objective`` maps task rows to objectives (None: row j is objective j).
    """
    if visibility is None:
        return cov
    vis, grad = visibility
    if row_objective is not None:
        vis, grad = vis[..., row_objective, :], grad[..., row_objective, :, :]
    f = vis * cov.f
    J = vis[..., None] * cov.J + cov.f[..., None] * grad
    return CoverageEval(V=f.sum(axis=-1), J=J, f=f, diff=cov.diff, dist=cov.dist)


def occludes(scenario: Scenario, settings: ControllerSettings | None = None) -> bool:
    """Whether the coverage of ``scenario`` under ``settings`` (default: its own) is
    occlusion-aware: ``shadows.occlusion`` (the smooth law's default), shadows enabled
    and obstacles present."""
    sh = resolved_shadows(scenario.shadows, settings or scenario.controller)
    return bool(sh.occlusion and sh.enabled and scenario.obstacles.count)


def coverage_in_force(scenario: Scenario, positions: NDArray[np.float64],
                      settings: ControllerSettings | None = None) -> CoverageEval:
    """The coverage the controller works with at ``positions`` ``(n, 3)`` [m]: occluded
    when :func:`occludes`, else the paper's (eq. 3-5)."""
    cov = scenario.capability_model.evaluate(positions, scenario.objective_positions)
    if not occludes(scenario, settings):
        return cov
    sh = resolved_shadows(scenario.shadows, settings or scenario.controller)
    field = ShadowField(scenario.objective_positions, scenario.obstacles, sh)
    rows = scenario.capability_model.pair_objective
    return occlude(cov, field.visibility(positions), rows)
