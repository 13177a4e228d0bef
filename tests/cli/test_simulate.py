"""``pcavoid simulate`` as a user runs it: worlds, outputs, logs, jobs, and bad input."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import SAMPLES
from tests.hostile import run_cli

WORLDS = str(SAMPLES / "worlds.json")
FAST = ["--trials", "2", "--time-limit", "6"]


def _runs(folder: Path) -> list[dict[str, str]]:
    with (folder / "runs.csv").open(newline="") as f:
        return list(csv.DictReader(f))


def test_a_study_writes_runs_summary_plots_page_and_logs(tmp_path: Path) -> None:
    out = tmp_path / "study"
    run = run_cli(
        ["simulate", WORLDS + ":1-2", "--kernel", "greedy", "--kernel", "erosion", *FAST, "-o", str(out)],
        tmp_path,
    )
    assert run.code == 0, run.stderr
    rows = _runs(out)
    assert len(rows) == 2 * 2 * 2  # worlds x configurations x seeds
    assert {r["world"] for r in rows} == {"generated_1", "generated_2"}
    assert {r["outcome"] for r in rows} <= {"success", "collision", "timeout"}
    jsonl = [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines()]
    assert [j["seed"] for j in jsonl] == [int(r["seed"]) for r in rows]
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["configurations"]) == 2
    manifest = json.loads((out / "pcavoid-simulate.json").read_text())
    assert manifest["complete"] is True
    on_disk = {p.name for p in out.iterdir()} - {"pcavoid-simulate.json"}
    assert set(manifest["files"]) == on_disk
    logs = sorted(p.name for p in out.glob("run_*.mcap"))
    assert logs, "failed runs and a success per configuration keep their logs"
    page = (out / "index.html").read_text()
    assert all(name in page for name in logs)
    assert "configuration" in run.stdout and "success" in run.stdout


def test_jobs_do_not_change_the_results(tmp_path: Path) -> None:
    common = ["simulate", WORLDS, "--kernel", "gaussian", "--kernel", "median", *FAST, "--keep-logs", "none"]
    one = run_cli([*common, "-o", str(tmp_path / "one")], tmp_path)
    two = run_cli([*common, "--jobs", "2", "-o", str(tmp_path / "two")], tmp_path)
    assert one.code == 0 and two.code == 0, one.stderr + two.stderr
    assert _runs(tmp_path / "one") == _runs(tmp_path / "two")
    assert not list((tmp_path / "one").glob("*.mcap"))


def test_a_kept_log_replays_to_the_decisions_the_run_made(tmp_path: Path) -> None:
    out = tmp_path / "study"
    run = run_cli(["simulate", WORLDS + ":2", "--kernel", "box", "--trials", "1", "-o", str(out)], tmp_path)
    assert run.code == 0, run.stderr
    [log] = out.glob("run_*.mcap")
    replayed = tmp_path / "d.csv"
    again = run_cli(
        ["replay", str(log), "--kernel", "box", "--goal-topic", "/goal_pose", "-o", str(replayed)], tmp_path
    )
    assert again.code == 0, again.stderr
    with replayed.open(newline="") as f:
        sectors = [int(r["sector"]) for r in csv.DictReader(f)]
    from mcap.reader import make_reader

    with log.open("rb") as f:
        made = [
            json.loads(m.data)["sector"] for _s, _c, m in make_reader(f).iter_messages(["/pcavoid/decision"])
        ]
    assert sectors == made and len(made) > 5


def _map(tmp: Path) -> Path:
    """A 6 m x 4 m room (0.1 m cells) with a wall across it, a gap on one side."""
    grid = np.full((40, 60), 254, dtype=np.uint8)  # free
    grid[[0, -1], :] = 0
    grid[:, [0, -1]] = 0
    grid[0:28, 30] = 0  # the wall, from the top row down; the gap near y = 0.1-1.1 m
    header = b"P5\n60 40\n255\n"
    (tmp / "room.pgm").write_bytes(header + grid.tobytes())
    (tmp / "room.yaml").write_text(
        "image: room.pgm\nresolution: 0.1\norigin: [0.0, 0.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\n"
        "free_thresh: 0.196\n"
    )
    return tmp / "room.yaml"


def test_a_map_world_needs_a_start_and_a_goal(tmp_path: Path) -> None:
    room = str(_map(tmp_path))
    out = tmp_path / "study"
    refused = run_cli(["simulate", room, "--kernel", "gaussian", "-o", str(out)], tmp_path)
    assert refused.code == 2
    assert "--start" in refused.stderr and not out.exists()
    run = run_cli(
        [
            "simulate",
            room,
            "--start",
            "1,2,0",
            "--goal",
            "5,2",
            "--kernel",
            "gaussian",
            *FAST,
            "-o",
            str(out),
        ],
        tmp_path,
    )
    assert run.code == 0, run.stderr
    rows = _runs(out)
    assert [r["world"] for r in rows] == ["room", "room"]


@pytest.mark.parametrize(
    ("spec", "code", "words"),
    [
        ("missing.json", 1, ["missing.json"]),
        (WORLDS + ":9", 2, ["9"]),
        (WORLDS + ":3-1", 2, ["3-1"]),
    ],
)
def test_bad_worlds_get_one_line_and_leave_nothing(
    tmp_path: Path, spec: str, code: int, words: list[str]
) -> None:
    out = tmp_path / "study"
    run = run_cli(["simulate", spec, "-o", str(out)], tmp_path)
    assert run.code == code, run.stderr
    lines = [line for line in run.stderr.splitlines() if line.strip()]
    assert len(lines) <= 3 and "Traceback" not in run.stderr
    assert all(w in run.stderr for w in words)
    assert not out.exists()


def test_bad_options_are_usage_errors(tmp_path: Path) -> None:
    bad = (
        ["--dropout", "2"],
        ["--footprint", "wide"],
        ["--trials", "0"],
        ["--start", "1,2"],
        ["--w-max", "1e308"],  # (review: a traceback from a huge collision-check count)
        ["--v-max", "1e5"],
        ["--trials", "1000000000"],  # (review: 24 GB and an OOM kill)
        ["--beams", "100000000"],
        ["--d-stop", "inf"],
        ["--footprint", "1000x1000"],  # more than 1000 contact checks a period
    )
    for args in bad:
        run = run_cli(["simulate", WORLDS, *args, "-o", str(tmp_path / "x")], tmp_path)
        assert run.code == 2, (args, run.stderr)
        assert "Traceback" not in run.stderr


def _world(name: str, index: int, **extra: object) -> dict[str, object]:
    entry: dict[str, object] = {
        "index": index,
        "radius": 0.075,
        "cylinders": [[0.0, 5.0]],
        "start": [0.0, 0.0, 1.5708],
        "goal": [0.0, 10.0],
    }
    entry.update(extra)
    return {name: entry}


@pytest.mark.parametrize(
    ("worlds", "words"),
    [
        ({**_world("room-1", 1), **_world("room_1", 2)}, ["room-1", "room_1", "run logs"]),
        (_world("far", 1, start=[1e300, 0.0, 0.0]), ["far", "within"]),
        (_world("stuck", 1, cylinders=[[0.1, 0.0]]), ["stuck", "touches an obstacle"]),
        (_world("there", 1, goal=[0.0, 0.5]), ["there", "goal tolerance"]),
    ],
)
def test_worlds_that_cannot_be_run_are_refused_in_one_line(
    tmp_path: Path, worlds: dict[str, object], words: list[str]
) -> None:
    path = tmp_path / "w.json"
    path.write_text(json.dumps(worlds))
    out = tmp_path / "study"
    run = run_cli(["simulate", str(path), "--trials", "1", "-o", str(out)], tmp_path)
    assert run.code == 2, run.stderr
    assert "Traceback" not in run.stderr and all(w in run.stderr for w in words), run.stderr
    assert not out.exists()
