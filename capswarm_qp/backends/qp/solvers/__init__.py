"""The solver registry: one adapter per solver, by name.

Adding a solver: write ``solvers/NAME_.py`` with a
:class:`~capswarm_qp.backends.qp.solvers.base.SolverAdapter` subclass and register it
here (:data:`SOLVERS`, a :class:`~capswarm_qp.registry.Registry`), or in another package
through the ``capswarm_qp.solvers`` entry points. Every qpsolvers solver is registered
as ``qpsolvers:NAME``; bare qpsolvers names (``daqp``) are accepted as aliases.
"""

from __future__ import annotations

from ....errors import OptionError
from ....registry import Registry
from ....settings import QPOptions
from .base import Declined, SolverAdapter
from .clarabel_ import ClarabelAdapter
from .cvxpy_ import CvxpyAdapter
from .dual_newton_ import DualNewtonAdapter
from .osqp_ import OsqpAdapter
from .qpsolvers_ import qpsolvers_adapter

#: The solvers qpsolvers 4.13 has an interface for (installed or not; importing qpsolvers
#: to ask costs 0.3 s, so the list is written out and a test checks it covers every
#: installed one).
QPSOLVERS_NAMES = ("clarabel", "copt", "cvxopt", "daqp", "ecos", "gurobi", "highs", "hpipm",
                   "jaxopt_osqp", "kvxopt", "mosek", "nppro", "osqp", "pdhcg", "piqp", "proxqp",
                   "pyqpmad", "qpalm", "qpax", "qpoases", "qpswift", "qtqp", "quadprog", "scs",
                   "sip")

#: Every adapter, by registry name (entry points: ``capswarm_qp.solvers``).
SOLVERS: Registry[type[SolverAdapter]] = Registry("solver", "capswarm_qp.solvers")
for _adapter in (DualNewtonAdapter, ClarabelAdapter, CvxpyAdapter, OsqpAdapter,
                 *(qpsolvers_adapter(sub) for sub in QPSOLVERS_NAMES)):
    SOLVERS.register(_adapter)


def canonical_name(name: str) -> str:
    """Registry name of a solver: bare qpsolvers names become ``qpsolvers:NAME``."""
    if name in SOLVERS:
        return name
    return name if name.startswith("qpsolvers:") else f"qpsolvers:{name}"


def solver_names() -> tuple[str, ...]:
    """Every registered solver name (installed or not)."""
    return tuple(SOLVERS)


def available_solvers() -> list[str]:
    """The registered solvers whose packages are installed, in registry order."""
    return [name for name, cls in SOLVERS.items() if cls.installed()]


def adapter_class(name: str) -> type[SolverAdapter]:
    """The adapter class of a solver name.

    Raises:
        OptionError: unknown or not installed.
    """
    key = canonical_name(name)
    cls = SOLVERS.get(key)
    if cls is None or not cls.installed():
        what = "is not installed" if cls is not None else "is unknown"
        raise OptionError(f"solver {name!r} {what} (available: "
                          f"{', '.join(available_solvers())})")
    return cls


def make_chain(opts: QPOptions, n: int) -> list[SolverAdapter]:
    """The adapters of ``opts.solver`` then ``opts.fallback`` (each once), checked
    against the options they must honour.

    Raises:
        OptionError: unknown or uninstalled solver, or an option a solver cannot honour.
    """
    names: list[str] = []
    for name in (opts.solver, *opts.fallback):
        if canonical_name(name) not in [canonical_name(x) for x in names]:
            names.append(name)
    classes = [adapter_class(name) for name in names]
    for cls in classes:
        if opts.time_limit is not None and not cls.time_limit:
            supported = ", ".join(k for k, c in SOLVERS.items() if c.time_limit)
            raise OptionError(f"option 'time_limit' is not supported by solver {cls.name!r} "
                              f"(supported: {supported})")
        reached = cls.reached_tolerance
        if (opts.tolerance != QPOptions.tolerance and not cls.settable_tolerance
                and (reached is None or opts.tolerance < reached)):
            floor = f" tighter than {reached:g}" if reached is not None else ""
            raise OptionError(f"option 'tolerance' cannot be set{floor} for solver "
                              f"{cls.name!r} (it uses its own fixed tolerances)")
    return [cls(opts, n) for cls in classes]


__all__ = ["SOLVERS", "Declined", "SolverAdapter", "adapter_class", "available_solvers",
           "canonical_name", "make_chain", "solver_names"]
