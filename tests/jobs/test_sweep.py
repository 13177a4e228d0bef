"""Sweeps: metrics with known answers, rows, grid files, failing logs, parallel runs."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from pcavoid_cli.main import main

from pcavoid.core import config_grid, parse_kernel
from pcavoid.core.corridors import corridor_clearance
from pcavoid.core.metrics import MetricOptions, ranking
from pcavoid.core.spikes import spike_sectors
from pcavoid.errors import ConfigError
from pcavoid.frames.spec import RunSpec, Source
from pcavoid.io.loglists import find_logs
from pcavoid.io.writers import write_mcap, write_ros1_bag
from pcavoid.jobs.grid_file import load_grid
from pcavoid.jobs.sweep import SweepPlan, run_sweep, sweep_log
from pcavoid.runs.task import Execution
from pcavoid.sim.scenes import corridor_run, profile_scan
from tests.conftest import SAMPLES

T0 = 1_700_000_000_000_000_000


def _profile_log(path: Path, profiles: np.ndarray, range_max: float = 12.0) -> Path:
    write_mcap(
        path,
        [profile_scan(r, time_ns=T0 + k * 100_000_000, range_max=range_max) for k, r in enumerate(profiles)],
    )
    return path


def test_corridor_clearance_exact_geometry() -> None:
    # one obstacle 4 m ahead, 0.2 m to the left; a 0.5 m corridor straight ahead meets it at 4 m,
    # a corridor towards 30 deg left does not (lateral offset > 0.25 m)
    x = np.array([[4.0]])
    y = np.array([[0.2]])
    c = corridor_clearance(x, y, np.array([[True]]), np.radians([0.0, 30.0, -90.0]), 0.25, 10.0)
    assert c[0, 0] == pytest.approx(4.0)
    assert c[0, 1] == 10.0
    assert c[0, 2] == 10.0  # behind the corridor's start: not in the way
    c = corridor_clearance(x, y, np.array([[False]]), np.radians([0.0]), 0.25, 10.0)
    assert c[0, 0] == 10.0  # not an obstacle (a no-return reading)


def test_spike_sectors_are_deterministic_and_independent_of_batching() -> None:
    frames = np.arange(1000, dtype=np.int64)
    a = spike_sectors(3, frames, 36)
    b = np.concatenate([spike_sectors(3, frames[:400], 36), spike_sectors(3, frames[400:], 36)])
    assert np.array_equal(a, b) and a.min() >= 0 and a.max() < 36
    assert len(np.unique(a)) == 36  # every sector gets spikes
    assert not np.array_equal(a, spike_sectors(4, frames, 36))


def test_gaussian_is_less_spike_susceptible_than_greedy(tmp_path: Path) -> None:
    """The paper's claim, measured: isolated false maxima pull greedy, not the Gaussian."""
    rng = np.random.default_rng(5)
    profiles = rng.uniform(1.0, 2.0, (80, 36))  # clutter, and a broad opening that moves about
    for k, start in enumerate(rng.integers(0, 31, 80)):
        profiles[k, start : start + 5] = 8.0
    log = _profile_log(tmp_path / "room.mcap", profiles, range_max=10.0)
    configs = config_grid([parse_kernel("greedy"), parse_kernel("gaussian")], betas=[0.0, 1.0])
    result = sweep_log(log, SweepPlan(RunSpec(configs), options=MetricOptions(seed=1)))
    assert result.error is None and result.sums is not None
    assert result.sums.values(0)["spike_rate"] == 1.0  # beta 0: a lone 10 m reading always wins argmax P
    for greedy_i, gauss_i in ((0, 2), (1, 3)):
        g, q = result.sums.values(greedy_i), result.sums.values(gauss_i)
        assert q["spike_rate"] < g["spike_rate"] / 2


def test_single_open_direction_gives_every_kernel_zero_regret(tmp_path: Path) -> None:
    r = np.full(36, 3.0)
    r[14:22] = 10.0  # the only way out: -20..+20 deg, 10 m deep
    log = _profile_log(tmp_path / "gap.mcap", np.tile(r, (20, 1)))
    kernels = [
        parse_kernel(k)
        for k in (
            "greedy",
            "gaussian",
            "rational",
            "inverse-power",
            "inverse-shifted",
            "triangular",
            "box:radius=2",
        )
    ]
    configs = config_grid(kernels)
    result = sweep_log(log, SweepPlan(RunSpec(configs), options=MetricOptions(robot_width=0.5)))
    assert result.sums is not None
    for i in range(len(configs)):
        v = result.sums.values(i)
        assert v["regret_mean"] == 0.0, configs[i].label
        assert v["clearance_mean"] >= 9.9
        assert v["jitter_mean_deg"] == 0.0 and v["switch_rate"] == 0.0


