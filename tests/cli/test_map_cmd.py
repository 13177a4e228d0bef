"""``pcavoid map LOG -o DIR`` as a command, in a fresh process: its summary, its folder, its errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from pcavoid.core.records import Scan
from pcavoid.io.maps import read_map
from pcavoid.io.writers import write_mcap
from tests.hostile import run_cli
from tests.jobs.test_map import simulated_log

FILES = [
    "map.pgm",
    "map.png",
    "map.yaml",
    "pcavoid-map.json",
    "trajectory.csv",
    "trajectory.mcap",
    "trajectory.tum",
]


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return simulated_log(tmp_path_factory.mktemp("sim"))


@pytest.mark.parametrize("pose_source", ["tf", "registration"])
def test_map_writes_the_folder_and_a_summary(sim_log: Path, tmp_path: Path, pose_source: str) -> None:
    run = run_cli(["map", str(sim_log), "-o", "out", "--pose-source", pose_source], tmp_path)
    assert run.code == 0, run.stderr
    lines = run.stdout.splitlines()
    assert [line.split(":")[0] for line in lines] == ["poses", "scans", "path", "map", "quality"]
    assert lines[0].startswith(f"poses:   {pose_source}")
    assert lines[1] == "scans:   51 mapped on /scan"
    assert "scans registered (100.0 %)" in lines[4] and "largest step" in lines[4]
    assert "wrote 6 files to out" in run.stderr
    out = tmp_path / "out"
    assert sorted(p.name for p in out.iterdir()) == FILES
    assert read_map(out / "map.yaml").occupied.any()
    assert len((out / "trajectory.csv").read_text().splitlines()) == 52
    again = run_cli(
        ["map", str(sim_log), "-o", "out", "--pose-source", pose_source, "--resolution", "0.1"], tmp_path
    )
    assert again.code == 0, again.stderr  # its own folder: replaced
    assert read_map(out / "map.yaml").resolution == 0.1


def test_an_unregistrable_log_is_one_line_and_leaves_nothing(tmp_path: Path) -> None:
    ranges = np.full(360, np.inf, np.float32)
    scans = [
        Scan(
            "/scan", 10**9 + i * 10**8, 10**9 + i * 10**8, "laser", -math.pi, math.pi / 180, 0.1, 10.0, ranges
        )
        for i in range(20)
    ]
    write_mcap(tmp_path / "blank.mcap", scans)
    run = run_cli(["map", "blank.mcap", "-o", "out"], tmp_path)
    assert run.code == 1
    assert run.stderr.strip().splitlines() == [
        "Error: blank.mcap: cannot register the scans: only 0 of 20 have at least 10 points within 0-10 m"
        " (registration needs 50 %); this log cannot be mapped without recorded poses."
    ]
    assert not (tmp_path / "out").exists()


def test_options_are_checked_before_work(sim_log: Path, tmp_path: Path) -> None:
    for args, text in [
        (["--resolution", "0"], "--resolution"),
        (["--max-range", "nan"], "--max-range"),
        (["--pose-source", "gps"], "--pose-source"),
        (["--max-cells", "0"], "--max-cells"),
    ]:
        run = run_cli(["map", str(sim_log), "-o", "out", *args], tmp_path)
        assert run.code == 2 and text in run.stderr, run.stderr
    assert not (tmp_path / "out").exists()
    help_run = run_cli(["map", "--help"], tmp_path)
    assert help_run.code == 0 and "--pose-source" in help_run.stdout and "Exit codes" in help_run.stdout
