"""Hostile worlds for ``pcavoid simulate``: large maps and worlds files, costly small ones, absurd
options. docs/bad-inputs.md ("Hostile worlds") has the same table.

Each case writes its file in ``tmp_path`` (``tests/hostile_worlds.py``: streamed, up to 200 MB,
removed afterwards) and runs the installed ``pcavoid`` in a fresh process under a 6 GiB address
space limit (``tests/hostile.py``), checking the exit code, the one ``Error:`` line (it names the
file, the limit and the option that raises it), no traceback, the CPU time (30 s) and the
process's peak memory (``wait4``).
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

from pcavoid.errors import ConfigError
from pcavoid.sim.loop import MAX_STEPS, MAX_TIME_LIMIT, SimSettings
from pcavoid.sim.world import MAX_OBSTACLES, MAX_WORLD_INDEX, MAX_WORLDS, World
from tests.hostile import PEAK_BUDGET_MB, Run, run_cli
from tests.hostile_worlds import (
    big_worlds_file,
    dots_map,
    index_worlds_file,
    many_worlds_file,
    plain_map,
    pocket_map,
)

LINUX = sys.platform.startswith("linux")
#: Every case: within 30 s (the issue's bound), refused or done.
SECONDS = 30.0
MB = 1_000_000


def _error_line(run: Run) -> str:
    """The one ``Error:`` line of a refused run (and nothing that looks like a traceback)."""
    assert "Traceback" not in run.stderr, run.stderr[-2000:]
    errors = [line for line in run.stderr.splitlines() if line.startswith("Error:")]
    assert len(errors) == 1, run.stderr[-2000:]
    assert len(errors[0]) <= 1000
    return errors[0]


def _within_budget(run: Run) -> None:
    """The bound on the process's CPU time, which a busy machine does not stretch (its wall time
    did: 49-83 s for a 16 s case with four other test runs on the two cores); the wall clock
    only against a hang. bench/bench_hostile_worlds.py measures the wall time on a quiet machine."""
    assert run.cpu_seconds < SECONDS, (run.cpu_seconds, run.seconds)
    assert run.seconds < 4 * SECONDS, run.seconds
    if LINUX:
        assert run.peak_mb < PEAK_BUDGET_MB, run.peak_mb


@dataclass(frozen=True)
class Refusal:
    """A world spec built by ``make`` in a folder, refused with ``code`` and these words."""

    make: Callable[[Path], Path]
    args: tuple[str, ...]
    code: int
    words: tuple[str, ...]


REFUSED = {
    # 10^4 x 10^4 cells, 100 MB, within the cell limit: 25 million dots, 10^8 wall segments
    # (it was 10.8 GB, then out of memory)
    "dots_map_10k": Refusal(
        lambda d: dots_map(d, 10_000),
        ("--start", "0.02,0.02,0", "--goal", "5,5"),
        1,
        (
            "dots.yaml: its occupied cells make 100,000,000 wall segments, more than the 200,000"
            " obstacles a world may have (--max-obstacles raises the limit)",
        ),
    ),
    # the 4000 x 4000 map of isolated dots (16 MB): a run was killed at 300 s
    "dots_map_4k": Refusal(
        lambda d: dots_map(d, 4000),
        ("--start", "0.02,0.02,0", "--goal", "5,5"),
        1,
        ("its occupied cells make 16,000,000 wall segments", "(--max-obstacles raises the limit)"),
    ),
    # a 200 MB worlds file (256 MiB were allowed): it was 4.1 GB
    "worlds_200mb": Refusal(
        lambda d: big_worlds_file(d, 200 * MB),
        (),
        1,
        (
            "big.json: larger than 16 MiB, too large for a worlds file (split it into several:"
            " each is one of WORLDS)",
        ),
    ),
    # just under 16 MiB, 200,000 worlds of nothing: 394 s and 4 GB before --max-worlds
    "worlds_many": Refusal(
        lambda d: many_worlds_file(d, (16 << 20) - 100),
        (),
        1,
        ("many.json: 2", "worlds, more than the 10,000 a study may have (--max-worlds raises the limit)"),
    ),
    # it was an OverflowError in the Parquet writer, after the whole study
    "world_index_1e30": Refusal(
        lambda d: index_worlds_file(d, 10**30),
        (),
        1,
        (
            "index.json: world 'huge': 'index' must be a whole number from 0 to 2,147,483,647,"
            " got 1000000000000000000000000000000",
        ),
    ),
}


@pytest.mark.parametrize("name", list(REFUSED))
def test_hostile_worlds_are_refused_before_the_work(tmp_path: Path, name: str) -> None:
    case = REFUSED[name]
    spec = case.make(tmp_path)
    try:
        out = tmp_path / "study"
        run = run_cli(["simulate", str(spec), *case.args, "-o", str(out)], tmp_path, timeout=120)
    finally:
        for big in tmp_path.glob("*.pgm"):
            big.unlink()
        if spec.suffix == ".json":
            spec.unlink()
    assert run.code == case.code, run.stderr[-2000:]
    line = _error_line(run)
    assert all(w in line for w in case.words), line
    assert not out.exists()
    _within_budget(run)


def test_a_map_index_too_large_for_its_column_is_refused(tmp_path: Path) -> None:
    (tmp_path / "world_99999999999.yaml").write_text("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n")
    (tmp_path / "m.pgm").write_bytes(b"P5\n2 2\n255\n" + bytes([254] * 4))
    run = run_cli(
        ["simulate", "world_99999999999.yaml", "--start", "0.1,0.1,0", "--goal", "1,1", "-o", "o"], tmp_path
    )
    assert run.code == 2
    assert "the world index 99999999999 (the number the name ends with) is above 2,147,483,647" in (
        _error_line(run)
    )


def test_a_plain_120_mb_map_is_read_in_bounded_memory(tmp_path: Path) -> None:
    """A P2 map of 120 MB (5,477 x 5,477 cells): it was 2.3 GB, as a list of 30 million values."""
    spec = plain_map(tmp_path, 120 * MB)
    try:
        run = run_cli(
            [
                "simulate",
                str(spec),
                "--start",
                "10,10,0",
                "--goal",
                "12,10",
                "--kernel",
                "gaussian",
                "--trials",
                "1",
                "--time-limit",
                "5",
                "--keep-logs",
                "none",
                "-o",
                str(tmp_path / "study"),
            ],
            tmp_path,
            timeout=120,
        )
    finally:
        (tmp_path / "plain.pgm").unlink()
    assert run.code == 0, run.stderr[-2000:]
    assert "Traceback" not in run.stderr
    assert "success" in (tmp_path / "study" / "runs.csv").read_text()
    _within_budget(run)


@pytest.mark.parametrize("sensor", ["laser", "sonar"])
def test_a_stuck_robot_among_many_obstacles_runs_within_the_budget(tmp_path: Path, sensor: str) -> None:
    """144,560 obstacles (40,000 random dots on a 60 m x 60 m map), a closed 3 m room: every run
    turns for the whole 100 s (1,000 steps) with them all around; each step casts only those
    within the sensor's range, nearest first (testing all of them took 220 s, same results)."""
    spec = pocket_map(tmp_path)
    run = run_cli(
        [
            "simulate",
            str(spec),
            "--start",
            "5,5,0",
            "--goal",
            "20,20",
            "--reduction",
            "corridor",
            "--sensor",
            sensor,
            "--keep-logs",
            "none",
            "-o",
            str(tmp_path / "study"),
        ],
        tmp_path,
        timeout=120,
    )
    assert run.code == 0, run.stderr[-2000:]
    rows = (tmp_path / "study" / "runs.csv").read_text().splitlines()[1:]
    assert len(rows) == 6 and all(",timeout,100," in r for r in rows)
    _within_budget(run)


