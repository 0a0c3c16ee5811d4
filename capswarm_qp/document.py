"""Typed reading of a parsed scenario document, with errors naming the file and key path.

Used by the scenario loader and by every obstacle shape's parser, so that a value is
reported the same way wherever it sits: ``scenarios/x.toml: units[2].max_speed: must be
> 0, got -1``. Settings groups are read through their declarations
(:mod:`capswarm_qp.settings`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from .errors import ScenarioError
from .settings import SettingError, SettingsGroup, Spec, check_value, kind_name

G = TypeVar("G", bound=SettingsGroup)

_NUMBER_SPEC = Spec("", "")


def join(path: str, key: str) -> str:
    """Key path ``path.key`` (or ``key`` at the top)."""
    return f"{path}.{key}" if path else key


def clean_key(key: object) -> str:
    """A key as it may appear in a one-line message (control characters escaped)."""
    text = str(key)
    return text if text.isprintable() else repr(text)


class DocumentReader:
    """Typed access to a parsed TOML document.

    Args:
        source: The file the document came from (``"<memory>"`` for dictionaries).
        base_dir: Folder that relative paths in the document are resolved against.
        root: Folder that the mesh files a scenario file names must lie in (symlinks
            resolved; the scenario file's folder); ``None`` for documents given from
            Python, whose paths may also be absolute.
    """

    def __init__(self, source: str, base_dir: Path | None = None,
                 root: Path | None = None) -> None:
        self.source = source
        self.base_dir = base_dir
        self.root = root

    def fail(self, key: str, message: str) -> ScenarioError:
        return ScenarioError(self.source, key, message)

    def table(self, doc: dict[str, Any], key: str, path: str,
              allowed: set[str] | None = None) -> dict[str, Any]:
        """The sub-table ``doc[key]`` (empty when absent), with only ``allowed`` keys."""
        value = doc.get(key, {})
        if not isinstance(value, dict):
            raise self.fail(path, f"expected a table, got {kind_name(value)}")
        if allowed is not None:
            self.keys(value, allowed, path)
        return value

    def keys(self, tbl: dict[str, Any], allowed: set[str], path: str) -> None:
        """Refuse any key of ``tbl`` outside ``allowed``."""
        for key in tbl:
            if key not in allowed:
                hint = ", ".join(sorted(allowed))
                raise self.fail(join(path, clean_key(key)),
                                f"unknown key (expected one of: {hint})")

    def group(self, doc: dict[str, Any], cls: type[G]) -> G:
        """Read the settings group ``cls`` from its table ``[cls.SECTION]``."""
        section = cls.SECTION
        tbl = self.table(doc, section, section)
        try:
            group: G = cls.from_values(tbl, prefix=f"{section}.")
            return group
        except SettingError as exc:
            raise self.fail(exc.key, exc.message) from None

    def array_of_tables(self, doc: dict[str, Any], key: str) -> list[dict[str, Any]]:
        value = doc.get(key, [])
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise self.fail(key, f"expected an array of tables ([[{key}]]), got "
                                 f"{kind_name(value)}")
        return value

    def check_number(self, value: Any, full: str, *, positive: bool = False,
                     minimum: float | None = None, integer: bool = False) -> float:
        """A finite number, optionally > 0, >= ``minimum`` or an integer."""
        spec = Spec("", "", low=0.0 if positive else minimum, low_open=positive,
                    integer=integer)
        try:
            return float(check_value(spec, float, value, full))
        except SettingError as exc:
            raise self.fail(exc.key, exc.message) from None

    def number(self, tbl: dict[str, Any], key: str, path: str, default: Any = ..., *,
               positive: bool = False, minimum: float | None = None,
               integer: bool = False) -> float:
        full = join(path, key)
        if key not in tbl:
            if default is ...:
                raise self.fail(full, "missing required key")
            return float(default)
        return self.check_number(tbl[key], full, positive=positive, minimum=minimum,
                                 integer=integer)

    def boolean(self, tbl: dict[str, Any], key: str, path: str, default: bool) -> bool:
        if key not in tbl:
            return default
        value = tbl[key]
        if not isinstance(value, bool):
            raise self.fail(join(path, key), f"expected true or false, got "
                                             f"{kind_name(value)}")
        return value

    def string(self, tbl: dict[str, Any], key: str, path: str, default: str | None = None
               ) -> str:
        if key not in tbl:
            if default is None:
                raise self.fail(join(path, key), "missing required key")
            return default
        value = tbl[key]
        if not isinstance(value, str):
            raise self.fail(join(path, key), f"expected a string, got {kind_name(value)}")
        return value

    def vector(self, tbl: dict[str, Any], key: str, path: str, length: int
               ) -> NDArray[np.float64]:
        """A list of exactly ``length`` finite numbers."""
        full = join(path, key)
        if key not in tbl:
            raise self.fail(full, "missing required key")
        value = tbl[key]
        if not isinstance(value, list):
            raise self.fail(full, f"expected an array of {length} numbers, got "
                                  f"{kind_name(value)}")
        if len(value) != length:
            raise self.fail(full, f"expected {length} coordinates, got {len(value)}")
        return np.array([self.check_number(v, f"{full}[{i}]") for i, v in enumerate(value)])
