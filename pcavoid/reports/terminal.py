"""Plain-text tables for the terminal (no colour codes: output is often piped or logged).

Every cell and header is :func:`pcavoid.text.printable`: a topic named with an escape sequence
or a newline prints as one inert line.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

from pcavoid.core.clearance import Alignment
from pcavoid.core.engine import Config, Settings
from pcavoid.core.kernels import format_number
from pcavoid.frames.spec import RunSpec
from pcavoid.jobs.replay import ReplayOutcome
from pcavoid.text import printable, table

if TYPE_CHECKING:  # the sweep module is loaded by the sweep command only
    from pcavoid.jobs.sweep import SweepOutcome, SweepPlan
    from pcavoid.sim.summary import SimSummary


def alignment_label(used: Alignment, *, goal: bool = False, long: bool = False) -> str:
    """The alignment term eq. 1 used: ``abs`` or ``forward``, with ``, about the goal`` when it
    was measured from a goal's bearing; ``long`` adds the formula (the HTML pages)."""
    text = used.value
    if long:
        text += ": |cos theta|^beta (the paper's)" if used is Alignment.ABS else ": max(0, cos theta)^beta"
    return text + (", about the goal" if goal else "")


def open_loop_alignment(settings: Settings, goal: bool = False) -> Alignment:
    """What a replay, report or sweep used: :meth:`Settings.eq1_alignment` (about a
    ``--goal-topic``'s goal: ``forward`` unless ``--alignment`` says otherwise, as ``pcavoid
    simulate`` decides)."""
    return settings.eq1_alignment(goal=goal)


def _f(x: float, fmt: str) -> str:
    return "-" if math.isnan(x) else format(x, fmt)


SUMMARY_HEADERS = [
    "#",
    "kernel",
    "alpha",
    "beta",
    "width",
    "frames",
    "blocked",
    "mean|hdg|",
    "switches",
    "agree%",
]


def summary_rows(
    outcome: ReplayOutcome, topic: str, configs: Sequence[Config]
) -> tuple[list[str], list[list[str]]]:
    """The summary of one topic as text cells: a row per configuration."""
    rows = []
    for i, (cfg, s) in enumerate(zip(configs, outcome.summaries.get(topic, []), strict=False)):
        rows.append(
            [
                str(i),
                cfg.kernel.label,
                format_number(cfg.alpha),
                format_number(cfg.beta),
                format_number(cfg.sector_width_deg),
                str(s.frames),
                str(s.blocked),
                _f(s.mean_abs_heading_deg, ".1f"),
                str(s.switches),
                _f(100 * s.agreement, ".1f"),
            ]
        )
    return SUMMARY_HEADERS, rows


def render_summary(outcome: ReplayOutcome, run: RunSpec, *, goal: bool = False) -> str:
    """One block per topic: a row per configuration with frames, blocked, |heading|, switches
    (``goal``: eq. 1's alignment was measured from a ``--goal-topic``)."""
    configs, settings = run.configs, run.settings
    unknown = settings.binning.unknown.value
    alignment = alignment_label(open_loop_alignment(settings, goal), goal=goal)
    blocks = []
    for topic in outcome.topics:
        headers, rows = summary_rows(outcome, topic, configs)
        head = (
            f"{printable(outcome.path)}  topic {printable(topic)}  fov {settings.fov_deg:g} deg  "
            f"alignment {alignment}  edge {settings.edge.value}  unknown sectors {unknown}"
        )
        if not rows:
            blocks.append(f"{head}\n(no frames in the window)")
            continue
        blocks.append(head + "\n" + table(headers, rows, [c != 1 for c in range(len(headers))]))
    return "\n\n".join(blocks) + "\n" + outcome.readings_line()


#: The figures of the printed ranking after the ranking metric: (column header, metric).
RANKING_COLUMNS = (
    ("path", "path_contact_rate"),
    ("contact", "contact_rate"),
    ("ttc_p5", "ttc_p5_s"),
    ("clear", "clearance_mean"),
    ("clear_p5", "clearance_p5"),
    ("regret", "regret_mean"),
    ("jitter", "jitter_mean_deg"),
    ("switch", "switch_rate"),
    ("spike", "spike_rate"),
    ("blocked", "blocked_rate"),
)


def _g3(value: object) -> str:
    if isinstance(value, float):
        return "-" if math.isnan(value) else f"{value:.3g}"
    return str(value)