@pytest.mark.parametrize(
    ("value", "shown"), [("1e12", "1e+12"), ("inf", "inf"), ("nan", "nan"), ("0", "0"), ("1000.5", "1000.5")]
)
def test_a_time_limit_beyond_the_cap_is_a_usage_error(tmp_path: Path, value: str, shown: str) -> None:
    out = tmp_path / "study"
    run = run_cli(["simulate", "barn:1", "--time-limit", value, "-o", str(out)], tmp_path)
    assert run.code == 2
    assert _error_line(run) == (
        f"Error: Invalid value for '--time-limit': {shown}: a run lasts more than 0 and at most 1000 s"
        " of simulated time (10,000 control periods); a run that has not arrived by then is a timeout"
    )
    assert not out.exists()
    assert run.seconds < 10


def test_a_seed_beyond_int64_is_a_usage_error(tmp_path: Path) -> None:
    run = run_cli(["simulate", "barn:1", "--seed", str(10**20), "-o", str(tmp_path / "s")], tmp_path)
    assert run.code == 2
    assert "Invalid value for '--seed'" in _error_line(run)


def test_the_limits_are_the_librarys() -> None:
    from pcavoid_cli import simulate_cmd

    assert simulate_cmd.MAX_TIME_LIMIT == MAX_TIME_LIMIT
    assert simulate_cmd.MAX_OBSTACLES == MAX_OBSTACLES
    assert simulate_cmd.MAX_WORLDS == MAX_WORLDS
    assert round(MAX_TIME_LIMIT / 0.1) == MAX_STEPS
    assert simulate_cmd.MAX_SEED + 1000 <= 2**63


