"""The simulation folder: ``runs.csv``/``.jsonl``/``.parquet``, the summary, the comparisons, the plots and
``index.html`` (issue 13).

:func:`write_simulation` writes a finished study into a folder the caller gives: the command
gives it the temporary folder of :func:`pcavoid.outputs.files.atomic_folder` with
:data:`pcavoid.outputs.files.SIMULATE_MARKER`, so a study that stops half-way leaves nothing behind.
Kept run logs are the caller's, named by :func:`log_name` and written into the same folder.

matplotlib is imported only where a figure is drawn; the plot functions take the axes first.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path, PurePosixPath
from typing import TYPE_CHECKING, Final

import numpy as np

from pcavoid.core.engine import Config
from pcavoid.outputs.files import sim_log_name
from pcavoid.reports.html_page import definitions, esc, img, link, page, table
from pcavoid.sim.loop import Outcome, RunResult
from pcavoid.sim.summary import (
    MIN_WORLDS_FOR_VERDICT,
    Comparison,
    ConfigSummary,
    Estimate,
    SimSummary,
)
from pcavoid.sim.world import World
from pcavoid.text import json_lines_safe, spreadsheet_safe

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from pcavoid.studies.simulate import SimOutcome

RUN_COLUMNS: Final = (
    "world",
    "world_index",
    "config",
    "kernel",
    "alpha",
    "beta",
    "sector_width_deg",
    "seed",
    "outcome",
    "time_s",
    "path_m",
    "score",
    "steps",
    "blocked_steps",
    "contact_x",
    "contact_y",
)

#: The column types of ``runs.parquet`` (kinds of :func:`pcavoid.outputs.parquet.schema`).
RUN_TYPES: Final = (
    ("world", "string"),
    ("world_index", "int32"),
    ("config", "int32"),
    ("kernel", "dictionary"),
    ("alpha", "float64"),
    ("beta", "float64"),
    ("sector_width_deg", "float64"),
    ("seed", "int64"),
    ("outcome", "dictionary"),
    ("time_s", "float64"),
    ("path_m", "float64"),
    ("score", "float64"),
    ("steps", "int64"),
    ("blocked_steps", "int64"),
    ("contact_x", "float64"),
    ("contact_y", "float64"),
)

SUMMARY_COLUMNS: Final = (
    "config",
    "label",
    "kernel",
    "alpha",
    "beta",
    "sector_width_deg",
    "runs",
    "worlds",
    "successes",
    "collisions",
    "timeouts",
    "success_rate",
    "success_low",
    "success_high",
    "collision_rate",
    "collision_low",
    "collision_high",
    "timeout_rate",
    "timeout_low",
    "timeout_high",
    "score_mean",
    "score_low",
    "score_high",
    "mean_time_s",
    "mean_path_m",
)

COMPARISON_COLUMNS: Final = (
    "a",
    "b",
    "label_a",
    "label_b",
    "comparable",
    "pairs",
    "worlds",
    "success_diff",
    "success_diff_low",
    "success_diff_high",
    "success_verdict",
    "score_diff",
    "score_diff_low",
    "score_diff_high",
    "score_verdict",
    "note",
)

#: Worlds drawn with their trajectories: the first, then those where the configurations disagree most.
MAX_TRAJECTORY_WORLDS: Final = 6
#: Configurations drawn per trajectory plot (the first ones; the legend says when there are more).
MAX_TRACES: Final = 10

OUTCOME_COLORS: Final = {"success": "tab:green", "collision": "tab:red", "timeout": "tab:gray"}


def log_name(world: str, config: int, seed: int) -> str:
    """The file name of a kept run log (matches :data:`pcavoid.outputs.files.SIM_LOG_PATTERN`)."""
    return sim_log_name(world, config, seed)


def write_simulation(
    folder: Path,
    results: Sequence[RunResult],
    configs: Sequence[Config],
    worlds: Mapping[str, World],
    summary: SimSummary,
    *,
    settings_info: Mapping[str, object],
    fmt: str = "png",
    logs: Sequence[Path] = (),
) -> list[Path]:
    """Write the tables, the figures (in ``fmt``) and ``index.html`` into ``folder``.

    ``settings_info``: what the page and ``summary.json`` show of the study's settings (values
    JSON can hold, or shown as text). ``logs``: the kept run logs, relative to ``folder``, which
    must already be there (the page links them).
    """
    folder = Path(folder)
    for log in logs:
        rel = PurePosixPath(Path(log).as_posix())
        if rel.is_absolute() or ".." in rel.parts or not (folder / rel).is_file():
            raise ValueError(f"{log}: a kept log must be a file inside the simulation folder")
    written = write_runs(folder, results, configs)
    written.append(_write_csv(folder / "summary.csv", SUMMARY_COLUMNS, summary_rows(summary, configs)))
    written.append(_write_csv(folder / "comparisons.csv", COMPARISON_COLUMNS, comparison_rows(summary)))
    written.append(write_summary_json(folder / "summary.json", summary, configs, settings_info))
    rates = draw_rates(folder / f"rates.{fmt}", summary)
    written.append(rates)
    trajectories = [
        (
            worlds[name],
            draw_trajectories(folder / f"trajectories_{slug}.{fmt}", worlds[name], results, configs),
        )
        for name, slug in _slugs(select_worlds(results, len(configs))).items()
        if name in worlds
    ]
    written += [p for _, p in trajectories]
    index = folder / "index.html"
    index.write_text(
        _page(summary, configs, settings_info, rates, trajectories, [Path(x) for x in logs], len(results)),
        encoding="utf-8",
    )
    written.append(index)
    return written


# -- tables ---------------------------------------------------------------------------------------


def run_rows(results: Sequence[RunResult], configs: Sequence[Config]) -> list[dict[str, object]]:
    """One row per run (:data:`RUN_COLUMNS`); no contact: ``None``."""
    rows = []
    for r in results:
        cfg = configs[r.config]
        contact = r.contact if r.contact is not None else (None, None)
        rows.append(
            {
                "world": r.world,
                "world_index": r.world_index,
                "config": r.config,
                "kernel": cfg.kernel.label,
                "alpha": cfg.alpha,
                "beta": cfg.beta,
                "sector_width_deg": cfg.sector_width_deg,
                "seed": r.seed,
                "outcome": Outcome(r.outcome).value,
                "time_s": r.time_s,
                "path_m": r.path_m,
                "score": r.score,
                "steps": r.steps,
                "blocked_steps": r.blocked_steps,
                "contact_x": contact[0],
                "contact_y": contact[1],
            }
        )
    return rows


def write_runs(folder: Path, results: Sequence[RunResult], configs: Sequence[Config]) -> list[Path]:
    """``runs.csv``, ``runs.jsonl`` and ``runs.parquet`` (no contact, NaN: an empty cell in CSV,
    null in JSON and Parquet)."""
    rows = run_rows(results, configs)
    csv_path = _write_csv(folder / "runs.csv", RUN_COLUMNS, rows)
    jsonl_path = folder / "runs.jsonl"
    with jsonl_path.open("w", encoding="utf-8") as f:
        for row in rows:
            clean = {c: _json_value(row[c]) for c in RUN_COLUMNS}
            f.write(json_lines_safe(json.dumps(clean, ensure_ascii=False)) + "\n")
    from pcavoid.outputs.parquet import write_rows

    parquet_path = write_rows(folder / "runs.parquet", RUN_TYPES, rows)
    return [csv_path, jsonl_path, parquet_path]


def _rate_cells(name: str, low_high: tuple[float, float, float]) -> dict[str, object]:
    return {f"{name}_rate": low_high[0], f"{name}_low": low_high[1], f"{name}_high": low_high[2]}


def summary_rows(summary: SimSummary, configs: Sequence[Config]) -> list[dict[str, object]]:
    """One row per configuration (:data:`SUMMARY_COLUMNS`)."""
    rows = []
    for s in summary.configs:
        cfg = configs[s.config]
        row: dict[str, object] = {
            "config": s.config,
            "label": s.label,
            "kernel": cfg.kernel.label,
            "alpha": cfg.alpha,
            "beta": cfg.beta,
            "sector_width_deg": cfg.sector_width_deg,
            "runs": s.runs,
            "worlds": s.worlds,
            "successes": s.successes,
            "collisions": s.collisions,
            "timeouts": s.timeouts,
        }
        for name, rate in (("success", s.success), ("collision", s.collision), ("timeout", s.timeout)):
            row.update(_rate_cells(name, (rate.rate, rate.low, rate.high)))
        row.update(
            score_mean=s.score.value,
            score_low=s.score.low,
            score_high=s.score.high,
            mean_time_s=s.mean_time_s,
            mean_path_m=s.mean_path_m,
        )
        rows.append(row)
    return rows


def comparison_rows(summary: SimSummary) -> list[dict[str, object]]:
    """One row per paired comparison (:data:`COMPARISON_COLUMNS`); differences are A - B."""
    rows = []
    for c in summary.comparisons:
        rows.append(
            {
                "a": c.a,
                "b": c.b,
                "label_a": c.label_a,
                "label_b": c.label_b,
                "comparable": c.comparable,
                "pairs": c.pairs,
                "worlds": c.worlds,
                "success_diff": c.success_diff.value,
                "success_diff_low": c.success_diff.low,
                "success_diff_high": c.success_diff.high,
                "success_verdict": c.success_verdict,
                "score_diff": c.score_diff.value,
                "score_diff_low": c.score_diff.low,
                "score_diff_high": c.score_diff.high,
                "score_verdict": c.score_verdict,
                "note": c.note,
            }
        )
    return rows


def write_summary_json(
    path: Path, summary: SimSummary, configs: Sequence[Config], settings_info: Mapping[str, object]
) -> Path:
    """``summary.json``: the settings, the per-configuration rows and the comparisons (NaN: null)."""
    data = {
        "tool": "pcavoid",
        "settings": {str(k): _json_safe(v) for k, v in settings_info.items()},
        "baseline": summary.baseline,
        "comparisons_of": "every pair" if summary.all_pairs else "each against the baseline",
        "bootstrap": {"resamples": summary.resamples, "seed": summary.seed, "over": "worlds"},
        "min_worlds_for_verdict": MIN_WORLDS_FOR_VERDICT,
        "configurations": [{k: _json_value(v) for k, v in r.items()} for r in summary_rows(summary, configs)],
        "comparisons": [{k: _json_value(v) for k, v in r.items()} for r in comparison_rows(summary)],
    }
    path.write_text(json.dumps(data, indent=1, ensure_ascii=False, allow_nan=False) + "\n", encoding="utf-8")
    return path


def _json_safe(value: object) -> object:
    """A settings value as JSON holds it: numbers, text, booleans, lists and dicts; else its text."""
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        return _json_value(value)
    if isinstance(value, Mapping):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return str(value)


def _write_csv(path: Path, columns: Sequence[str], rows: Sequence[Mapping[str, object]]) -> Path:
    import csv

    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(columns)
        for row in rows:
            writer.writerow([_cell(row[c]) for c in columns])
    return path


def _json_value(value: object) -> object:
    return None if isinstance(value, float) and not math.isfinite(value) else value


def _cell(value: object) -> object:
    """A CSV cell: numbers as numbers (nine significant digits), none or NaN empty, text with a
    formula start neutralised (:func:`pcavoid.text.spreadsheet_safe`)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "" if math.isnan(value) else f"{value:.9g}"
    if isinstance(value, str):
        return spreadsheet_safe(value)
    return "" if value is None else value


