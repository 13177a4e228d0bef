"""The sweep folder: ``results.csv``, ``.jsonl`` and ``.parquet``, the plots, ``sweep-logs.json`` and
``index.html``.

:func:`write_sweep` writes a finished :class:`~pcavoid.jobs.sweep.SweepOutcome` into a folder (the
command gives it the temporary folder of :func:`pcavoid.outputs.files.atomic_report_dir`, so a sweep
that stops half-way leaves nothing behind).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from pcavoid.core.metrics import METRICS
from pcavoid.jobs.sweep import RESULT_TYPES, SweepOutcome
from pcavoid.outputs.cells import write_table

#: The file of the sweep folder that lists each log: how it went, what it lost.
LOGS_FILE = "sweep-logs.json"


def write_sweep(folder: Path, outcome: SweepOutcome, fmt: str = "png") -> list[Path]:
    """Write the results tables, the plots (in ``fmt``), the log list and ``index.html`` (the page
    of :mod:`pcavoid.reports.sweep_page`) into ``folder``; the files written."""
    from pcavoid.reports.sweep_page import write_sweep_page
    from pcavoid.reports.sweep_plots import draw_sweep_plots

    rows = outcome.rows()
    written = write_results(folder, rows)
    configs = outcome.plan.run.configs
    per_config = [outcome.total.values(i) for i in range(len(configs))]
    metric = outcome.plan.rank_by
    plots = draw_sweep_plots(folder, configs, per_config, metric, METRICS[metric], fmt)
    written += plots
    written.append(write_log_list(folder, outcome))
    written.append(write_sweep_page(folder, outcome, rows, plots))
    return written


def write_log_list(folder: Path, outcome: SweepOutcome) -> Path:
    """``sweep-logs.json``: per log, whether it was swept, its error, time, losses and readings.

    Written log by log (the bytes of ``json.dumps(..., indent=1)``): a sweep of 10^5 logs does
    not hold them all as JSON objects and text at once."""
    head = {"rank_by": outcome.plan.rank_by, "configurations": len(outcome.plan.run.configs), "logs": []}
    opening = json.dumps(head, indent=1)[: -len("[]\n}")]  # up to and with '"logs": '
    path = folder / LOGS_FILE
    with path.open("w", encoding="utf-8") as f:
        f.write(opening + ("[" if outcome.results else "[]"))
        for i, r in enumerate(outcome.results):
            entry = {
                "log": r.log,
                "topic": r.topic,
                "ok": r.ok,
                "error": r.error,
                "seconds": round(r.seconds, 3),
                "problems": r.problems,
                "readings": r.readings,
                "invalid_readings": {"nan": r.dropped_nan, "out_of_range": r.dropped_out_of_range},
            }
            text = json.dumps(entry, indent=1).replace("\n", "\n  ")
            f.write(("," if i else "") + "\n  " + text)
        f.write("\n ]\n}\n" if outcome.results else "\n}\n")
    return path


def write_results(folder: Path, rows: Sequence[dict[str, object]]) -> list[Path]:
    """``results.csv``, ``results.jsonl`` and ``results.parquet`` (:func:`pcavoid.outputs.cells.write_table`:
    NaN is empty in CSV, null in JSON and Parquet)."""
    return write_table(folder, "results", RESULT_TYPES, rows)
