"""One source of truth for every setting: its default, unit, bounds and one line of help.

Each group of settings is a frozen dataclass whose fields are declared with
:func:`setting`. The scenario loader (``[sim]``, ``[controller]``, ``[capability]``,
``[shadows]``, ``[defaults]``, ``[safety]``), ``Controller(**options)`` overrides, the
command line's choices and the table in ``scenarios/README.md`` (:func:`markdown_table`,
checked by a test) all read these declarations; the checks are :func:`check_value` and
each group's ``cross_check``, so a value is accepted or refused by the same rule wherever
it comes from. Nothing here imports the scenario loader or a backend.

Print the tables with ``capswarm settings`` (the README holds the same text).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import types
import typing
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, ClassVar

from .enums import Formulation
from .errors import CapswarmError


class SettingError(CapswarmError, ValueError):
    """A value breaks its declaration; ``key`` is the setting's name within its group.

    Internal: the loader turns it into a :class:`~capswarm_qp.errors.ScenarioError`
    naming the file and the key path, the controller into an
    :class:`~capswarm_qp.errors.OptionError`.
    """

    def __init__(self, key: str, message: str) -> None:
        self.key = key
        self.message = message
        super().__init__(f"{key}: {message}")


@dataclass(frozen=True)
class Spec:
    """What a setting may hold.

    Attributes:
        unit: Physical unit (``"m"``, ``"1/s"``, ``"-"``; empty for flags and names).
        help: One line of help.
        low / high: Bounds; ``low_open`` / ``high_open`` make them strict.
        integer: The value must be an integer.
        choices: Allowed strings (a callable for choices known only at run time).
        none_means: For a default of None: what None means (``"same as rho"``).
        in_file: Whether the setting may appear in a scenario file (False: run option).
    """

    unit: str
    help: str
    low: float | None = None
    low_open: bool = False
    high: float | None = None
    high_open: bool = False
    integer: bool = False
    choices: tuple[str, ...] | Callable[[], tuple[str, ...]] | None = None
    none_means: str = ""
    in_file: bool = True

    def allowed(self, kind: Any = float) -> str:
        """The bounds as text, e.g. ``"> 0"``, ``"[0, 1)"``, ``"integer >= 0"``."""
        if kind is bool:
            return "true, false"
        if typing.get_origin(kind) is tuple:
            return "list of names"
        if kind is str and self.choices is None:
            return "a name"
        if self.choices is not None:
            names = self.choices() if callable(self.choices) else self.choices
            return ", ".join(names)
        lo, hi = self.low, self.high
        prefix = "integer " if self.integer else ""
        if lo is not None and hi is not None:
            return (f"{prefix}{'(' if self.low_open else '['}{_num(lo)}, {_num(hi)}"
                    f"{')' if self.high_open else ']'}")
        if lo is not None:
            return f"{prefix}{'>' if self.low_open else '>='} {_num(lo)}"
        if hi is not None:
            return f"{prefix}{'<' if self.high_open else '<='} {_num(hi)}"
        return prefix.strip() or "any"


def setting(default: Any, unit: str, help: str, **spec: Any) -> Any:
    """Declare one dataclass field as a setting (see :class:`Spec` for ``spec``)."""
    return field(default=default, metadata={"spec": Spec(unit, help, **spec)})


def _num(x: float) -> str:
    if x == math.pi / 2:
        return "pi/2"
    if x == -math.pi / 2:
        return "-pi/2"
    return repr(int(x)) if float(x).is_integer() else repr(x)


def kind_name(value: Any) -> str:
    """``"a number"``, ``"a string"``, ... for messages."""
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "an array", dict: "a table", tuple: "an array"}.get(
        type(value), type(value).__name__)


def check_value(spec: Spec, kind: Any, value: Any, key: str) -> Any:
    """Validate ``value`` for a setting of type ``kind``; return it normalised.

    Raises:
        SettingError: naming ``key``, with the same message wherever the value came from.
    """
    origin = typing.get_origin(kind)
    args = typing.get_args(kind)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        kind = next(a for a in args if a is not type(None))
        origin, args = typing.get_origin(kind), typing.get_args(kind)
    if kind is bool:
        if not isinstance(value, bool):
            raise SettingError(key, f"expected true or false, got {kind_name(value)}")
        return value
    if kind is str:
        if not isinstance(value, str):
            raise SettingError(key, f"expected a string, got {kind_name(value)}")
        if spec.choices is not None:
            names = spec.choices() if callable(spec.choices) else spec.choices
            if value not in names:
                raise SettingError(key, f"unknown value {value!r} (expected one of: "
                                        f"{', '.join(names)})")
        return value
    if origin is tuple:
        if isinstance(value, str) or not isinstance(value, (list, tuple)) or not all(
                isinstance(v, str) for v in value):
            raise SettingError(key, f"expected a list of names, got {value!r}")
        return tuple(value)
    if isinstance(value, bool) or type(value).__name__ == "bool_" or not isinstance(
            value, numbers.Real):
        raise SettingError(key, f"expected a number, got {kind_name(value)} {value!r}")
    if (kind is int or spec.integer) and not isinstance(value, numbers.Integral):
        raise SettingError(key, f"expected an integer, got {value!r}")
    try:
        number = float(value)
    except OverflowError:
        raise SettingError(key, f"must be finite, got an integer of {len(str(value))} "
                                f"digits") from None
    if not math.isfinite(number):
        raise SettingError(key, f"must be finite, got {value!r}")
    lo, hi = spec.low, spec.high
    if lo is not None and (number <= lo if spec.low_open else number < lo):
        raise SettingError(key, f"must be {'>' if spec.low_open else '>='} {_num(lo)}, "
                                f"got {_num(number)}")
    if hi is not None and (number >= hi if spec.high_open else number > hi):
        raise SettingError(key, f"must be {'<' if spec.high_open else '<='} {_num(hi)}, "
                                f"got {_num(number)}")
    return int(typing.cast(int, value)) if kind is int else number


class SettingsGroup:
    """Mixin of the setting groups: declarations, validation, tables."""

    #: Table name in a scenario file (``"controller"``), or ``""`` for run options.
    SECTION: ClassVar[str] = ""

    @classmethod
    def declarations(cls) -> Iterator[tuple[str, Spec, Any, Any]]:
        """``(name, spec, type, default)`` of every setting of the group, in order."""
        hints = _hints(cls)
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            yield f.name, f.metadata["spec"], hints[f.name], f.default

    @classmethod
    def from_values(cls, values: dict[str, Any], prefix: str = "") -> Any:
        """Build the group from ``values`` (missing keys take their defaults), checking
        every value and the group's cross-checks; keys are reported as ``prefix + key``.

        Raises:
            SettingError: unknown key or invalid value.
        """
        decl = {name: (spec, kind) for name, spec, kind, _ in cls.declarations()}
        out: dict[str, Any] = {}
        for key, value in values.items():
            if key not in decl:
                raise SettingError(prefix + key, "unknown key (expected one of: "
                                                 f"{', '.join(sorted(decl))})")
            spec, kind = decl[key]
            out[key] = check_value(spec, kind, value, prefix + key)
        group = cls(**out)
        group.cross_check(prefix)
        return group

    def cross_check(self, prefix: str = "") -> None:
        """Rules that tie settings of the group together (none by default)."""

    def updated(self, prefix: str = "", **changes: Any) -> Any:
        """A copy with ``changes`` applied, validated like :meth:`from_values`."""
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}  # type: ignore[arg-type]
        values.update(changes)
        return type(self).from_values(values, prefix)

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}  # type: ignore[arg-type]


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


HALF_PI = 0.5 * math.pi


@dataclass(frozen=True)
class SimSettings(SettingsGroup):
    """``[sim]``: time step and length of a run."""

    SECTION: ClassVar[str] = "sim"
    dt: float = setting(0.01, "s", "time step of the closed loop (forward Euler)",
                        low=0.0, low_open=True)
    duration: float = setting(60.0, "s", "length of a run", low=0.0, low_open=True)

    def cross_check(self, prefix: str = "") -> None:
        """A run is a whole number of steps (:func:`step_count`)."""
        from .timegrid import step_count

        step_count(self.duration, self.dt, prefix)


@dataclass(frozen=True)
class ControllerSettings(SettingsGroup):
    """``[controller]``: gains and options of the paper's law (``formulations/pinv.md``)."""

    SECTION: ClassVar[str] = "controller"
    K: float = setting(0.2, "1/s", "task gain (paper 0.2)", low=0.0, low_open=True)
    K_N: float = setting(1000.0, "m^3/s", "null-space gain, multiplies fields in 1/m^2 "
                         "(paper 1000)", low=0.0)
    rho: float = setting(0.5, "m", "range of unit-unit repulsion (paper 0.5)", low=0.0,
                         low_open=True)
    obstacle_rho: float = setting(None, "m", "range of obstacle repulsion, from the "
                                         "surface", low=0.0, low_open=True,
                                         none_means="same as rho")
    objective_rho: float = setting(None, "m", "range of objective repulsion",
                                          low=0.0, low_open=True, none_means="same as rho")
    max_iterations: int = setting(500, "-", "cap of the speed-correction loop", low=0)
    speed_tolerance: float = setting(1e-6, "-", "relative speed excess accepted as "
                                     "converged", low=0.0, high=1.0, high_open=True)
    promote: bool = setting(True, "", "avoidance may be promoted to the primary task")
    promote_distance: float = setting(0.3, "m", "critical clearance for promotion", low=0.0)
    promote_ratio: float = setting(0.05, "-", "null-space ratio that counts as vanished",
                                   low=0.0, high=1.0, high_open=True)
    rcond: float = setting(1e-12, "-", "eigenvalue cut-off of J J^T (truncated inverse)",
                           low=0.0, low_open=True)
    feed_forward: bool = setting(True, "", "include dVd/dt in the task (eq. 6, 9)")

    def __post_init__(self) -> None:
        # None (the declared default) means "same as rho": resolved once, so the record
        # always holds numbers
        for name in ("obstacle_rho", "objective_rho"):
            if getattr(self, name) is None:
                object.__setattr__(self, name, self.rho)


