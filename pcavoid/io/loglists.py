"""The logs a sweep names: files, globs, folders and ``@LIST`` files, each log once, bounded.

A fleet's list of logs is input like any other: it may be huge, name itself, fan out into
lists that name each other, or not be a list at all (``@/dev/zero``). :func:`find_logs` reads
every list under the bounds below, checked as it reads (docs/bad-inputs.md, "Lists of logs"):

- a list is a regular file or a pipe (``@/dev/stdin``, ``@<(find ...)``), read in blocks of at
  most :data:`MAX_LIST_BYTES` in all; a FIFO that no program writes to, a device or a folder is
  refused at once;
- each list is read once, however many times and under whatever names it is named (by its
  device and inode); each entry and each log is taken once, as it is read, so that lists that
  name each other cost what their distinct entries cost, never the product of their lengths;
- lists nest at most :data:`MAX_LIST_DEPTH` deep; a line is at most :data:`MAX_LINE_BYTES`
  (a path); a NUL byte or text that is not UTF-8 is not a list;
- at most ``max_logs`` logs in all (``--max-logs``, :data:`DEFAULT_MAX_LOGS`), and as many
  distinct entries: reading stops at the first one over.

A list's relative entries are read from the list's folder; a pipe's, from the current folder.
"""

from __future__ import annotations

import glob
import itertools
import os
import stat
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Final

from pcavoid.errors import ConfigError
from pcavoid.io.inputs import file_kind, open_nonblocking
from pcavoid.text import clip

#: The bytes one list may hold: 10^5 logs at 100 characters a path take 10 MB, a million of
#: 64 characters 64 MB. A larger list is refused (split it: the bound is per list).
MAX_LIST_BYTES: Final = 64 << 20
#: How deep lists may name lists.
MAX_LIST_DEPTH: Final = 8
#: The logs one sweep takes unless ``--max-logs`` says more: a fleet's thousands with room to
#: spare. Each log costs its result (its figures per configuration) until the sweep is written.
DEFAULT_MAX_LOGS: Final = 100_000
#: The longest line of a list: Linux's PATH_MAX. A longer line is not a path.
MAX_LINE_BYTES: Final = 4096
#: Bytes read at a time; the distinct lines of each block are taken in the order they come.
BLOCK_BYTES: Final = 1 << 20
#: How much of an entry a message shows.
SHOWN: Final = 200
LOG_SUFFIXES: Final = (".mcap", ".bag")
_GLOB: Final = frozenset("*?[")


def find_logs(inputs: Iterable[str], *, max_logs: int = DEFAULT_MAX_LOGS) -> list[Path]:
    """Logs from files, globs and folders (searched for .mcap, .bag and ROS 2 bag folders), and
    ``@LIST`` files or pipes: one input per line (a log, a glob, a folder or another ``@LIST``;
    blank lines and ``#`` comments skipped), relative to the list's folder (a pipe's: the
    current folder). Each log once, in the order found. An input with ``*?[`` that names an
    existing file is that file (``log[1].mcap``), not a glob.

    Raises:
        ConfigError: a list that cannot be read or crosses a bound of the module's docstring,
            a glob that matches nothing, or more than ``max_logs`` logs (or distinct entries).
    """
    if max_logs < 1:
        raise ConfigError(f"--max-logs must be at least 1, got {max_logs}")
    finder = _Finder(max_logs)
    for text in inputs:
        finder.entry(text, None, 0)
    return finder.found


