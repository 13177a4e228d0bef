"""Decision tables (CSV or JSON Lines) and output folders, written atomically: complete, or not at all."""

from __future__ import annotations

import contextlib
import csv
import errno
import fnmatch
import io
import itertools
import math
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Final

import numpy as np

from pcavoid.core.engine import BatchResult, Config
from pcavoid.core.kernels import format_number
from pcavoid.core.records import ConeBatch, ScanBatch
from pcavoid.errors import ConfigError
from pcavoid.signals import deferred
from pcavoid.text import json_lines_safe, spreadsheet_safe

COLUMNS: Final = (
    "time_ns",
    "stamp_ns",
    "frame",
    "topic",
    "config",
    "kernel",
    "alpha",
    "beta",
    "sector_width_deg",
    "sector",
    "heading_deg",
    "q_max",
    "margin",
    "range_m",
    "status",
)
ROW: Final = "%s%s,%s,%.6g,%.6g,%.6g,%s\n"
FORMATS: Final = {".csv": "csv", ".jsonl": "jsonl", ".ndjson": "jsonl"}


def format_for(path: Path) -> str:
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise ConfigError(f"{path}: output format is chosen by suffix; use .csv or .jsonl")
    return fmt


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


@contextlib.contextmanager
def atomic_output(path: Path, mode: str = "w") -> Iterator[IO[str]]:
    """Write to a temporary file beside ``path``; rename over it only when the block succeeds.

    On any error or interrupt the temporary file is removed and an existing ``path`` is kept.
    Errors while writing (a full disk) name ``path``.
    """
    if mode != "w":
        raise ValueError(f"atomic_output writes text ('w'), not {mode!r}")
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent or ".")
    except OSError as err:
        raise _named(err, path) from err
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; a finished file gets the usual mode
        with _NamedText(os.fdopen(fd, "wb"), path) as f:
            yield f
        try:
            os.replace(tmp, path)
        except OSError as err:
            raise _named(err, path) from err
    except BaseException:
        with deferred(), contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


REPORT_MARKER: Final = "pcavoid-report.json"
SWEEP_MARKER: Final = "pcavoid-sweep.json"
FIGURES_MARKER: Final = "pcavoid-figures.json"
FIGURE_FORMATS: Final = ("png", "svg", "pdf")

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
    SWEEP_MARKER: ("results.csv", "results.jsonl", "sweep-logs.json", "heatmap_*.{fmt}", "tradeoff.{fmt}"),
    FIGURES_MARKER: ("figure1.{fmt}", "figure2.{fmt}", "figure3.{fmt}"),
}

