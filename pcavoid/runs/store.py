"""The store of a sweep's or study's finished tasks, for ``--resume`` (:mod:`pcavoid.runs.tasks`):
one data-only file per task, written and read by the job's codec (:mod:`pcavoid.runs.codec`), in
the output folder's ``.pcavoid-work``, tied to the run's plan, and the folder's lock
(:mod:`pcavoid.runs.lock`)."""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Final, TypeVar

from pcavoid.errors import ConfigError

if TYPE_CHECKING:
    from pcavoid.runs.codec import ResultCodec
    from pcavoid.runs.lock import WorkLock

R = TypeVar("R")

#: The store's description of itself (the plan's fingerprint, the tool's version).
STORE_FILE: Final = "store.json"
#: A saved result's file: its task's key and this (:mod:`pcavoid.runs.codec`'s format).
RESULT_SUFFIX: Final = ".npz"
#: ``store.json`` larger than this is not pcavoid's.
MAX_STORE_FILE: Final = 64 << 10
#: The note on saved results that were not valid is cut to this many characters.
MAX_NOTE: Final = 1000


class TaskStore:
    """Finished tasks' results, one file each, in ``folder`` (an output folder's ``.pcavoid-work``).

    Each result is saved as data only, by its job's codec (:mod:`pcavoid.runs.codec`: JSON and
    ``.npz`` arrays, never a pickle), stamped with the plan's ``fingerprint`` and its task's key,
    and checked against both when it is loaded. The store belongs to one plan: ``resume`` opens a
    store of the same plan and keeps its results; a store of another plan, one that cannot be
    verified (results without ``store.json``, a result of another plan, pickles), or any store
    without ``resume``, is refused (nothing is thrown away, nor mixed in, unasked). A saved result
    that is not a valid one (damaged, or not pcavoid's) is run again, and listed in
    :attr:`rejected`. Files are written atomically: a task cut off leaves none.

    With ``lock``, the store first takes its folder's lock (:class:`pcavoid.runs.lock.WorkLock`:
    one run at a time in an output folder) and holds it until :meth:`close` (or the end of a
    ``with`` block).
    """

    def __init__(
        self, folder: Path, fingerprint: str, *, resume: bool = False, what: str = "run", lock: bool = False
    ) -> None:
        import json

        from pcavoid._version import __version__

        self.folder = Path(folder)
        self.fingerprint = fingerprint
        self.what = what
        #: Saved results that were not valid (their tasks run again): (file name, why).
        self.rejected: list[tuple[str, str]] = []
        here = {"tool": "pcavoid", "version": __version__, "plan": fingerprint, "what": what}
        self._here = json.dumps(here, indent=1).encode()
        self._lock: WorkLock | None = None
        if lock:
            from pcavoid.runs.lock import WorkLock

            self._lock = WorkLock(self.folder)
            self._lock.acquire()
        try:
            # made with the first result saved: a run that saves none leaves nothing
            self._made = self._check(resume, __version__)
        except BaseException:
            self.close()
            raise

    def _check(self, resume: bool, version: str) -> bool:
        """Whether the folder holds this plan's store (refused unless ``resume``)."""
        import json

        from pcavoid.runs.lock import read_bounded

        if not self.folder.is_dir():
            return False
        parent = self.folder.parent
        again = f"remove {self.folder} to start again"
        pickles = sum(1 for _ in self.folder.glob("*.pkl"))
        if pickles:
            raise ConfigError(
                f"{self.folder}: holds {_count(pickles, 'pickled task result')} (of an older pcavoid, or"
                f" not pcavoid's), which pcavoid does not load (a pickle can run code); {again}"
            )
        n = len(self.keys_on_disk())
        if not n:
            return False
        described = self.folder / STORE_FILE
        try:
            found = json.loads(read_bounded(described, MAX_STORE_FILE))
        except FileNotFoundError:
            raise ConfigError(
                f"{self.folder}: holds {_count(n, 'saved result')} but no {STORE_FILE}: they cannot be"
                f" checked against this {self.what} and are not used; {again}"
            ) from None
        except (OSError, ValueError, RecursionError):
            found = None
        if not isinstance(found, dict) or found.get("tool") != "pcavoid":
            raise ConfigError(f"{described}: not a pcavoid task store; {again}")
        what = found.get("what")
        what = what if what in ("sweep", "study", "run") else self.what
        if not resume:
            raise ConfigError(
                f"{parent}: holds {_count(n, 'finished task')} of an interrupted {what}:"
                f" pass --resume to complete it, or {again}"
            )
        if found.get("plan") != self.fingerprint or found.get("version") != version:
            other = found.get("version")
            raise ConfigError(
                f"{parent}: its interrupted {what} had other options (or pcavoid"
                f" {_clip(str(other))}): --resume needs the same command; {again}"
            )
        return True

    def __enter__(self) -> TaskStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextlib.contextmanager
    def until_done(self) -> Iterator[TaskStore]:
        """A command's work: when the block ends without an exception, the command is done and
        the store goes (:meth:`remove`); on an error or interrupt its results stay, for
        ``--resume``. The lock (if held) is released either way."""
        try:
            yield self
            self.remove()
        finally:
            self.close()

    def close(self) -> None:
        """Release the folder's lock (the results stay, for ``--resume``)."""
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    @staticmethod
    def key(*parts: object) -> str:
        """A task's file name from what the task is (e.g. a log's path, size and mtime)."""
        return hashlib.sha256(repr(parts).encode()).hexdigest()[:24]

    def _path(self, key: str) -> Path:
        return self.folder / f"{key}{RESULT_SUFFIX}"

    def keys_on_disk(self) -> set[str]:
        if not self.folder.is_dir():
            return set()
        return {p.name[: -len(RESULT_SUFFIX)] for p in self.folder.glob(f"*{RESULT_SUFFIX}")}

    def load(self, key: str, codec: ResultCodec[R]) -> R | None:
        """A saved result, read by ``codec``, checked to be one of this plan and task (and of
        the sizes the codec expects), or ``None`` when it is not valid (it is run again, and
        listed in :attr:`rejected`).

        Raises:
            ConfigError: it is a result of another plan: the store is not this run's.
        """
        from pcavoid.runs.codec import OtherStampError, ResultError, decode_result
        from pcavoid.runs.data_format import MAX_RESULT_BYTES
        from pcavoid.runs.lock import read_bounded

        path = self._path(key)
        try:
            data = read_bounded(path, MAX_RESULT_BYTES)
            return decode_result(data, codec, {"plan": self.fingerprint, "key": key})
        except OtherStampError as err:
            if err.field != "plan":
                self.rejected.append((path.name, str(err)))
                return None
            raise ConfigError(
                f"{path}: a result of another plan than this {self.what}'s: the store cannot be"
                f" verified and is not used; remove {self.folder} to start again"
            ) from None
        except ResultError as err:
            self.rejected.append((path.name, str(err)))
        except OSError as err:
            self.rejected.append((path.name, err.strerror or type(err).__name__))
        return None

    def rejection_note(self) -> str | None:
        """One line on the saved results that were not valid, or None when all were."""
        if not self.rejected:
            return None
        shown = "; ".join(f"{name}: {why}" for name, why in self.rejected[:3])
        more = f"; and {len(self.rejected) - 3} more" if len(self.rejected) > 3 else ""
        bad = _count(len(self.rejected), "saved result")
        line = f"{self.folder}: {bad} not valid, run again ({shown}{more})"
        return _clip(line, MAX_NOTE)

    def save(self, key: str, result: R, codec: ResultCodec[R]) -> None:
        """Save ``result`` as task ``key``'s, written by its job's ``codec``."""
        from pcavoid.runs.codec import encode_result

        data = encode_result(result, codec, {"plan": self.fingerprint, "key": key})
        try:
            if not self._made:
                self.folder.mkdir(parents=True, exist_ok=True)
                _write_atomic(self.folder / STORE_FILE, self._here)
                self._made = True
            _write_atomic(self._path(key), data)
        except OSError as err:
            raise OSError(err.errno, err.strerror, str(self._path(key))) from err

    def remove(self) -> None:
        """The command finished: the store goes (its lock, if held, with :meth:`close`)."""
        if self._lock is None:
            shutil.rmtree(self.folder, ignore_errors=True)
            return
        from pcavoid.runs.lock import LOCK_FILE

        with contextlib.suppress(OSError):
            for entry in os.scandir(self.folder):
                if entry.name == LOCK_FILE:
                    continue
                if entry.is_dir(follow_symlinks=False):
                    shutil.rmtree(entry.path, ignore_errors=True)
                else:
                    with contextlib.suppress(OSError):
                        os.unlink(entry.path)
        self._made = False


def _count(n: int, what: str) -> str:
    return f"{n} {what}" if n == 1 else f"{n} {what}s"


def _clip(text: str, n: int = 80) -> str:
    return text if len(text) <= n else text[: n - 3] + "..."


def _write_atomic(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
