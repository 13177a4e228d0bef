"""The tables of a simulation folder: ``runs.csv``/``.jsonl``/``.parquet``, ``summary.csv``,
``comparisons.csv`` and ``summary.json`` (issue 13).

Rows are dicts keyed by the column tuples below, built from the runs and the study's
:class:`~pcavoid.sim.summary.SimSummary`; the page (:mod:`pcavoid.reports.study_page`) and the
figures (:mod:`pcavoid.reports.study_plots`) read the same summary.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Final

from pcavoid.core.engine import Config
from pcavoid.outputs.cells import json_value, write_table
from pcavoid.sim.loop import Outcome, RunResult
from pcavoid.sim.summary import MIN_WORLDS_FOR_VERDICT, SimSummary

#: The columns of ``runs.csv``, ``.jsonl`` and ``.parquet``, with their Parquet types (kinds of
#: :func:`pcavoid.outputs.parquet.schema`).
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

#: The names of :data:`RUN_TYPES`, in order.
RUN_COLUMNS: Final = tuple(name for name, _ in RUN_TYPES)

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
    null in JSON and Parquet; :func:`pcavoid.outputs.cells.write_table`)."""
    return write_table(folder, "runs", RUN_TYPES, run_rows(results, configs))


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
        "configurations": [{k: json_value(v) for k, v in r.items()} for r in summary_rows(summary, configs)],
        "comparisons": [{k: json_value(v) for k, v in r.items()} for r in comparison_rows(summary)],
    }
    path.write_text(json.dumps(data, indent=1, ensure_ascii=False, allow_nan=False) + "\n", encoding="utf-8")
    return path


def _json_safe(value: object) -> object:
    """A settings value as JSON holds it: numbers, text, booleans, lists and dicts; else its text."""
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        return json_value(value)
    if isinstance(value, Mapping):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return str(value)
