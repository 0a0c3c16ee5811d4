"""Sweep axes: one ``[[axes]]`` table of a sweep file -> an :class:`Axis` with its values.

An axis is a grid (``values``, ``linspace = [start, stop, num]``, ``logspace = [start,
stop, num]``, ``range = [start, stop(, step)]``) or random samples (``distribution`` with
its parameters, ``count`` and ``seed``). Axes sharing a ``group`` name are zipped (they
must have as many values each) instead of crossed. The axes span a grid
(:func:`dimensions`, :func:`points`) of at most :data:`MAX_RUNS` runs
(:func:`check_run_count`). See ``sweeps/README.md``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..backends import BACKENDS
from ..errors import ScenarioError
from . import keypath

#: Run options an axis or the ``[run]`` table may set besides the document's key paths.
SIM_OPTIONS = ("backend", "duration", "dt")
#: Every backend's own run options (``solver``, ``formulation``, ...), by backend.
BACKEND_OPTIONS: dict[str, frozenset[str]] = {
    name: frozenset(n for n, *_ in kind.options.declarations()) if kind.options
    else frozenset() for name, kind in BACKENDS.items()}
RUN_OPTIONS = frozenset(SIM_OPTIONS).union(*BACKEND_OPTIONS.values())
#: Most runs one sweep may expand to (value combinations x replicates, counted before any
#: run is built: validating a run takes about 1.7 ms, so 10,000 runs list in 17 s on 2
#: cores). An axis may have at most as many values.
MAX_RUNS = 10_000

_GRID = ("values", "linspace", "logspace", "range")
_RANDOM = {"uniform": ("low", "high"), "loguniform": ("low", "high"),
           "normal": ("mean", "std"), "integers": ("low", "high")}
_KEYS = {"key", "scale", "group", "distribution", "count", "seed", *_GRID,
         *{p for ps in _RANDOM.values() for p in ps}}


class SweepError(ScenarioError):
    """A sweep file is invalid; the message names the file and the key
    (``sweeps/x.toml: axes[1] (controller.K): ...``)."""


@dataclass(frozen=True)
class Axis:
    """One axis of a sweep.

    Attributes:
        index: Position in the file's ``[[axes]]``.
        key: Key path (``controller.K``) or run option (``backend``).
        values: The values, in order (numbers, strings or booleans; one kind).
        scale: Multiply the base value(s) instead of replacing them.
        group: Axes of one group are zipped; None: crossed with the others.
        log: Values spaced geometrically (``logspace``, ``loguniform``): the report
            draws this axis on a log scale.
    """

    index: int
    key: str
    values: tuple[Any, ...]
    scale: bool = False
    group: str | None = None
    log: bool = False

    @property
    def kind(self) -> str:
        """``"run"`` (a run option), ``"generate"`` (edits ``[generate]`` before it is
        expanded) or ``"document"``."""
        if self.key in RUN_OPTIONS:
            return "run"
        return "generate" if self.key.split(".")[0] == "generate" else "document"

    @property
    def label(self) -> str:
        return f"axes[{self.index}] ({self.key})"


def parse_axis(source: str, index: int, tbl: Any) -> Axis:
    """Read one ``[[axes]]`` table.

    Raises:
        SweepError: naming ``axes[index]``: unknown keys, no or several value sources, an
            empty axis, mixed kinds of values, a malformed key path.
    """
    where = f"axes[{index}]"
    if not isinstance(tbl, dict):
        raise SweepError(source, where, "expected a table with key = ... and values")
    for k in tbl:
        if k not in _KEYS:
            raise SweepError(source, f"{where}.{k}", f"unknown key (expected one of: "
                                                     f"{', '.join(sorted(_KEYS))})")
    key = tbl.get("key")
    if not isinstance(key, str):
        raise SweepError(source, f"{where}.key", "missing: the key path or run option the "
                                                 "axis varies (e.g. controller.K)")
    label = f"{where} ({key})"
    if not key.isprintable() or key != key.strip():
        raise SweepError(source, f"{where}.key", "expected a key path or run option without "
                                                 "control characters (newline, tab, ...) or "
                                                 "white space around it, got " + repr(key))
    if key not in RUN_OPTIONS:
        try:
            keypath.parse(key)
        except keypath.KeyPathError as exc:
            raise SweepError(source, label, str(exc)) from None
    given = [k for k in (*_GRID, "distribution") if k in tbl]
    if len(given) != 1:
        raise SweepError(source, label, "give exactly one of values, linspace, logspace, "
                                        f"range or distribution (got {given or 'none'})")
    how = given[0]
    try:
        values, log = (_random(tbl) if how == "distribution" else _grid(how, tbl[how]))
    except ValueError as exc:
        raise SweepError(source, f"{label}.{how}", str(exc)) from None
    if not values:
        raise SweepError(source, f"{label}.{how}", "the axis has no values")
    if len(values) > MAX_RUNS:
        raise SweepError(source, f"{label}.{how}", f"{len(values):,} values; an axis may "
                                                   f"have at most {MAX_RUNS:,} (MAX_RUNS)")
    kinds = {_kind(v) for v in values}
    if len(kinds) != 1 or None in kinds:
        raise SweepError(source, f"{label}.{how}", "values must be all numbers, all "
                                                   f"strings or all booleans, got {values!r}")
    scale = tbl.get("scale", False)
    if not isinstance(scale, bool):
        raise SweepError(source, f"{label}.scale", "expected true or false")
    if scale and (kinds != {"number"} or key in RUN_OPTIONS):
        raise SweepError(source, f"{label}.scale", "scale needs numeric values on a key "
                                                   "path of the scenario")
    group = tbl.get("group")
    if group is not None and not isinstance(group, str):
        raise SweepError(source, f"{label}.group", "expected a name")
    return Axis(index, key, tuple(values), scale, group, log)


def _kind(v: Any) -> str | None:
    if isinstance(v, bool):
        return "bool"
    if isinstance(v, (int, float)):
        return "number" if math.isfinite(v) else None
    return "string" if isinstance(v, str) else None


def _numbers(value: Any, what: str, size: tuple[int, ...]) -> list[float]:
    if (not isinstance(value, list) or len(value) not in size
            or not all(_kind(v) == "number" for v in value)):
        raise ValueError(f"expected {what}, got {value!r}")
    return [float(v) for v in value]


def _count(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or int(value) != value:
        raise ValueError(f"the count must be an integer, got {value!r}")
    return int(value)


def _bounded(values: range) -> list[int]:
    """``values`` as a list, refused before it is built when it is longer than an axis
    may be (:data:`MAX_RUNS`)."""
    try:
        values[MAX_RUNS]  # len() overflows for ranges beyond 2**63 entries
    except IndexError:
        return list(values)
    size = (values.stop - values.start + values.step - (1 if values.step > 0 else -1)
            ) // values.step
    raise ValueError(f"{size:,} values; an axis may have at most {MAX_RUNS:,} (MAX_RUNS)")


def _grid(how: str, value: Any) -> tuple[list[Any], bool]:
    if how == "values":
        if not isinstance(value, list):
            raise ValueError(f"expected an array of values, got {value!r}")
        return list(value), False
    if how == "range":
        nums = _numbers(value, "[start, stop] or [start, stop, step] integers", (2, 3))
        if not all(v.is_integer() for v in nums) or (len(nums) == 3 and nums[2] == 0):
            raise ValueError(f"expected integers and a step other than 0, got {value!r}")
        return _bounded(range(*(int(v) for v in nums))), False
    start, stop, num = _numbers(value, "[start, stop, num]", (3,))
    n = _count(num)
    _bounded(range(n))
    if how == "logspace":
        if start <= 0 or stop <= 0:
            raise ValueError(f"logspace needs start and stop > 0, got {value!r}")
        return [float(v) for v in np.geomspace(start, stop, n)], True
    return [float(v) for v in np.linspace(start, stop, n)], False


def _random(tbl: dict[str, Any]) -> tuple[list[Any], bool]:
    dist = tbl["distribution"]
    if dist not in _RANDOM:
        raise ValueError(f"unknown distribution {dist!r} (expected one of: "
                         f"{', '.join(_RANDOM)})")
    a_name, b_name = _RANDOM[dist]
    if a_name not in tbl or b_name not in tbl:
        raise ValueError(f"{dist} needs {a_name} and {b_name}")
    a, b = _numbers([tbl[a_name], tbl[b_name]], f"numbers {a_name} and {b_name}", (2,))
    count = _count(tbl.get("count", 0))
    seed = _count(tbl.get("seed", 0))
    if count < 1 or seed < 0:
        raise ValueError(f"needs count >= 1 and seed >= 0, got count {count}, seed {seed}")
    _bounded(range(count))
    rng = np.random.default_rng(seed)
    if dist == "normal":
        if b <= 0:
            raise ValueError(f"std must be > 0, got {b}")
        return [float(v) for v in rng.normal(a, b, count)], False
    if b < a or (dist == "loguniform" and a <= 0):
        raise ValueError(f"needs {a_name} <= {b_name}" + (" and low > 0" if dist ==
                                                           "loguniform" else ""))
    if dist == "integers":
        if not (a.is_integer() and b.is_integer()):
            raise ValueError("integers needs integer low and high")
        return [int(v) for v in rng.integers(int(a), int(b), count, endpoint=True)], False
    if dist == "loguniform":
        return [float(v) for v in np.exp(rng.uniform(np.log(a), np.log(b), count))], True
    return [float(v) for v in rng.uniform(a, b, count)], False


def dimensions(source: str, axes: tuple[Axis, ...]) -> list[list[Axis]]:
    """The dimensions of the grid: each ungrouped axis alone, each group's axes together
    (in the order of their first axis).

    Raises:
        SweepError: axes of one group with different numbers of values.
    """
    dims: list[list[Axis]] = []
    groups: dict[str, list[Axis]] = {}
    for a in axes:
        if a.group is None:
            dims.append([a])
        elif a.group in groups:
            groups[a.group].append(a)
        else:
            groups[a.group] = [a]
            dims.append(groups[a.group])
    for dim in dims:
        n = len(dim[0].values)
        for a in dim[1:]:
            if len(a.values) != n:
                raise SweepError(source, a.label, f"group {a.group!r} zips axes of "
                                 f"equal length: {len(a.values)} values against "
                                 f"{n} in {dim[0].label}")
    return dims


def points(source: str, axes: tuple[Axis, ...]) -> list[dict[int, Any]]:
    """Every combination of axis values, as ``{axis index: value}`` (first axis slowest;
    axes of one group zipped)."""
    choices = []
    for dim in dimensions(source, axes):
        choices.append([{a.index: a.values[i] for a in dim}
                        for i in range(len(dim[0].values))])
    return [dict(kv for part in combo for kv in part.items())
            for combo in itertools.product(*choices)]


def grid_size(dims: list[list[Axis]], replicates: int) -> int:
    """Runs of a grid of :func:`dimensions`: the product of their lengths times the
    replicates."""
    count = replicates
    for dim in dims:
        count *= len(dim[0].values)
    return count


def check_run_count(source: str, axes: tuple[Axis, ...], replicates: int) -> None:
    """Refuse a sweep of more than :data:`MAX_RUNS` runs, naming the axes that multiply
    up to it.

    Raises:
        SweepError: key ``axes`` (``replicates`` when the axes alone fit), with the
            product spelled out.
    """
    dims = dimensions(source, axes)
    count = grid_size(dims, replicates)
    if count <= MAX_RUNS:
        return
    parts = [(f"{dim[0].label}" if len(dim) == 1 else
              f"group {dim[0].group!r} ({', '.join(a.label for a in dim)})")
             + f" {len(dim[0].values):,}" for dim in dims]
    if replicates > 1:
        parts.append(f"replicates {replicates:,}")
    key = "axes" if grid_size(dims, 1) > MAX_RUNS else "replicates"
    raise SweepError(source, key,
                     f"{' x '.join(parts)} = {count:,} runs; a sweep may have at most "
                     f"{MAX_RUNS:,} (MAX_RUNS): use fewer values or replicates, or split "
                     f"it into several sweeps")
