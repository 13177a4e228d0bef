"""One run at a time in an output folder: a lock file in its work folder, and bounded reads of the
small files kept there.

A sweep or study takes ``OUT/.pcavoid-work/run.lock`` before it looks at ``OUT`` (created with
``O_EXCL``, so that of two runs exactly one gets it), holding the run's process id, host and
start time, and removes it when it ends. A second run into the folder is refused with one line
saying that another run is writing there. A lock left by a run that was killed (``SIGKILL``, a
power cut) is stale when its host is this machine and its process is gone (or the id is now
another process's, by its start time); the next run takes it over. A lock of another host
cannot be checked from here: the message says to remove it if no run is writing.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import socket
import stat
from pathlib import Path
from typing import Any, Final

from pcavoid.errors import ConfigError

LOCK_FILE: Final = "run.lock"
#: A lock file larger than this is not a pcavoid lock.
MAX_LOCK_BYTES: Final = 4096


def read_bounded(path: Path, limit: int) -> bytes:
    """The bytes of the regular file ``path``, not followed if it is a symbolic link (a FIFO or a
    device is not opened for reading, so it cannot hang or fill memory).

    Raises:
        OSError: it cannot be read, is not a regular file, or holds more than ``limit`` bytes.
    """
    flags = (
        os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0)
    )
    try:
        fd = os.open(path, flags)
    except OSError as err:
        if err.errno == errno.ELOOP:
            raise OSError(errno.ELOOP, "a symbolic link, not a file", str(path)) from None
        raise
    with os.fdopen(fd, "rb") as f:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise OSError(errno.EINVAL, "not a regular file", str(path))
        if st.st_size > limit:
            raise OSError(errno.EFBIG, f"{st.st_size:,} bytes, more than the limit of {limit:,}", str(path))
        data = f.read(limit + 1)
    if len(data) > limit:
        raise OSError(errno.EFBIG, f"more than the limit of {limit:,} bytes", str(path))
    return data


def _start_time(pid: int) -> int | None:
    """When process ``pid`` started (clock ticks since boot, from /proc), or None where unknown."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return int(fields[19])
    except (OSError, IndexError, ValueError):
        return None


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs on this machine (True where that cannot be told)."""
    if os.name == "nt":  # os.kill would end the process: no check there
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # another user's (EPERM), or cannot tell
        return True
    try:  # a zombie (ended, not yet reaped) runs no more
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


def _clip(text: str, n: int = 80) -> str:
    return text if len(text) <= n else text[: n - 3] + "..."


class WorkLock:
    """The lock of the work folder ``folder`` (whose parent is the output folder named in messages)."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self.path = self.folder / LOCK_FILE
        self._mine: bytes | None = None
        self._made: list[Path] = []

    def acquire(self) -> None:
        """Take the lock, making the folder (and the output folder) if missing.

        Raises:
            ConfigError: another run holds it.
            OSError: the folder cannot be made (named).
        """
        out = self.folder.parent
        if out.exists() and not out.is_dir():
            raise OSError(errno.ENOTDIR, "exists and is not a folder", str(out))
        if self.folder.is_symlink() or (self.folder.exists() and not self.folder.is_dir()):
            raise ConfigError(
                f"{self.folder}: is not a folder (pcavoid keeps a run's finished tasks there); move it away"
            )
        me = {
            "tool": "pcavoid",
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": _start_time(os.getpid()),
        }
        mine = json.dumps(me).encode()
        for _attempt in range(5):
            self._make_folders()
            try:
                fd = os.open(
                    self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o644
                )
            except FileExistsError:
                held = self._held()
                if held is None:  # stale: taken over
                    continue
                raise ConfigError(held) from None
            except FileNotFoundError:  # the folder went meanwhile (a run that ended removed it)
                continue
            except OSError as err:
                raise OSError(err.errno, err.strerror, str(self.path)) from None
            with os.fdopen(fd, "wb") as f:
                f.write(mine)
            self._mine = mine
            return
        raise ConfigError(self._message(None))

    def _make_folders(self) -> None:
        missing = []
        p = self.folder
        while not p.exists() and not p.is_symlink():
            missing.append(p)
            if p.parent == p:
                break
            p = p.parent
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise OSError(err.errno, err.strerror, str(err.filename or self.folder)) from None
        self._made += [m for m in missing if m not in self._made]

    def _held(self) -> str | None:
        """Why the existing lock holds (the message), or None once a stale one is removed."""
        try:
            raw = read_bounded(self.path, MAX_LOCK_BYTES)
        except FileNotFoundError:
            return None  # released meanwhile: try again
        except OSError:
            return self._message(None)
        held = _parse(raw)
        if held is None:
            return self._message(None)
        pid, host, started = held
        if host == socket.gethostname():
            now = _start_time(pid)
            reused = started is not None and now is not None and now != started  # the id is another's now
            if reused or (pid != os.getpid() and not _alive(pid)):
                self._break(raw)
                return None
        return self._message(held)

    def _break(self, raw: bytes) -> None:
        """Remove the stale lock whose content is ``raw`` (and only that one: another run may
        have broken it and taken the lock meanwhile)."""
        aside = self.folder / f".{LOCK_FILE}.{os.getpid()}.stale"
        try:
            os.replace(self.path, aside)
        except OSError:
            return
        try:
            same = read_bounded(aside, MAX_LOCK_BYTES) == raw
        except OSError:
            same = False
        if not same:  # a fresh lock of another run: put it back, unless a third has one now
            with contextlib.suppress(OSError):
                os.link(aside, self.path)
        with contextlib.suppress(OSError):
            os.unlink(aside)

    def _message(self, held: tuple[int, str, int | None] | None) -> str:
        out = self.folder.parent
        if held is None:
            who = f"another pcavoid run is writing there ({self.path} exists)"
        else:
            pid, host, _ = held
            on = "" if host == socket.gethostname() else f" on {_clip(host)}"
            who = f"another pcavoid run (process {pid}{on}) is writing there"
        return (
            f"{out}: {who}; wait for it to end, or choose another folder (if no run is, remove {self.path})"
        )

    def release(self) -> None:
        """Remove the lock (if still this run's), then the work folder and the folders made for
        it if they are empty."""
        if self._mine is not None:
            with contextlib.suppress(OSError):
                if read_bounded(self.path, MAX_LOCK_BYTES) == self._mine:
                    os.unlink(self.path)
            self._mine = None
        with contextlib.suppress(OSError):
            self.folder.rmdir()
        for p in self._made:
            if p == self.folder:
                continue
            try:
                p.rmdir()
            except OSError:
                break
        self._made = []


def _parse(raw: bytes) -> tuple[int, str, int | None] | None:
    try:
        held: Any = json.loads(raw)
    except (ValueError, RecursionError):
        return None
    if not isinstance(held, dict) or held.get("tool") != "pcavoid":
        return None
    pid, host, started = held.get("pid"), held.get("host"), held.get("started")
    if (
        not isinstance(pid, int)
        or isinstance(pid, bool)
        or not 0 < pid < 1 << 31
        or not isinstance(host, str)
    ):
        return None
    if not isinstance(started, int) or isinstance(started, bool):
        started = None
    return pid, host, started
