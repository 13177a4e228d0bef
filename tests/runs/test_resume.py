"""Tasks: retried, pooled in order whatever order they finish in, saved as they finish, and
resumed after Ctrl-C to the very results of an uninterrupted run (``--resume``)."""

from __future__ import annotations

import csv
import dataclasses
import pickle
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from pcavoid.core import config_grid, parse_kernel
from pcavoid.errors import ConfigError
from pcavoid.frames.spec import RunSpec
from pcavoid.io.loglists import find_logs
from pcavoid.io.writers import write_mcap
from pcavoid.jobs.log_result import log_codec
from pcavoid.jobs.sweep import SweepPlan, run_sweep, sweep_log
from pcavoid.outputs.files import WORK_FOLDER
from pcavoid.runs.tasks import Execution, Retrying, TaskFailed, TaskStore, run_tasks
from pcavoid.sim.scenes import corridor_run
from tests.conftest import REPO
from tests.hostile import pcavoid_command, run_cli

TIMED = ("compute_s", "compute_frames")


def _logs(folder: Path, n: int, frames: int = 40) -> list[Path]:
    folder.mkdir(exist_ok=True)
    paths = []
    for i in range(n):
        p = folder / f"log{i:02d}.mcap"
        write_mcap(p, corridor_run(frames, seed=i))
        paths.append(p)
    return paths


class Flaky:
    """Fails its first ``fails`` calls per item (counted in a file: works across processes)."""

    def __init__(self, folder: Path, fails: int) -> None:
        self.folder, self.fails = folder, fails

    def __call__(self, item: int) -> int:
        tally = self.folder / f"calls{item}"
        calls = int(tally.read_text()) + 1 if tally.exists() else 1
        tally.write_text(str(calls))
        if calls <= self.fails:
            raise OSError(f"item {item}: attempt {calls} failed")
        return item * 10


def test_a_failing_task_is_retried_then_recorded(tmp_path: Path) -> None:
    assert Retrying(Flaky(tmp_path, 2), retries=2)(3) == 30
    assert (tmp_path / "calls3").read_text() == "3"
    failed = Retrying(Flaky(tmp_path, 5), retries=2)(4)
    assert failed == TaskFailed("OSError: item 4: attempt 3 failed")
    # a result that says it failed is run again too
    calls: list[int] = []

    def work(i: int) -> str:
        calls.append(i)
        return "bad" if len(calls) < 2 else "good"

    assert Retrying(work, 2, failed=lambda r: None if r == "good" else r)(1) == "good"
    assert calls == [1, 1]

    # bad input is the command's error at once, not retried
    def refuse(i: int) -> int:
        calls.append(i)
        raise ConfigError("world w: bad start")

    calls.clear()
    with pytest.raises(ConfigError, match="bad start"):
        run_tasks(refuse, [1], Execution(retries=2), lambda i, r: None)
    assert calls == [1]


def test_results_are_pooled_in_the_logs_order_bit_for_bit(tmp_path: Path) -> None:
    logs = _logs(tmp_path, 6)
    configs = config_grid([parse_kernel("greedy"), parse_kernel("gaussian")], [1.0, 2.0])
    plan = SweepPlan(RunSpec(configs))
    one = run_sweep(logs, plan)
    two = run_sweep(logs, plan, execution=Execution(jobs=2))
    for f in dataclasses.fields(one.total):
        if f.name not in TIMED:
            assert np.array_equal(getattr(one.total, f.name), getattr(two.total, f.name)), f.name
    assert [r.log for r in two.results] == [str(p) for p in logs]
    assert all(r.sums is None and r.values is not None for r in two.results)  # kept small
    assert [r.metric_values(1)["clearance_p5"] for r in one.results] == [
        r.metric_values(1)["clearance_p5"] for r in two.results
    ]


