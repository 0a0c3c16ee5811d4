"""Scenario names: a name is a plain folder name, because results go to ``runs/<name>``.

A name with ``/`` or ``\\``, ``.``, ``..``, control characters or nothing at all would
write (and overwrite) files outside ``runs/`` or into ``runs/`` itself; the loader refuses
such a ``name`` (:func:`name_problem`) and replaces a file stem used as the default name
by a safe one (:func:`safe_name`). :func:`default_folder` checks once more where a
scenario built in code (bypassing the loader) would write.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import OptionError

#: The folder results go to when no output folder is given.
RUNS = Path("runs")
#: Longest name in bytes (UTF-8): the usual file-system limit of one path component.
MAX_NAME_BYTES = 255


def name_problem(name: str) -> str | None:
    """Why ``name`` cannot name a results folder (None when it can)."""
    if not name:
        return "must not be empty (it names the folder runs/<name>)"
    if name in (".", ".."):
        return f"{name!r} is not a folder name (results go to runs/<name>)"
    bad = sorted({c for c in name if c in "/\\" or not c.isprintable()})
    if bad:
        shown = ", ".join(repr(c) for c in bad)
        return f"must be a plain folder name without {shown} (results go to runs/<name>)"
    if name != name.strip():
        return "must not start or end with white space"
    if len(name.encode("utf-8")) > MAX_NAME_BYTES:
        return f"must be at most {MAX_NAME_BYTES} bytes long"
    return None


def safe_name(stem: str) -> str:
    """A valid name made from a file stem (used when the file gives no ``name``)."""
    text = "".join(c if (c.isprintable() and c not in "/\\") else "_" for c in stem).strip()
    text = text.encode("utf-8")[:MAX_NAME_BYTES].decode("utf-8", "ignore").strip()
    return text if name_problem(text) is None else "scenario"


def default_folder(name: str) -> Path:
    """``runs/<name>``, refusing a name that would leave ``runs/``.

    Raises:
        OptionError: the name is not a plain folder name.
    """
    why = name_problem(name)
    if why is not None:
        raise OptionError(f"scenario name {name!r} {why}; give --out")
    return RUNS / name
