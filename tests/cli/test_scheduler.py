"""``--scheduler``: ``pcavoid sweep`` and ``pcavoid simulate`` on a Dask cluster give the serial
results, row for row; a scheduler that does not answer, or a bad address, is a one-line error."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from pcavoid.io.writers import write_mcap
from pcavoid.outputs.files import WORK_FOLDER
from pcavoid.sim.scenes import corridor_run
from tests.conftest import REPO
from tests.hostile import run_cli
from tests.loopback import fake_scheduler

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


CORRIDOR = REPO / "sample_logs" / "corridor.mcap"


def _one_error(stderr: str) -> str:
    errors = [line for line in stderr.splitlines() if line.startswith("Error:")]
    assert len(errors) == 1, stderr
    assert "Traceback" not in stderr, stderr
    return errors[0]


@pytest.mark.parametrize(
    ("mode", "says", "within"),
    [
        # Dask's connect has no timeout on the handshake: more than 400 s before.
        ("silent", "accepted the connection but sent nothing in 10 s: not a Dask scheduler", 30.0),
        # Dask read "HTTP/1.1" as a length to allocate: "Error: corridor.mcap: out of memory".
        (
            "http",
            "does not speak Dask's protocol (it sent b'HTTP/1.1', not the start of a Dask message)",
            10.0,
        ),
        ("garbage", "does not speak Dask's protocol (it sent b", 10.0),  # b'...' or b"..."
    ],
)
def test_a_server_that_is_not_a_scheduler_is_one_line_naming_it(
    tmp_path: Path, mode: str, says: str, within: float
) -> None:
    with fake_scheduler(mode) as address:
        run = run_cli(["sweep", str(CORRIDOR), "--scheduler", address, "-o", "out"], tmp_path, 60)
    assert run.code == 1, run.stderr
    line = _one_error(run.stderr)
    at = address.removeprefix("tcp://")
    assert line.startswith(f"Error: --scheduler {address}: "), line
    assert says in line and at in line.removeprefix(f"Error: --scheduler {address}: "), line
    assert "corridor.mcap" not in line and "out of memory" not in line  # the log is not blamed
    assert run.seconds < within, run.seconds
    assert not (tmp_path / "out" / "results.csv").exists()


@pytest.mark.parametrize(
    ("content", "says"),
    [
        ("not json", "not a scheduler file (not JSON: JSONDecodeError: Expecting value"),
        ('{"type": "Scheduler"}', "not a scheduler file (no address in it"),
        ("[" * 100_000 + "]" * 100_000, "not a scheduler file (JSON nested too deeply)"),
    ],
    ids=["not-json", "no-address", "nested-1e5"],
)
def test_a_malformed_scheduler_file_is_one_line(tmp_path: Path, content: str, says: str) -> None:
    """Before: a 71-77-line traceback (AssertionError, RecursionError), exit 1."""
    (tmp_path / "scheduler.json").write_text(content)
    run = run_cli(["sweep", str(CORRIDOR), "--scheduler", "scheduler.json", "-o", "out"], tmp_path, 60)
    assert run.code == 2, run.stderr
    assert _one_error(run.stderr).startswith(f"Error: --scheduler scheduler.json: {says}")
    assert len(run.stderr.splitlines()) <= 5, run.stderr  # the line, and click's usage lines
    assert not (tmp_path / "out" / "results.csv").exists()
