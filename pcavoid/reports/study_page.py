"""The page of a simulation folder, ``index.html``: the settings, the outcome and comparison
tables, the figures and links to every file (issue 13), through :mod:`pcavoid.reports.html_page`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from pcavoid.core.engine import Config
from pcavoid.reports.html_page import definitions, esc, img, link, page, table
from pcavoid.sim.summary import MIN_WORLDS_FOR_VERDICT, Comparison, Estimate, SimSummary
from pcavoid.sim.world import World


def _num(value: float, digits: int = 3) -> str:
    return "-" if not math.isfinite(value) else f"{value:.{digits}f}"


def _interval(e: Estimate | tuple[float, float, float], digits: int = 3) -> str:
    v, lo, hi = (e.value, e.low, e.high) if isinstance(e, Estimate) else e
    if not math.isfinite(v):
        return "-"
    return f"{v:.{digits}f} [{_num(lo, digits)}, {_num(hi, digits)}]"


def _summary_table(summary: SimSummary) -> str:
    rows = []
    for s in summary.configs:
        rows.append(
            [
                f"#{s.config}",
                s.label + (" (baseline)" if s.config == summary.baseline else ""),
                s.runs,
                s.worlds,
                _interval((s.success.rate, s.success.low, s.success.high)),
                _interval((s.collision.rate, s.collision.low, s.collision.high)),
                _interval((s.timeout.rate, s.timeout.low, s.timeout.high)),
                _interval(s.score),
                _num(s.mean_time_s, 2),
                _num(s.mean_path_m, 2),
            ]
        )
    headers = [
        "#",
        "configuration",
        "runs",
        "worlds",
        "success",
        "collision",
        "timeout",
        "mean score",
        "time (s)",
        "path (m)",
    ]
    return table(headers, rows)


def _comparison_table(comparisons: Sequence[Comparison]) -> str:
    rows = [
        [
            f"#{c.a}",
            c.label_a,
            f"#{c.b}",
            c.label_b,
            c.worlds,
            _interval(c.success_diff),
            c.success_verdict,
            _interval(c.score_diff),
            c.score_verdict,
            c.note,
        ]
        for c in comparisons
    ]
    headers = [
        "A",
        "configuration A",
        "B",
        "configuration B",
        "worlds",
        "success A - B",
        "verdict",
        "score A - B",
        "verdict",
        "note",
    ]
    return table(headers, rows)


def simulation_page(
    summary: SimSummary,
    configs: Sequence[Config],
    settings_info: Mapping[str, object],
    rates: Path,
    trajectories: Sequence[tuple[World, Path]],
    logs: Sequence[Path],
    n_runs: int,
) -> str:
    meta = [("runs", str(n_runs)), ("configurations", str(len(configs)))]
    meta += [(str(k), str(v)) for k, v in settings_info.items()]
    base = summary.configs[summary.baseline].label if summary.configs else "-"
    which = (
        "every pair of configurations"
        if summary.all_pairs
        else f"each configuration against the baseline #{summary.baseline} ({base})"
    )
    supported = sum(
        1 for c in summary.comparisons for v in (c.success_verdict, c.score_verdict) if v.endswith("better")
    )
    traj = (
        "".join(img(p, f"trajectories in {w.name}", f"{w.name} (world {w.index})") for w, p in trajectories)
        or "<p>No world to draw.</p>"
    )
    files = ["runs.csv", "runs.jsonl", "runs.parquet", "summary.csv", "summary.json", "comparisons.csv"]
    links = "".join(f"<li>{link(f)}</li>" for f in files)
    if logs:
        log_list = "".join(f"<li>{link(p)}</li>" for p in logs)
        logs_html = (
            f"<h2>Run logs</h2><p>{len(logs)} kept (MCAP; pcavoid info, replay and report read them).</p>"
        )
        logs_html += f"<ul>{log_list}</ul>"
    else:
        logs_html = "<h2>Run logs</h2><p>None kept.</p>"
    body = f"""{definitions(meta)}
<h2>Outcomes per configuration</h2>
{_summary_table(summary)}
<p class=caption>Rates over runs with Wilson 95 % intervals; the mean BARN score is the mean over worlds
of each world's mean over its seeds, with a percentile bootstrap 95 % interval over worlds
({summary.resamples} resamples, seed {summary.seed}). Time and path: successful runs only.</p>
{img(rates, "rates and scores per configuration")}
<h2>Paired comparisons</h2>
<p>{esc(which.capitalize())}, on the same worlds and seeds; differences are A - B with a paired bootstrap
95 % interval over worlds. A verdict says which is better when the interval excludes 0, and
"not supported" otherwise or with fewer than {MIN_WORLDS_FOR_VERDICT} worlds. {supported} of
{2 * len(summary.comparisons)} differences are supported; the intervals are each at 95 %, not corrected
for the number of comparisons.</p>
{_comparison_table(summary.comparisons)}
<h2>Trajectories</h2>
<p class=caption>The first world and those where the configurations disagree most; one run per
configuration (the first seed).</p>
{traj}
<h2>Files</h2>
<ul>{links}</ul>
{logs_html}
<p><small>Made by pcavoid. The simulation follows ALGORITHM.md section 7; every further choice is in
docs/decisions.md.</small></p>"""
    return page("pcavoid simulation", body)
