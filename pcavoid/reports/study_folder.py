"""The simulation folder: ``runs.csv``/``.jsonl``/``.parquet``, the summary, the comparisons, the plots and
``index.html`` (issue 13).

:func:`write_simulation` writes a finished study into a folder the caller gives: the command
gives it the temporary folder of :func:`pcavoid.outputs.files.atomic_folder` with
:data:`pcavoid.outputs.files.SIMULATE_MARKER`, so a study that stops half-way leaves nothing behind.
Kept run logs are the caller's (:func:`pcavoid.studies.run_log.record_runs`, named by
:func:`pcavoid.outputs.files.sim_log_name`), written into the same folder.

The tables are :mod:`pcavoid.reports.study_tables`, the figures :mod:`pcavoid.reports.study_plots`
and the page :mod:`pcavoid.reports.study_page`; this module puts them in one folder.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path, PurePosixPath
from typing import TYPE_CHECKING

from pcavoid.core.engine import Config
from pcavoid.outputs.cells import write_csv
from pcavoid.reports.study_page import simulation_page
from pcavoid.reports.study_plots import draw_rates, draw_trajectories, select_worlds, world_slugs
from pcavoid.reports.study_tables import (
    COMPARISON_COLUMNS,
    SUMMARY_COLUMNS,
    comparison_rows,
    summary_rows,
    write_runs,
    write_summary_json,
)
from pcavoid.sim.loop import RunResult
from pcavoid.sim.summary import SimSummary
from pcavoid.sim.world import World

if TYPE_CHECKING:
    from pcavoid.studies.simulate import SimOutcome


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
    written.append(write_csv(folder / "summary.csv", SUMMARY_COLUMNS, summary_rows(summary, configs)))
    written.append(write_csv(folder / "comparisons.csv", COMPARISON_COLUMNS, comparison_rows(summary)))
    written.append(write_summary_json(folder / "summary.json", summary, configs, settings_info))
    rates = draw_rates(folder / f"rates.{fmt}", summary)
    written.append(rates)
    trajectories = [
        (
            worlds[name],
            draw_trajectories(folder / f"trajectories_{slug}.{fmt}", worlds[name], results, configs),
        )
        for name, slug in world_slugs(select_worlds(results, len(configs))).items()
        if name in worlds
    ]
    written += [p for _, p in trajectories]
    index = folder / "index.html"
    index.write_text(
        simulation_page(
            summary, configs, settings_info, rates, trajectories, [Path(x) for x in logs], len(results)
        ),
        encoding="utf-8",
    )
    written.append(index)
    return written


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