# -- which worlds to draw -------------------------------------------------------------------------


def select_worlds(
    results: Sequence[RunResult], n_configs: int, limit: int = MAX_TRAJECTORY_WORLDS
) -> list[str]:
    """The first world (smallest index), then the worlds where the configurations disagree most:
    the largest spread (max - min over configurations) of the success rate, then of the mean score."""
    if not results or limit < 1:
        return []
    names = list(dict.fromkeys(r.world for r in results))
    where = {n: i for i, n in enumerate(names)}
    w = np.array([where[r.world] for r in results])
    c = np.array([r.config for r in results])
    flat = w * n_configs + c
    size = len(names) * n_configs
    counts = np.bincount(flat, minlength=size).reshape(len(names), n_configs)
    ok = np.bincount(flat, weights=[r.outcome is Outcome.SUCCESS for r in results], minlength=size)
    score = np.bincount(flat, weights=[r.score for r in results], minlength=size)
    ran = counts > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        rate = ok.reshape(counts.shape) / counts
        mean = score.reshape(counts.shape) / counts

    def spread(v: np.ndarray) -> np.ndarray:
        hi = np.where(ran, v, -np.inf).max(axis=1)
        lo = np.where(ran, v, np.inf).min(axis=1)
        return np.asarray(hi - lo)

    index = {r.world: r.world_index for r in results}
    first = min(names, key=lambda n: (index[n], n))
    order = np.lexsort((np.arange(len(names)), -spread(mean), -spread(rate)))
    rest = [names[i] for i in order.tolist() if names[i] != first]
    return [first, *rest][:limit]


