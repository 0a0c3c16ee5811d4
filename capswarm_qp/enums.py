"""The package's names, checked in one place: backends, formulations, stages, statuses.

Every name that crosses a module boundary is a :class:`enum.StrEnum` member, so that a
typo is an ``AttributeError`` at import time instead of a silent mismatch, while values
still compare equal to their strings (``Stage.STAGE2 == "stage2"``) for users and for
saved results.
"""

from __future__ import annotations

from enum import StrEnum


class Backend(StrEnum):
    """How a step problem is solved (``formulations/README.md``)."""

    PINV = "pinv"  #: the paper's law, eq. 9 + iterative speed correction
    QP = "qp"  #: the same step as an optimisation problem


class Formulation(StrEnum):
    """Formulations of the qp backend (``formulations/qp.md``)."""

    STRICT = "strict"  #: lexicographic: the task first, the secondary terms below it
    WEIGHTED = "weighted"  #: w |J x - task|^2 + |x - u|^2, always feasible


class Stage(StrEnum):
    """Which path produced a step's command (the ``stage`` diagnostic)."""

    PINV = "pinv"  #: eq. 9 with the iterative correction
    CLOSED_FORM = "closed_form"  #: the formulation's closed form met every constraint
    STAGE2 = "stage2"  #: strict, J x = task held
    STAGE1_2 = "stage1+2"  #: strict, least task residual first, then the secondary terms
    WEIGHTED = "weighted"  #: the weighted formulation
    FALLBACK_PINV = "fallback_pinv"  #: every solver failed: the paper's law (met the rows)
    #: every solver failed: the paper's law scaled down per group of linked units until
    #: it meets the distance rows (``backends/qp/row_fallback.py``)
    FALLBACK_SCALED = "fallback_scaled"
    FALLBACK_STOP = "fallback_stop"  #: every solver failed and the scaled law did not check

    @property
    def code(self) -> int:
        """Integer code stored in the per-step diagnostics (``int8``)."""
        return _STAGE_CODES[self]

    @classmethod
    def from_code(cls, code: int) -> Stage:
        return _STAGES_BY_CODE[int(code)]


_STAGE_CODES = {s: i for i, s in enumerate(Stage)}
_STAGES_BY_CODE = {i: s for s, i in _STAGE_CODES.items()}


class Status(StrEnum):
    """Outcome of a step (the ``status`` of a :class:`~capswarm_qp.StepSolution`)."""

    OK = "ok"
    NONFINITE = "nonfinite"  #: the law produced a non-finite command: zero velocity sent
    FALLBACK = "fallback"  #: every solver failed; the fallback command was sent
    FALLBACK_NONFINITE = "fallback+nonfinite"


class ProgramKind(StrEnum):
    """The optimisation programs the qp backend assembles (``formulations/qp.md``)."""

    STAGE2 = "stage2"  #: min |x - u|^2 s.t. J x = task (or |J x - task| <= r_1), C
    STAGE1 = "stage1"  #: min |e|^2 + eps |x|^2 s.t. J x - e = task, C
    WEIGHTED = "weighted"  #: min w |e|^2 + |x - u|^2 s.t. J x - e = task, C
