"""The sweep folder's ``index.html``: the ranking, the plots, each configuration's figures, the
settings and the logs swept (:func:`write_sweep_page`, called by
:func:`pcavoid.reports.sweep_folder.write_sweep`).

Every metric column of ``results.csv`` is on the page (:data:`pcavoid.core.metrics.METRICS`, in
its order), so a metric added there appears here too. The ranking metric is named with how far
ranking by it has been validated against the closed loop
(:data:`pcavoid.core.metrics.RANK_VALIDATION`). Names from the logs (paths, topics) are escaped;
links are relative to the folder.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

from pcavoid.core.kernels import format_number
from pcavoid.core.metrics import METRICS, TIE_BREAKS
from pcavoid.jobs.sweep import POOLED, LogResult, SweepOutcome, SweepPlan
from pcavoid.reports.html_page import definitions, esc, img, link, page, table
from pcavoid.reports.terminal import rank_validation, sweep_alignment

#: What the page says of a ranking metric without an entry in RANK_VALIDATION.
NOT_VALIDATED = "not validated against the closed loop"

#: Rows of the ranking table (the rest are in results.csv).
MAX_RANKED = 1000
#: Each configuration's figures per log are shown for at most this many logs, and for the best
#: this many configurations (results.csv has them all).
MAX_LOGS_PER_CONFIG = 8
MAX_CONFIG_TABLES = 100

#: The files of the folder that the page links to.
DATA_FILES = ("results.csv", "results.jsonl", "results.parquet", "sweep-logs.json")

# The ranking table's kernel (third column) and the per-log tables' log (first) are names.
PAGE_CSS = """
table.ranked td:nth-child(2),table.ranked th:nth-child(2){text-align:right;font-family:inherit}
table.ranked td:nth-child(3),table.ranked th:nth-child(3){text-align:left;font-family:monospace}
table.bylog td:first-child,table.bylog th:first-child{text-align:left;font-family:monospace}
.scroll{overflow-x:auto}
"""


def write_sweep_page(
    folder: Path, outcome: SweepOutcome, rows: Sequence[Mapping[str, object]], plots: Sequence[Path]
) -> Path:
    """Write ``folder/index.html`` of a sweep: ``rows`` are ``results.csv``'s, ``plots`` the heat
    maps (one per kernel, in the grid's order) and then the trade-off plot."""
    path = folder / "index.html"
    path.write_text(sweep_page(outcome, rows, plots), encoding="utf-8")
    return path


def validation_text(plan: SweepPlan) -> str:
    """How far ranking by the plan's metric agrees with closed-loop success, as far as it is
    known (:func:`pcavoid.reports.terminal.rank_validation`)."""
    return rank_validation(plan) or f"ranking by {plan.rank_by} is {NOT_VALIDATED}."


def sweep_page(outcome: SweepOutcome, rows: Sequence[Mapping[str, object]], plots: Sequence[Path]) -> str:
    """The page's HTML (see :func:`write_sweep_page`)."""
    plan = outcome.plan
    metric = plan.rank_by
    configs = plan.run.configs
    pooled = sorted((r for r in rows if r["log"] == POOLED), key=_rank)
    others = [m for m in METRICS if m != metric]
    ties = ", then ".join(f"the {_better(m)} {m}" for m in TIE_BREAKS if m != metric)
    shown = pooled[:MAX_RANKED]
    ranked = table(
        ["rank", "#", "kernel", "alpha", "beta", "width", metric, *others],
        [
            [r["rank"] if r["rank"] is not None else "-", r["config"], *_grid_cells(r)]
            + [_num(r[m]) for m in (metric, *others)]
            for r in shown
        ],
        "ranked",
    )
    more = (
        f" The first {len(shown)} of {len(pooled)} are shown; results.csv has all."
        if len(pooled) > len(shown)
        else ""
    )
    kernels = list(dict.fromkeys(c.kernel.label for c in configs))
    heatmaps, tradeoff = list(plots[:-1]), plots[-1:]
    figures = "".join(
        img(p, f"heat map of {metric} for {label}", f"{label}: {metric}, pooled over the logs")
        for label, p in zip(kernels, heatmaps, strict=False)
    )
    figures += "".join(
        img(p, "clearance against jitter", "every configuration's mean clearance against its mean jitter")
        for p in tradeoff
    )
    files = "".join(f"<li>{link(f)}</li>" for f in DATA_FILES)
    body = f"""{definitions(settings(outcome))}
<h2>Ranking</h2>
<p>Ranked by <code>{esc(metric)}</code> ({_better(metric)} is better), pooled over {outcome.frames}
frames from {len(outcome.swept)} log(s); ties go to {esc(ties)}; a metric that cannot be measured ("-")
goes last.</p>
<p><strong>Agreement with the closed loop:</strong> {esc(validation_text(plan))}</p>
{_scroll(ranked)}
<p class=caption>Pooled figures of each configuration (docs/metrics.md defines them; {esc(_directions())}).
{esc(more)}</p>
<h2>Plots</h2>
{figures}
<h2>Each configuration</h2>
{_per_config(outcome, rows, pooled)}
<h2>Logs</h2>
{_logs_table(outcome.results)}
<h2>Files</h2>
<ul>{files}</ul>
<p><small>Made by pcavoid. The metrics and the ranking are defined in docs/metrics.md; every further choice
is in docs/decisions.md.</small></p>"""
    return page(
        f"pcavoid sweep: {len(configs)} configurations over {len(outcome.results)} log(s)", body, PAGE_CSS
    )


def settings(outcome: SweepOutcome) -> list[tuple[str, str]]:
    """The sweep's settings as the page lists them: (name, text)."""
    plan = outcome.plan
    configs, run = plan.run.configs, plan.run.settings
    b = run.binning
    kernels = list(dict.fromkeys(c.kernel.label for c in configs))
    axes = {
        "alpha": _values(c.alpha for c in configs),
        "beta": _values(c.beta for c in configs),
        "sector widths": _values(c.sector_width_deg for c in configs),
    }
    sizes = " x ".join(str(len(v)) for v in (kernels, *axes.values()))
    horizon = "each scan's range_max" if b.horizon is None else f"{b.horizon:g} m"
    sectors = f"reduction {b.reduction.value}, horizon {horizon}, unknown sectors {b.unknown.value}"
    if b.reduction.value == "corridor":
        sectors += f", corridor {b.corridor_width:g} m wide"
    failed = len(outcome.failed)
    meta = [
        ("configurations", f"{len(configs)} (kernels x alpha x beta x sector widths: {sizes})"),
        ("kernels", ", ".join(kernels)),
        *((k, ", ".join(v)) for k, v in axes.items()),
        ("field of view", f"{run.fov_deg:g} deg, edge mode {run.edge.value}"),
        ("sectors", sectors),
        ("no-return readings", ", ".join(sorted(v.value for v in b.no_return)) or "+inf only (REP 117)"),
        ("safety distance", f"{run.safety_distance:g} m"),
        ("ranked by", f"{plan.rank_by} ({_better(plan.rank_by)} is better)"),
        ("metrics", _metric_options(plan)),
        ("robot", _robot(plan)),
        ("eq. 1 alignment", sweep_alignment(plan)),
        (
            "goal",
            f"from {plan.source.goal_topic} and /tf"
            if plan.source.goal_topic
            else "none (the robot's heading)",
        ),
        ("topic", plan.source.topics[0] if plan.source.topics else "each log's only scan topic (or ring)"),
    ]
    if plan.source.windowed:
        meta.append(("window", f"from {plan.source.start or 'the start'} to {plan.source.end or 'the end'}"))
    if plan.source.fused:
        meta.append(("frames fused", "every source of each log, about the base frame"))
    readings = sum(r.readings for r in outcome.swept)
    dropped = sum(r.dropped_nan + r.dropped_out_of_range for r in outcome.swept)
    meta += [
        ("logs", f"{len(outcome.results)}: {len(outcome.swept)} swept, {failed} failed"),
        ("frames", f"{outcome.frames} (pooled)"),
        ("readings", f"{readings} in the field of view, {dropped} invalid dropped"),
    ]
    return meta


def _robot(plan: SweepPlan) -> str:
    r, c = plan.options.robot, plan.options.controller
    fp = r.footprint
    outline = f"a circle of {fp.radius:g} m" if fp.radius is not None else f"{fp.length:g} m x {fp.width:g} m"
    return (
        f"{outline}, v_max {r.v_max:g} m/s, w_max {r.w_max:g} rad/s, a_max {r.a_max:g} m/s^2, "
        f"alpha_max {r.alpha_max:g} rad/s^2; controller k_w {c.k_w:g} /s, d_stop {c.d_stop:g} m, "
        f"d_slow {c.d_slow:g} m, period {c.period:g} s"
    )


def _metric_options(plan: SweepPlan) -> str:
    opt = plan.options
    # the corridor as wide as the robot's outline when no robot width is given (newer MetricOptions)
    width = getattr(opt, "corridor_width", opt.robot_width)
    timed = f"compute_us timed on {opt.timing_frames} frames per log"
    return f"corridor {width:g} m wide, spike seed {opt.seed}, {timed}"


def _per_config(
    outcome: SweepOutcome, rows: Sequence[Mapping[str, object]], pooled: Sequence[Mapping[str, object]]
) -> str:
    """Per configuration (best first): its figures on each log and pooled, when the logs are few."""
    swept = len(outcome.swept)
    if swept > MAX_LOGS_PER_CONFIG:
        return (
            f"<p>Each configuration's figures on each of the {swept} logs are in {link('results.csv')} "
            f"(and {link('results.jsonl')}); the pooled ones are in the ranking above.</p>"
        )
    by_config: dict[object, list[Mapping[str, object]]] = {}
    for r in rows:
        if r["log"] != POOLED:
            by_config.setdefault(r["config"], []).append(r)
    columns = ["frames", *METRICS]
    parts = []
    for p in pooled[:MAX_CONFIG_TABLES]:
        c = p["config"]
        per_log = [[r["log"], r["topic"], *(_num(r[m]) for m in columns)] for r in by_config.get(c, [])]
        per_log.append([POOLED, p["topic"], *(_num(p[m]) for m in columns)])
        rank = p["rank"] if p["rank"] is not None else "-"
        label = f"#{c} {p['kernel']} a={_fmt(p['alpha'])} b={_fmt(p['beta'])} w={_fmt(p['sector_width_deg'])}"
        parts.append(f'<h3 id="config-{esc(c)}">Rank {esc(rank)}: {esc(label)}</h3>')
        parts.append(_scroll(table(["log", "topic", *columns], per_log, "bylog")))
    if len(pooled) > MAX_CONFIG_TABLES:
        parts.append(
            f"<p>The best {MAX_CONFIG_TABLES} of {len(pooled)} configurations are shown; "
            f"{link('results.csv')} has every one.</p>"
        )
    return "\n".join(parts)


def _logs_table(results: Sequence[LogResult]) -> str:
    def losses(r: LogResult) -> str:
        found = [f"{n} {kind}" for kind, n in {**r.problems, **r.notes}.items()]
        return "; ".join(found) or "-"

    body = [
        [
            r.log,
            r.topic or "-",
            "swept" if r.ok else f"failed: {r.error}",
            _frames(r) if r.ok else "-",
            f"{r.seconds:.2f}",
            r.readings,
            r.dropped_nan + r.dropped_out_of_range,
            losses(r),
        ]
        for r in results
    ]
    headers = ["log", "topic", "status", "frames", "seconds", "readings", "invalid dropped", "read problems"]
    return _scroll(table(headers, body, "bylog"))


def _scroll(html: str) -> str:
    """A wide table, scrolled sideways on a narrow screen rather than overflowing the page."""
    return f'<div class="scroll">{html}</div>'


def _frames(r: LogResult) -> int:
    return int(r.sums.frames[0]) if r.sums is not None else r.frames


def _grid_cells(r: Mapping[str, object]) -> list[str]:
    return [str(r["kernel"]), _fmt(r["alpha"]), _fmt(r["beta"]), _fmt(r["sector_width_deg"])]


def _rank(r: Mapping[str, object]) -> int:
    rank = r["rank"]
    return rank if isinstance(rank, int) else sys.maxsize


def _better(metric: str) -> str:
    return "higher" if METRICS[metric] else "lower"


def _directions() -> str:
    higher = [m for m, up in METRICS.items() if up]
    lower = [m for m, up in METRICS.items() if not up]
    return f"higher is better for {', '.join(higher)}; lower for {', '.join(lower)}"


def _values(values: Iterable[float]) -> list[str]:
    return [format_number(v) for v in dict.fromkeys(values)]


def _fmt(value: object) -> str:
    return format_number(value) if isinstance(value, (int, float)) else str(value)


def _num(value: object) -> str:
    """A figure as the terminal shows it (3 significant digits; '-' where not measurable)."""
    if isinstance(value, float):
        return "-" if math.isnan(value) else f"{value:.3g}"
    return str(value)
