"""The limit protocol and the registry of limit types.

Formulation document: ``formulations/qp.md`` (sections "Speed cones", "Distance
constraints").

A limit is a hard bound on the step's command. It computes its data for the step (plain
arrays on the :class:`~capswarm_qp.step.problem.StepProblem`, attribute ``target``), and
the backends turn that data into constraints of their own kind: the speed balls become
the paper's radial correction (pinv), exact second-order cones or inscribed polytopes
(qp), projections (dual-newton); the distance rows become linear rows with bounded
slacks. Like mink's limits, the builder loops over the registered limits. Adding a limit
is one file with a subclass and a :func:`register_limit` call (plus its constraint in
the qp backend's assembly when it is a new kind of data).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, Any, ClassVar

from ...registry import Registry

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ...scenario.record import Scenario
    from ...settings import ControllerSettings
    from ..context import StepContext
    from ..plant_model import PlantModel


class Limit(ABC):
    """One hard bound on the command."""

    #: Name of the limit.
    name: ClassVar[str]
    #: The StepProblem attribute the limit fills.
    target: ClassVar[str]

    @classmethod
    @abstractmethod
    def create(cls, scenario: Scenario, settings: ControllerSettings, distance_rows: bool,
               plant: PlantModel) -> Limit | None:
        """The limit for a scenario under the controller settings and plant in force
        (static parts built once); None when it does not apply (``distance_rows`` says
        whether the backend asked for distance rows)."""

    @abstractmethod
    def compute(self, ctx: StepContext) -> Any:
        """The limit's data at the step's positions (the value of ``target``)."""


#: Limit types, by name (entry points: ``capswarm_qp.limits``).
LIMITS: Registry[type[Limit]] = Registry("limit", "capswarm_qp.limits")


def register_limit(cls: type[Limit]) -> type[Limit]:
    """Class decorator: make a limit type part of every step."""
    out: type[Limit] = LIMITS.register(cls)
    return out