@dataclass(frozen=True)
class CapabilitySettings(SettingsGroup):
    """``[capability]``: defaults of eq. 1 for every unit (``M`` is scenario-wide)."""

    SECTION: ClassVar[str] = "capability"
    G: float = setting(1.0, "capability", "peak capability (at d = k)", low=0.0,
                       low_open=True)
    A: float = setting(0.3, "1/m", "decay of the far tail", low=0.0, low_open=True)
    k: float = setting(1.0, "m", "distance of peak capability", low=0.0, low_open=True)
    M: float = setting(2.0, "-", "exponent of the near branch (scenario-wide)", low=1.0)


@dataclass(frozen=True)
class ShadowSettings(SettingsGroup):
    """``[shadows]``: the line-of-sight escape field, eq. 8."""

    SECTION: ClassVar[str] = "shadows"
    enabled: bool = setting(True, "", "line-of-sight (shadow) escape on")
    widening: float = setting(0.1, "rad", "added to each shadow edge (paper: 'slightly')",
                              low=0.0, high=HALF_PI, high_open=True)
    offset: float = setting(0.05, "rad", "alpha_o from the shadow centre (paper: "
                            "'slightly to one side')", low=-HALF_PI, low_open=True,
                            high=HALF_PI, high_open=True)


@dataclass(frozen=True)
class UnitDefaults(SettingsGroup):
    """``[defaults]``: per-unit values that ``[[units]]`` may override."""

    SECTION: ClassVar[str] = "defaults"
    max_speed: float = setting(1.0, "m/s", "speed limit", low=0.0, low_open=True)
    radius: float = setting(0.1, "m", "body radius (not given by the paper)", low=0.0,
                            low_open=True)