def render_ranking(outcome: SweepOutcome, top: int = 10) -> str:
    """The sweep's ranking for the terminal: a heading line, then its ``top`` configurations."""
    from pcavoid.core.metrics import METRICS
    from pcavoid.jobs.sweep import POOLED

    metric = outcome.plan.rank_by
    columns = [(h, c) for h, c in RANKING_COLUMNS if c != metric]
    pooled = sorted((r for r in outcome.rows() if r["log"] == POOLED), key=lambda r: _rank(r["rank"]))
    shown = pooled[:top]
    headers = ["rank", "#", "kernel", "alpha", "beta", "width", metric, *(h for h, _ in columns)]
    body = [
        [
            str(r["rank"]),
            str(r["config"]),
            str(r["kernel"]),
            f"{r['alpha']:g}",
            f"{r['beta']:g}",
            f"{r['sector_width_deg']:g}",
            _g3(r[metric]),
            *(_g3(r[c]) for _, c in columns),
        ]
        for r in shown
    ]
    heading = (
        f"ranked by {metric} ({'higher' if METRICS[metric] else 'lower'} is better), "
        f"{outcome.frames} frames from {len(outcome.swept)} log(s); "
        f"top {len(shown)} of {len(outcome.plan.run.configs)}; "
        f"alignment {sweep_alignment(outcome.plan)}\n"
        f"{metric}: {rank_validation(outcome.plan, brief=True) or 'not validated against the closed loop'}"
    )
    return heading + "\n" + table(headers, body, [c != 2 for c in range(len(headers))])


def sweep_alignment(plan: SweepPlan) -> str:
    """The alignment a sweep's configurations shared (:func:`alignment_label`)."""
    goal = plan.source.goal_topic is not None
    return alignment_label(open_loop_alignment(plan.run.settings, goal), goal=goal)


def _rank(value: object) -> int:
    return value if isinstance(value, int) else 0


def _pct(rate: float, low: float, high: float) -> str:
    if math.isnan(rate):
        return "-"
    return f"{100 * rate:5.1f} [{100 * low:4.1f}, {100 * high:5.1f}]"


def render_simulation(summary: SimSummary) -> str:
    """Rates per configuration with their 95 % intervals, then the paired comparisons that the
    intervals support (or a line saying none is)."""
    rows = []
    for i, c in enumerate(summary.configs):
        s = c.score
        score = "-" if math.isnan(s.value) else f"{s.value:.3f} [{s.low:.3f}, {s.high:.3f}]"
        rows.append(
            [
                str(i),
                c.label,
                str(c.runs),
                _pct(c.success.rate, c.success.low, c.success.high),
                _pct(c.collision.rate, c.collision.low, c.collision.high),
                _pct(c.timeout.rate, c.timeout.low, c.timeout.high),
                score,
            ]
        )
    out = [
        table(
            [
                "#",
                "configuration",
                "runs",
                "success % [95% CI]",
                "collision %",
                "timeout %",
                "score [95% CI]",
            ],
            rows,
            [True, False, True, True, True, True, True],
        )
    ]
    supported = [
        p for p in summary.comparisons if p.comparable and "better" in (p.success_verdict + p.score_verdict)
    ]
    if not supported:
        out.append("paired comparisons (same worlds and seeds): no difference is supported by the intervals")
    else:
        out.append("paired comparisons (same worlds and seeds) that the 95 % intervals support (A - B):")
        for p in supported:
            parts = []
            if "better" in p.success_verdict:
                d = p.success_diff
                parts.append(f"success {100 * d.value:+.1f} pts [{100 * d.low:+.1f}, {100 * d.high:+.1f}]")
            if "better" in p.score_verdict:
                d = p.score_diff
                parts.append(f"score {d.value:+.3f} [{d.low:+.3f}, {d.high:+.3f}]")
            out.append(printable(f"  A {p.label_a} vs B {p.label_b}: " + "; ".join(parts)))
    return "\n".join(out)


def rank_validation(plan: SweepPlan, *, brief: bool = False) -> str | None:
    """How far ranking by ``plan.rank_by`` has been validated against the closed loop
    (:data:`pcavoid.core.metrics.RANK_VALIDATION`), with a caveat where this sweep's robot,
    controller or field of view is not the validated one; ``None``: not validated."""
    from pcavoid.core.metrics import RANK_VALIDATION, RANK_VALIDATION_BRIEF
    from pcavoid.core.robot import Controller, Robot

    text = (RANK_VALIDATION_BRIEF if brief else RANK_VALIDATION).get(plan.rank_by)
    if text is None:
        return None
    differs = [
        what
        for what, same in (
            ("robot", plan.options.robot == Robot()),
            ("controller", plan.options.controller == Controller()),
            (f"field of view ({plan.run.settings.fov_deg:g} deg)", plan.run.settings.fov_deg == 180),
        )
        if not same
    ]
    if differs:
        verb = "differs" if len(differs) == 1 else "differ"
        caveat = (
            f"this sweep's {' and '.join(differs)} {verb} from that setup: its ranking is not validated here"
        )
        text = f"{text[:-1]}. But {caveat}." if text.endswith(".") else f"{text}; but {caveat}"
    return text
