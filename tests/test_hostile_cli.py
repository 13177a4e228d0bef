"""Hostile input through the CLI: option values that used to be accepted, and kernels whose
weights overflow.

Every log is written in ``tmp_path`` with the real writers; every case runs the real command
line (click's CliRunner) and checks the exit code, the text, and what is (not) written.
docs/bad-inputs.md, "Hostile input", has the same cases.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner, Result
from pcavoid_cli.main import main

from pcavoid.io.writers import write_mcap
from pcavoid.synth import profile_scan

T0 = 1_700_000_000_000_000_000


def invoke(*args: str | Path) -> Result:
    result = CliRunner().invoke(main, [str(a) for a in args])
    if result.exception and not isinstance(result.exception, SystemExit):
        raise result.exception
    assert "Traceback" not in result.stderr
    return result


def scans(topic: str = "/scan", n: int = 10, *, frame_id: str = "laser", backwards: bool = False) -> list:  # type: ignore[type-arg]
    r = np.linspace(1.0, 6.0, 36)
    out = []
    for k in range(n):
        s = profile_scan(np.roll(r, k), time_ns=T0 + k * 100_000_000, topic=topic)
        stamp = T0 - k * 100_000_000 if backwards else s.stamp_ns  # a warning that names the topic
        out.append(s._replace(frame_id=frame_id, stamp_ns=stamp))
    return out


@pytest.fixture
def log(tmp_path: Path) -> Path:
    (tmp_path / "in").mkdir()
    path = tmp_path / "in" / "ok.mcap"
    write_mcap(path, scans())
    return path


def written(tmp_path: Path) -> list[str]:
    return sorted(p.name for p in tmp_path.iterdir() if p.name != "in")


# --- option values that were accepted -------------------------------------------------------

REFUSED = [
    (["--fov", "1e-300"], "Invalid value for '--fov': 1e-300: the field of view must be from 0.01"),
    (["--fov", "1e-300", "--sector-width", "1e-300"], "Invalid value for '--fov': 1e-300"),
    (["--fov", "0.001", "--sector-width", "0.001"], "Invalid value for '--fov': 0.001"),
    (["--fov", "0"], "Invalid value for '--fov': 0:"),
    (["--fov", "nan"], "Invalid value for '--fov': nan:"),
    (["--fov", "400"], "Invalid value for '--fov': 400: the field of view must be from 0.01"),
    (["--sector-width", "0.001"], "Invalid value for '--sector-width': '0.001': sector width must be"),
    (["--z-min", "nan"], "Invalid value for '--z-min': nan: a height must be a number of metres"),
    (["--z-max", "nan"], "Invalid value for '--z-max': nan"),
    (["--z-min", "1", "--z-max", "0"], "--z-min 1 is above --z-max 0: the height band would keep no point"),
    (["--horizon", "nan"], "Invalid value for '--horizon': nan: the horizon must be a finite number"),
    (["--horizon", "inf"], "Invalid value for '--horizon': inf"),
    (
        ["--horizon", "0"],
        "Invalid value for '--horizon': 0: the horizon must be a finite number of metres > 0",
    ),
    (["--horizon", "-1"], "Invalid value for '--horizon': -1"),
    (["--safety-distance", "nan"], "Invalid value for '--safety-distance': nan"),
    (["--safety-distance", "inf"], "Invalid value for '--safety-distance': inf"),
    (["--safety-distance", "-0.5"], "the safety distance must be a finite number of metres >= 0"),
]


@pytest.mark.parametrize(("args", "message"), REFUSED, ids=[" ".join(a) for a, _ in REFUSED])
def test_a_bad_option_value_is_a_usage_error_and_nothing_is_written(
    tmp_path: Path, log: Path, args: list[str], message: str
) -> None:
    result = invoke("replay", log, "-o", tmp_path / "out.csv", *args)
    assert result.exit_code == 2, result.stderr
    error = [line for line in result.stderr.splitlines() if line.startswith("Error: ")]
    assert len(error) == 1 and message in error[0], result.stderr
    assert written(tmp_path) == []


@pytest.mark.parametrize(
    ("command", "args", "message"),
    [
        ("report", ["--frame", "-1"], "Invalid value for '--frame': -1 is not in the range x>=0"),
        ("report", ["--z-min", "1", "--z-max", "0"], "--z-min 1 is above --z-max 0"),
        ("report", ["--fov", "1e-300"], "Invalid value for '--fov'"),
        ("sweep", ["--z-min", "2", "--z-max", "-2"], "--z-min 2 is above --z-max -2"),
        ("sweep", ["--horizon", "nan"], "Invalid value for '--horizon'"),
        ("sweep", ["--robot-width", "nan"], "Invalid value for '--robot-width': nan"),
    ],
)
def test_report_and_sweep_refuse_before_making_any_folder(
    tmp_path: Path, log: Path, command: str, args: list[str], message: str
) -> None:
    result = invoke(command, log, "-o", tmp_path / "new" / "out", *args)
    assert result.exit_code == 2, result.stderr
    assert message in result.stderr
    assert written(tmp_path) == []  # not even the missing parent folder


def test_the_sane_edges_are_accepted(tmp_path: Path, log: Path) -> None:
    # a closed height band of zero thickness keeps the points at exactly that height; infinite
    # heights mean "no limit"; the narrowest field of view is one 0.01 degree sector
    for args in (
        ["--z-min", "0", "--z-max", "0"],
        ["--z-min", "-inf", "--z-max", "inf"],
        ["--fov", "360", "--sector-width", "10"],
        ["--fov", "0.01", "--sector-width", "0.01"],
        ["--safety-distance", "0", "--horizon", "1e-3"],
    ):
        result = invoke("replay", log, "-o", tmp_path / "out.csv", *args)
        assert result.exit_code == 0, (args, result.stderr)


def test_a_report_frame_of_zero_is_accepted(tmp_path: Path, log: Path) -> None:
    result = invoke("report", log, "-o", tmp_path / "r", "--frame", "0", "--kernel", "greedy")
    assert result.exit_code == 0, result.stderr
    assert "Frame 0 at" in (tmp_path / "r" / "index.html").read_text()


# --- kernels whose weights overflow ---------------------------------------------------------


def _csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("edge", ["truncate", "renormalize"])
def test_a_huge_triangular_kernel_is_a_box_not_all_blocked(tmp_path: Path, log: Path, edge: str) -> None:
    """``triangular:l=1e308`` weighs every sector l - d + 1 = 1e308: a moving average over the
    view (box:radius=inf) in exact arithmetic. Its sums used to overflow: every frame blocked."""
    out = tmp_path / "out.csv"
    args = ["--kernel", "triangular:l=1e308", "--kernel", "box:radius=inf", "--edge", edge]
    result = invoke("replay", log, "-o", out, *args)
    assert result.exit_code == 0, result.stderr
    assert "overflow" not in result.stderr
    rows = _csv(out)
    assert {r["status"] for r in rows} == {"ok"}
    huge = [r for r in rows if r["config"] == "0"]
    box = [r for r in rows if r["config"] == "1"]
    assert len(huge) == len(box) == 10
    assert [r["sector"] for r in huge] == [r["sector"] for r in box]
    assert [float(r["q_max"]) for r in huge] == pytest.approx([float(r["q_max"]) for r in box], rel=1e-12)


def test_a_huge_kernel_in_a_sweep_is_not_blocked(tmp_path: Path, log: Path) -> None:
    # A sweep decides on Q before normalising (no sum to overflow): it was right, and must stay
    # right with the weights rescaled.
    result = invoke("sweep", log, "-o", tmp_path / "sw", "--kernel", "triangular:l=1e308")
    assert result.exit_code == 0, result.stderr
    (pooled,) = [r for r in _csv(tmp_path / "sw" / "results.csv") if r["log"] == "(pooled)"]
    assert float(pooled["blocked_rate"]) == 0.0


def test_a_registered_kernel_whose_weights_go_infinite_is_refused(tmp_path: Path, log: Path) -> None:
    from pcavoid.core.kernels import KERNELS, register_kernel

    # finite for the first 65 distances that Kernel() probes, infinite from distance 100 on
    register_kernel("test-blowup", lambda d: np.where(d < 100, 1.0, np.inf), replace=True)
    try:
        out = tmp_path / "out.csv"
        args = ["--kernel", "test-blowup:radius=inf", "--sector-width", "1"]
        result = invoke("replay", log, "-o", out, *args)
        assert result.exit_code == 2
        assert "kernel 'test-blowup:radius=inf': its weights are not finite at sector distance 100" in (
            result.stderr
        )
        assert written(tmp_path) == []
    finally:
        del KERNELS["test-blowup"]
