"""Input files that must be files: a log, a map image, a worlds, grid, layout or metadata file.

Opening a named pipe (FIFO) waits until some program writes to it, and reading a character
device such as ``/dev/zero`` never ends: an input that is not a regular file is refused at
once, in one line naming it and what it is (docs/bad-inputs.md). The file is opened without
waiting (``O_NONBLOCK``) and checked on the open descriptor, so that nothing is swapped in
between the check and the read. (Lists of logs may also come from a pipe:
:mod:`pcavoid.io.loglists`.)
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import BinaryIO, Final

from pcavoid.errors import PcavoidError

#: What a file that is not a regular file is, by its type bits.
_KINDS: Final = (
    (stat.S_ISDIR, "a folder"),
    (stat.S_ISFIFO, "a named pipe (FIFO)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def file_kind(mode: int) -> str:
    """What a file of mode ``mode`` (``st_mode``) is, in words: ``a regular file``, ``a named
    pipe (FIFO)``, ``a character device``..."""
    if stat.S_ISREG(mode):
        return "a regular file"
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def open_nonblocking(path: str | Path) -> tuple[int, os.stat_result]:
    """A descriptor of ``path`` opened for reading without waiting for a FIFO's writer, and its
    status (raises :class:`OSError` as ``os.open`` does)."""
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    try:
        return fd, os.fstat(fd)
    except BaseException:
        os.close(fd)
        raise


def open_regular(path: str | Path, error: type[PcavoidError], need: str | None = None) -> BinaryIO:
    """``path`` opened for reading (binary), if it is a regular file; otherwise ``error`` at
    once: ``PATH: a named pipe (FIFO), not a regular file``, then `` (NEED)`` when given (what
    the input must be); ``PATH: STRERROR`` when it cannot be opened."""
    try:
        fd, info = open_nonblocking(path)
    except OSError as err:
        raise error(f"{path}: {err.strerror or err}") from err
    if not stat.S_ISREG(info.st_mode):
        os.close(fd)
        why = f" ({need})" if need else ""
        raise error(f"{path}: {file_kind(info.st_mode)}, not a regular file{why}")
    os.set_blocking(fd, True)  # no effect on a regular file's reads; as open() would leave it
    return os.fdopen(fd, "rb")