def _slugs(names: Sequence[str]) -> dict[str, str]:
    """A file-name part per world name: ASCII letters and digits, runs of anything else as one
    ``_``; unique (``_2``, ``_3`` after a name already taken)."""
    out: dict[str, str] = {}
    for name in names:
        base = re.sub(r"[^A-Za-z0-9]+", "_", name)[:40].strip("_") or "world"
        slug, k = base, 1
        while slug in out.values():
            k += 1
            slug = f"{base}_{k}"
        out[name] = slug
    return out


# -- figures --------------------------------------------------------------------------------------


def plot_rates(ax: Axes, summaries: Sequence[ConfigSummary]) -> None:
    """Success, collision and timeout rates per configuration, Wilson 95 % intervals as error bars."""
    n = len(summaries)
    x = np.arange(n, dtype=np.float64)
    width = 0.27
    for k, name in enumerate(("success", "collision", "timeout")):
        rates = [getattr(s, name) for s in summaries]
        value = np.array([r.rate for r in rates])
        err = np.array([[r.rate - r.low for r in rates], [r.high - r.rate for r in rates]])
        ax.bar(
            x + (k - 1) * width,
            np.nan_to_num(value),
            width,
            yerr=np.nan_to_num(err),
            capsize=2,
            color=OUTCOME_COLORS[name],
            label=name,
            error_kw={"linewidth": 0.8},
        )
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("rate of runs (Wilson 95 % interval)")
    _config_axis(ax, n)
    ax.set_xlabel("")
    ax.legend(fontsize=8, loc="best")
    ax.grid(True, axis="y", alpha=0.3)


