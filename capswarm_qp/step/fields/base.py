"""The secondary-field protocol and the ordered registry of field types.

Formulation document: ``formulations/secondary_fields.md``.

A secondary field contributes a velocity-like vector per unit to the secondary task
u = K_N sum_f v_f (eq. 9); the builder loops over the registered fields in order
(mink's ``solve_ik`` loops over tasks in the same way). A field marked ``avoidance`` is
collision avoidance: it also enters ``u_avoid``, which avoidance promotion (Section
III.B.1) may raise to the primary task. Adding a field is one file with a subclass and a
:func:`register_field` call.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from ...registry import Registry

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ...scenario.record import Scenario
    from ...settings import ControllerSettings
    from ..context import StepContext


class SecondaryField(ABC):
    """One term of the secondary task."""

    #: Name of the field (diagnostics, documents).
    name: ClassVar[str]
    #: Whether the field is collision avoidance (enters ``u_avoid``).
    avoidance: ClassVar[bool]
    #: Position in the sum (ascending): the order fixes the round-off of u.
    order: ClassVar[int]
    #: Whether :meth:`value_batch` evaluates B swarms at once. A batch of swarms is built
    #: only while every registered field either is one the batched step implements
    #: (``step/batch.py``, ``BATCHED_FIELDS``) or says True here; with any other
    #: registered, ``simulate_batch`` and the sweeps run each scenario on its own.
    batched: ClassVar[bool] = False

    @classmethod
    @abstractmethod
    def create(cls, scenario: Scenario, settings: ControllerSettings
               ) -> SecondaryField | None:
        """The field for a scenario, with its static parts built once; None when it
        cannot act (e.g. obstacle repulsion without obstacles)."""

    @abstractmethod
    def value(self, ctx: StepContext) -> NDArray[np.float64]:
        """The field at the step's positions, ``(n, 3)``, before the gain K_N (repulsion
        fields in [1/m^2], the shadow field in [rad^3])."""

    @classmethod
    def value_batch(cls, fields: Sequence[SecondaryField | None], ctx: BatchContext
                    ) -> NDArray[np.float64]:
        """The field of B swarms at once, ``(B, n, 3)``, from each swarm's instance
        (``fields[b]``, made by :meth:`create`; None where it does not act): swarm b's
        rows equal :meth:`value` of ``fields[b]`` on swarm b alone. Only for
        ``batched = True``."""
        raise NotImplementedError(f"{cls.__name__} does not evaluate a batch")


@dataclass
class BatchContext:
    """What a batched field sees of B swarms' step: positions ``(B, n, 3)`` [m], the
    time [s], the batch's coverage evaluation (``f``, ``diff``, ``dist``, ``J`` with a
    leading axis B; occluded when the coverage is occlusion-aware), each unit's capability
    before occlusion ``(B, m, n)``, the previous commands ``(B, n, 3)`` [m/s] (None: at
    rest or no rate limit), the time step [s], and the swarms' scenarios and controller
    settings."""

    positions: NDArray[np.float64]
    time: float
    coverage: Any
    capability: NDArray[np.float64]
    reference: NDArray[np.float64] | None
    dt: float
    scenarios: Sequence[Scenario]
    settings: Sequence[ControllerSettings]


#: Field types by name, iterated in the order their vectors are summed (ascending
#: ``order``; entry points: ``capswarm_qp.fields``).
FIELDS: Registry[type[SecondaryField]] = Registry("secondary field", "capswarm_qp.fields",
                                                  order="order")


def register_field(cls: type[SecondaryField]) -> type[SecondaryField]:
    """Class decorator: make a field type part of every step, summed by its ``order``."""
    out: type[SecondaryField] = FIELDS.register(cls)
    return out
