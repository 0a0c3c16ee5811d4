"""Signals during a run: a stop request read between steps, never an exception mid-step.

Three helpers, kept apart from the integration loop of :func:`~capswarm_qp.simulate`:

- :func:`stop_requests`: while active, SIGINT, SIGTERM and SIGHUP set a flag that the
  loop reads after every step (the run stops at a step boundary and the partial result
  is complete up to it). A second signal raises :class:`Interrupted` at once, for a step
  that takes too long. A signal whose disposition is "ignore" (``nohup``, a background
  job) stays ignored.
- :func:`deferred_signals`: while a result is being written, the same signals are noted
  and held back, so that a second Ctrl-C neither leaves a traceback nor loses the file.
- :func:`replay_interrupt`: some solvers install their own SIGINT handler while they run
  (OSQP, SCS) and consume the signal; an adapter that sees their "interrupted" status
  calls this to deliver the signal again to whoever handles it now (the stop flag in a
  run, KeyboardInterrupt otherwise). A solver that consumes the signal without reporting
  it (SCS during its setup) cannot be detected from Python: the next Ctrl-C stops.

Handlers can only be installed in the main thread; elsewhere the helpers do nothing
(Python delivers signals to the main thread only).
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from types import FrameType
from typing import Any

#: The signals that stop a run and save what it has: Ctrl-C, ``kill``/batch schedulers/
#: ``timeout``, a closed terminal.
STOP_SIGNALS: tuple[signal.Signals, ...] = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))


class Interrupted(KeyboardInterrupt):
    """A stop signal that must end the current operation now; ``signum`` says which."""

    def __init__(self, signum: int = signal.SIGINT) -> None:
        self.signum = int(signum)
        super().__init__(signal_name(signum))


def signal_name(signum: int | None) -> str:
    """``"SIGINT"``, ``"SIGTERM"``, ... (``"signal N"`` for others)."""
    if signum is None:
        return "no signal"
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def exit_code(signum: int | None) -> int:
    """The shell's exit status of a process ended by ``signum``: 128 + signum."""
    return 128 + int(signum if signum is not None else signal.SIGINT)


@dataclass
class StopRequest:
    """What :func:`stop_requests` saw: the first stop signal (None: none yet)."""

    signum: int | None = None

    @property
    def requested(self) -> bool:
        return self.signum is not None


Handler = Callable[[int, FrameType | None], Any] | int | signal.Handlers | None


@contextmanager
def _handlers(signals: tuple[signal.Signals, ...], handler: Callable[[int, FrameType | None],
                                                                     None]) -> Iterator[None]:
    """Install ``handler`` for each of ``signals`` that is not ignored; restore on exit."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous: dict[signal.Signals, Handler] = {}
    try:
        for s in signals:
            old = signal.getsignal(s)
            if old == signal.SIG_IGN:  # nohup, background jobs: keep ignoring
                continue
            previous[s] = old
            signal.signal(s, handler)
        yield
    finally:
        for s, old in previous.items():
            signal.signal(s, old if old is not None else signal.SIG_DFL)


@contextmanager
def stop_requests(signals: tuple[signal.Signals, ...] = STOP_SIGNALS
                  ) -> Iterator[StopRequest]:
    """Turn ``signals`` into a flag for the duration of the block (see the module doc).

    Yields:
        The :class:`StopRequest` the handler fills in; a second signal raises
        :class:`Interrupted` wherever the main thread is.
    """
    request = StopRequest()

    def handler(signum: int, frame: FrameType | None) -> None:
        if request.signum is not None:
            raise Interrupted(request.signum)
        request.signum = signum

    with _handlers(signals, handler):
        yield request


@contextmanager
def deferred_signals(signals: tuple[signal.Signals, ...] = STOP_SIGNALS
                     ) -> Iterator[StopRequest]:
    """Hold ``signals`` back while the block runs (e.g. writing a result).

    Yields:
        A :class:`StopRequest` naming the first signal that arrived meanwhile; the caller
        decides what to do once the block is done.
    """
    request = StopRequest()

    def handler(signum: int, frame: FrameType | None) -> None:
        if request.signum is None:
            request.signum = signum

    with _handlers(signals, handler):
        yield request


@contextmanager
def signals_as_interrupts(signals: tuple[signal.Signals, ...] = STOP_SIGNALS
                          ) -> Iterator[None]:
    """Let ``signals`` unwind the stack as :class:`Interrupted` (a KeyboardInterrupt), so
    that temporary files are removed and the command line exits with 128 + signum instead
    of dying between two writes."""

    def handler(signum: int, frame: FrameType | None) -> None:
        raise Interrupted(signum)

    with _handlers(signals, handler):
        yield


def replay_interrupt() -> None:
    """Deliver SIGINT again after a solver consumed it and said so (see the module doc)."""
    signal.raise_signal(signal.SIGINT)
