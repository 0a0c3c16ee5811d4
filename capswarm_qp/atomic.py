"""Atomic file writes: write a temporary file beside the target, then rename it.

The temporary file is created with mode 0666 minus the process umask (as ``open`` would
create the target), not mkstemp's 0600, so a result or figure in a shared folder is as
readable as any other file the user writes there. A failure (or a signal that unwinds the
stack) before the rename leaves the previous file untouched and removes the temporary one.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0) | getattr(
    os, "O_CLOEXEC", 0)


def _create_temporary(path: Path, suffix: str = "") -> tuple[int, Path]:
    """A new, empty temporary file beside ``path`` (name ending in ``.tmp`` + ``suffix``):
    its descriptor and name."""
    while True:
        tmp = path.parent / f".{path.name}.{secrets.token_hex(6)}.tmp{suffix}"
        try:
            return os.open(tmp, _FLAGS, 0o666), tmp  # the kernel applies the umask
        except FileExistsError:  # pragma: no cover - 48 random bits collided
            continue


def write_atomic(path: str | Path, writer: Callable[[IO[Any]], object], binary: bool = True
                 ) -> None:
    """Call ``writer(fh)`` on a temporary file in the target's folder, then rename it."""
    path = Path(path)
    fd, tmp = _create_temporary(path)
    with _renamed_on_success(tmp, path):
        with os.fdopen(fd, "wb" if binary else "w") as fh:
            writer(fh)
            fh.flush()
            os.fsync(fh.fileno())


@contextmanager
def replaced_atomically(path: str | Path) -> Iterator[Path]:
    """For writers that want a file name (``savefig``, matplotlib's movie writers): yield
    an empty temporary file beside ``path`` with the same suffix, then rename it to
    ``path``; on any exception the temporary file is removed and ``path`` untouched."""
    path = Path(path)
    fd, tmp = _create_temporary(path, path.suffix)
    os.close(fd)
    with _renamed_on_success(tmp, path):
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())


@contextmanager
def _renamed_on_success(tmp: Path, path: Path) -> Iterator[None]:
    """Rename ``tmp`` to ``path`` (durably) when the body returns; on any exception,
    including a signal that unwinds the stack, remove ``tmp`` and leave ``path`` as it
    was."""
    try:
        yield
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    _sync_folder(path.parent)


def _sync_folder(folder: Path) -> None:
    """Make the rename durable (POSIX; a no-op where folders cannot be opened)."""
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:  # pragma: no cover - Windows
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - file systems without folder fsync
        pass
    finally:
        os.close(fd)


def probe_folder(folder: str | Path) -> None:
    """Create ``folder`` (and its parents) and check that a file can be written in it, by
    creating and removing a temporary file.

    Raises:
        OSError: it cannot be created or written to (a file in the way, no permission, a
            read-only file system).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = _create_temporary(folder / "probe")
    os.close(fd)
    os.unlink(tmp)
