"""Output files and folders, written atomically: complete, or not at all."""

from __future__ import annotations

import contextlib
import errno
import fnmatch
import io
import os
import re
import shutil
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, BinaryIO, Final

from pcavoid.errors import ConfigError
from pcavoid.signals import deferred

#: Errors that only writing can raise: one without a file name is the output's.
WRITE_ERRNOS: Final = frozenset(
    e for e in (getattr(errno, n, None) for n in ("ENOSPC", "EDQUOT", "EFBIG", "EROFS")) if e is not None
)


def _named(err: OSError, path: Path | str) -> OSError:
    """``err`` naming ``path`` (the output the user asked for, not a temporary name)."""
    named = OSError(err.errno, err.strerror or str(err), str(path))
    named.__cause__ = err
    return named


class _NamedText(io.TextIOWrapper):
    """A text file whose write errors (a full disk, a file size limit) name the output file."""

    def __init__(self, raw: IO[bytes], target: Path) -> None:
        super().__init__(raw, encoding="utf-8", newline="")
        self.target = target

    def write(self, s: str) -> int:
        try:
            return super().write(s)
        except OSError as err:
            raise _named(err, self.target) from err

    def flush(self) -> None:
        try:
            super().flush()
        except OSError as err:
            raise _named(err, self.target) from err

    def close(self) -> None:
        try:
            super().close()
        except OSError as err:
            raise _named(err, self.target) from err


