"""The solver adapter protocol: one adapter per solver, capabilities as attributes.

Formulation document: ``formulations/qp.md`` (section "Solvers and the fallback chain").

An adapter solves :class:`~capswarm_qp.backends.qp.program.Program` objects. Its class
attributes say what it can do, and the backend reads them instead of lists of names:
whether its speed sets are the exact balls or inscribed polytopes, whether it honours a
time limit, takes a tolerance, warm-starts, updates its data in place, and which
programs it accepts at all. An adapter that is handed a program outside its scope raises
:class:`Declined` (the chain goes on without counting a failure); one that fails raises
:class:`~capswarm_qp.errors.SolveFailure` (the chain goes on and counts it). Adding a
solver is one module with a subclass and its registration (``SOLVERS.register`` in
``solvers/__init__.py``, or a ``capswarm_qp.solvers`` entry point of another package).
"""

from __future__ import annotations

import importlib.util
from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from ....enums import ProgramKind
from ....errors import SolveFailure
from ....interrupts import replay_interrupt
from ....settings import QPOptions
from ..program import Program
from ..residuals import QPSolution


class Declined(SolveFailure):
    """The program is outside what the adapter solves (e.g. an unattainable task for an
    exact dual method, or rows that need slacks): not a failure of the solver."""


class SolverAdapter(ABC):
    """One solver behind the common interface.

    Args:
        opts: The qp options (tolerance, time limit, facets, ...).
        n: Number of units (adapters with a size limit refuse larger swarms).
    """

    #: Registry name (``"clarabel"``, ``"qpsolvers:daqp"``).
    name: str
    #: Python module that must be importable for the adapter to work.
    module: ClassVar[str]
    #: True: the speed sets are the exact balls; False: inscribed polytopes.
    exact_cones: ClassVar[bool]
    #: Whether ``time_limit`` is honoured.
    time_limit: ClassVar[bool] = False
    #: Whether ``tolerance`` is passed to the solver (False: its own fixed tolerances).
    settable_tolerance: ClassVar[bool] = True
    #: For a fixed-tolerance solver, the relative residual it always reaches: a requested
    #: tolerance at least this large is met as is (None: unknown, every request refused).
    reached_tolerance: ClassVar[float | None] = None
    #: Whether the previous step's answer is used as a warm start.
    warm_start: ClassVar[bool] = False
    #: Whether the data of an unchanged pattern is updated in place between steps.
    in_place_update: ClassVar[bool] = False
    #: Whether answers lie inside the speed balls by construction (no final clip needed).
    inside_balls: ClassVar[bool] = False
    #: Programs the adapter accepts.
    kinds: ClassVar[frozenset[ProgramKind]] = frozenset(ProgramKind)
    #: Whether it accepts the stage-2 residual cone |R x - r0| <= r_max.
    residual_cone: ClassVar[bool] = False
    #: Largest swarm accepted (None: no limit).
    max_units: ClassVar[int | None] = None
    #: Whether the solver installs its own SIGINT handler while it runs (OSQP, SCS): a
    #: Ctrl-C it reports is delivered again by :func:`check_interrupt`.
    catches_sigint: ClassVar[bool] = False

    def __init__(self, opts: QPOptions, n: int) -> None:
        self.opts = opts
        self.n = n

    @classmethod
    def installed(cls) -> bool:
        """Whether the solver's Python module can be imported."""
        return importlib.util.find_spec(cls.module) is not None

    def accepts(self, prog: Program) -> str | None:
        """Why the adapter cannot take ``prog`` (None when it can)."""
        if prog.kind not in self.kinds:
            return f"does not solve {prog.kind.value} programs"
        if prog.R is not None and not self.residual_cone:
            return "has no residual cone"
        return None

    @abstractmethod
    def solve(self, prog: Program, x0: NDArray[np.float64] | None) -> QPSolution:
        """Solve ``prog`` (``x0``: the previous step's z, when the pattern allows).

        Raises:
            Declined: the program is outside the adapter's scope.
            SolveFailure: no usable answer (status, time limit, exception inside).
        """

    def reset(self) -> None:  # noqa: B027 - optional hook, a no-op by default
        """Forget warm-start state (after a step that did not use this adapter)."""


def check_interrupt(status: object, solver: str) -> None:
    """After a solve: if ``status`` says the solver caught Ctrl-C itself, deliver the
    signal again (:func:`~capswarm_qp.interrupts.replay_interrupt`: the run's stop flag,
    or KeyboardInterrupt) and fail this solve.

    Raises:
        SolveFailure: the solve was interrupted.
    """
    if "interrupt" in str(status).lower():
        replay_interrupt()
        raise SolveFailure(f"{solver}: interrupted by Ctrl-C")
