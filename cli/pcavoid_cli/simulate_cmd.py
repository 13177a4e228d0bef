"""``pcavoid simulate``: the closed loop on benchmark worlds: its options parsed into worlds, a
plan and an execution, one call of :func:`pcavoid.api.simulate`, the summary rendered."""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import click

from pcavoid_cli.common import EXIT_LOST, command, debug_option, handle_errors, tasks_progress
from pcavoid_cli.messages import WarningLines, say, useful_execution
from pcavoid_cli.option_groups import choice_option, count_option
from pcavoid_cli.options import execution_options, format_option, grid_options, results_folder_option
from pcavoid_cli.robot_options import robot_options
from pcavoid_cli.route_options import RouteArgs, route_options, route_study

if TYPE_CHECKING:
    from pcavoid.frames.spec import GridOptions, RobotOptions
    from pcavoid.runs.task import Execution

F = TypeVar("F", bound=Callable[..., Any])


def _rate(what: str) -> Callable[[F], F]:
    return click.option(
        f"--{what}",
        type=click.FloatRange(0.0, 1.0),
        default=0.0,
        show_default=True,
        help=f"Share of readings with {what} errors (ALGORITHM.md section 7).",
    )


#: The longest --time-limit, simulated seconds (pcavoid.sim.loop.MAX_TIME_LIMIT; not imported: numpy).
MAX_TIME_LIMIT = 1000.0
#: The defaults of --max-obstacles and --max-worlds (pcavoid.sim.world; not imported: numpy).
MAX_OBSTACLES = 200_000
MAX_WORLDS = 10_000
#: The largest --seed: every seed of a study (the first + trials - 1) fits runs.parquet's int64.
MAX_SEED = 2**63 - 1000


def _time_limit(_ctx: click.Context, _param: click.Parameter, value: float) -> float:
    if not 0 < value <= MAX_TIME_LIMIT:  # NaN too
        raise click.BadParameter(
            f"{value:g}: a run lasts more than 0 and at most {MAX_TIME_LIMIT:g} s of simulated time"
            f" ({MAX_TIME_LIMIT / 0.1:,.0f} control periods); a run that has not arrived by then is a timeout"
        )
    return value


