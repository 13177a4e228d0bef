"""Sweeps on Dask against the process pool, and what the scheduler costs per task.

    python bench/bench_dask.py [--logs 200] [--frames 600] [--repeats 3] [--tasks 2000]

Needs the dask extra (``pip install ".[dask]"``). Parts:

1. whole commands, start-up included, interleaved and repeated: ``pcavoid sweep @LIST`` of
   ``--logs`` small logs (simulated 360-beam corridor runs of ``--frames`` frames, written once
   under ``bench/out/dask_logs/``; two kernels x two alphas) with ``--jobs 2`` and with
   ``--scheduler local:2`` (without its dashboard, as the command runs when stderr is not a
   terminal, and with ``--dashboard``); the results must be equal row for row; prints the
   throughputs (logs/s) and their ratios (the target: Dask at least 0.9 times the pool's);
2. the scheduler's cost, in this process through :class:`pcavoid.runs.dask_pool.DaskPool`: the time
   to start ``local:2`` and check its versions, and per task of ``--tasks`` empty tasks the wall
   time and the CPU time of the client and the scheduler (:func:`scheduler_cost`);
3. from 1 and 2, an estimate on paper of 10,000 logs on 20 workers.

Not a unit test: run it by hand.
"""

from __future__ import annotations

import argparse
import csv
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_replay import OUT

from pcavoid.io.writers import write_mcap
from pcavoid.sim.scenes import LidarModel, corridor_run

GRID = ["--kernel", "greedy", "--kernel", "gaussian", "--alpha", "1,2"]
FLEET_LOGS, FLEET_WORKERS = 10_000, 20


def make_logs(n: int, frames: int) -> Path:
    """``n`` logs of ``frames`` 360-beam scans each, and a list of them; made once."""
    folder = OUT / f"dask_logs_{n}x{frames}"
    listing = folder / "logs.txt"
    if listing.exists():
        return listing
    tmp = folder.with_name(folder.name + ".part")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    lidar = LidarModel(beams=360)
    names = []
    for i in range(n):
        name = f"log{i:04d}.mcap"
        write_mcap(tmp / name, corridor_run(frames, seed=i, lidar=lidar))
        names.append(name)
    (tmp / "logs.txt").write_text("".join(f"{name}\n" for name in names))
    shutil.rmtree(folder, ignore_errors=True)
    tmp.rename(folder)
    return listing


def pcavoid_command() -> list[str]:
    found = shutil.which("pcavoid")
    return [found] if found else [sys.executable, "-m", "pcavoid_cli.launch"]


def sweep(listing: Path, where: list[str], out: Path) -> float:
    t = time.perf_counter()
    subprocess.run(
        [*pcavoid_command(), "sweep", f"@{listing}", *GRID, *where, "-o", str(out)],
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    return time.perf_counter() - t


def rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return [{k: v for k, v in r.items() if k != "compute_us"} for r in csv.DictReader(f)]


def empty(x: int) -> int:
    return x


def scheduler_cost(tasks: int, dashboard: bool) -> tuple[float, float, float]:
    """Seconds to start ``local:2`` (versions checked; with or without its dashboard), and per
    empty task: the wall time through :meth:`DaskPool.map_unordered` (its window of tasks in
    flight: each finished task's round trip before the next is sent), and the CPU time of this
    process, which runs the client and the ``LocalCluster``'s scheduler (what one scheduler pays
    for every task, whatever the number of workers)."""
    from pcavoid.runs.dask_pool import DaskPool

    t = time.perf_counter()
    with DaskPool("local:2", retries=0, dashboard=dashboard) as pool:
        start = time.perf_counter() - t
        list(pool.map_unordered(empty, [(i, i) for i in range(50)]))  # warm: the function is sent once
        t, cpu = time.perf_counter(), time.process_time()
        done = sum(1 for _ in pool.map_unordered(empty, [(i, i) for i in range(tasks)]))
        per_task = (time.perf_counter() - t) / tasks
        cpu_per_task = (time.process_time() - cpu) / tasks
    assert done == tasks
    return start, per_task, cpu_per_task


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--logs", type=int, default=200)
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--tasks", type=int, default=2000)
    args = ap.parse_args()
    listing = make_logs(args.logs, args.frames)
    cases = {
        "--jobs 2": ["--jobs", "2"],
        "--scheduler local:2": ["--scheduler", "local:2"],
        "  with --dashboard": ["--scheduler", "local:2", "--dashboard"],
    }
    times: dict[str, list[float]] = {name: [] for name in cases}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            for i, (name, where) in enumerate(cases.items()):
                times[name].append(sweep(listing, where, Path(tmp) / f"{r}-{i}"))
        a, b = (rows(Path(tmp) / f"0-{i}" / "results.csv") for i in (0, 1))
        assert a == b and len(a) == (args.logs + 1) * 4, "the two sweeps differ"
    print(
        f"pcavoid sweep @LIST of {args.logs} logs x {args.frames} frames x 360 beams (2 kernels x 2 alphas),"
        f" whole commands, median of {args.repeats} interleaved (results equal row for row):"
    )
    med = {name: statistics.median(ts) for name, ts in times.items()}
    for name, ts in times.items():
        spread = f"({min(ts):.2f}-{max(ts):.2f})"
        print(f"  {name:20s} {med[name]:6.2f} s {spread}  {args.logs / med[name]:6.1f} logs/s")
    pool = times["--jobs 2"]
    for name in list(cases)[1:]:
        ratio = med["--jobs 2"] / med[name]
        paired = statistics.median(j / d for j, d in zip(pool, times[name], strict=True))
        print(
            f"  Dask ({name.strip()}) throughput / process pool throughput: {ratio:.2f} of the medians,"
            f" {paired:.2f} the median of the rounds' (target: at least 0.9)"
        )

    for dashboard in (True, False):  # the estimate below: without it, as the command runs unattended
        start, per_task, cpu_per_task = scheduler_cost(args.tasks, dashboard)
        print(
            f"DaskPool('local:2', dashboard={dashboard}): {start:.2f} s to start and check versions;"
            f" {args.tasks} empty tasks: {per_task * 1e3:.2f} ms wall per task through map_unordered,"
            f" {cpu_per_task * 1e3:.2f} ms CPU per task of the client and scheduler"
        )

    # On paper: each log's compute, from the pool's run (2 workers busy), plus the scheduler's
    # per-task CPU, which one scheduler pays for every task in turn.
    per_log = med["--jobs 2"] * 2 / args.logs  # worker-seconds per log, start-up spread over them
    compute = FLEET_LOGS * per_log / FLEET_WORKERS
    scheduling = FLEET_LOGS * cpu_per_task
    print(
        f"estimate, {FLEET_LOGS} such logs on {FLEET_WORKERS} workers: {per_log:.3f} worker-s per log ->"
        f" {compute:.0f} s of compute, the scheduler busy {scheduling:.0f} s of it"
        f" ({scheduling / compute:.0%}; overlapped with the workers), plus {start:.1f} s to start:"
        f" about {max(compute, scheduling) + start:.0f} s"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
