"""A sweep of 100 configurations over 4 sector widths against a sweep of one, as whole processes.

    python bench/bench_sweep_widths.py [--frames 20000] [--repeats 5] [--log PATH] [--threads N]

Both are ``pcavoid sweep`` processes on the same 720-beam MCAP (made once under ``bench/out/``
by :func:`bench_replay.make_log`, unless ``--log`` names one): start-up, reading, every metric
(corridor clearance from the raw beams, jitter, spike injection, timing), the results and the
plots. The grid is the Gaussian kernel at 5 alphas x 5 betas x widths of 2, 3, 4 and 5 degrees;
also timed: its 25 configurations at 5 degrees alone. Runs are interleaved; prints the medians of
wall time and of CPU time (user + system, the children's) and their ratios to one configuration.
``--threads N`` caps the BLAS threads of the children (``OPENBLAS_NUM_THREADS`` and the like):
with 1, CPU time hardly depends on what else the machine runs. Not a unit test: run it by hand,
or from ``run_all.py`` (:func:`measure`, :func:`report`).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_replay import make_log

GRID = ["--kernel", "gaussian", "--alpha", "0.5,1,1.5,2,3", "--beta", "0,0.5,1,2,3"]
CASES: dict[str, list[str]] = {
    "1 configuration": ["--kernel", "gaussian", "--alpha", "1", "--beta", "1", "--sector-width", "5"],
    "25 configurations, 1 width": [*GRID, "--sector-width", "5"],
    "100 configurations, 4 widths": [*GRID, "--sector-width", "2,3,4,5"],
}
#: The command that runs the CLI in a fresh interpreter (the one running this script).
CLI = [sys.executable, "-c", "import sys; from pcavoid_cli.main import main; sys.exit(main())"]


@dataclass
class Timing:
    wall: list[float]
    cpu: list[float]


def child_env(threads: int | None) -> dict[str, str]:
    """The environment of the sweeps: this one, with the BLAS threads capped at ``threads``."""
    env = dict(os.environ)
    if threads is not None:
        for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            env[name] = str(threads)
    return env


def run_once(log: Path, options: list[str], out: Path, env: dict[str, str]) -> tuple[float, float]:
    """(wall, CPU) seconds of one ``pcavoid sweep`` process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run(
        [*CLI, "sweep", str(log), "-o", str(out), *options],
        check=True,
        cwd=out.parent,  # not the checkout: the child imports the installed pcavoid (or PYTHONPATH's)
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def measure(log: Path, repeats: int, threads: int | None = None) -> dict[str, Timing]:
    """Every case ``repeats`` times, interleaved, after one warm-up run of each."""
    times = {name: Timing([], []) for name in CASES}
    env = child_env(threads)
    with tempfile.TemporaryDirectory() as tmp:
        for options in CASES.values():
            run_once(log, options, Path(tmp) / "warm", env)
        for i in range(repeats):
            for name, options in CASES.items():
                wall, cpu = run_once(log, options, Path(tmp) / f"{i}", env)
                times[name].wall.append(wall)
                times[name].cpu.append(cpu)
    return times


def report(times: dict[str, Timing], log: Path, repeats: int) -> list[str]:
    base = times["1 configuration"]
    base_wall, base_cpu = statistics.median(base.wall), statistics.median(base.cpu)
    lines = [f"pcavoid sweep {log.name}: whole processes, median of {repeats} interleaved runs"]
    for name, t in times.items():
        wall, cpu = statistics.median(t.wall), statistics.median(t.cpu)
        lines.append(
            f"  {name:30s} wall {wall:7.3f} s  ratio {wall / base_wall:5.2f}"
            f"   CPU {cpu:7.3f} s  ratio {cpu / base_cpu:5.2f}"
        )
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=20_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--log", type=Path, help="a log to sweep instead of the generated one")
    ap.add_argument("--threads", type=int, help="BLAS threads of the sweeps [the library's default]")
    args = ap.parse_args()
    log = args.log or make_log(args.frames, 720)
    threads = "default" if args.threads is None else args.threads
    print(f"{os.cpu_count()} cores, Python {sys.version.split()[0]}, BLAS threads {threads}, log {log}")
    for line in report(measure(log, args.repeats, args.threads), log, args.repeats):
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