def test_a_store_keeps_results_and_refuses_another_plan(tmp_path: Path) -> None:
    [log] = _logs(tmp_path, 1, frames=20)
    result = run_sweep([log], SweepPlan(RunSpec(config_grid([parse_kernel("greedy")])))).results[0]
    result = dataclasses.replace(result, values=None, sums=None, error="x.mcap: kept as it was")
    folder = tmp_path / WORK_FOLDER
    store = TaskStore(folder, "plan-a")
    assert not folder.exists()  # nothing saved, nothing made
    store.save(TaskStore.key("x"), result, log_codec())
    assert {p.name for p in folder.iterdir()} == {"store.json", f"{TaskStore.key('x')}.npz"}
    assert TaskStore(folder, "plan-a", resume=True).load(TaskStore.key("x"), log_codec(1)) == result
    with pytest.raises(ConfigError, match="--resume to complete it"):
        TaskStore(folder, "plan-a")
    with pytest.raises(ConfigError, match="had other options"):
        TaskStore(folder, "plan-b", resume=True)
    (folder / f"{TaskStore.key('y')}.npz").write_bytes(b"PK\x03\x04 not a zip")
    store = TaskStore(folder, "plan-a", resume=True)
    assert store.load(TaskStore.key("y"), log_codec()) is None  # run again
    bad = "not a pcavoid task result (not a zip/.npz file)"
    assert store.rejected == [(f"{TaskStore.key('y')}.npz", bad)]
    # a result saved as another task's is not this one's
    (folder / f"{TaskStore.key('x')}.npz").rename(folder / f"{TaskStore.key('z')}.npz")
    assert (
        store.load(TaskStore.key("z"), log_codec()) is None
        and "its key is not this run's" in store.rejected[-1][1]
    )


def test_lists_of_logs(tmp_path: Path) -> None:
    logs = _logs(tmp_path / "data", 3)
    (tmp_path / "lists").mkdir()
    (tmp_path / "lists" / "more.txt").write_text(f"{logs[2]}\n")
    (tmp_path / "lists" / "all.txt").write_text(
        "# the fleet's logs\n../data/log00.mcap\n\n  ../data/log0[01].mcap  \n@more.txt\n"
    )
    assert find_logs([f"@{tmp_path / 'lists' / 'all.txt'}"]) == [
        tmp_path / "lists" / ".." / "data" / "log00.mcap",
        tmp_path / "lists" / ".." / "data" / "log01.mcap",
        logs[2],
    ]
    with pytest.raises(ConfigError, match="cannot read the list of logs"):
        find_logs([f"@{tmp_path / 'nothing.txt'}"])


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return [{k: v for k, v in row.items() if k != "compute_us"} for row in csv.DictReader(f)]