_PARTIAL_PREFIX: Final = ".pcavoid-"
_PARTIAL_SUFFIX: Final = ".partial"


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
        names = frozenset(os.listdir(path))
    except OSError as err:
        raise _named(err, path) from err
    if marker not in names:
        return _Earlier(True, names, None, frozenset(), None)
    import json  # json is imported where it is used: a CSV replay needs none (start-up)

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
def atomic_folder(path: Path, marker: str, fmt: str = "png", *, any_folder: bool = False) -> Iterator[Path]:
    """Build a command's files in a temporary folder inside ``path``; swap them in on success.

    Only files that pcavoid wrote there before (listed in ``marker``, its manifest) are replaced
    or deleted; anything else in the folder is kept. A new file whose name is taken by a file
    pcavoid did not write makes the run refuse, before and again after the work, with nothing
    touched. The folder itself is never renamed, so a run from inside it (``-o .``) is safe.
    Without ``any_folder``, a folder that holds files but no manifest is refused.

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
            _write_json(tmp / marker, {"complete": True, "tool": "pcavoid", "files": new})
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
    import json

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
def atomic_report_dir(path: Path, marker: str = REPORT_MARKER, fmt: str = "png") -> Iterator[Path]:
    """:func:`atomic_folder` for a report or sweep folder (a folder of someone else's is refused)."""
    with atomic_folder(path, marker, fmt) as tmp:
        yield tmp


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _csv_quote(value: str) -> str:
    """A text cell: quoted as CSV needs, and with a formula start neutralised
    (:func:`pcavoid.text.spreadsheet_safe`: a topic named ``=HYPERLINK(...)`` stays text)."""
    buf = io.StringIO()
    # the csv module quotes a field holding a character of the line terminator: with "\r\n"
    # a topic named with a newline or a carriage return is quoted (it cannot forge a row)
    csv.writer(buf, lineterminator="\r\n").writerow([spreadsheet_safe(value)])
    return buf.getvalue()[:-2]


class DecisionWriter:
    """Writes one row per frame per configuration, frame-major within each batch."""

    def __init__(self, stream: IO[str], fmt: str, configs: Sequence[Config]) -> None:
        self.stream = stream
        self.fmt = fmt
        self.configs = list(configs)
        self.rows = 0
        self._prefix: dict[str, list[str]] = {}
        self._sector_text: dict[int, dict[int, str]] = {}
        if fmt == "csv":
            stream.write(",".join(COLUMNS) + "\n")

    def _prefixes(self, topic: str) -> list[str]:
        pre = self._prefix.get(topic)
        if pre is None:
            t = _csv_quote(topic)
            pre = [
                f"{t},{i},{_csv_quote(c.kernel.label)},{format_number(c.alpha)},{format_number(c.beta)},"
                f"{format_number(c.sector_width_deg)}"
                for i, c in enumerate(self.configs)
            ]
            self._prefix[topic] = pre
        return pre

    def write(self, result: BatchResult) -> None:
        if self.fmt == "csv":
            self._write_csv(result)
        else:
            self._write_jsonl(result)

    def _write_csv(self, result: BatchResult) -> None:
        b = result.batch
        pre = self._prefixes(b.topic)
        n_cfg = len(pre)
        if not (np.isfinite(result.margin) | (result.sector < 0)).all():
            self._write_csv_slow(result, pre)
            return
        # "sector,heading" depends only on the sector (per configuration): format it once
        sh = self._sector_text
        for c in range(n_cfg):
            known = sh.setdefault(c, {})
            uniq, first = np.unique(result.sector[c], return_index=True)
            for s_, i_ in zip(uniq.tolist(), first.tolist(), strict=True):
                if s_ not in known:
                    known[s_] = f"{s_},{math.degrees(float(result.heading[c, i_])):.3f}"
        times = zip(b.time_ns.tolist(), b.stamp_ns.tolist(), b.frame.tolist(), strict=True)
        texts = [sh[c] for c in range(n_cfg)]
        if (result.sector >= 0).all():
            # one %-format over the whole batch (frame-major): the formatting loop runs in C
            heads = [f"{t},{st},{fr}," for t, st, fr in times]
            frames = len(heads)
            sector_txt = np.empty(result.sector.shape, dtype=object)
            for c in range(n_cfg):
                table = np.array(
                    [texts[c].get(i, "") for i in range(int(result.sector[c].max()) + 1)], dtype=object
                )
                sector_txt[c] = table[result.sector[c]]
            status = np.where(result.blocked, "blocked", "ok").astype(object)
            cols = zip(
                np.repeat(np.array(heads, dtype=object), n_cfg).tolist(),
                pre * frames,
                sector_txt.T.ravel().tolist(),
                result.q_max.T.ravel().tolist(),
                result.margin.T.ravel().tolist(),
                result.r_chosen.T.ravel().tolist(),
                status.T.ravel().tolist(),
                strict=True,
            )
            self.stream.write((ROW * (frames * n_cfg)) % tuple(itertools.chain.from_iterable(cols)))
            self.rows += frames * n_cfg
            return
        sector = result.sector.T.tolist()
        q_max = result.q_max.T.tolist()
        margin = result.margin.T.tolist()
        r = result.r_chosen.T.tolist()
        status_l = np.where(result.blocked, "blocked", "ok").T.tolist()
        lines = []
        for f, (t, st, fr) in enumerate(times):
            ss, qs, ms, rs, sts = sector[f], q_max[f], margin[f], r[f], status_l[f]
            head = f"{t},{st},{fr},"
            for c in range(n_cfg):
                if ss[c] < 0:
                    lines.append(f"{head}{pre[c]},,,,,,{sts[c]}\n")
                else:
                    lines.append(ROW % (head, pre[c], texts[c][ss[c]], qs[c], ms[c], rs[c], sts[c]))
        self.stream.write("".join(lines))
        self.rows += len(lines)

    def _write_csv_slow(self, result: BatchResult, pre: list[str]) -> None:
        """Batches with a non-finite margin (a single sector: no runner-up)."""
        b = result.batch
        heading = np.degrees(result.heading).T.tolist()
        sector = result.sector.T.tolist()
        q_max = result.q_max.T.tolist()
        margin: list[list[float | str]] = [
            [m if m == m else "" for m in row] for row in result.margin.T.tolist()
        ]
        r = result.r_chosen.T.tolist()
        status = np.where(result.blocked, "blocked", "ok").T.tolist()
        lines = [_fmt_row_slow(b, f, pre, sector, heading, q_max, margin, r, status) for f in range(len(b))]
        self.stream.write("".join(lines))
        self.rows += len(b) * len(pre)

    def _write_jsonl(self, result: BatchResult) -> None:
        import json

        b = result.batch
        lines = []
        heading = np.degrees(result.heading)
        for f in range(len(b)):
            for c, cfg in enumerate(self.configs):
                none = result.sector[c, f] < 0
                row = {
                    "time_ns": int(b.time_ns[f]),
                    "stamp_ns": int(b.stamp_ns[f]),
                    "frame": int(b.frame[f]),
                    "topic": b.topic,
                    "config": c,
                    "kernel": cfg.kernel.label,
                    "alpha": cfg.alpha,
                    "beta": cfg.beta,
                    "sector_width_deg": cfg.sector_width_deg,
                    "sector": None if none else int(result.sector[c, f]),
                    "heading_deg": None if none else round(float(heading[c, f]), 3),
                    "q_max": None if none else _num(result.q_max[c, f]),
                    "margin": None if none else _num(result.margin[c, f]),
                    "range_m": None if none else _num(result.r_chosen[c, f]),
                    "status": "blocked" if result.blocked[c, f] else "ok",
                }
                lines.append(json.dumps(row, ensure_ascii=False) + "\n")
        self.stream.write(json_lines_safe("".join(lines)))
        self.rows += len(lines)


def _fmt_row_slow(
    b: ScanBatch | ConeBatch,
    f: int,
    pre: list[str],
    sector: list[list[int]],
    heading: list[list[float]],
    q_max: list[list[float]],
    margin: list[list[float | str]],
    r: list[list[float]],
    status: list[list[str]],
) -> str:
    head = f"{int(b.time_ns[f])},{int(b.stamp_ns[f])},{int(b.frame[f])},"
    out = []
    for c in range(len(pre)):
        if sector[f][c] < 0:
            out.append(f"{head}{pre[c]},,,,,,{status[f][c]}\n")
        else:
            m = margin[f][c]
            ms = m if isinstance(m, str) else f"{m:.6g}"
            out.append(
                f"{head}{pre[c]},{sector[f][c]},{heading[f][c]:.3f},{q_max[f][c]:.6g},{ms},{r[f][c]:.6g},"
                f"{status[f][c]}\n"
            )
    return "".join(out)


def _num(x: float) -> float | None:
    v = float(x)
    return v if math.isfinite(v) else None