def plot_scores(ax: Axes, summaries: Sequence[ConfigSummary]) -> None:
    """The mean BARN score per configuration with its bootstrap 95 % interval over worlds."""
    from pcavoid.reports.plots import color

    n = len(summaries)
    score = [s.score for s in summaries]
    value = np.array([e.value for e in score])
    err = np.array([[e.value - e.low for e in score], [e.high - e.value for e in score]])
    ax.errorbar(
        np.arange(n),
        value,
        yerr=np.nan_to_num(err),
        fmt="none",
        ecolor="black",
        capsize=3,
        linewidth=0.9,
    )
    ax.scatter(np.arange(n), value, s=30, c=[color(i) for i in range(n)], zorder=3)
    ax.set_ylabel("mean BARN score (bootstrap 95 % over worlds)")
    ax.set_ylim(-0.01, 0.52)  # BARN's score is at most 0.5
    _config_axis(ax, n)
    ax.grid(True, axis="y", alpha=0.3)


def _config_axis(ax: Axes, n: int) -> None:
    step = max(1, math.ceil(n / 40))
    ax.set_xticks(range(0, n, step), [f"#{i}" for i in range(0, n, step)], rotation=90 if n > 12 else 0)
    ax.set_xlim(-0.6, n - 0.4)
    ax.set_xlabel("configuration (numbered as in the table)")


def draw_rates(path: Path, summary: SimSummary) -> Path:
    from pcavoid.reports.figures import new_figure, save

    n = len(summary.configs)
    fig = new_figure((min(30.0, max(8.0, 0.45 * n + 2.0)), 7.2))
    top, bottom = fig.subplots(2, 1, sharex=True)
    plot_rates(top, summary.configs)
    top.set_title("Outcomes per configuration (runs)", fontsize=10)
    plot_scores(bottom, summary.configs)
    bottom.set_title("Mean BARN score per configuration (worlds)", fontsize=10)
    return save(fig, path)


def plot_world(ax: Axes, world: World) -> None:
    """The obstacles (circles as one collection, segments as another), the start and the goal
    with its tolerance circle."""
    from matplotlib.collections import EllipseCollection, LineCollection
    from matplotlib.patches import Circle

    ob = world.obstacles
    if ob.radii.size:
        d = 2 * ob.radii
        ax.add_collection(
            EllipseCollection(
                d,
                d,
                np.zeros_like(d),
                units="xy",
                offsets=ob.centers,
                offset_transform=ax.transData,
                facecolors="0.35",
                edgecolors="none",
            )
        )
    if ob.segments.shape[0]:
        ax.add_collection(LineCollection(list(ob.segments), colors="0.2", linewidths=1.0))
    sx, sy, yaw = world.start
    ax.plot([sx], [sy], marker="o", color="black", markersize=6, linestyle="none", label="start")
    ax.annotate(
        "",
        xy=(sx + 0.6 * math.cos(yaw), sy + 0.6 * math.sin(yaw)),
        xytext=(sx, sy),
        arrowprops={"arrowstyle": "->", "color": "black"},
    )
    gx, gy = world.goal
    ax.add_patch(Circle((gx, gy), world.goal_tolerance, fill=False, edgecolor="tab:green", linestyle="--"))
    ax.plot([gx], [gy], marker="*", color="tab:green", markersize=11, linestyle="none", label="goal")


