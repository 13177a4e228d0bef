"""``--alignment abs|forward`` and a grid file's ``alignment:`` on the command line, and what the
outputs say of it; the real 360 deg log (docs/decisions.md, "Eq. 1 over a full view")."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from pcavoid_cli.main import main

from pcavoid.core.clearance import Alignment
from pcavoid.core.sectors import SectorGrid
from pcavoid.errors import ConfigError
from pcavoid.io.writers import write_mcap
from pcavoid.jobs.grid_file import load_grid
from pcavoid.sim.scenes import profile_scan
from tests.conftest import SAMPLES, real_log

FULL = ["--fov", "360", "--edge", "wrap", "--sector-width", "10"]


def run(*args: str | Path) -> tuple[int, str, str]:
    result = CliRunner().invoke(main, [str(a) for a in args])
    if result.exception and not isinstance(result.exception, SystemExit):
        raise result.exception
    return result.exit_code, result.stdout, result.stderr


def headings(path: Path) -> dict[str, list[float]]:
    """The chosen headings (deg) of each kernel in a decisions CSV."""
    out: dict[str, list[float]] = {}
    with path.open(newline="") as f:
        for row in csv.DictReader(f):
            out.setdefault(row["kernel"], []).append(float(row["heading_deg"]))
    return out


def _full_view_log(path: Path) -> Path:
    """Five 360 deg scans: 1 m everywhere, 3 m at 175 deg (behind), 2 m at 5 deg (ahead)."""
    deg = np.degrees(SectorGrid.from_degrees(360, 10).centers)
    r = np.ones(deg.size)
    r[np.argmin(np.abs(deg - 175))], r[np.argmin(np.abs(deg - 5))] = 3.0, 2.0
    write_mcap(path, [profile_scan(r, fov_deg=360, time_ns=10**9 * (k + 1)) for k in range(5)])
    return path


def test_replay_takes_forward_by_default_over_360_deg_and_abs_when_told(tmp_path: Path) -> None:
    log = _full_view_log(tmp_path / "ring.mcap")
    code, out, err = run("replay", log, *FULL, "-o", tmp_path / "default.csv")
    assert code == 0, err
    assert "fov 360 deg  alignment forward  edge wrap  unknown sectors blocked" in out.splitlines()[0]
    assert headings(tmp_path / "default.csv") == {"greedy": [5.0] * 5, "gaussian:w=1,radius=4": [5.0] * 5}
    code, out, err = run("replay", log, *FULL, "--alignment", "abs", "-o", tmp_path / "abs.csv")
    assert code == 0, err
    assert "fov 360 deg  alignment abs  edge wrap" in out.splitlines()[0]
    assert headings(tmp_path / "abs.csv") == {"greedy": [175.0] * 5, "gaussian:w=1,radius=4": [175.0] * 5}
    code, out, _ = run("replay", log, *FULL, "--alignment", "forward", "-o", tmp_path / "fwd.csv")
    assert (tmp_path / "fwd.csv").read_bytes() == (tmp_path / "default.csv").read_bytes()
    code, out, _ = run("replay", SAMPLES / "corridor.mcap", "--kernel", "greedy")
    assert code == 0 and "fov 180 deg  alignment abs  edge truncate" in out  # the paper's, unchanged
    code, _, err = run("replay", log, "--alignment", "back")
    assert code == 2 and "'back' is not one of 'abs', 'forward'" in err


def test_every_command_of_a_grid_offers_alignment() -> None:
    for command in ("replay", "report", "sweep", "simulate"):
        code, out, _ = run(command, "--help")
        assert code == 0 and "--alignment [abs|forward]" in out, command


def test_report_and_sweep_say_which_alignment_they_used(tmp_path: Path) -> None:
    log = _full_view_log(tmp_path / "ring.mcap")
    code, _, err = run("report", log, *FULL, "-o", tmp_path / "report")
    assert code == 0, err
    page = (tmp_path / "report" / "index.html").read_text()
    assert "<dt>eq. 1 alignment</dt><dd>forward: max(0, cos theta)^beta</dd>" in page
    grid = tmp_path / "grid.yaml"
    grid.write_text("alignment: abs\nfov: 360\nedge: wrap\nsector_width: 10\nkernels: [greedy]\n")
    code, out, err = run("sweep", log, "--grid", grid, "-o", tmp_path / "sweep")
    assert code == 0, err
    assert out.splitlines()[0].endswith("; alignment abs")
    manifest = json.loads((tmp_path / "sweep" / "pcavoid-sweep.json").read_text())
    assert manifest["alignment"] == "abs" and manifest["fov_deg"] == 360 and manifest["complete"] is True
    code, out, err = run("sweep", log, "--grid", grid, "--alignment", "forward", "-o", tmp_path / "sweep")
    assert code == 0, err  # the command line over the file
    assert out.splitlines()[0].endswith("; alignment forward")
    assert json.loads((tmp_path / "sweep" / "pcavoid-sweep.json").read_text())["alignment"] == "forward"


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("back", "alignment: expected one of abs, forward, got 'back'"),
        ("[abs, forward]", "alignment: expected one of abs, forward, got ["),
        ("1", "alignment: expected one of abs, forward, got 1"),
    ],
)
def test_a_bad_alignment_in_a_grid_file_is_refused_in_one_line(
    tmp_path: Path, value: str, message: str
) -> None:
    grid = tmp_path / "grid.yaml"
    grid.write_text(f"alignment: {value}\n")
    code, _, err = run("sweep", SAMPLES / "corridor.mcap", "--grid", grid, "-o", tmp_path / "s")
    (line,) = [x for x in err.splitlines() if x.startswith("Error: ")]
    assert code == 2 and line.startswith(f"Error: {grid}: {message}"), err
    assert not (tmp_path / "s").exists()
    with pytest.raises(ConfigError, match=f"^{re.escape(f'{grid}: {message}')}"):
        load_grid(grid)
    grid.write_text("alignment: forward\n")
    assert load_grid(grid).alignment is Alignment.FORWARD
    assert load_grid(grid).run().settings.eq1_alignment() is Alignment.FORWARD


def test_simulate_says_its_alignment_about_the_goal(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    worlds = str(SAMPLES / "worlds.json") + ":1"
    common = ["simulate", worlds, "--kernel", "gaussian", "--trials", "1", "--time-limit", "4"]
    for alignment in ("forward", "abs"):
        out = tmp_path / alignment
        code, _, err = run(*common, "--keep-logs", "all", "--alignment", alignment, "-o", out)
        assert code == 0, err
        assert f"= 1 runs; alignment {alignment}, about the goal" in err
        summary = json.loads((out / "summary.json").read_text())
        assert f'"alignment": "{alignment}, about the goal"' in json.dumps(summary)
        assert f"{alignment}, about the goal" in (out / "index.html").read_text()
        (path,) = out.glob("run_*.mcap")
        with path.open("rb") as f:
            (meta,) = [m for m in make_reader(f).iter_metadata() if m.name == "pcavoid.run"]
        assert meta.metadata["alignment"] == alignment
    code, _, err = run(*common, "--keep-logs", "none", "-o", tmp_path / "default")
    assert code == 0 and "alignment forward, about the goal" in err  # section 7's, at --fov 180 too
    assert (tmp_path / "default" / "runs.csv").read_text() == (tmp_path / "forward" / "runs.csv").read_text()


@pytest.mark.real_logs
def test_the_real_360_deg_log_heads_ahead_by_default_and_behind_with_abs(tmp_path: Path) -> None:
    """lidar360_nov1 (ROS 2 bag, 0..2 pi): with the paper's |cos| the gaussian chose 152.5 deg,
    behind the robot, in every frame; the default for --fov 360 keeps the headings ahead."""
    log = real_log("ros2/lidar360_nov1")
    wrap = ["--fov", "360", "--edge", "wrap"]
    code, out, err = run("replay", log, *wrap, "-o", tmp_path / "default.csv")
    assert code == 0, err
    assert "alignment forward" in out.splitlines()[0]
    code, out, err = run("replay", log, *wrap, "--alignment", "abs", "-o", tmp_path / "abs.csv")
    assert code == 0, err
    assert "alignment abs" in out.splitlines()[0]
    default, absolute = headings(tmp_path / "default.csv"), headings(tmp_path / "abs.csv")
    for kernel in ("greedy", "gaussian:w=1,radius=4"):
        ahead = np.abs(default[kernel]) < 90
        behind = np.abs(absolute[kernel]) > 90
        assert len(default[kernel]) == len(absolute[kernel]) == 436
        assert ahead.mean() > 0.9 and behind.mean() > 0.9, kernel  # measured: 100 % and 100 %
    assert set(absolute["gaussian:w=1,radius=4"]) == {152.5}  # what it was before --alignment
