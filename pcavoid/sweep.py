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

import numpy as np

from pcavoid.core.engine import Config, Evaluator, Settings
from pcavoid.core.metrics import (
    CLEARANCE_BINS_M,
    METRICS,
    MetricSums,
    corridor_clearance,
    histogram_add,
    spike_sectors,
)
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


@dataclass(frozen=True)
class SweepOptions:
    """Choices of a sweep beyond the configurations and settings.

    Args:
        robot_width: corridor width for the clearance metrics, metres.
        seed: seed of the spike injection (same seed, same spikes).
        timing_frames: frames timed one at a time per configuration for ``compute_us``.
    """

    robot_width: float = 0.5
    seed: int = 0
    timing_frames: int = 4

    def __post_init__(self) -> None:
        if not (math.isfinite(self.robot_width) and self.robot_width > 0):
            raise ConfigError(f"robot_width must be a positive number of metres, got {self.robot_width}")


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


class _Measure:
    """Accumulates :class:`MetricSums` for one log, batch by batch."""

    def __init__(self, evaluator: Evaluator, options: SweepOptions) -> None:
        self.ev = evaluator
        self.opt = options
        n = len(evaluator.configs)
        self.sums = MetricSums.zeros(n)
        self.last_heading = np.full(n, np.nan)
        self.group_of = np.array(evaluator.group_of)
        self.timing: Batch | None = None
        self.readings = self.dropped_nan = self.dropped_out_of_range = 0

    def add(self, batch: Batch) -> None:
        ev, s = self.ev, self.sums
        res = ev.evaluate(batch, decisions_only=True)
        self.readings += res.readings
        self.dropped_nan += res.dropped_nan
        self.dropped_out_of_range += res.dropped_out_of_range
        if self.timing is None:
            self.timing = batch.take(slice(0, self.opt.timing_frames))
        frames = len(batch)
        horizon = batch.horizon(ev.settings.binning)
        spike_value = min(batch.max_range, horizon)
        # every reading as points (a cone: an arc across it), from the raw readings (all of
        # them, not only the field of view)
        angles, ranges, obstacle = batch.points(ev.settings.binning)
        v = np.where(obstacle, ranges, 0.0).astype(np.float32)
        x, y = v * np.cos(angles).astype(np.float32), v * np.sin(angles).astype(np.float32)
        ok = ~res.blocked
        s.frames += frames
        s.blocked += res.blocked.sum(axis=1)
        s.with_heading += ok.sum(axis=1)
        chosen_clear = np.zeros(res.sector.shape)
        regret = np.zeros(res.sector.shape)
        spiked_ranges = []
        spike_at = []
        eligible_g = []
        for gi, grid in enumerate(ev.grids()):
            clear = corridor_clearance(
                x, y, obstacle, grid.centers + grid.reference, self.opt.robot_width / 2, horizon
            )
            best = clear.max(axis=1)
            for c in np.flatnonzero(self.group_of == gi):
                sec = np.maximum(res.sector[c], 0)
                chosen_clear[c] = clear[np.arange(frames), sec]
                regret[c] = best - chosen_clear[c]
            r = res.ranges[gi]
            at = spike_sectors(self.opt.seed + 7919 * gi, batch.frame, grid.n)
            before = r[np.arange(frames), at]
            eligible_g.append(before < spike_value)
            r2 = r.copy()
            r2[np.arange(frames), at] = spike_value
            spiked_ranges.append(r2)
            spike_at.append(at)
        s.clearance_sum += np.where(ok, chosen_clear, 0.0).sum(axis=1)
        s.regret_sum += np.where(ok, regret, 0.0).sum(axis=1)
        histogram_add(s.clearance_hist, chosen_clear, ok, CLEARANCE_BINS_M)
        # jitter: consecutive frames that both have a heading (across batches too)
        heading = np.where(ok, np.degrees(res.heading), np.nan)
        seq = np.concatenate([self.last_heading[:, None], heading], axis=1)
        delta = np.abs(np.diff(seq, axis=1))
        if ev.settings.fov_deg >= 360:
            delta = np.minimum(delta, 360 - delta)
        pair = ~np.isnan(delta)
        s.pairs += pair.sum(axis=1)
        s.switches += (pair & (delta > 1e-9)).sum(axis=1)
        s.jitter_sum += np.where(pair, delta, 0.0).sum(axis=1)
        histogram_add(s.jitter_hist, delta, pair, 0.5)
        self.last_heading = heading[:, -1].copy()
        # spike susceptibility
        spiked = ev.sectors_from_ranges(spiked_ranges)
        at_c = np.stack([spike_at[g] for g in self.group_of])
        eligible = np.stack([eligible_g[g] for g in self.group_of]) & ok & (res.sector != at_c)
        s.spike_eligible += eligible.sum(axis=1)
        s.spike_jumps += (eligible & (spiked == at_c)).sum(axis=1)

    def time_configs(self) -> None:
        """Time each configuration alone on a few frames: what one frame costs it here."""
        if self.timing is None or len(self.timing) == 0:
            return
        frames = [self.timing.take([i]) for i in range(len(self.timing))]
        for c, cfg in enumerate(self.ev.configs):
            one = Evaluator([cfg], self.ev.settings)
            one.evaluate(frames[0])  # warm the layout cache
            t = time.perf_counter()
            for f in frames:
                one.evaluate(f)
            self.sums.compute_s[c] = time.perf_counter() - t
        self.sums.compute_frames = len(frames)


def sweep_log(
    path: str | Path,
    configs: Sequence[Config],
    settings: Settings,
    options: SweepOptions,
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
            measure = _Measure(evaluator, options)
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
    options: SweepOptions,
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


#: After the ranking metric, ties are broken by these, in order (each in its better direction).
TIE_BREAKS = ("spike_rate", "regret_mean", "jitter_mean_deg")


def ranking(sums: MetricSums, metric: str) -> list[int]:
    """Configuration indices, best first, by ``metric``; then by :data:`TIE_BREAKS`; NaN last."""
    if metric not in METRICS:
        raise ConfigError(f"cannot rank by {metric!r}; metrics: {', '.join(METRICS)}")
    n = sums.frames.shape[0]
    values = [sums.values(i) for i in range(n)]
    chain = [metric, *(m for m in TIE_BREAKS if m != metric)]

    def key(i: int) -> tuple[tuple[bool, float], ...]:
        parts = []
        for m in chain:
            v = values[i][m]
            parts.append((math.isnan(v), 0.0 if math.isnan(v) else (-v if METRICS[m] else v)))
        return tuple(parts)

    return sorted(range(n), key=key)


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
