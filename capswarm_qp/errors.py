"""Exception hierarchy of capswarm-qp: every error the library raises derives from
:class:`CapswarmError`, so callers can catch one type."""

from __future__ import annotations


def one_line(text: str) -> str:
    """``text`` with every control character (newline, tab, escape, ...) written as its
    escape sequence, so that a message stays one line whatever a key or value holds."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


class CapswarmError(Exception):
    """Base class of every error raised by capswarm-qp."""


class ScenarioError(CapswarmError, ValueError):
    """A scenario file or scenario value is invalid.

    The message names the file and the key path, e.g.
    ``scenarios/x.toml: units[2].max_speed: must be > 0, got -1``.
    """

    def __init__(self, source: str, key: str, message: str) -> None:
        self.source = source
        self.key = key
        self.detail = message
        where = f"{source}: {key}" if key else source
        super().__init__(one_line(f"{where}: {message}"))


class OptionError(CapswarmError, ValueError):
    """An option passed to the controller, the simulator or the command line is invalid."""


class ResultError(CapswarmError):
    """A saved result cannot be read (missing, truncated or foreign file)."""


class SolveFailure(CapswarmError):
    """A solver did not deliver a usable answer.

    Raised inside the qp backend and caught there (the next solver of the chain, or the
    fallback, takes over); it never escapes a control step.
    """


class CapswarmWarning(UserWarning):
    """A valid but degenerate input the user should know about (e.g. an unreachable
    desired coverage, or objectives that make J lose rank)."""