def _interrupt_when_saved(
    args: list[str], cwd: Path, store: Path, at_least: int
) -> subprocess.CompletedProcess[str]:
    """Run ``pcavoid ARGS``; Ctrl-C it once ``store`` holds ``at_least`` results."""
    proc = subprocess.Popen(
        [*pcavoid_command(), *args], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        end = time.monotonic() + 120
        while time.monotonic() < end and proc.poll() is None:
            if store.is_dir() and len(list(store.glob("*.npz"))) >= at_least:
                proc.send_signal(signal.SIGINT)
                break
            time.sleep(0.02)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    return subprocess.CompletedProcess(args, proc.returncode, out, err)


@pytest.mark.parametrize("where", [["--jobs", "1"], ["--jobs", "2"], ["--scheduler", "local:2"]])
def test_a_sweep_cut_off_by_ctrl_c_resumes_to_the_same_results(tmp_path: Path, where: list[str]) -> None:
    if where[0] == "--scheduler":
        pytest.importorskip("distributed", reason="the dask extra: pip install '.[dask]'")
    logs = _logs(tmp_path / "data", 24, frames=300)
    grid = ["--kernel", "greedy", "--kernel", "gaussian", "--alpha", "1,2", *where]
    whole = run_cli(["sweep", str(tmp_path / "data"), *grid, "-o", "whole"], tmp_path, timeout=300)
    assert whole.code == 0, whole.stderr
    out = tmp_path / "cut"
    store = out / WORK_FOLDER
    cut = _interrupt_when_saved(["sweep", str(tmp_path / "data"), *grid, "-o", "cut"], tmp_path, store, 3)
    assert cut.returncode == 130, cut.stderr
    assert "--resume completes the run" in cut.stderr
    assert "Traceback" not in cut.stderr
    done = len(list(store.glob("*.npz")))
    assert 3 <= done < len(logs)
    assert not (out / "results.csv").exists()
    again = run_cli(["sweep", str(tmp_path / "data"), *grid, "-o", "cut"], tmp_path)
    assert again.code == 2 and "--resume" in again.stderr and "Traceback" not in again.stderr
    other = run_cli(["sweep", str(tmp_path / "data"), "--kernel", "box", "-o", "cut", "--resume"], tmp_path)
    assert other.code == 2 and "other options" in other.stderr
    resumed = run_cli(
        ["sweep", str(tmp_path / "data"), *grid, "-o", "cut", "--resume"], tmp_path, timeout=300
    )
    assert resumed.code == 0, resumed.stderr
    assert f"resuming: {done} of {len(logs)} logs were done" in resumed.stderr
    assert _rows(out / "results.csv") == _rows(tmp_path / "whole" / "results.csv")
    assert not store.exists()


def test_a_study_cut_off_resumes_to_the_same_runs(tmp_path: Path) -> None:
    worlds = f"{REPO / 'sample_logs' / 'worlds.json'}"
    args = [
        "simulate",
        worlds,
        "--trials",
        "2",
        "--kernel",
        "greedy",
        "--kernel",
        "gaussian",
        "--keep-logs",
        "none",
    ]
    whole = run_cli([*args, "-o", "whole"], tmp_path, timeout=300)
    assert whole.code == 0, whole.stderr
    store = tmp_path / "cut" / WORK_FOLDER
    cut = _interrupt_when_saved([*args, "-o", "cut"], tmp_path, store, 1)
    assert cut.returncode == 130, cut.stderr
    kept = len(list(store.glob("*.npz")))
    resumed = run_cli([*args, "-o", "cut", "--resume"], tmp_path, timeout=300)
    assert resumed.code == 0, resumed.stderr
    assert f"resuming: {kept} of 4 worlds were done" in resumed.stderr
    whole_runs = (tmp_path / "whole" / "runs.csv").read_text()
    assert (tmp_path / "cut" / "runs.csv").read_text() == whole_runs
    assert not store.exists()


def test_a_logs_partial_travels_small_and_unchanged(tmp_path: Path) -> None:
    [log] = _logs(tmp_path, 1, frames=200)
    plan = SweepPlan(RunSpec(config_grid([parse_kernel("greedy"), parse_kernel("gaussian")], [1.0, 2.0])))
    run = run_sweep([log], plan)
    sums = run.total
    dense = sum(getattr(sums, f.name).nbytes for f in dataclasses.fields(sums) if f.name.endswith("_hist"))
    blob = pickle.dumps(sums)
    assert len(blob) < dense / 20  # the histograms' empty bins are not sent
    back = pickle.loads(blob)
    for f in dataclasses.fields(sums):
        a, b = getattr(sums, f.name), getattr(back, f.name)
        assert np.array_equal(a, b) and getattr(a, "dtype", None) == getattr(b, "dtype", None), f.name
    assert back.clearance_hist.flags.writeable and back.clearance_hist.shape == sums.clearance_hist.shape
    # a full histogram stays dense, and comes back the same
    sums.jitter_hist[:] = 1
    assert np.array_equal(pickle.loads(pickle.dumps(sums)).jitter_hist, sums.jitter_hist)
    # the store keeps it as data (JSON and .npz arrays), small too, and gives back the same arrays
    fresh = sweep_log(log, plan)
    store = TaskStore(tmp_path / WORK_FOLDER, "p")
    store.save(TaskStore.key("a"), fresh, log_codec())
    [saved] = (tmp_path / WORK_FOLDER).glob("*.npz")
    assert saved.stat().st_size < dense / 20
    again = TaskStore(tmp_path / WORK_FOLDER, "p", resume=True).load(TaskStore.key("a"), log_codec())
    assert again is not None and again.sums is not None and fresh.sums is not None
    for f in dataclasses.fields(sums):
        a, b = getattr(fresh.sums, f.name), getattr(again.sums, f.name)
        assert np.array_equal(a, b) and getattr(a, "dtype", None) == getattr(b, "dtype", None), f.name


def test_an_error_that_comes_back_does_not_send_the_user_to_resume(tmp_path: Path) -> None:
    # --strict refuses a damaged log after the good one is saved: resuming would refuse it again
    good = REPO / "sample_logs" / "corridor.mcap"
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(good.read_bytes()[:150_000])  # ends inside a chunk
    args = ["sweep", str(good), str(damaged), "--kernel", "greedy", "--strict", "-o", "sw"]
    first = run_cli(args, tmp_path, timeout=120)
    assert first.code == 1 and "(refused: --strict)" in first.stderr.splitlines()[-1]
    assert "--resume" not in first.stderr
    assert (tmp_path / "sw" / WORK_FOLDER).is_dir()  # the good log's result is kept all the same
