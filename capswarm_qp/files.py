"""Reading input files: regular files only, of a bounded size.

A path that names a FIFO, a terminal, ``/dev/zero`` or a socket would block forever or
read without end; :func:`open_regular` opens without blocking (``O_NONBLOCK``), checks
the kind of file on the open descriptor (no race between a check and the open) and
refuses anything but a regular file. Callers turn :class:`InputFileError` into their own
error (:class:`~capswarm_qp.errors.ScenarioError`, :class:`~capswarm_qp.errors.ResultError`).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import BinaryIO

#: Largest input file read whole (scenario TOML, ``.npy`` arrays, ``meta.json``) [bytes].
MAX_INPUT_BYTES = 1 << 30

_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISSOCK, "a socket"))


class InputFileError(OSError):
    """A path that cannot be read as an input file; the message says why."""


def open_regular(path: str | Path, limit: int | None = MAX_INPUT_BYTES) -> BinaryIO:
    """Open ``path`` for reading if it is a regular file of at most ``limit`` bytes.

    Raises:
        FileNotFoundError: no such file.
        InputFileError: a folder, FIFO, device or socket, a file larger than ``limit``,
            or any other OS error (the message holds its reason).
    """
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) | getattr(
        os, "O_BINARY", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise
    except IsADirectoryError:
        raise InputFileError(f"{path}: is a directory, expected a file") from None
    except OSError as exc:
        raise InputFileError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        info = os.fstat(fd)
        for test, what in _KINDS:
            if test(info.st_mode):
                raise InputFileError(f"{path}: is {what}, expected a regular file")
        if limit is not None and info.st_size > limit:
            raise InputFileError(f"{path}: {info.st_size / 2**20:.0f} MiB is more than the "
                                 f"{limit / 2**20:.0f} MiB an input file may hold")
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_regular(path: str | Path, limit: int | None = MAX_INPUT_BYTES) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes (see :func:`open_regular`)."""
    with open_regular(path, limit) as fh:
        try:
            return fh.read()
        except OSError as exc:
            raise InputFileError(f"{path}: cannot read: {exc.strerror or exc}") from None
