"""Key paths into a scenario document: ``controller.K``, ``units[0].max_speed``,
``units[*].max_speed``, ``units[0,1].max_speed``, ``units[0:2].max_speed``.

A key path names a value of the document that :meth:`Scenario.to_dict` writes and
:func:`~capswarm_qp.scenario.scenario_from_dict` reads (``scenarios/README.md``). Applying
an axis value is editing the document at its key path; the loader then validates the
edited document, so a value is refused exactly as it would be in a scenario file.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

_SEGMENT = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[([^\]]*)\])?$")


class KeyPathError(ValueError):
    """A key path that is malformed or names nothing in the document."""


@dataclass(frozen=True)
class Segment:
    """One step of a key path: a table key and, for arrays of tables, a selector
    (``*``, an index, a comma list of indices or a slice ``a:b``)."""

    name: str
    selector: str | None = None

    def indices(self, length: int, path: str) -> list[int]:
        """The selected indices of an array of ``length`` entries."""
        sel = (self.selector or "").replace(" ", "")
        if sel == "*":
            return list(range(length))
        try:
            if ":" in sel:
                lo, _, hi = sel.partition(":")
                out = list(range(length))[slice(int(lo) if lo else None,
                                                int(hi) if hi else None)]
            else:
                out = [int(s) for s in sel.split(",")]
        except ValueError:
            raise KeyPathError(f"{path}: bad selector [{self.selector}] (expected *, an "
                               f"index, indices like 0,2 or a slice like 0:2)") from None
        bad = [i for i in out if not 0 <= i < length]
        if bad or not out:
            raise KeyPathError(f"{path}: [{self.selector}] selects no entry or one outside "
                               f"the {length} entries of {self.name}")
        return out


def parse(path: str) -> tuple[Segment, ...]:
    """Split a key path into segments.

    Raises:
        KeyPathError: an empty or malformed path (white space or a newline around a
            segment included).
    """
    if not isinstance(path, str) or not path.strip():
        raise KeyPathError(f"expected a key path like controller.K, got {path!r}")
    out = []
    for part in path.split("."):
        m = _SEGMENT.fullmatch(part)  # no white space or newline around a segment
        if m is None:
            raise KeyPathError(f"{path}: malformed key path at {part!r} (expected name or "
                               f"name[selector], without spaces)")
        out.append(Segment(m.group(1), m.group(2)))
    return tuple(out)


def targets(doc: dict[str, Any], path: str) -> list[tuple[dict[str, Any], str, str]]:
    """The tables and keys a path edits: ``(table, key, concrete path)`` per target.

    Every segment but the last must exist; the last key may be absent from its table
    (the loader then takes it as a new key and refuses it if it is not one).

    Raises:
        KeyPathError: a segment that names nothing, or a selector on a non-array.
    """
    segments = parse(path)
    nodes: list[tuple[Any, str]] = [(doc, "")]
    for depth, seg in enumerate(segments):
        last = depth == len(segments) - 1
        step: list[tuple[Any, str]] = []
        for node, where in nodes:
            here = f"{where}.{seg.name}" if where else seg.name
            if not isinstance(node, dict):
                raise KeyPathError(f"{path}: {where} is not a table")
            if last and seg.selector is None:
                step.append((node, here))
                continue
            if seg.name not in node:
                raise KeyPathError(f"{path}: no {here} in the base scenario (expected one "
                                   f"of: {', '.join(sorted(map(str, node)))})")
            child = node[seg.name]
            if seg.selector is None:
                step.append((child, here))
                continue
            if not isinstance(child, list):
                raise KeyPathError(f"{path}: {here} is not an array, [{seg.selector}] "
                                   f"selects nothing")
            for i in seg.indices(len(child), path):
                step.append((child[i], f"{here}[{i}]"))
        nodes = step
    if segments[-1].selector is not None:
        raise KeyPathError(f"{path}: a key path must end at a key, not at an array entry")
    name = segments[-1].name
    return [(node, name, where) for node, where in nodes]


def apply(doc: dict[str, Any], path: str, value: Any, scale: bool = False) -> list[str]:
    """Set (or, with ``scale``, multiply) the value at ``path`` in ``doc`` in place.

    Scaling multiplies a number, or each number of a list (a position), by ``value``.

    Returns:
        The concrete key paths edited (``units[0].max_speed``, ...).

    Raises:
        KeyPathError: the path names nothing, or a scaled value is not numeric.
    """
    edited = []
    for table, key, where in targets(doc, path):
        if scale:
            if key not in table:
                raise KeyPathError(f"{path}: {where} is not in the base scenario, nothing "
                                   f"to scale")
            table[key] = _scaled(table[key], value, path, where)
        else:
            table[key] = value
        edited.append(where)
    return edited


def _scaled(old: Any, factor: Any, path: str, where: str) -> Any:
    if isinstance(old, bool) or isinstance(factor, bool) or not isinstance(
            factor, (int, float)):
        raise KeyPathError(f"{path}: scale needs numbers, {where} is {old!r} and the factor "
                           f"{factor!r}")
    if isinstance(old, (int, float)):
        return old * factor
    if isinstance(old, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                     for v in old):
        return [v * factor for v in old]
    raise KeyPathError(f"{path}: scale needs a number or a list of numbers at {where}, "
                       f"got {old!r}")
