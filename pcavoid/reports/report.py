"""``pcavoid report``: replay a log and write a folder with ``index.html`` and its figures.

The figures are a fixed set, whatever the log's length: per topic a heading timeline and, for
each selected frame, P/Q panels per configuration and a top view of the scan; once, the kernels.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pcavoid.core.engine import BatchResult, Config, Evaluator, Settings
from pcavoid.frames.spec import DEFAULT_SOURCE, RunSpec, Source
from pcavoid.frames.timespec import format_time
from pcavoid.jobs.replay import ReplayOutcome, replay
from pcavoid.reports.collect import FramePicker, Pick, Timeline
from pcavoid.reports.figures import new_figure, save
from pcavoid.reports.html_page import definitions, esc, img, page, table
from pcavoid.reports.plots import color, plot_kernels, plot_p_and_q, plot_polar_scan, plot_timeline, safe
from pcavoid.reports.terminal import alignment_label, open_loop_alignment, summary_rows

#: Characters of a title line in the top view (7.5 in wide, 9 pt text).
TOP_VIEW_TITLE_CHARS = 72

#: More configurations than this are summarised in the table but not each drawn in a panel.
MAX_PANELS = 12


@dataclass
class ReportResult:
    outcome: ReplayOutcome
    files: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # e.g. a --frame the log does not have


@dataclass
class _TopicState:
    timeline: Timeline
    picker: FramePicker
    first_ns: int | None = None


def build_report(
    log: Path,
    out_dir: Path,
    run: RunSpec,
    source: Source = DEFAULT_SOURCE,
    *,
    frames: Sequence[int] = (),
    times: Sequence[int] = (),
    fmt: str = "png",
    progress: Callable[[int], None] | None = None,
    on_draw: Callable[[str], None] | None = None,
) -> ReportResult:
    """Replay ``log`` under ``run`` and write the report into ``out_dir`` (which must exist).

    Besides the frames it picks, the report shows ``frames`` (per topic, from 0) and the frames
    closest to ``times`` (log time, ns).
    """
    configs, settings = run.configs, run.settings
    states: dict[str, _TopicState] = {}

    def collect(result: BatchResult) -> None:
        topic = result.batch.topic
        st = states.get(topic)
        if st is None:
            st = states[topic] = _TopicState(Timeline(len(configs)), FramePicker(tuple(frames), tuple(times)))
        if st.first_ns is None:
            st.first_ns = int(result.batch.time_ns[0])
        st.timeline.add(result)
        st.picker.add(result)
        if progress is not None:
            progress(len(result.batch))

    outcome = replay(log, run, source, sinks=[collect])
    res = ReportResult(outcome)
    evaluator = Evaluator(configs, settings)
    labels = [f"#{i} {c.label}" for i, c in enumerate(configs)]
    sections: list[str] = []
    for topic in outcome.topics:
        st = states.get(topic)
        if st is None or st.first_ns is None:
            sections.append(f"<h2>Topic {esc(topic)}</h2><p>No frames in the window.</p>")
            continue
        slug = _slug(topic, len(sections))
        summaries = outcome.summaries.get(topic) or []
        count = summaries[0].frames if summaries else 0
        for f in st.picker.missing_frames():
            res.notes.append(
                f"--frame {f}: {topic} has {count} frames in the window (0 to {count - 1}); not shown"
            )
        if on_draw:
            on_draw(f"timeline of {topic}")
        timeline = _draw_timeline(out_dir / f"timeline_{slug}.{fmt}", log, topic, st, labels, settings)
        res.files.append(timeline)
        parts = [
            f"<h2>Topic {esc(topic)}</h2>",
            _summary_table(outcome, topic, configs),
            img(timeline, f"heading timeline of {topic}"),
            f"<p class=caption>Chosen heading of each configuration over the log"
            f"{esc(_decimation_note(st.timeline))}.</p>",
        ]
        for pick in st.picker.selected():
            if on_draw:
                on_draw(f"frame {pick.frame} of {topic}")
            pq, polar = _draw_frame(out_dir, slug, fmt, log, pick, evaluator, configs, labels, settings)
            res.files += [pq, polar]
            when = format_time(pick.time_ns)
            parts.append(
                f"<h3>Frame {pick.frame} at {esc(when)}</h3>"
                f"<p>Selected: {esc(pick.reason)}. Sensor frame: <code>{esc(pick.batch.frame_id)}</code>"
                f", {esc(pick.batch.size_label)}.</p>"
                + img(pq, f"P and Q of frame {pick.frame}")
                + img(polar, f"top view of frame {pick.frame}")
            )
        sections.append("\n".join(parts))
    if on_draw:
        on_draw("kernels")
    kernels_fig = _draw_kernels(out_dir / f"kernels.{fmt}", configs)
    res.files.append(kernels_fig)
    index = out_dir / "index.html"
    goal = source.goal_topic is not None
    index.write_text(_page(log, outcome, settings, sections, kernels_fig, goal), encoding="utf-8")
    res.files.append(index)
    return res


def _slug(topic: str, i: int) -> str:
    clean = "".join(ch if ch.isalnum() else "_" for ch in topic.strip("/"))[:40].strip("_")
    return f"{i}_{clean or 'topic'}"


def _decimation_note(t: Timeline) -> str:
    return (
        "" if t.stride == 1 else f" (one point per {t.stride} frames; a bin is blocked if any frame in it is)"
    )


def _title(log: Path, topic: str, when: str, width: int = 90) -> str:
    """``log  topic  when`` on one line if it fits in ``width`` characters; otherwise the log's
    name on lines of its own (a long name is wrapped, never cut), then topic and time."""
    one = f"{log.name}  {topic}  {when}"
    if len(one) <= width:
        return safe(one)
    lines = textwrap.wrap(log.name, width, break_long_words=True, break_on_hyphens=False)
    lines += textwrap.wrap(f"{topic}  {when}", width, break_long_words=True)
    return safe("\n".join(lines))


def _draw_timeline(
    path: Path, log: Path, topic: str, st: _TopicState, labels: list[str], settings: Settings
) -> Path:
    t = st.timeline
    first = st.first_ns or 0
    fig = new_figure((10.0, 4.8))
    ax = fig.add_subplot()
    t_s = ((t.time_ns - first) * 1e-9).astype(np.float64)
    plot_timeline(
        ax,
        t_s,
        t.heading[:MAX_PANELS],
        t.blocked[:MAX_PANELS],
        [safe(x) for x in labels[:MAX_PANELS]],
        settings.fov_deg,
    )
    ax.set_title(
        _title(log, topic, f"from {format_time(first)}") + "\nchosen heading per configuration", fontsize=10
    )
    return save(fig, path)


def _draw_frame(
    out_dir: Path,
    slug: str,
    fmt: str,
    log: Path,
    pick: Pick,
    evaluator: Evaluator,
    configs: Sequence[Config],
    labels: list[str],
    settings: Settings,
) -> tuple[Path, Path]:
    batch = pick.batch
    shown = list(range(min(len(configs), MAX_PANELS)))
    details = [evaluator.detail(batch, 0, c) for c in shown]
    cols = 1 if len(shown) == 1 else 2
    rows = math.ceil(len(shown) / cols)
    fig = new_figure((6.0 * cols, 3.3 * rows + 0.6))
    when = format_time(pick.time_ns)
    for i, (c, d) in enumerate(zip(shown, details, strict=True)):
        ax = fig.add_subplot(rows, cols, i + 1)
        greedy_sector = int(np.argmax(d.p)) if d.p.any() else None
        chosen = int(d.decision.sector) if int(d.decision.sector) >= 0 else None
        plot_p_and_q(
            ax,
            d.p,
            d.q,
            chosen=chosen,
            greedy=greedy_sector,
            label_points=bool(d.p.any()),
            q_label=f"Q(x) #{c}",
        )
        status = (
            "blocked"
            if bool(d.decision.blocked)
            else f"heading {math.degrees(float(d.decision.heading)):.1f} deg"
        )
        ax.set_title(
            safe(f"{labels[c]}: sector {int(d.decision.sector)}, {status}"), fontsize=9, color=color(c)
        )
    fig.suptitle(
        _title(log, batch.topic, f"frame {pick.frame} at {when}", width=55 * cols)
        + "\nP (solid) and Q (broken)",
        fontsize=10,
    )
    pq = save(fig, out_dir / f"frame_{slug}_{pick.frame}_pq.{fmt}")

    points = batch.points(settings.binning, per_cone=15)  # a cone: an arc across it
    cleaned = points.ranges[0].astype(np.float64)
    angles = points.angles[0] if points.angles.ndim == 2 else points.angles  # fused: per frame
    horizon = batch.horizon(settings.binning)
    shade = next((i for i, cfg in enumerate(configs[: len(shown)]) if cfg.kernel.name != "greedy"), 0)
    headings = [
        (safe(labels[c]), None if int(d.decision.sector) < 0 else float(d.decision.heading))
        for c, d in zip(shown, details, strict=True)
    ]
    fig = new_figure((7.5, 7.4 if details[shade].grid.is_full_circle else 5.8))
    ax = fig.add_subplot()
    plot_polar_scan(ax, angles, cleaned, details[shade].grid, details[shade].q, headings, horizon)
    # Centred on the figure, not on the axes (which the colour bar pushes left), and wrapped to
    # the figure's width: a long log name is never cut off.
    fig.suptitle(
        _title(log, batch.topic, f"frame {pick.frame} at {when}", width=TOP_VIEW_TITLE_CHARS)
        + f"\nsectors shaded by Q of #{shade}; arrows: chosen heading per configuration",
        fontsize=9,
    )
    polar = save(fig, out_dir / f"frame_{slug}_{pick.frame}_top.{fmt}")
    return pq, polar


def _draw_kernels(path: Path, configs: Sequence[Config]) -> Path:
    kernels = list(dict.fromkeys(c.kernel for c in configs))
    fig = new_figure((8.5, 4.2))
    ax = fig.add_subplot()
    plot_kernels(ax, kernels)
    ax.set_title("Kernels of this report: weight over sector distance", fontsize=10)
    return save(fig, path)


def _summary_table(outcome: ReplayOutcome, topic: str, configs: Sequence[Config]) -> str:
    headers, rows = summary_rows(outcome, topic, configs)
    return table(headers, rows)


def _page(
    log: Path,
    outcome: ReplayOutcome,
    settings: Settings,
    sections: list[str],
    kernels: Path,
    goal: bool = False,
) -> str:
    b = settings.binning
    horizon = "each scan's range_max" if b.horizon is None else f"{b.horizon:g} m"
    meta = [
        ("log", str(log)),
        ("topics", ", ".join(outcome.topics)),
        ("frames", f"{outcome.frames}"),
        ("readings", outcome.readings_line().removeprefix("readings: ")),
        ("field of view", f"{settings.fov_deg:g} deg, edge mode {settings.edge.value}"),
        ("eq. 1 alignment", alignment_label(open_loop_alignment(settings, goal), goal=goal, long=True)),
        ("sectors", f"reduction {b.reduction.value}, horizon {horizon}, unknown sectors {b.unknown.value}"),
        ("no-return readings", ", ".join(sorted(v.value for v in b.no_return)) or "+inf only (REP 117)"),
        ("safety distance", f"{settings.safety_distance:g} m"),
    ]
    note = outcome.readings_note()
    warnings = "".join(f'<li class="warn">{esc(w)}</li>' for w in outcome.warnings())
    warnings += f"<li>{esc(note)}</li>" if note else ""
    heading = "Warnings" if outcome.warnings() else "Notes"
    warn_html = f"<h2>{heading}</h2><ul>{warnings}</ul>" if warnings else ""
    body = f"""{definitions(meta)}
{warn_html}
{"".join(sections)}
<h2>Kernels</h2>
{img(kernels, "the kernels of this report")}
<p><small>Made by pcavoid. The algorithm follows ALGORITHM.md; every further choice is in docs/decisions.md.
</small></p>"""
    return page(f"pcavoid report: {log.name}", body)
