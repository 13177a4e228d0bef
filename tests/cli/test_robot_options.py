"""The robot is the user's (issue 22): ``--body`` is the self-filter, ``--footprint`` and the
limits are the robot that ``sweep`` and ``simulate`` share, defined once."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import click
import pytest
from click.testing import CliRunner
from pcavoid_cli.main import main
from pcavoid_cli.robot_options import robot_from_values

import pcavoid.api
import pcavoid.studies.study
from pcavoid.core.fused import Body
from pcavoid.core.robot import Controller, Footprint, Robot
from pcavoid.errors import ConfigError
from pcavoid.frames.spec import GridOptions, RobotOptions
from pcavoid.jobs.grid_file import load_grid
from tests.conftest import SAMPLES

ROBOT = ("footprint", "v_max", "w_max", "k_w", "d_stop", "d_slow")
AMR = SAMPLES / "amr.mcap"
CORRIDOR = SAMPLES / "corridor.mcap"
WORLDS = SAMPLES / "worlds.json"


def invoke(*args: str | Path) -> Any:
    return CliRunner().invoke(main, [str(a) for a in args])


def rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _params(command: str) -> dict[str, click.Parameter]:
    return {p.name: p for p in main.commands[command].params if p.name in ROBOT}


def test_sweep_and_simulate_share_the_robot_options_and_their_defaults_are_the_jackal() -> None:
    sweep, simulate = _params("sweep"), _params("simulate")
    assert set(sweep) == set(simulate) == set(ROBOT)
    for name in ROBOT:
        a, b = sweep[name], simulate[name]
        assert (a.opts, a.default, a.help, a.callback is not None) == (b.opts, b.default, b.help, True), name
    helps = []
    for command in ("sweep", "simulate"):
        out = invoke(command, "--help").stdout
        start, end = out.index("  --footprint"), out.index("  --d-slow")
        helps.append(out[start : out.index("\n  -", end + 1)])
    assert helps[0] == helps[1] and "[default: 0.42x0.33]" in helps[0]
    # every default, as if typed, is the library's robot and controller (BARN's Jackal, section 7)
    ctx = main.commands["simulate"].make_context("simulate", [str(WORLDS), "-o", "out"])
    every = robot_from_values(dict(ctx.params), given=set(ROBOT))
    assert every.robot() == Robot() and every.controller() == Controller()
    assert every.robot().footprint == Footprint(length=0.42, width=0.33)
    assert RobotOptions().robot() == Robot()  # nothing given: the same
    # replay and report have no robot: --footprint is not in their help
    for command in ("replay", "report"):
        out = invoke(command, "--help").stdout
        listed = [line.split()[0] for line in out.splitlines() if line.startswith("  --")]
        assert "--body" in listed and "--footprint" not in listed and "--v-max" not in listed


def test_body_drops_the_robots_own_returns_and_fuses(tmp_path: Path) -> None:
    result = invoke("replay", AMR, "--body", "0.7x0.5", "-o", tmp_path / "body.csv")
    assert result.exit_code == 0, result.stderr
    assert "18900 readings inside the robot's --body or below --min-range (dropped)" in result.stderr
    assert "readings: 144079 in the field of view" in result.stdout  # 153498 with the chassis
    body = rows(tmp_path / "body.csv")
    assert {r["topic"] for r in body} == {"fused"}  # --body implies --fuse
    result = invoke("replay", AMR, "--fuse", "-o", tmp_path / "fused.csv")
    assert result.exit_code == 0 and "--body" not in result.stderr
    assert "readings: 153498 in the field of view" in result.stdout
    # a layout's body is --body's default; its old spelling, footprint:, is read the same
    mounts = "sensors:\n  laser_front_left: {yaw_deg: 45, x: 0.3, y: 0.2}\n"  # as the log's TF has it
    for key in ("body", "footprint"):
        layout = tmp_path / f"{key}.yaml"
        layout.write_text(f"{key}: {{length: 0.7, width: 0.5}}\n{mounts}")
        out = tmp_path / f"layout-{key}.csv"
        result = invoke("replay", AMR, "--layout", layout, "-o", out)
        assert result.exit_code == 0 and "18900 readings inside the robot's --body" in result.stderr, key
        assert rows(out) == body, key
    # with the corridor reduction the chassis closes corridors: the decisions change
    args = ["--reduction", "corridor", "--kernel", "greedy"]
    result = invoke("replay", AMR, "--fuse", *args, "-o", tmp_path / "chassis.csv")
    assert result.exit_code == 0, result.stderr
    result = invoke("replay", AMR, "--body", "0.45", *args, "-o", tmp_path / "round.csv")  # a radius
    assert result.exit_code == 0 and "inside the robot's --body" in result.stderr
    assert rows(tmp_path / "chassis.csv") != rows(tmp_path / "round.csv")


@pytest.mark.parametrize("command", ["replay", "report"])
def test_replay_and_report_refuse_footprint_pointing_at_body(tmp_path: Path, command: str) -> None:
    out = tmp_path / ("out.csv" if command == "replay" else "rep")
    result = invoke(command, AMR, "--footprint", "0.7x0.5", "-o", out)
    assert result.exit_code == 2, result.stderr
    [error] = [line for line in result.stderr.splitlines() if line.startswith("Error: ")]
    assert "'--footprint'" in error and f"{command} has no robot model" in error
    assert "use --body LENGTHxWIDTH|RADIUS" in error
    assert not out.exists()


def _captured_plans(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    plans: list[Any] = []
    real = pcavoid.api.sweep

    def spy(*args: Any, **kwargs: Any) -> Any:
        plans.append(kwargs["plan"])
        return real(*args, **kwargs)

    monkeypatch.setattr(pcavoid.api, "sweep", spy)
    return plans


def test_footprint_on_sweep_is_the_robot_not_a_filter(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    plans = _captured_plans(monkeypatch)
    base: list[str | Path] = [CORRIDOR, "--kernel", "greedy", "--kernel", "box:radius=2"]
    figures = {}
    for name, args in [
        ("default", []),
        ("wide", ["--footprint", "0.7x0.5", "--v-max", "1.5", "--w-max", "2", "--k-w", "3", "--d-slow", "1"]),
        ("width", ["--robot-width", "0.5"]),
    ]:
        result = invoke("sweep", *base, *args, "-o", tmp_path / name)
        assert result.exit_code == 0, result.stderr
        table = rows(tmp_path / name / "results.csv")
        assert {r["topic"] for r in table} == {"/scan"}  # not fused: the scan topic itself
        figures[name] = [(r["clearance_mean"], r["clearance_p5"], r["regret_mean"]) for r in table]
    default, wide, width = plans
    assert default.options.robot == Robot() and default.options.controller == Controller()
    assert default.options.corridor_width == pytest.approx(0.33) and not default.source.fused
    assert wide.options.robot == Robot(footprint=Footprint(length=0.7, width=0.5), v_max=1.5, w_max=2.0)
    assert wide.options.controller == Controller(k_w=3.0, d_slow=1.0)
    assert wide.options.corridor_width == pytest.approx(0.5) and not wide.source.fused
    assert width.options.robot == Robot() and width.options.corridor_width == pytest.approx(0.5)
    # the corridor of the clearance metrics follows the outline: as --robot-width 0.5 does
    assert figures["wide"] == figures["width"] != figures["default"]


def test_the_robot_is_a_grid_files_keys_and_the_command_line_overrides_them(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    grid = tmp_path / "grid.yaml"
    grid.write_text("kernels: [greedy]\nfootprint: 0.6x0.4\nv_max: 1.2\nw_max: 1\nk_w: 1.5\nd_stop: 0.5\n")
    loaded = load_grid(grid)
    assert loaded.robot == RobotOptions(
        footprint=Footprint(length=0.6, width=0.4), v_max=1.2, w_max=1.0, k_w=1.5, d_stop=0.5
    )
    for text, footprint in [
        ("footprint: {length: 0.6, width: 0.4}\n", Footprint(length=0.6, width=0.4)),
        ("footprint: {radius: 0.3}\n", Footprint(radius=0.3)),
        ("footprint: 0.3\n", Footprint(radius=0.3)),
    ]:
        grid.write_text(text)
        got = load_grid(grid).robot
        assert got is not None and got.footprint == footprint, text
    assert load_grid(_write(tmp_path, "alpha: 1\n")).robot is None
    # key by key: the command line's --v-max over the file's, the file's footprint kept
    cli = GridOptions(robot=RobotOptions(v_max=0.8))
    merged = cli.over(load_grid(_write(tmp_path, "footprint: 0.6x0.4\nv_max: 1.2\n")))
    assert merged.robot == RobotOptions(footprint=Footprint(length=0.6, width=0.4), v_max=0.8)
    plans = _captured_plans(monkeypatch)
    path = _write(tmp_path, "kernels: [greedy]\nfootprint: 0.6x0.4\nv_max: 1.2\n")
    result = invoke("sweep", CORRIDOR, "--grid", path, "--v-max", "0.8", "-o", tmp_path / "s")
    assert result.exit_code == 0, result.stderr
    [plan] = plans
    assert plan.options.robot == Robot(footprint=Footprint(length=0.6, width=0.4), v_max=0.8)
    assert plan.options.corridor_width == pytest.approx(0.4)


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "g.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("footprint: wide\n", "g.yaml: footprint 'wide': expected LENGTHxWIDTH or a radius"),
        ("footprint: {length: 0.4}\n", "g.yaml: footprint: expected {length: L, width: W} or {radius: R}"),
        ("footprint: {radius: 0}\n", "g.yaml: footprint.radius: expected a positive number"),
        ("footprint: 0.0x1\n", "g.yaml: footprint '0.0x1'"),
        ("v_max: 0\n", "g.yaml: v_max: must be a positive number and at most 50"),
        ("w_max: 60\n", "g.yaml: w_max: must be a positive number and at most 50"),
        ("k_w: .inf\n", "g.yaml: k_w: expected a finite number"),
        ("d_stop: -1\n", "g.yaml: d_stop: must be >= 0"),
        ("d_slow: 0\n", "g.yaml: d_slow: must be a positive number"),
        ("v_max: fast\n", "g.yaml: v_max: expected a number"),
    ],
)
def test_bad_robot_keys_in_a_grid_file_are_refused_naming_the_key(
    tmp_path: Path, text: str, message: str
) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_grid(path)
    assert message in str(err.value)
    result = invoke("sweep", CORRIDOR, "--grid", path, "-o", tmp_path / "s")
    assert result.exit_code == 2
    [error] = [line for line in result.stderr.splitlines() if line.startswith("Error: ")]
    assert message in error and not (tmp_path / "s").exists()


BAD = [
    (["--footprint", "wide"], "'--footprint': 'wide': expected LENGTHxWIDTH or a radius"),
    (["--footprint", "0x0.3"], "'--footprint': '0x0.3'"),
    (["--footprint", "-1"], "'--footprint': '-1'"),
    (["--footprint", "nan"], "'--footprint': 'nan'"),
    (["--footprint", "1x2x3"], "'--footprint': '1x2x3'"),
    (["--v-max", "0"], "'--v-max': 0: expected a number of m/s > 0, at most 50"),
    (["--v-max", "nan"], "'--v-max': nan"),
    (["--w-max", "51"], "'--w-max': 51: expected a number of rad/s > 0, at most 50"),
    (["--k-w", "inf"], "'--k-w': inf"),
    (["--d-stop", "-0.1"], "'--d-stop': -0.1: expected a number of m >= 0"),
    (["--d-slow", "0"], "'--d-slow': 0"),
    (["--v-max", "fast"], "'--v-max': 'fast' is not a valid float"),
]


@pytest.mark.parametrize("command", ["sweep", "simulate"])
@pytest.mark.parametrize(("args", "message"), BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_robot_values_are_one_line_usage_errors(
    tmp_path: Path, command: str, args: list[str], message: str
) -> None:
    target = CORRIDOR if command == "sweep" else WORLDS
    result = invoke(command, target, *args, "-o", tmp_path / "out")
    assert result.exit_code == 2, result.stderr
    [error] = [line for line in result.stderr.splitlines() if line.startswith("Error: ")]
    assert message in error, error
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--body", "wide"], "Invalid value for '--body': 'wide': expected LENGTHxWIDTH or a radius"),
        (["--body", "0.7x0"], "Invalid value for '--body': '0.7x0'"),
        (["--body", "inf"], "Invalid value for '--body': 'inf'"),
    ],
)
def test_bad_body_values_are_one_line_usage_errors(tmp_path: Path, args: list[str], message: str) -> None:
    for command in ("replay", "sweep"):
        result = invoke(command, AMR, *args, "-o", tmp_path / "out")
        assert result.exit_code == 2, result.stderr
        [error] = [line for line in result.stderr.splitlines() if line.startswith("Error: ")]
        assert message in error and not (tmp_path / "out").exists()


class _StopError(Exception):
    pass


def test_simulate_drives_the_robot_of_the_options_and_its_corridor_is_as_wide(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    plans: list[Any] = []

    def capture(_worlds: Any, plan: Any, **_kwargs: Any) -> Any:
        plans.append(plan)
        raise _StopError

    monkeypatch.setattr(pcavoid.studies.study, "run_simulation", capture)
    base: list[str | Path] = [WORLDS, "--kernel", "greedy", "--reduction", "corridor", "--trials", "1"]
    for args in (
        [],
        [
            "--footprint",
            "0.3",
            "--v-max",
            "1",
            "--w-max",
            "2",
            "--k-w",
            "1",
            "--d-stop",
            "0",
            "--d-slow",
            "3",
        ],
        ["--footprint", "0.3", "--robot-width", "0.45"],
    ):
        result = invoke("simulate", *base, *args, "-o", tmp_path / "sim")
        assert isinstance(result.exception, _StopError), result.stderr
    default, round_, width = plans
    assert default.sim.robot == Robot() and default.sim.controller == Controller()
    assert default.run.settings.binning.corridor_width == pytest.approx(0.33)
    assert round_.sim.robot == Robot(footprint=Footprint(radius=0.3), v_max=1.0, w_max=2.0)
    assert round_.sim.controller == Controller(k_w=1.0, d_stop=0.0, d_slow=3.0)
    assert round_.run.settings.binning.corridor_width == pytest.approx(0.6)  # the circle's diameter
    assert width.run.settings.binning.corridor_width == pytest.approx(0.45)  # --robot-width wins


def test_the_python_api_sweeps_with_a_robot(tmp_path: Path) -> None:
    wide = Robot(footprint=Footprint(length=0.7, width=0.5), v_max=1.0)
    outcome = pcavoid.sweep([CORRIDOR], kernels=["greedy"], robot=wide, controller=Controller(k_w=3.0))
    plain = pcavoid.sweep([CORRIDOR], kernels=["greedy"], grid=GridOptions(robot_width=0.5))
    default = pcavoid.sweep([CORRIDOR], kernels=["greedy"])
    values = [o.total.values(0)["clearance_mean"] for o in (outcome, plain, default)]
    assert outcome.plan.options.robot == wide and outcome.plan.options.controller == Controller(k_w=3.0)
    assert values[0] == values[1] != values[2]
    with pytest.raises(ConfigError, match="either a plan or the grid's keywords"):
        pcavoid.sweep([CORRIDOR], plan=outcome.plan, robot=wide)


def test_a_body_is_not_a_footprint() -> None:
    """Two classes, two names: the self-filter's body and the robot's outline."""
    assert Body.__name__ == "Body" and Footprint.__name__ == "Footprint"
    assert not hasattr(pcavoid.core.fused, "Footprint")
    assert Body.parse("0.7x0.5") == Body(length=0.7, width=0.5)
    assert Footprint.parse({"radius": 0.2}) == Footprint(radius=0.2)
    with pytest.raises(ConfigError, match=r"--body '0\.7x'"):
        Body.parse("0.7x")
