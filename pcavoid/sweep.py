"""Parameter sweeps: every configuration of a grid on every frame of every log, measured.

Each log is read and decoded once; all configurations are evaluated together on each batch
(:class:`pcavoid.core.Evaluator`), and :mod:`pcavoid.core.metrics` accumulates their figures.
Logs may run in parallel processes; a log that fails is reported and skipped.
"""

from __future__ import annotations

import contextlib
import functools
import glob
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from pcavoid.core.engine import Config, Evaluator, Settings
from pcavoid.core.metrics import METRICS, MetricAccumulator, MetricOptions, MetricSums
from pcavoid.core.records import Batch, Mount
from pcavoid.errors import ConfigError, LogError, PcavoidError
from pcavoid.io.limits import DEFAULT_MAX_BEAMS
from pcavoid.io.scans import select_sources
from pcavoid.io.sonar import ring_label
from pcavoid.io.sources import open_log
from pcavoid.prefetch import prefetch
from pcavoid.replay import log_mounts, make_framer, resolve_window
from pcavoid.signals import deferred, starting_workers, worker_init
from pcavoid.text import json_lines_safe, spreadsheet_safe

#: The default ranking: the 5th percentile of corridor clearance, i.e. how much room the robot
#: had in its tightest moments (higher is better); ties go to the lower spike rate, then the
#: lower mean regret, then the lower mean jitter.
DEFAULT_RANK = "clearance_p5"


@dataclass
class LogResult:
    """One log's sweep: its figures per configuration, or why it failed."""

    log: str
    topic: str = ""
    sums: MetricSums | None = None
    error: str | None = None
    problems: dict[str, int] = field(default_factory=dict)
    notes: dict[str, int] = field(default_factory=dict)  # oddities that lose nothing (warnings only)
    seconds: float = 0.0
    readings: int = 0  # in the field of view
    dropped_nan: int = 0  # invalid readings dropped (data, not losses)
    dropped_out_of_range: int = 0


def find_logs(inputs: Iterable[str]) -> list[Path]:
    """Logs from files, globs and folders (searched for .mcap, .bag and ROS 2 bag folders)."""
    found: list[Path] = []

    def add(p: Path) -> None:
        if p not in found:
            found.append(p)

    for text in inputs:
        matches = (
            [Path(m) for m in sorted(glob.glob(text))] if any(ch in text for ch in "*?[") else [Path(text)]
        )
        if not matches:
            raise ConfigError(f"{text}: no file matches")
        for p in matches:
            if p.is_dir() and not (p / "metadata.yaml").exists():
                inner = sorted(
                    [q for q in p.rglob("*") if q.suffix in (".mcap", ".bag") and q.is_file()]
                    + [q.parent for q in p.rglob("metadata.yaml")]
                )
                bag_dirs = {q for q in inner if q.is_dir()}
                for q in inner:
                    if q.is_file() and q.parent in bag_dirs:
                        continue  # the storage files of a ROS 2 bag folder are read through it
                    add(q)
            else:
                add(p)
    return found


def sweep_log(
    path: str | Path,
    configs: Sequence[Config],
    settings: Settings,
    options: MetricOptions,
    *,
    topic: str | None = None,
    start: str | None = None,
    end: str | None = None,
    mounts: Mapping[str, Mount] | None = None,
    base_frame: str | None = "base_link",
    z_band: tuple[float, float] = (-math.inf, math.inf),
    max_beams: int = DEFAULT_MAX_BEAMS,
) -> LogResult:
    """Sweep one log; errors become :attr:`LogResult.error` (one line naming the log)."""
    t0 = time.perf_counter()
    result = LogResult(str(path))
    try:
        evaluator = Evaluator(configs, settings)
        with open_log(path) as reader:
            kind, chosen = select_sources(reader, [topic] if topic else [])
            if kind == "laser" and len(chosen) > 1:
                raise LogError(f"{path}: a sweep reads one scan topic per log; pass --topic")
            result.topic = ring_label([t.name for t in chosen])
            lo, hi = resolve_window(reader, start, end)
            measure = MetricAccumulator(evaluator, options)
            mounted = log_mounts(reader, base_frame, mounts)
            frames = evaluator.batch_frames()  # fewer frames per batch for a large grid
            framer = make_framer(
                kind, chosen, reader, mounted, batch_size=frames, z_band=z_band, max_beams=max_beams
            )
            batches: Iterable[Batch] = prefetch(framer.run(reader.stream([t.name for t in chosen], lo, hi)))
            for batch in batches:
                measure.add(batch)
            measure.time_configs()
            result.sums = measure.sums
            result.problems = dict(reader.problems.counts)
            result.notes = dict(reader.problems.notes)
            result.readings, result.dropped_nan = measure.readings, measure.dropped_nan
            result.dropped_out_of_range = measure.dropped_out_of_range
    except PcavoidError as err:
        result.error = str(err)
    except OSError as err:
        result.error = f"{path}: {err.strerror or err}"
    result.seconds = time.perf_counter() - t0
    return result