def test_the_library_caps_simulated_time_and_world_indices() -> None:
    assert SimSettings(time_limit=MAX_TIME_LIMIT).time_limit == MAX_TIME_LIMIT
    for bad in (1e12, float("inf"), float("nan"), 0.0):
        with pytest.raises(ConfigError, match="time limit"):
            SimSettings(time_limit=bad)
    from pcavoid.core.robot import Controller

    with pytest.raises(ConfigError, match="more than 10,000 control periods"):
        SimSettings(time_limit=100.0, controller=Controller(period=0.001))
    from pcavoid.sim.obstacles import Obstacles

    World("w", MAX_WORLD_INDEX, Obstacles(), (0.0, 0.0, 0.0), (5.0, 0.0))
    for bad_index in (MAX_WORLD_INDEX + 1, -1, 10**30):
        with pytest.raises(ConfigError, match="the index must be from 0 to 2,147,483,647"):
            World("w", bad_index, Obstacles(), (0.0, 0.0, 0.0), (5.0, 0.0))


def test_many_worlds_together_are_bounded(tmp_path: Path) -> None:
    """The limits count a study's worlds together: the same map given 11 times is refused as
    soon as it passes 10 x --max-obstacles, before the work."""
    occ_rows = ["0 " * 40] + [("0 " + "254 " * 38 + "0 ") for _ in range(38)] + ["0 " * 40]
    (tmp_path / "m.pgm").write_text("P2\n40 40\n255\n" + "\n".join(occ_rows) + "\n")
    (tmp_path / "room.yaml").write_text("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n")
    args = ["simulate", *["room.yaml"] * 11, "--start", "2,2,0", "--goal", "3,2", "--max-obstacles", "8"]
    run = run_cli([*args, "-o", "o"], tmp_path)
    assert run.code == 2
    assert _error_line(run) == (
        "Error: the WORLDS hold 88 obstacles in all, more than the 80 a study may have"
        " (10 x --max-obstacles): simulate them in several studies"
    )
    run = run_cli([*args[:4], *args[12:], "--max-worlds", "2", "-o", "o"], tmp_path)
    assert run.code == 2
    assert _error_line(run) == (
        "Error: the WORLDS make 3 worlds, more than the 2 a study may have (--max-worlds raises the limit)"
    )