class PartialFile:
    """The one atomic writer: a binary file under a hidden temporary name beside ``path``
    (``.<name>.<random>.partial``, with the mode a new file gets), which :meth:`commit` renames
    over ``path`` and :meth:`discard` removes (an earlier ``path`` is then kept). For a writer
    that outlives a ``with`` block (a run's log); :func:`atomic_binary` and
    :func:`atomic_output` are this file as a block. Errors name ``path``, not the temporary name."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        try:
            fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".partial", dir=self.path.parent)
        except OSError as err:
            raise _named(err, self.path) from err
        self.tmp = Path(tmp)
        try:
            os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; a finished file gets the usual mode
            self.stream: BinaryIO = os.fdopen(fd, "wb")
        except BaseException:
            os.close(fd)
            self.discard()
            raise

    def commit(self) -> None:
        """Close the file and rename it over :attr:`path`."""
        try:
            self.stream.close()
            os.replace(self.tmp, self.path)
        except OSError as err:
            raise _named(err, self.path) from err

    def discard(self) -> None:
        """Close the file (errors ignored) and remove it; signals wait until it is gone."""
        with deferred():
            with contextlib.suppress(OSError, AttributeError):  # no stream: fdopen failed
                self.stream.close()
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.tmp)


@contextlib.contextmanager
def atomic_output(path: Path, mode: str = "w") -> Iterator[IO[str]]:
    """Write to a temporary file beside ``path``; rename over it only when the block succeeds.

    On any error or interrupt the temporary file is removed and an existing ``path`` is kept.
    Errors while writing (a full disk) name ``path``.
    """
    if mode != "w":
        raise ValueError(f"atomic_output writes text ('w'), not {mode!r}")
    partial = PartialFile(path)
    try:
        with _NamedText(partial.stream, partial.path) as f:
            yield f
        partial.commit()
    except BaseException:
        partial.discard()
        raise


REPORT_MARKER: Final = "pcavoid-report.json"
SWEEP_MARKER: Final = "pcavoid-sweep.json"
FIGURES_MARKER: Final = "pcavoid-figures.json"
SIMULATE_MARKER: Final = "pcavoid-simulate.json"
MAP_MARKER: Final = "pcavoid-map.json"
#: The name of a run log ``pcavoid simulate`` keeps in its folder (world, configuration, seed);
#: :data:`OUTPUT_NAMES` owns only logs named so (:func:`sim_log_name`).
SIM_LOG_PATTERN: Final = "run_*_c*_s*.mcap"
FIGURE_FORMATS: Final = ("png", "svg", "pdf")


def sim_log_name(world: str, config: int, seed: int) -> str:
    """``run_<world>_c<config>_s<seed>.mcap``: a kept run log's name (the world's name with
    runs of characters other than ASCII letters and digits as one ``_``)."""
    slug = re.sub(r"[^A-Za-z0-9]+", "_", world).strip("_") or "world"
    return f"run_{slug}_c{config}_s{seed}.mcap"


#: What each command writes into its folder, by its manifest; ``{fmt}`` is the figure format.
#: pcavoid replaces or deletes a file there only when its manifest lists it and its name is one
#: of these (a manifest made by hand cannot make pcavoid delete a log).
OUTPUT_NAMES: Final[dict[str, tuple[str, ...]]] = {
    REPORT_MARKER: (
        "index.html",
        "kernels.{fmt}",
        "timeline_*.{fmt}",
        "frame_*_pq.{fmt}",
        "frame_*_top.{fmt}",
    ),
    SWEEP_MARKER: (
        "index.html",
        "results.csv",
        "results.jsonl",
        "results.parquet",
        "sweep-logs.json",
        "heatmap_*.{fmt}",
        "tradeoff.{fmt}",
    ),
    FIGURES_MARKER: ("figure1.{fmt}", "figure2.{fmt}", "figure3.{fmt}"),
    SIMULATE_MARKER: (
        "index.html",
        "runs.csv",
        "runs.jsonl",
        "runs.parquet",
        "summary.csv",
        "summary.json",
        "comparisons.csv",
        "rates.{fmt}",
        "trajectories_*.{fmt}",
        SIM_LOG_PATTERN,
    ),
    MAP_MARKER: ("map.yaml", "map.pgm", "map.png", "trajectory.csv", "trajectory.tum", "trajectory.mcap"),
}

_PARTIAL_PREFIX: Final = ".pcavoid-"
_PARTIAL_SUFFIX: Final = ".partial"
#: The hidden folder of an output folder where a sweep or study keeps its finished tasks until it
#: completes (:mod:`pcavoid.runs.tasks`; ``--resume``): pcavoid's own, never in the way of a run.
WORK_FOLDER: Final = ".pcavoid-work"


def output_patterns(marker: str, formats: Sequence[str]) -> list[str]:
    """The names the command of ``marker`` writes, in the figure ``formats``, and ``marker``."""
    return [marker, *dict.fromkeys(p.format(fmt=f) for p in OUTPUT_NAMES[marker] for f in formats)]


def _matches(name: str, patterns: Sequence[str]) -> bool:
    return any(fnmatch.fnmatchcase(name, p) for p in patterns)


@dataclass(frozen=True)
class _Earlier:
    """What an output folder holds before a run: which of its files pcavoid wrote."""

    exists: bool
    names: frozenset[str]  # everything in the folder
    manifest: dict[str, object] | None
    ours: frozenset[str]  # files pcavoid may replace or delete (never the marker: handled apart)
    partial: str | None  # the temporary folder of a swap that was cut off (SIGKILL, power cut)


def _read_earlier(path: Path, marker: str) -> _Earlier:
    if not path.exists():
        return _Earlier(False, frozenset(), None, frozenset(), None)
    if not path.is_dir():
        raise OSError(errno.ENOTDIR, "exists and is not a folder", str(path))
    try:
        names = frozenset(os.listdir(path)) - {WORK_FOLDER}
    except OSError as err:
        raise _named(err, path) from err
    if marker not in names:
        return _Earlier(True, names, None, frozenset(), None)
    import json

    mpath = path / marker
    try:
        manifest = json.loads(mpath.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        manifest = None
    if not isinstance(manifest, dict) or manifest.get("tool") != "pcavoid" or not mpath.is_file():
        raise ConfigError(f"{mpath}: not a pcavoid manifest; move it away or choose another folder")
    every = output_patterns(marker, FIGURE_FORMATS)
    listed = manifest.get("files")
    if isinstance(listed, list):
        candidates = {n for n in listed if isinstance(n, str) and n in names}
    else:  # written before manifests listed their files: what the command writes is its own
        candidates = set(names)
    ours = frozenset(
        n
        for n in candidates
        if n != marker and not n.startswith(".") and _matches(n, every) and not (path / n).is_dir()
    )
    partial = manifest.get("partial")
    if not (
        isinstance(partial, str)
        and partial.startswith(_PARTIAL_PREFIX)
        and partial.endswith(_PARTIAL_SUFFIX)
        and "/" not in partial
        and partial in names
    ):
        partial = None
    return _Earlier(True, names, manifest, ours, partial)


def _in_the_way(path: Path, marker: str, earlier: _Earlier, new: Sequence[str]) -> None:
    """Refuse (before anything is written) when a new file's name is taken by one not pcavoid's."""
    for name in sorted(new):
        if name in earlier.names and name not in earlier.ours and name != marker:
            raise ConfigError(
                f"{path / name}: pcavoid would write this file, but it is not one it wrote before "
                f"(not in {marker}); move it away or choose another folder"
            )


@contextlib.contextmanager
def atomic_folder(
    path: Path,
    marker: str,
    fmt: str = "png",
    *,
    any_folder: bool = False,
    info: Mapping[str, object] | None = None,
) -> Iterator[Path]:
    """Build a command's files in a temporary folder inside ``path``; swap them in on success.

    Only files that pcavoid wrote there before (listed in ``marker``, its manifest) are replaced
    or deleted; anything else in the folder is kept. A new file whose name is taken by a file
    pcavoid did not write makes the run refuse, before and again after the work, with nothing
    touched. The folder itself is never renamed, so a run from inside it (``-o .``) is safe.
    Without ``any_folder``, a folder that holds files but no manifest is refused. ``info``: more
    keys for the manifest (what the run used, e.g. a sweep's ``alignment``).

    On success the manifest is written last, listing the new files with ``"complete": true``;
    during the swap it says ``"complete": false`` and lists old and new files, so a swap cut
    off by a power cut is recognised and finished by the next run. Signals wait for the swap.
    On any error or interrupt the temporary folder is removed (and ``path`` too if this made
    it), and the folder is left as it was.
    """
    path = Path(path)
    earlier = _read_earlier(path, marker)
    if earlier.exists and not any_folder and earlier.manifest is None and earlier.names:
        kind = marker.removeprefix("pcavoid-").removesuffix(".json")
        raise ConfigError(
            f"{path}: the folder exists and is not a pcavoid {kind} (it holds files but no {marker}); "
            "choose a new or empty folder"
        )
    wanted = output_patterns(marker, [fmt])
    _in_the_way(path, marker, earlier, [n for n in earlier.names if _matches(n, wanted)])
    made = _make_folders(path)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=_PARTIAL_PREFIX, suffix=_PARTIAL_SUFFIX, dir=path))
    except OSError as err:
        with deferred():
            _remove_folders(made)
        raise _named(err, path) from err
    try:
        try:
            yield tmp
            new = sorted(p.name for p in tmp.iterdir() if p.name != marker)
            _write_json(tmp / marker, {**(info or {}), "complete": True, "tool": "pcavoid", "files": new})
        except OSError as err:
            raise _output_error(err, tmp, path) from err
        with deferred():
            _swap(path, marker, tmp, new)
    except BaseException:
        with deferred():
            shutil.rmtree(tmp, ignore_errors=True)
            _remove_folders(made)
        raise


def _swap(path: Path, marker: str, tmp: Path, new: list[str]) -> None:
    """Move the finished files of ``tmp`` into ``path``, replacing only pcavoid's own files."""
    earlier = _read_earlier(path, marker)  # read again: the folder may have changed meanwhile
    _in_the_way(path, marker, earlier, new)
    for name in new:
        if (path / name).is_dir():
            raise ConfigError(f"{path / name}: a folder is in the way of the file pcavoid writes there")
    old_manifest = (path / marker).read_bytes() if earlier.manifest is not None else None
    stale = [earlier.partial] if earlier.partial else []
    try:
        _write_json(
            tmp / ".swap",
            {
                "complete": False,
                "tool": "pcavoid",
                "files": sorted(earlier.ours | set(new)),
                "partial": tmp.name,
            },
        )
        os.replace(tmp / ".swap", path / marker)
    except OSError as err:
        raise _named(err, path / marker) from err
    backup = tmp / ".earlier"
    moved_old: list[str] = []
    moved_new: list[str] = []
    try:
        backup.mkdir()
        for name in sorted(earlier.ours):
            os.replace(path / name, backup / name)
            moved_old.append(name)
        mode = 0o666 & ~_umask()
        for name in new:
            os.chmod(tmp / name, mode)
            os.replace(tmp / name, path / name)
            moved_new.append(name)
        os.replace(tmp / marker, path / marker)  # last: the output is complete
    except OSError as err:
        # Put the earlier output back as it was (renames within one folder: they succeed).
        for name in moved_new:
            with contextlib.suppress(OSError):
                os.unlink(path / name)
        for name in moved_old:
            with contextlib.suppress(OSError):
                os.replace(backup / name, path / name)
        with contextlib.suppress(OSError):
            if old_manifest is None:
                os.unlink(path / marker)
            else:
                (tmp / ".swap").write_bytes(old_manifest)
                os.replace(tmp / ".swap", path / marker)
        raise _named(err, path) from err
    shutil.rmtree(tmp, ignore_errors=True)
    for name in stale:
        shutil.rmtree(path / name, ignore_errors=True)


def _output_error(err: OSError, tmp: Path, path: Path) -> OSError:
    """An error while writing into ``tmp``, naming the output ``path`` instead."""
    if err.filename is not None:
        try:
            rel = Path(os.fsdecode(err.filename)).relative_to(tmp)
        except ValueError:
            return err
        return _named(err, path / rel)
    if err.errno in WRITE_ERRNOS:
        return _named(err, path)
    return err


def _write_json(path: Path, data: dict[str, object]) -> None:
    import json  # json is imported where it is used: a CSV replay needs none (start-up)

    with path.open("w", encoding="utf-8") as f:
        f.write(json.dumps(data, indent=1) + "\n")


def _make_folders(path: Path) -> list[Path]:
    """Make ``path`` and its missing parents; the ones made, innermost first."""
    missing = []
    p = path
    while not p.exists():
        missing.append(p)
        if p.parent == p:
            break
        p = p.parent
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise _named(err, path) from err
    return missing


def _remove_folders(made: Sequence[Path]) -> None:
    for p in made:
        try:
            p.rmdir()
        except OSError:
            return


@contextlib.contextmanager
def atomic_report_dir(
    path: Path, marker: str = REPORT_MARKER, fmt: str = "png", info: Mapping[str, object] | None = None
) -> Iterator[Path]:
    """:func:`atomic_folder` for a report or sweep folder (a folder of someone else's is refused)."""
    with atomic_folder(path, marker, fmt, info=info) as tmp:
        yield tmp


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_binary(path: Path) -> Iterator[BinaryIO]:
    """A binary file beside ``path`` under a hidden temporary name, renamed over ``path`` when
    the block succeeds; on any error or interrupt it is removed and an earlier ``path`` is kept.
    A write error of the block that names no file (a full disk, a file size limit, raised by a
    write to the stream, perhaps on a writer's thread) names ``path``, as text outputs do."""
    partial = PartialFile(path)
    try:
        try:
            yield partial.stream
        except BaseException as err:
            with contextlib.suppress(OSError):  # the error of the block is the one to report
                partial.stream.close()
            if isinstance(err, OSError) and err.filename is None and err.errno in WRITE_ERRNOS:
                raise _named(err, partial.path) from err
            raise
        partial.commit()
    except BaseException:
        partial.discard()
        raise
