"""``pcavoid info``: what a log holds, as a report record and a text rendering."""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

from pcavoid.core.records import Mount, ScanBatch
from pcavoid.core.stats import ScanStats
from pcavoid.errors import LogError
from pcavoid.frames.pipeline import open_frames
from pcavoid.frames.spec import DEFAULT_SOURCE, Source
from pcavoid.frames.timespec import format_time
from pcavoid.io.batching import Batcher
from pcavoid.io.cloud import CLOUD_TYPES
from pcavoid.io.names import normalize_frame_id
from pcavoid.io.pose_probe import pose_summary
from pcavoid.io.reader import LogReader, ReadProblems, TopicInfo
from pcavoid.io.sonar import RANGE_TYPES, SonarFramer, ring_label
from pcavoid.text import printable, table


@dataclass
class SourceInfo:
    """A scan source other than a LaserScan topic: a projected cloud or a ring of range sensors."""

    name: str
    kind: str
    frames: int
    rate_hz: float
    detail: str
    mount: str
    problem: str = ""


@dataclass
class LogInfo:
    path: Path
    format: str
    topics: list[TopicInfo]
    scans: list[ScanStats]
    warnings: list[str] = field(default_factory=list)
    lost: bool = False  # something could not be read as recorded (the command exits 3)
    mounts: dict[str, str] = field(default_factory=dict)  # scan topic -> where its mount comes from
    sources: list[SourceInfo] = field(default_factory=list)
    plan: list[list[str]] = field(default_factory=list)  # what --fuse would fuse: a row per source
    clock: str = ""  # the source whose messages make the fused frames by default
    poses: str = ""  # which pose source the log offers (pcavoid.io.pose_probe.pose_summary)


def describe(path: str | Path, source: Source = DEFAULT_SOURCE) -> LogInfo:
    """Read every scan message of the log once and summarise each scan source.

    Of ``source``, the mounts (layout), base frame and beam limit are used: info shows every
    scan topic of the whole log.
    """
    with open_frames(path, source, every_scan_topic=True) as frames:
        reader, tf = frames.reader, frames.tf
        layout = source.mounts or None
        stats = {t.name: ScanStats(t.name) for t in frames.chosen}
        for batch in frames:
            stats[batch.topic].add(cast(ScanBatch, batch))  # every_scan_topic: LaserScans only
        tf_frames = set(tf)
        layout_frames = _frame_names(layout)
        where = {t: _mount_source(st.frame_ids, tf_frames, layout_frames) for t, st in stats.items()}
        sources = [_cloud_source(reader, t, tf, layout) for t in reader.topics if t.msgtype in CLOUD_TYPES]
        rings = [t for t in reader.topics if t.msgtype in RANGE_TYPES]
        if rings:
            sources.append(_ring_source(reader, rings, frames.mounts, tf, layout))
        plan, clock = _fusion_plan(reader, stats, frames.mounts, sources)
        found = [*reader.problems.counts.items(), *reader.problems.notes.items()]
        # ``LOG: ...``, as replay's warnings (ReplayOutcome.warnings) are
        log = Path(path)
        warnings = [f"{log}: {n} {kind}" if n > 1 else f"{log}: {kind}" for kind, n in found]
        lost = bool(reader.problems.counts)
        poses = pose_summary(reader, source.base_frame)
        return LogInfo(
            Path(path),
            reader.format,
            list(reader.topics),
            list(stats.values()),
            warnings,
            lost,
            where,
            sources,
            plan,
            clock,
            poses,
        )


def _mount_text(m: Mount | None) -> str:
    if m is None:
        return "none (at the origin, facing ahead)"
    flip = ", upside down" if m.flipped else ""
    return f"x {m.x:+.3f} m, y {m.y:+.3f} m, yaw {math.degrees(m.yaw):+.1f} deg{flip}"


def _fusion_plan(
    reader: LogReader, stats: Mapping[str, ScanStats], mounts: Mapping[str, Mount], sources: list[SourceInfo]
) -> tuple[list[list[str]], str]:
    """The sources ``--fuse`` would fuse (when there are two or more), each with its frame,
    rate and mount, and the default clock (the source with the most messages)."""
    rows: list[list[str]] = []
    counts: dict[str, int] = {}
    for name, st in stats.items():
        frames_ = sorted(st.frame_ids)
        mount = mounts.get(normalize_frame_id(frames_[0])) if len(frames_) == 1 else None
        rate = "-" if math.isnan(st.rate_hz) else f"{st.rate_hz:.1f}"
        rows.append([name, "LaserScan", ", ".join(frames_) or "-", rate, _mount_text(mount)])
        counts[name] = st.messages
    for src in sources:
        if src.problem:
            continue
        rate = "-" if math.isnan(src.rate_hz) else f"{src.rate_hz:.1f}"
        rows.append([src.name, src.kind, "-", rate, src.mount])
        counts[src.name] = src.frames
    if len(rows) < 2:
        return [], ""
    topics = {t.name: t.count or 0 for t in reader.topics}
    clock = max(counts, key=lambda n: topics.get(n, counts[n]))
    return rows, clock


