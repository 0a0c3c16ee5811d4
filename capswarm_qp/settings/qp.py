"""Run options of the qp backend (``formulations/qp.md``; not in scenario files)."""

from __future__ import annotations

from dataclasses import dataclass

from ..enums import Formulation
from ..registry import FORMULATIONS
from .spec import SettingsGroup, setting


@dataclass(frozen=True)
class QPOptions(SettingsGroup):
    """Run options of the qp backend (``formulations/qp.md``); not in scenario files."""

    formulation: str = setting(Formulation.STRICT.value, "", "strict (lexicographic) or "
                               "weighted", choices=FORMULATIONS.names, in_file=False)
    solver: str = setting("dual-newton", "", "first solver of the chain (see 'capswarm "
                          "solvers')", in_file=False)
    distance_constraints: bool = setting(True, "", "add the distance rows", in_file=False)
    facets: int = setting(32, "-", "facets of the inscribed speed polytope (QP-only "
                          "solvers)", low=6, in_file=False)
    weight: float = setting(1e6, "-", "w of the weighted formulation", low=0.0,
                            low_open=True, in_file=False)
    slack_penalty: float = setting(1e4, "s/m", "linear cost of each unit of row slack",
                                   low=0.0, low_open=True, in_file=False)
    regularization: float = setting(1e-9, "-", "eps of stage 1 and of the slacks", low=0.0,
                                    in_file=False)
    tolerance: float = setting(1e-10, "-", "solver tolerance (gap and feasibility)",
                               low=0.0, low_open=True, high=1.0, high_open=True,
                               in_file=False)
    check_tolerance: float = setting(1e-6, "-", "accepted residual of our own checks, "
                                     "relative to the data", low=0.0, low_open=True,
                                     high=1.0, high_open=True, in_file=False)
    time_limit: float | None = setting(None, "s", "per-solve time limit", low=0.0,
                                       low_open=True, none_means="none", in_file=False)
    fallback: tuple[str, ...] = setting(("clarabel",), "", "solvers tried, in order, after "
                                        "the first fails; then the pinv law", in_file=False)
    closed_form_shortcut: bool = setting(True, "", "return the closed form when it meets "
                                         "every constraint (provably optimal)",
                                         in_file=False)