def sweep(
    logs: Sequence[Path],
    configs: Sequence[Config],
    settings: Settings,
    options: MetricOptions,
    *,
    topic: str | None = None,
    start: str | None = None,
    end: str | None = None,
    jobs: int = 1,
    on_done: Callable[[LogResult], None] | None = None,
    mounts: Mapping[str, Mount] | None = None,
    base_frame: str | None = "base_link",
    z_band: tuple[float, float] = (-math.inf, math.inf),
    max_beams: int = DEFAULT_MAX_BEAMS,
) -> list[LogResult]:
    """Sweep every log, ``jobs`` at a time in separate processes; results in the logs' order."""
    Evaluator(configs, settings)  # refuse a bad grid before starting anything
    one = functools.partial(
        sweep_log,
        configs=configs,
        settings=settings,
        options=options,
        topic=topic,
        start=start,
        end=end,
        mounts=mounts,
        base_frame=base_frame,
        z_band=z_band,
        max_beams=max_beams,
    )
    results: list[LogResult] = []
    if jobs <= 1 or len(logs) <= 1:
        for log in logs:
            results.append(one(log))
            if on_done:
                on_done(results[-1])
        return results
    pool = ProcessPoolExecutor(max_workers=jobs, initializer=worker_init)
    try:
        with starting_workers():  # the workers start here: signals wait for worker_init
            ordered = pool.map(one, logs)
        for r in ordered:
            if on_done:
                on_done(r)
            results.append(r)
    except BaseException:
        # Ctrl-C, SIGTERM, an error: stop the workers now, not after the logs they are on.
        with deferred():
            _stop_workers(pool)
        raise
    pool.shutdown()
    return results


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """Terminate the pool's worker processes and wait for them (a second or less)."""
    terminate = getattr(pool, "terminate_workers", None)  # Python 3.14
    if terminate is not None:
        terminate()
        return
    processes = list((getattr(pool, "_processes", None) or {}).values())
    manager = getattr(pool, "_executor_manager_thread", None)
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        with contextlib.suppress(Exception):
            proc.terminate()
    end = time.monotonic() + 2
    for proc in processes:
        proc.join(timeout=max(0.0, end - time.monotonic()))
        if proc.is_alive():
            proc.kill()  # SIGTERM ends a worker at once; this is the last resort
            proc.join(timeout=2)
    if manager is not None:
        # It sees the workers gone and closes its pipes; waiting for it here keeps Python's
        # exit from writing to a pipe it is closing (a traceback on stderr, in Python 3.11).
        manager.join(timeout=2)


def pooled(results: Sequence[LogResult]) -> MetricSums | None:
    """The figures of all logs that succeeded, added up (every accumulator is a sum)."""
    sums = [r.sums for r in results if r.sums is not None]
    if not sums:
        return None
    total = sums[0]
    for more in sums[1:]:
        total = total + more
    return total


POOLED = "(pooled)"
ID_COLUMNS = ("log", "topic", "config", "kernel", "alpha", "beta", "sector_width_deg", "rank")
VALUE_COLUMNS = ("frames", *METRICS)


def result_rows(
    results: Sequence[LogResult], configs: Sequence[Config], order: Sequence[int]
) -> list[dict[str, object]]:
    """One row per configuration per swept log, then one pooled row per configuration.

    ``rank`` is the configuration's place in the pooled ranking ``order`` (1 = best).
    """
    rank = {c: i + 1 for i, c in enumerate(order)}
    rows: list[dict[str, object]] = []
    total = pooled(results)
    blocks = [(r.log, r.topic, r.sums) for r in results if r.sums is not None]
    if total is not None:
        blocks.append((POOLED, ",".join(sorted({r.topic for r in results if r.sums is not None})), total))
    for log, topic, sums in blocks:
        for c, cfg in enumerate(configs):
            row: dict[str, object] = {
                "log": log,
                "topic": topic,
                "config": c,
                "kernel": cfg.kernel.label,
                "alpha": cfg.alpha,
                "beta": cfg.beta,
                "sector_width_deg": cfg.sector_width_deg,
                "rank": rank.get(c),
            }
            row.update(sums.values(c))
            row["frames"] = int(sums.frames[c])
            rows.append(row)
    return rows


def write_results(folder: Path, rows: Sequence[dict[str, object]]) -> list[Path]:
    """``results.csv`` and ``results.jsonl`` (NaN: empty in CSV, null in JSON)."""
    import csv
    import json

    columns = [*ID_COLUMNS, *VALUE_COLUMNS]
    csv_path = folder / "results.csv"
    with csv_path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(columns)
        for row in rows:
            writer.writerow([_cell(row[c]) for c in columns])
    jsonl_path = folder / "results.jsonl"
    with jsonl_path.open("w", encoding="utf-8") as f:
        for row in rows:
            clean = {c: _json_value(row[c]) for c in columns}
            f.write(json_lines_safe(json.dumps(clean, ensure_ascii=False)) + "\n")
    return [csv_path, jsonl_path]


def _json_value(value: object) -> object:
    return None if isinstance(value, float) and math.isnan(value) else value


def _cell(value: object) -> object:
    """A CSV cell: numbers as numbers; text (log, topic, kernel) with a formula start neutralised
    (:func:`pcavoid.text.spreadsheet_safe`); the JSON Lines file keeps every text as it is."""
    if isinstance(value, float):
        if math.isnan(value):
            return ""
        return f"{value:.6g}"
    if isinstance(value, str):
        return spreadsheet_safe(value)
    return "" if value is None else value