def _frame_names(layout: Mapping[str, Mount] | None) -> set[str] | None:
    return {normalize_frame_id(k) for k in layout} if layout else None


def _mount_source(frames: set[str], tf: Collection[str], layout: Collection[str] | None) -> str:
    """Where the mounts of ``frames`` come from; ``tf`` and ``layout`` are the frame names each
    knows (``set`` or dict keys: built once, not once per topic)."""
    names = {normalize_frame_id(f) for f in frames}
    if layout and names and all(n in layout for n in names):
        return "layout"
    if names and all(n in tf for n in names):
        return "TF"
    return "as recorded"


def _rate(times: list[int]) -> float:
    return (
        (len(times) - 1) / ((max(times) - min(times)) * 1e-9)
        if len(times) > 1 and max(times) > min(times)
        else math.nan
    )


def _cloud_source(
    reader: LogReader, topic: TopicInfo, tf: Mapping[str, Mount], layout: Mapping[str, Mount] | None
) -> SourceInfo:
    times: list[int] = []
    frames: set[str] = set()
    try:
        problems = ReadProblems()
        for batch in Batcher([topic], problems, source=str(reader.path)).run(reader.stream([topic.name])):
            times += batch.time_ns.tolist()
            frames.add(batch.frame_id)
        problem = next(iter(problems.counts), "")
    except LogError as err:
        problem = str(err).removeprefix(f"{reader.path}: ")
    detail = "points of the height band in 0.25 deg bearing bins"
    return SourceInfo(
        topic.name,
        "PointCloud2",
        len(times),
        _rate(times),
        detail,
        _mount_source(frames, tf, _frame_names(layout)),
        problem,
    )


def _ring_source(
    reader: LogReader,
    rings: list[TopicInfo],
    mounts: Mapping[str, Mount],
    tf: Mapping[str, Mount],
    layout: Mapping[str, Mount] | None,
) -> SourceInfo:
    name = ring_label([t.name for t in rings])
    framer = SonarFramer(rings, reader.problems, mounts, source=str(reader.path))
    times: list[int] = []
    problem = ""
    try:
        for batch in framer.run(reader.stream([t.name for t in rings])):
            times += batch.time_ns.tolist()
    except LogError as err:
        problem = str(err).removeprefix(f"{reader.path}: ")
    names = framer.sensors
    sensors = ", ".join(names) if len(names) <= 4 else f"{len(names)} sensors, {names[0]} .. {names[-1]}"
    sensors = sensors or "-"
    return SourceInfo(
        name,
        "Range ring",
        len(times),
        _rate(times),
        f"sensors: {sensors}",
        _mount_source(set(framer.sensors), tf, _frame_names(layout)),
        problem,
    )


def _pct(x: float) -> str:
    return "-" if math.isnan(x) else f"{100 * x:.1f}%"


def render_info(info: LogInfo) -> str:
    """The report as text for a terminal; every name from the log is :func:`printable`."""
    lines = [f"path:    {printable(info.path)}", f"format:  {printable(info.format)}"]
    firsts = [s.first_ns for s in info.scans if s.first_ns is not None]
    lasts = [s.last_ns for s in info.scans if s.last_ns is not None]
    if firsts and lasts:
        lo, hi = min(firsts), max(lasts)
        lines.append(f"scans:   {format_time(lo)} .. {format_time(hi)}  ({(hi - lo) * 1e-9:.2f} s)")
    lines.append(f"topics:  {len(info.topics)} ({len(info.scans)} LaserScan)")
    if info.poses:
        lines.append(f"poses:   {printable(info.poses)}")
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
                    info.mounts.get(s.topic, "as recorded"),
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
                    "mount",
                ],
                rows,
                [False, True, True, True, True, True, True, True, True, True, True, False],
            )
        )
    if info.sources:
        lines.append("")
        rows_s = [
            [
                src.name,
                src.kind,
                str(src.frames),
                "-" if math.isnan(src.rate_hz) else f"{src.rate_hz:.1f}",
                src.mount,
                src.detail if not src.problem else f"cannot be used: {src.problem}",
            ]
            for src in info.sources
        ]
        lines.append(table(["other source", "kind", "frames", "Hz", "mount", "notes"], rows_s))
    if info.plan:
        lines.append("")
        head = f"fusion plan (--fuse): {len(info.plan)} sources about the base frame's origin"
        lines.append(f"{head}, clock {printable(info.clock)}")
        lines.append(table(["source", "kind", "frame", "Hz", "mount in the base frame"], info.plan))
    used = {s.topic for s in info.scans} | {src.name for src in info.sources}
    other = [t for t in info.topics if t.name not in used and t.msgtype not in CLOUD_TYPES | RANGE_TYPES]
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