class _Finder:
    """The logs found so far, and what was already read (lists, entries, logs), each once."""

    def __init__(self, max_logs: int) -> None:
        self.max_logs = max_logs
        self.found: list[Path] = []
        self._logs: set[Path] = set()
        self._entries: set[str] = set()
        self._lists: set[tuple[int, int]] = set()

    def entry(self, text: str, where: Path | None, depth: int) -> None:
        """One input: ``@LIST`` or a log, glob or folder; ``where`` is the list naming it."""
        if text.startswith("@"):
            self._read_list(Path(text[1:]), depth)
        else:
            self._match(text, where)

    def _over(self, where: Path | None, text: str, what: str) -> ConfigError:
        named = f"@{where}" if where is not None else clip(text, SHOWN)
        if what == "logs":
            told = f"more than {self.max_logs:,} logs to sweep"
        else:
            told = f"the lists name more than {self.max_logs:,} distinct entries"
        return ConfigError(
            f"{named}: {told}, the limit (--max-logs {self.max_logs}); pass --max-logs N to take more"
        )

    def _add(self, p: Path, where: Path | None, text: str) -> None:
        if p in self._logs:
            return
        if len(self.found) >= self.max_logs:
            raise self._over(where, text, "logs")
        self._logs.add(p)
        self.found.append(p)

    def _match(self, text: str, where: Path | None) -> None:
        if _GLOB.intersection(text) and not os.path.lexists(text):  # a file named "log[1].mcap" is itself
            # at most one more than the limit is gathered: a glob over a huge folder stops there
            found = itertools.islice(glob.iglob(text), self.max_logs + 1)
            matches = sorted((Path(m) for m in found), key=_order)
            if not matches:
                inside = f" (in @{where})" if where is not None else ""
                raise ConfigError(f"{clip(text, SHOWN)}: no file matches{inside}")
        else:
            matches = [Path(text)]
        for p in matches:
            if _is_dir(p) and not (p / "metadata.yaml").exists():
                for log in self._scan(p, where, text):
                    self._add(log, where, text)
            else:
                self._add(p, where, text)

    def _scan(self, folder: Path, where: Path | None, text: str) -> list[Path]:
        """The .mcap and .bag files and the ROS 2 bag folders under ``folder``, sorted; the
        storage files of a bag folder are read through it. Symbolic links to folders are not
        followed."""
        files: list[Path] = []
        bags: set[Path] = set()
        for top, dirs, names in os.walk(folder):
            dirs.sort()
            here = Path(top)
            if "metadata.yaml" in names or "metadata.yaml" in dirs:
                bags.add(here)
            for name in names:
                if os.path.splitext(name)[1] in LOG_SUFFIXES and (here / name).is_file():
                    files.append(here / name)
            if len(files) + len(bags) > self.max_logs:  # more than the limit, whatever is found already
                raise self._over(where, text, "logs")
        return sorted([p for p in files if p.parent not in bags] + list(bags), key=_order)

    def _read_list(self, listed: Path, depth: int) -> None:
        if depth >= MAX_LIST_DEPTH:
            raise ConfigError(
                f"{clip(str(listed), SHOWN)}: lists of logs nest more than {MAX_LIST_DEPTH} deep"
            )
        try:
            fd, info = open_nonblocking(listed)
        except (OSError, ValueError) as err:
            why = err.strerror if isinstance(err, OSError) else str(err)
            raise ConfigError(f"{clip(str(listed), SHOWN)}: cannot read the list of logs ({why})") from None
        with os.fdopen(fd, "rb", buffering=0) as f:
            identity = (info.st_dev, info.st_ino)
            if identity in self._lists:
                return  # read already: its entries are in
            self._lists.add(identity)
            pipe = stat.S_ISFIFO(info.st_mode)
            if not (pipe or stat.S_ISREG(info.st_mode)):
                raise ConfigError(
                    f"{listed}: {file_kind(info.st_mode)}, not a list of logs (a list is a text file,"
                    " or a pipe such as @/dev/stdin)"
                )
            base = None if pipe else str(listed.parent)
            for line in _distinct_lines(f.fileno(), listed, pipe):
                entry = line.strip()
                if not entry or entry.startswith("#"):
                    continue
                entry = _relative_to(base, entry)
                if entry in self._entries:
                    continue
                if len(self._entries) >= self.max_logs:
                    raise self._over(listed, entry, "entries")
                self._entries.add(entry)
                self.entry(entry, listed, depth + 1)


def _order(p: Path) -> tuple[str, ...]:
    """Paths' order (``sorted`` of paths compares their parts), as a key: tuples compare fast."""
    return p.parts


def _is_dir(p: Path) -> bool:
    try:
        return p.is_dir()
    except (OSError, ValueError):  # a name too long, a NUL byte: a log that will fail, named
        return False


def _relative_to(base: str | None, entry: str) -> str:
    """A list's entry (``@``-list or not) read relative to the list's folder (``base``; None:
    as it is, from the current folder)."""
    at, name = ("@", entry[1:]) if entry.startswith("@") else ("", entry)
    if base is None or os.path.isabs(name):
        return entry
    return at + os.path.join(base, name)


def _distinct_lines(fd: int, listed: Path, pipe: bool) -> Iterator[str]:
    """The lines of a list, each distinct one once per block of :data:`BLOCK_BYTES` (the caller
    drops the repeats across blocks), in the order they first come; bounded as the module says."""
    total, carry, waited = 0, b"", False
    while True:
        try:
            data = os.read(fd, BLOCK_BYTES)
        except BlockingIOError:  # a pipe whose writer has not written yet: now wait for it
            os.set_blocking(fd, True)
            waited = True
            continue
        if pipe and not waited:
            os.set_blocking(fd, True)
            waited = True
            if not data:
                raise ConfigError(
                    f"{listed}: a pipe with nothing to read (no program writes to it): not a list of logs"
                )
        if data:
            nul = data.find(b"\0")
            if nul >= 0:
                raise ConfigError(
                    f"{listed}: holds a NUL byte at offset {total + nul:,}: not a list of logs"
                    " (one path per line, UTF-8 text)"
                )
            total += len(data)
            if total > MAX_LIST_BYTES:
                raise ConfigError(
                    f"{listed}: larger than {MAX_LIST_BYTES >> 20} MiB, too large for a list of logs"
                    f" (at most {MAX_LIST_BYTES >> 20} MiB each: split it into several lists)"
                )
            chunk = carry + data
            cut = chunk.rfind(b"\n")
            lines, carry = (chunk[:cut].split(b"\n"), chunk[cut + 1 :]) if cut >= 0 else ([], chunk)
        else:
            lines, carry = [carry], b""
        distinct = dict.fromkeys(lines)
        longest = max(distinct, key=len, default=b"")
        if len(carry) > MAX_LINE_BYTES or len(longest) > MAX_LINE_BYTES:
            line = carry if len(carry) > MAX_LINE_BYTES else longest
            shown = clip(line[:SHOWN].decode("utf-8", "replace"), 60)
            raise ConfigError(
                f"{listed}: a line longer than {MAX_LINE_BYTES:,} bytes ({shown!r}): not a path"
                " (a list names one log, glob, folder or list per line)"
            )
        for raw in distinct:
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError:
                raise ConfigError(f"{listed}: cannot read the list of logs (not UTF-8 text)") from None
            yield from text.splitlines()
        if not data:
            return
