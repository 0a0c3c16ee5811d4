"""The machinery of the settings declarations: :func:`setting`, :class:`Spec`,
:func:`check_value`, :class:`SettingsGroup`, :func:`markdown_table`.

A setting is a dataclass field whose metadata holds its :class:`Spec` (unit, help,
bounds); :func:`check_value` enforces it the same way for a file, an API call and the
command line; :func:`markdown_table` renders the declarations for the documentation.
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

from ..errors import CapswarmError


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
    # whole numbers without a decimal point, up to where repr switches to an exponent
    return repr(int(x)) if float(x).is_integer() and abs(x) < 1e16 else repr(x)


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
        values = self.as_dict()
        values.update(changes)
        return type(self).from_values(values, prefix)

    def as_dict(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in _field_names(type(self))}


_NAMES: dict[type, tuple[str, ...]] = {}


def _field_names(cls: type) -> tuple[str, ...]:
    """The dataclass field names of a settings group (``dataclasses.fields`` is slow)."""
    if cls not in _NAMES:
        _NAMES[cls] = tuple(f.name for f in dataclasses.fields(cls))
    return _NAMES[cls]


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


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


def markdown_table(groups: tuple[type[SettingsGroup], ...]) -> str:
    """The settings as a Markdown table (key, default, unit, allowed values, meaning)."""
    lines = ["| key | default | unit | allowed | meaning |", "|---|---|---|---|---|"]
    for group in groups:
        for name, spec, kind, default in group.declarations():
            key = f"{group.SECTION}.{name}" if group.SECTION else name
            lines.append(f"| `{key}` | {_default_text(spec, default)} | {spec.unit or '-'} | "
                         f"{spec.allowed(kind)} | {spec.help} |")
    return "\n".join(lines) + "\n"
