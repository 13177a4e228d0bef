"""``pcavoid simulate`` on hostile worlds: wall time, CPU time and peak memory (run by hand).

    python bench/bench_hostile_worlds.py [--cases dots_map_10k,plain_p2_120mb,...] [--repeats 1]

Builds each case of ``tests/sim/test_hostile_worlds.py`` under ``bench/out/hostile_worlds/``
(``tests/hostile_worlds.py``: up to 200 MB each, removed afterwards), runs the installed
``pcavoid simulate`` in a fresh process under a 6 GiB address space limit (as ``prlimit --as``),
and prints the exit code, the wall time, the CPU time (user + system, ``wait4``), the peak RSS
and the first line of stderr for each. The figures of docs/bad-inputs.md ("Hostile worlds") are
this script's; the "before" column is the issue's (23) or the commit before the limits.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.hostile import Run, run_cli  # noqa: E402
from tests.hostile_worlds import (  # noqa: E402
    big_worlds_file,
    crowded_worlds_file,
    dots_map,
    many_worlds_file,
    plain_map,
    pocket_map,
    walled_map,
)

OUT = Path(__file__).resolve().parent / "out" / "hostile_worlds"
MB = 1_000_000
FAST = ("--kernel", "gaussian", "--trials", "1", "--time-limit", "5", "--keep-logs", "none")
STUCK = ("--start", "5,5,0", "--goal", "20,20", "--reduction", "corridor", "--keep-logs", "none")

#: name: (builder, arguments after the spec, what it cost before)
CASES: dict[str, tuple[Callable[[Path], Path], tuple[str, ...], str]] = {
    "dots_map_10k": (
        lambda d: dots_map(d, 10_000),
        ("--start", "0.02,0.02,0", "--goal", "5,5"),
        "10.8 GB, then out of memory",
    ),
    "dots_map_4k": (
        lambda d: dots_map(d, 4000),
        ("--start", "0.02,0.02,0", "--goal", "5,5"),
        "killed at 300 s",
    ),
    "walled_map_10k": (
        lambda d: walled_map(d, 10_000),
        ("--start", "10,10,0", "--goal", "12,10", *FAST),
        "-",
    ),
    "plain_p2_120mb": (
        lambda d: plain_map(d, 120 * MB),
        ("--start", "10,10,0", "--goal", "12,10", *FAST),
        "2.3 GB",
    ),
    "worlds_200mb": (lambda d: big_worlds_file(d, 200 * MB), (), "4.1 GB"),
    "worlds_16mib_tiny": (lambda d: many_worlds_file(d, (16 << 20) - 100), (), "394 s, 4.0 GB"),
    "cylinders_2_8m": (lambda d: crowded_worlds_file(d, (16 << 20) - 100), (), "-"),
    "stuck_laser_144k": (lambda d: pocket_map(d), STUCK, "220 s"),
    "stuck_sonar_144k": (lambda d: pocket_map(d), (*STUCK, "--sensor", "sonar"), "-"),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", default=",".join(CASES), help="comma-separated case names")
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} ({os.cpu_count()} CPUs)")
    print(f"{'case':<20} {'exit':>4} {'wall s':>7} {'cpu s':>7} {'peak MB':>8}  {'before':<28} first line")
    for name in args.cases.split(","):
        make, extra, before = CASES[name]
        folder = OUT / name
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir(parents=True)
        spec = make(folder)
        runs: list[Run] = []
        for k in range(args.repeats):
            out = folder / f"study{k}"
            runs.append(run_cli(["simulate", str(spec), *extra, "-o", str(out)], folder, timeout=600))
        wall = statistics.median(r.seconds for r in runs)
        cpu = statistics.median(r.cpu_seconds for r in runs)
        peak = max(r.peak_mb for r in runs)
        first = next((line for line in runs[0].stderr.splitlines() if line.strip()), "")
        print(
            f"{name:<20} {runs[0].code:>4} {wall:>7.2f} {cpu:>7.2f} {peak:>8.0f}  {before:<28} {first[:150]}"
        )
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