@command
@click.argument("worlds", nargs=-1, required=True)
@handle_errors
@grid_options
@choice_option(
    "--sensor",
    choices=["laser", "sonar"],
    help="BARN's laser (720 beams over 270 deg, 0.1-30 m) or a ring of sonars (0.2-5 m).",
)
@count_option("--beams", default=720, maximum=100_000, help="Laser beams.")
@count_option("--sonars", default=16, maximum=360, help="Sonars in the ring.")
@click.option(
    "--cone",
    type=click.FloatRange(0.0, 180.0, min_open=True, max_open=True),
    default=30.0,
    show_default=True,
    help="A sonar's cone, deg.",
)
@click.option(
    "--noise",
    "sigma",
    type=click.FloatRange(min=0.0),
    default=0.0,
    show_default=True,
    help="Gaussian range noise (standard deviation), m.",
)
@_rate("dropout")
@choice_option(
    "--dropout-as",
    choices=["nan", "no-return"],
    help="What a dropped reading reads: NaN, or no return (+inf).",
)
@_rate("specular")
@_rate("crosstalk")
@count_option("--trials", default=3, maximum=1000, help="Seeds per world.")
@count_option("--seed", default=0, minimum=0, maximum=MAX_SEED, help="The first seed.")
@execution_options
@robot_options
@click.option(
    "--time-limit",
    type=float,
    default=100.0,
    show_default=True,
    callback=_time_limit,
    help=f"A run that has not arrived by then is a timeout, s (at most {MAX_TIME_LIMIT:g}).",
)
@count_option(
    "--max-obstacles",
    default=MAX_OBSTACLES,
    help="The most obstacles a world may have: cylinders, or the wall segments a map's cells make."
    " Each step costs more with the obstacles within the sensor's range.",
)
@count_option(
    "--max-worlds",
    default=MAX_WORLDS,
    help="The most worlds a study may have (a worlds file may hold).",
)
@click.option("--start", "start_pose", default=None, help="Start x,y,yaw (m, m, rad) for a map world.")
@click.option("--goal", "goal_point", default=None, help="Goal x,y (m) for a map world.")
@route_options
@choice_option(
    "--keep-logs",
    choices=["none", "failed", "all"],
    default="failed",
    help="Which runs keep an MCAP log in OUTPUT: up to 10 failed ones and one success per configuration, "
    "all, or none.",
)
@results_folder_option
@format_option
@debug_option
def simulate(
    worlds: tuple[str, ...],
    grid: GridOptions,
    max_configs: int,
    sensor: str,
    beams: int,
    sonars: int,
    cone: float,
    sigma: float,
    dropout: float,
    dropout_as: str,
    specular: float,
    crosstalk: float,
    trials: int,
    seed: int,
    execution: Execution,
    resume: bool,
    robot: RobotOptions,
    time_limit: float,
    max_obstacles: int,
    max_worlds: int,
    start_pose: str | None,
    goal_point: str | None,
    routes: RouteArgs,
    keep_logs: str,
    output: Path,
    fmt: str,
) -> None:
    """Drive the avoider through WORLDS and count successes, collisions and timeouts.

    WORLDS are worlds files in BARN's form (worlds.json, worlds.json:1-20, worlds.json:3,7,9),
    `barn` or `barn:1-20` (the BARN set shipped with pcavoid), or ROS map_server maps
    (map.yaml, with --start and --goal). With --routes TRACK, a map's worlds are the routes the
    robot drove: start and goal pairs along TRACK, each a world (route-NNN). A log as WORLDS
    (an MCAP file, a ROS 1 bag, a ROS 2 bag folder) is its own routes, in the map built from
    it as `pcavoid map` builds it (unknown cells are walls). Every world x
    configuration x seed is one run; the configurations are every combination of --kernel,
    --alpha, --beta and --sector-width.
    Writes runs.csv, runs.jsonl, a summary with 95 % intervals, plots and index.html to OUTPUT.
    """
    from pcavoid.api import simulate as run_study
    from pcavoid.io.worlds import parse_pose
    from pcavoid.outputs.files import WORK_FOLDER
    from pcavoid.reports.terminal import render_simulation
    from pcavoid.runs.store import TaskStore
    from pcavoid.sim.loop import SimSettings
    from pcavoid.sim.sensors import Dropout, Laser, Noise, SonarRing
    from pcavoid.studies.simulate import SimPlan, plan_fingerprint
    from pcavoid.studies.study import load_study_worlds

    start = parse_pose(start_pose, 3, name="--start") if start_pose is not None else None
    goal = parse_pose(goal_point, 2, name="--goal") if goal_point is not None else None
    footprint = robot.robot().footprint
    given = start is not None or goal is not None
    chosen = route_study(worlds, routes, footprint, max_obstacles=max_obstacles, pose_given=given)
    if chosen is not None:
        loaded = chosen.worlds
        click.echo(f"{worlds[0]}: {chosen.choice.describe()}", err=True)
    else:
        loaded = load_study_worlds(
            list(worlds),
            start=(start[0], start[1], start[2]) if start else None,
            goal=(goal[0], goal[1]) if goal else None,
            max_obstacles=max_obstacles,
            max_worlds=max_worlds,
        )
    execution = useful_execution(execution, len(loaded), "worlds")
    noise = Noise(
        sigma=sigma, dropout=dropout, dropout_as=Dropout(dropout_as), specular=specular, crosstalk=crosstalk
    )
    sim = SimSettings(
        sensor=Laser(beams=beams) if sensor == "laser" else SonarRing(count=sonars, cone_deg=cone),
        noise=noise,
        robot=robot.robot(),
        controller=robot.controller(),
        time_limit=time_limit,
    )
    plan = SimPlan.from_options(grid, sim, trials=trials, seed=seed, max_configs=max_configs)
    n_runs = len(loaded) * len(plan.run.configs) * trials
    click.echo(
        f"simulating {len(loaded)} world(s) x {len(plan.run.configs)} configuration(s) x {trials} seed(s)"
        f" = {n_runs} runs; alignment {plan.run.settings.eq1_alignment(goal=True).value}, about the goal",
        err=True,
    )
    fingerprint = plan_fingerprint(plan, loaded)
    store = TaskStore(output / WORK_FOLDER, fingerprint, resume=resume, what="study", lock=True)
    with (
        store.until_done(),  # one run at a time in OUTPUT; the store goes once the outputs are written
        tasks_progress(len(loaded), "worlds", store) as progress,
    ):
        study = run_study(
            loaded,
            plan=plan,
            execution=execution,
            store=store,
            progress=progress,
            output=output,
            keep_logs=keep_logs,
            fmt=fmt,
            warn=False,
        )
    click.echo(render_simulation(study.summary))
    click.echo(
        f"wrote {len(study.files)} files and {len(study.logs)} run logs to {output};"
        f" open {output / 'index.html'}",
        err=True,
    )
    if study.untold:
        say("note", f"{study.untold} more failed runs have no log (--keep-logs all keeps every run's)")
    warnings = WarningLines(None)  # 20 lines, then a count
    for world, why in study.failed:
        warnings.say(f"world {world} was not simulated: {why}")
    warnings.close()
    if study.lost:
        sys.exit(EXIT_LOST)