@dataclass(frozen=True)
class SafetySettings(SettingsGroup):
    """``[safety]``: distance constraints of the qp backend (first-order barriers).

    Rows: n . qdot >= -gamma (d - d_safe) for every pair closer than ``detection``.
    """

    SECTION: ClassVar[str] = "safety"
    d_safe: float = setting(0.05, "m", "smallest surface gap between bodies", low=0.0)
    gamma: float = setting(5.0, "1/s", "barrier rate: n . qdot >= -gamma (d - d_safe)",
                           low=0.0, low_open=True)
    detection: float = setting(1.0, "m", "rows for pairs with a smaller surface gap; "
                               "> d_safe", low=0.0, low_open=True)
    objective_radius: float = setting(0.1, "m", "keep-out sphere around each objective",
                                      low=0.0)

    def cross_check(self, prefix: str = "") -> None:
        if self.detection <= self.d_safe:
            raise SettingError(prefix + "detection", f"must be > d_safe ({self.d_safe}), "
                                                     f"got {self.detection}")


def _formulation_names() -> tuple[str, ...]:
    from .backends.qp.formulations import FORMULATIONS

    return tuple(FORMULATIONS)


@dataclass(frozen=True)
class QPOptions(SettingsGroup):
    """Run options of the qp backend (``formulations/qp.md``); not in scenario files."""

    formulation: str = setting(Formulation.STRICT.value, "", "strict (lexicographic) or "
                               "weighted", choices=_formulation_names, in_file=False)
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


#: The groups a scenario file holds, in the order of the schema.
FILE_GROUPS: tuple[type[SettingsGroup], ...] = (
    SimSettings, ControllerSettings, CapabilitySettings, ShadowSettings, UnitDefaults,
    SafetySettings)


def _default_text(spec: Spec, default: Any) -> str:
    if default is None:
        return spec.none_means
    if isinstance(default, bool):
        return str(default).lower()
    if isinstance(default, tuple):
        return "[" + ", ".join(f'"{v}"' for v in default) + "]"
    if isinstance(default, str):
        return f'"{default}"'
    if isinstance(default, float) and (abs(default) < 1e-3 or abs(default) >= 1e4):
        mantissa, exponent = f"{default:e}".split("e")
        return f"{float(mantissa):g}e{int(exponent)}"
    return _num(default)


def markdown_table(groups: tuple[type[SettingsGroup], ...] = FILE_GROUPS) -> str:
    """The settings as a Markdown table (key, default, unit, allowed values, meaning)."""
    lines = ["| key | default | unit | allowed | meaning |", "|---|---|---|---|---|"]
    for group in groups:
        for name, spec, kind, default in group.declarations():
            key = f"{group.SECTION}.{name}" if group.SECTION else name
            lines.append(f"| `{key}` | {_default_text(spec, default)} | {spec.unit or '-'} | "
                         f"{spec.allowed(kind)} | {spec.help} |")
    return "\n".join(lines) + "\n"
