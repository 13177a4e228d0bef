"""``--scheduler``: ``pcavoid sweep`` and ``pcavoid simulate`` on a Dask cluster give the serial
results, row for row; a scheduler that does not answer, or a bad address, is a one-line error."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from pcavoid.io.writers import write_mcap
from pcavoid.output import WORK_FOLDER
from pcavoid.synth import corridor_run
from tests.conftest import REPO
from tests.hostile import run_cli

pytest.importorskip("distributed", reason="the dask extra: pip install '.[dask]'")

TIMED = {"compute_us"}  # a timing, not a result


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return [{k: v for k, v in row.items() if k not in TIMED} for row in csv.DictReader(f)]


def _logs(folder: Path, n: int) -> Path:
    folder.mkdir()
    for i in range(n):
        write_mcap(folder / f"log{i:02d}.mcap", corridor_run(120, seed=i))
    return folder


def test_a_sweep_on_a_local_cluster_equals_the_serial_sweep(tmp_path: Path) -> None:
    data = _logs(tmp_path / "data", 8)
    grid = ["--kernel", "greedy", "--kernel", "gaussian", "--alpha", "1,2"]
    serial = run_cli(["sweep", str(data), *grid, "--jobs", "1", "-o", "serial"], tmp_path, timeout=300)
    assert serial.code == 0, serial.stderr
    dask = run_cli(
        ["sweep", str(data), *grid, "--scheduler", "local:2", "--dashboard", "-o", "dask"],
        tmp_path,
        timeout=300,
    )
    assert dask.code == 0, dask.stderr
    assert "Dask dashboard: http://127.0.0.1:" in dask.stderr
    assert "Traceback" not in dask.stderr
    rows = _rows(tmp_path / "dask" / "results.csv")
    assert len(rows) == (8 + 1) * 4  # each log, then the pooled figures
    assert rows == _rows(tmp_path / "serial" / "results.csv")
    assert not (tmp_path / "dask" / WORK_FOLDER).exists()  # removed once the run is complete


def test_a_study_on_a_local_cluster_equals_the_serial_study(tmp_path: Path) -> None:
    args = ["simulate", str(REPO / "sample_logs" / "worlds.json"), "--trials", "2"]
    args += ["--kernel", "greedy", "--kernel", "gaussian", "--keep-logs", "none"]
    serial = run_cli([*args, "-o", "serial"], tmp_path, timeout=300)
    assert serial.code == 0, serial.stderr
    dask = run_cli([*args, "--scheduler", "local:2", "-o", "dask"], tmp_path, timeout=300)
    assert dask.code == 0, dask.stderr
    assert "Dask dashboard" not in dask.stderr  # stderr is not a terminal: no dashboard unless asked
    assert (tmp_path / "dask" / "runs.csv").read_text() == (tmp_path / "serial" / "runs.csv").read_text()
    assert (tmp_path / "dask" / "summary.csv").read_text() == (
        tmp_path / "serial" / "summary.csv"
    ).read_text()


@pytest.mark.parametrize(
    ("options", "code", "message"),
    [
        (
            ["--scheduler", "tcp://127.0.0.1:9"],
            1,
            "Error: --scheduler tcp://127.0.0.1:9: no scheduler answered",
        ),
        (["--scheduler", "local:x"], 2, "Error: --scheduler local:x: N must be a positive integer"),
        (["--scheduler", "local:2", "--jobs", "2"], 2, "Error: give --jobs or --scheduler, not both"),
    ],
)
def test_a_scheduler_that_cannot_be_used_is_a_one_line_error(
    tmp_path: Path, options: list[str], code: int, message: str
) -> None:
    run = run_cli(
        ["sweep", str(REPO / "sample_logs" / "corridor.mcap"), *options, "-o", "out"], tmp_path, 120
    )
    assert run.code == code, run.stderr
    errors = [line for line in run.stderr.splitlines() if line.startswith("Error:")]
    assert len(errors) == 1 and errors[0].startswith(message), run.stderr
    assert "Traceback" not in run.stderr
    assert not (tmp_path / "out" / "results.csv").exists()