def test_rows_are_the_grid_times_the_logs_plus_pooled(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    logs = [str(SAMPLES / "corridor.mcap"), str(SAMPLES / "corridor_ros1.bag")]
    grid_args = ["--kernel", "greedy", "--kernel", "gaussian", "--kernel", "rational"]
    grid_args += ["--alpha", "1,2", "--beta", "0,1", "--sector-width", "5,10"]
    args = ["sweep", *logs, *grid_args, "-o", str(out)]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    grid = 3 * 2 * 2 * 2
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert len(rows) == grid * 2 + grid
    assert sum(r["log"] == "(pooled)" for r in rows) == grid
    lines = (out / "results.jsonl").read_text().splitlines()
    assert len(lines) == len(rows)
    pooled_rows = [json.loads(x) for x in lines if json.loads(x)["log"] == "(pooled)"]
    assert sorted(r["rank"] for r in pooled_rows) == list(range(1, grid + 1))
    assert all(r["frames"] == 400 for r in pooled_rows)
    # the two sample logs hold the same scans: each log's figures equal the other's
    a = [r for r in rows if r["log"].endswith("corridor.mcap")]
    b = [r for r in rows if r["log"].endswith("corridor_ros1.bag")]
    assert [r["clearance_mean"] for r in a] == [r["clearance_mean"] for r in b]
    for name in ("heatmap_0.png", "heatmap_1.png", "heatmap_2.png", "tradeoff.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
    assert json.loads((out / "pcavoid-sweep.json").read_text())["complete"] is True
    assert "ranked by path_contact_rate" in result.stdout


def test_grid_file_schema(tmp_path: Path) -> None:
    good = tmp_path / "grid.yaml"
    good.write_text(
        "kernels:\n  - greedy\n  - {name: gaussian, w: [0.5, 1]}\nalpha: [1, 2]\nbeta: 0\nsector_width: [5]\n"
        "robot_width: 0.6\nrank_by: regret_mean\n"
    )
    grid = load_grid(good)
    assert [k.label for k in grid.kernels or []] == [
        "greedy",
        "gaussian:w=0.5,radius=4",
        "gaussian:w=1,radius=4",
    ]
    assert (grid.alpha, grid.beta, grid.sector_width) == ((1.0, 2.0), (0.0,), (5.0,))
    assert grid.robot_width == 0.6 and grid.rank_by == "regret_mean" and grid.fov is None
    for text, message in [
        ("alpha: [1, x]\n", "alpha[1]: expected a number"),
        ("alhpa: [1]\n", "unknown key 'alhpa'"),
        ("kernels: [greedy, 'nope']\n", "kernels[1]: unknown kernel 'nope'"),
        ("kernels: [{name: gaussian, q: 1}]\n", "kernels[0]: kernel 'gaussian' has no parameter 'q'"),
        ("edge: sideways\n", "edge: expected one of truncate, renormalize, wrap"),
        ("- 1\n", "expected a mapping"),
        ("beta: -1\n", "beta: must be >= 0"),
        ("alpha: [1\n", "not valid YAML"),
    ]:
        bad = tmp_path / "bad.yaml"
        bad.write_text(text)
        with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")) as info:
            load_grid(bad)
        assert str(bad) in str(info.value)


def test_sweep_with_a_grid_file_and_a_failing_log(tmp_path: Path) -> None:
    grid = tmp_path / "grid.yaml"
    grid.write_text("kernels: [greedy, gaussian]\nalpha: [1, 2]\nno_return: [nan]\n")
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(b"not a log at all")
    out = tmp_path / "out"
    args = ["sweep", str(SAMPLES / "corridor.mcap"), str(broken), "--grid", str(grid), "-o", str(out)]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 3, result.output
    assert f"warning: {broken}: not a log pcavoid can read" in result.stderr
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert len(rows) == 4 * 2  # one log's rows and the pooled ones
    logs = json.loads((out / "sweep-logs.json").read_text())["logs"]
    assert [entry["ok"] for entry in logs] == [True, False]
    bad = tmp_path / "bad.yaml"
    bad.write_text("kernels: [greedy]\nspeed: 3\n")
    result = CliRunner().invoke(
        main, ["sweep", str(SAMPLES / "corridor.mcap"), "--grid", str(bad), "-o", str(out)]
    )
    assert result.exit_code == 2 and "unknown key 'speed'" in result.stderr


def test_parallel_jobs_give_the_same_results(tmp_path: Path) -> None:
    logs = []
    for i in range(3):
        p = tmp_path / f"l{i}.mcap"
        write_mcap(p, corridor_run(30, seed=i))
        logs.append(p)
    configs = config_grid([parse_kernel("greedy"), parse_kernel("gaussian")], [1.0, 2.0])
    one = run_sweep(logs, SweepPlan(RunSpec(configs))).results
    two = run_sweep(logs, SweepPlan(RunSpec(configs)), execution=Execution(jobs=2)).results
    for a, b in zip(one, two, strict=True):
        assert a.log == b.log and a.ok and b.ok
        for i in range(len(configs)):
            va, vb = a.metric_values(i), b.metric_values(i)
            va.pop("compute_us")
            vb.pop("compute_us")
            assert va == pytest.approx(vb, nan_ok=True)


def test_logs_from_files_globs_and_folders(tmp_path: Path) -> None:
    write_mcap(tmp_path / "a.mcap", corridor_run(3))
    (tmp_path / "sub").mkdir()
    write_ros1_bag(tmp_path / "sub" / "b.bag", corridor_run(3))
    from pcavoid.io.writers import write_ros2_bag

    write_ros2_bag(tmp_path / "sub" / "c", corridor_run(3), storage="mcap")
    found = find_logs([str(tmp_path)])
    assert sorted(p.relative_to(tmp_path).as_posix() for p in found) == ["a.mcap", "sub/b.bag", "sub/c"]
    assert find_logs([str(tmp_path / "*.mcap")]) == [tmp_path / "a.mcap"]
    with pytest.raises(ConfigError, match="no file matches"):
        find_logs([str(tmp_path / "*.nothing")])


def test_ranking_puts_the_best_first_and_nan_last(tmp_path: Path) -> None:
    log = _profile_log(tmp_path / "p.mcap", np.tile(np.linspace(1, 6, 36), (5, 1)))
    configs = config_grid([parse_kernel("greedy"), parse_kernel("box:radius=8")], betas=[0.0])
    total = run_sweep([log], SweepPlan(RunSpec(configs))).total
    order = ranking(total, "clearance_mean")
    values = [total.values(i)["clearance_mean"] for i in order]
    assert values == sorted(values, reverse=True)
    with pytest.raises(ConfigError, match="cannot rank by 'speed'"):
        ranking(total, "speed")
    assert not math.isnan(values[0])


def test_empty_option_texts_are_not_given(tmp_path: Path) -> None:
    """`--topic ""` and `--rank-by ""` mean "not given", as before the options became records:
    the log's only topic, and the grid file's metric."""
    grid = tmp_path / "grid.yaml"
    grid.write_text("rank_by: spike_rate\n")
    log = str(SAMPLES / "corridor.mcap")
    args = ["sweep", log, "--grid", str(grid), "--topic", "", "--rank-by", "", "-o", str(tmp_path / "o")]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    assert "ranked by spike_rate" in result.stdout


def test_a_failed_log_is_listed_with_its_topic(tmp_path: Path) -> None:
    """A log that fails after its topic is chosen (here: its window) still names the topic."""
    plan = SweepPlan(RunSpec(config_grid([parse_kernel("greedy")])), Source(start="+2", end="+1"))
    result = sweep_log(SAMPLES / "corridor.mcap", plan)
    assert result.error is not None and "ends before it starts" in result.error
    assert result.topic == "/scan"


def test_echoes_inside_the_footprint_are_warned_of(tmp_path: Path) -> None:
    """An unfused scanner on the AMR's corner sees the chassis inside a 0.7 m x 0.5 m outline:
    every rollout starts in contact, and the sweep says so (exit 0: nothing is lost); --body
    drops those returns and the metrics measure again."""
    log = str(SAMPLES / "amr.mcap")
    args = ["sweep", log, "--topic", "/scan_front_left", "--kernel", "greedy", "--footprint", "0.7x0.5"]
    result = CliRunner().invoke(main, [*args, "-o", str(tmp_path / "a")])
    assert result.exit_code == 0, result.output
    assert "frames with echoes inside the robot's --footprint" in result.stderr
    pooled_row = [
        r for r in csv.DictReader((tmp_path / "a" / "results.csv").open()) if r["log"] == "(pooled)"
    ]
    assert float(pooled_row[0]["path_contact_rate"]) == 1.0
    result = CliRunner().invoke(main, [*args, "--body", "0.7x0.5", "-o", str(tmp_path / "b")])
    assert result.exit_code == 0, result.output
    assert "inside the robot's --footprint" not in result.stderr
    pooled_row = [
        r for r in csv.DictReader((tmp_path / "b" / "results.csv").open()) if r["log"] == "(pooled)"
    ]
    assert float(pooled_row[0]["path_contact_rate"]) < 1.0