def draw_trajectories(
    path: Path, world: World, results: Sequence[RunResult], configs: Sequence[Config]
) -> Path:
    """The world and one trajectory per configuration (its first seed); every collision of the
    drawn configurations marked with an x (large: the drawn run's)."""
    from pcavoid.reports.figures import new_figure, save
    from pcavoid.reports.plots import color, safe

    here = [r for r in results if r.world == world.name]
    shown = sorted({r.config for r in here})
    more = len(shown) - MAX_TRACES
    shown = shown[:MAX_TRACES]
    fig = new_figure((7.5, 8.0))
    ax = fig.add_subplot()
    plot_world(ax, world)
    xmin, xmax, ymin, ymax = world.bounds()
    first_seed = min((r.seed for r in here), default=0)
    for c in shown:
        runs = [r for r in here if r.config == c]
        drawn = min(runs, key=lambda r: r.seed)
        trace = np.asarray(drawn.trace, dtype=np.float64).reshape(-1, 3)
        col = color(c)
        label = safe(f"#{c} {configs[c].label}: {Outcome(drawn.outcome).value}")
        ax.plot(trace[:, 0], trace[:, 1], "-", color=col, linewidth=1.4, label=label)
        if trace.size:
            xmin, xmax = min(xmin, float(trace[:, 0].min()) - 0.5), max(xmax, float(trace[:, 0].max()) + 0.5)
            ymin, ymax = min(ymin, float(trace[:, 1].min()) - 0.5), max(ymax, float(trace[:, 1].max()) + 0.5)
        for r in runs:
            if r.contact is not None:
                big = r is drawn
                ax.plot(
                    [r.contact[0]],
                    [r.contact[1]],
                    marker="x",
                    color=col,
                    markersize=11 if big else 6,
                    markeredgewidth=2.2 if big else 1.0,
                    linestyle="none",
                )
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, alpha=0.2)
    note = f"; {more} more configurations not drawn" if more > 0 else ""
    ax.set_title(
        safe(f"{world.name} (world {world.index}): seed {first_seed}")
        + f"\nx: collisions (large: the run drawn){note}",
        fontsize=10,
    )
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.07), ncols=1 if len(shown) <= 5 else 2)
    return save(fig, path)


# -- the page -------------------------------------------------------------------------------------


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


def _page(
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


def study_info(outcome: SimOutcome) -> dict[str, object]:
    """What the page and ``summary.json`` say of a study's settings."""
    plan = outcome.plan
    sim = plan.sim
    settings = plan.run.settings
    return {
        "worlds": len(outcome.worlds),
        "configurations": len(plan.run.configs),
        "seeds": plan.seeds,
        "sensor": repr(sim.sensor),
        "noise": repr(sim.noise),
        "robot": repr(sim.robot),
        "controller": repr(sim.controller),
        "time_limit_s": sim.time_limit,
        "fov_deg": settings.fov_deg,
        "alignment": f"{settings.eq1_alignment(goal=True).value}, about the goal",
        "edge": settings.edge.value,
        "reduction": settings.binning.reduction.value,
        "unknown_sectors": settings.binning.unknown.value,
        "horizon_m": settings.binning.horizon,
        "steps": outcome.steps,
    }


def write_study(
    folder: Path, outcome: SimOutcome, summary: SimSummary, fmt: str = "png", logs: Sequence[Path] = ()
) -> list[Path]:
    """:func:`write_simulation` of a finished study (``logs``: the kept run logs, in ``folder``)."""
    worlds = {w.name: w for w in outcome.worlds}
    return write_simulation(
        folder,
        outcome.results,
        outcome.plan.run.configs,
        worlds,
        summary,
        settings_info=study_info(outcome),
        fmt=fmt,
        logs=logs,
    )
