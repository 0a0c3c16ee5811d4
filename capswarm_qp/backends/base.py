"""The backend protocol and the registry of backends.

A backend turns a :class:`~capswarm_qp.step.problem.StepProblem` into a
:class:`~capswarm_qp.backends.solution.StepSolution`; it never builds a problem. Each
registered backend names the settings group of its run options (None: only the
controller settings).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from ..enums import Backend
from ..settings import ControllerSettings, QPOptions, SettingsGroup
from ..step.problem import StepProblem
from .pinv import PinvBackend
from .qp import QPBackend
from .solution import StepSolution


class StepBackend(Protocol):
    """What the controller needs of a backend."""

    def solve(self, problem: StepProblem) -> StepSolution:
        """Solve one step (never raises for a numerical failure)."""
        ...


@dataclass(frozen=True)
class BackendType:
    """A registered backend: its options group and its constructor
    ``make(n_units, controller_settings, options)``."""

    name: Backend
    options: type[SettingsGroup] | None
    make: Callable[[int, ControllerSettings, Any], StepBackend]


#: Every backend, by name.
BACKENDS: dict[str, BackendType] = {
    Backend.PINV: BackendType(Backend.PINV, None, PinvBackend),
    Backend.QP: BackendType(Backend.QP, QPOptions, QPBackend),
}
