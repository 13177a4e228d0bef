"""``pcavoid info``: what a log holds, as a report record and a text rendering."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from pcavoid.core.stats import ScanStats
from pcavoid.io.batching import Batcher
from pcavoid.io.scans import scan_topics
from pcavoid.io.sources import TopicInfo, open_log
from pcavoid.render import table
from pcavoid.timespec import format_time


@dataclass
class LogInfo:
    path: Path
    format: str
    topics: list[TopicInfo]
    scans: list[ScanStats]
    warnings: list[str] = field(default_factory=list)
    lost: bool = False  # something could not be read as recorded (the command exits 3)


def describe(path: str | Path) -> LogInfo:
    """Read every scan message of the log once and summarise each scan topic."""
    with open_log(path) as reader:
        scan_infos = scan_topics(reader)
        stats = {t.name: ScanStats(t.name) for t in scan_infos}
        batcher = Batcher(scan_infos, reader.problems, source=str(reader.path))
        for batch in batcher.run(reader.stream([t.name for t in scan_infos])):
            stats[batch.topic].add(batch)
        found = [*reader.problems.counts.items(), *reader.problems.notes.items()]
        warnings = [f"{n} {kind}" if n > 1 else kind for kind, n in found]
        lost = bool(reader.problems.counts)
        return LogInfo(Path(path), reader.format, list(reader.topics), list(stats.values()), warnings, lost)


def _pct(x: float) -> str:
    return "-" if math.isnan(x) else f"{100 * x:.1f}%"


def render_info(info: LogInfo) -> str:
    lines = [f"path:    {info.path}", f"format:  {info.format}"]
    firsts = [s.first_ns for s in info.scans if s.first_ns is not None]
    lasts = [s.last_ns for s in info.scans if s.last_ns is not None]
    if firsts and lasts:
        lo, hi = min(firsts), max(lasts)
        lines.append(f"scans:   {format_time(lo)} .. {format_time(hi)}  ({(hi - lo) * 1e-9:.2f} s)")
    lines.append(f"topics:  {len(info.topics)} ({len(info.scans)} LaserScan)")
    lines.append("")
    if info.scans:
        rows = []
        for s in info.scans:
            beams = (
                "-"
                if s.beams_min is None
                else (f"{s.beams_min}" if s.beams_min == s.beams_max else f"{s.beams_min}-{s.beams_max}")
            )
            span = (
                "-" if s.messages == 0 else f"{math.degrees(s.angle_lo):.1f}..{math.degrees(s.angle_hi):.1f}"
            )
            limits = "-" if s.messages == 0 else f"{s.range_min:g}-{s.range_max:g}"
            rows.append(
                [
                    s.topic,
                    str(s.messages),
                    "-" if math.isnan(s.rate_hz) else f"{s.rate_hz:.1f}",
                    beams,
                    span,
                    limits,
                    _pct(s.share(s.nan)),
                    _pct(s.share(s.pos_inf)),
                    _pct(s.share(s.neg_inf)),
                    _pct(s.share(s.zero)),
                    _pct(s.share(s.out_of_range)),
                ]
            )
        lines.append(
            table(
                [
                    "scan topic",
                    "msgs",
                    "Hz",
                    "beams",
                    "angles(deg)",
                    "range(m)",
                    "NaN",
                    "+inf",
                    "-inf",
                    "zero",
                    "out",
                ],
                rows,
                [False, True, True, True, True, True, True, True, True, True, True],
            )
        )
    other = [t for t in info.topics if t.name not in {s.topic for s in info.scans}]
    if other:
        lines.append("")
        lines.append(
            table(
                ["other topic", "type", "msgs"],
                [[t.name, t.msgtype, "?" if t.count is None else str(t.count)] for t in other],
                [False, False, True],
            )
        )
    return "\n".join(lines)
