"""``pcavoid sweep``: every configuration of a grid over many logs, ranked (a thin layer over
:func:`pcavoid.api.sweep`)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from pcavoid.io.loglists import DEFAULT_MAX_LOGS
from pcavoid.text import listing
from pcavoid_cli.common import EXIT_LOST, command, debug_option, handle_errors, tasks_progress
from pcavoid_cli.messages import WarningLines, useful_execution
from pcavoid_cli.option_groups import count_option
from pcavoid_cli.options import execution_options, format_option, grid_options, results_folder_option
from pcavoid_cli.robot_options import robot_options
from pcavoid_cli.source_options import source_options

if TYPE_CHECKING:
    from pcavoid.frames.spec import GridOptions, RobotOptions, Source
    from pcavoid.runs.tasks import Execution


@command
@click.argument("logs", nargs=-1, required=True)
@handle_errors
@grid_options
@source_options
@robot_options
@click.option("--grid", "grid_file", type=click.Path(path_type=Path, dir_okay=False), help="YAML grid file.")
@click.option("--seed", type=int, default=None, help="Seed of the spike injection [0].")
@click.option("--rank-by", default=None, help="Metric to rank by [path_contact_rate]; see docs/metrics.md.")
@count_option("--top", default=10, help="Rows of the printed ranking.")
@count_option(
    "--max-logs",
    default=DEFAULT_MAX_LOGS,
    help="Refuse to sweep more logs than this (or to read more entries from @LIST files), before any work.",
)
@execution_options
@results_folder_option
@format_option
@debug_option
def sweep(
    logs: tuple[str, ...],
    grid: GridOptions,
    max_configs: int,
    source: Source,
    robot: RobotOptions,
    grid_file: Path | None,
    seed: int | None,
    rank_by: str | None,
    top: int,
    max_logs: int,
    execution: Execution,
    resume: bool,
    output: Path,
    fmt: str,
) -> None:
    """Evaluate every configuration of a grid on every frame of LOGS and rank them.

    LOGS are files, globs, folders (searched for .mcap, .bag and ROS 2 bag folders) or @LIST
    files (one log, glob or folder per line; relative to the list's folder). The grid
    comes from the options (every combination of --kernel, --alpha, --beta, --sector-width)
    and/or --grid FILE; options given on the command line override the file. Writes
    results.csv, results.jsonl, heat maps, a trade-off plot and index.html (the page of it all:
    open OUTPUT/index.html in a browser) into OUTPUT.
    """
    import dataclasses

    from pcavoid.api import sweep as run_sweep
    from pcavoid.io.loglists import find_logs
    from pcavoid.jobs.sweep import SweepPlan, plan_fingerprint
    from pcavoid.outputs.files import WORK_FOLDER, atomic_report_dir
    from pcavoid.reports.sweep_folder import LOGS_FILE, write_sweep
    from pcavoid.reports.terminal import rank_validation, render_ranking, sweep_alignment
    from pcavoid.runs.tasks import TaskStore

    given = dataclasses.replace(grid, seed=seed, rank_by=rank_by or None, robot=robot)
    if grid_file is not None:
        from pcavoid.jobs.grid_file import load_grid

        given = given.over(load_grid(grid_file, max_configs=max_configs))
    plan = SweepPlan.from_options(given, source, max_configs=max_configs, where=grid_file)
    paths = find_logs(logs, max_logs=max_logs)  # bounded before any work (docs/bad-inputs.md)
    if not paths:
        raise click.UsageError("no logs found in " + listing(list(logs), 3))
    click.echo(f"sweeping {len(plan.run.configs)} configurations over {len(paths)} log(s)", err=True)
    execution = useful_execution(execution, len(paths), "logs")
    warnings = WarningLines(str(output / LOGS_FILE))  # 20 lines, then a count: that file has all

    def done(r: Any) -> None:
        if r.error:
            warnings.say(f"{r.error}; skipped")

    used = {
        "alignment": sweep_alignment(plan),
        "fov_deg": plan.run.settings.fov_deg,
        "rank_by": plan.rank_by,
        "rank_validation": rank_validation(plan),
        "goal_topic": plan.source.goal_topic,
        "robot": dataclasses.asdict(plan.options.robot),
        "controller": dataclasses.asdict(plan.options.controller),
    }
    store = TaskStore(output / WORK_FOLDER, plan_fingerprint(plan), resume=resume, what="sweep", lock=True)
    with (
        store.until_done(),  # one run at a time in OUTPUT; the store goes once the outputs are written
        atomic_report_dir(output, marker="pcavoid-sweep.json", fmt=fmt, info=used) as tmp,
        tasks_progress(len(paths), "logs", store) as progress,
    ):
        outcome = run_sweep(
            [str(p) for p in paths],
            plan=plan,
            execution=execution,
            store=store,
            on_done=done,
            progress=progress,
            warn=False,
            max_logs=max_logs,
        )
        written = write_sweep(tmp, outcome, fmt)  # a full disk here too leaves the logs done for --resume
    store.remove()
    click.echo(render_ranking(outcome, top))
    click.echo(f"wrote {len(written)} files to {output}; open {output / 'index.html'}", err=True)
    for line in [*outcome.problems(), *outcome.notes()]:  # notes lose nothing: they do not make exit 3
        warnings.say(line)
    warnings.close()
    if outcome.lost:
        sys.exit(EXIT_LOST)
