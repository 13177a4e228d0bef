"""A sweep of 100 configurations against a sweep of one, over the same log, in one run.

    python bench/bench_sweep.py [--frames 20000] [--repeats 3]

Both sweeps read and decode the 720-beam MCAP once and compute every metric (corridor
clearance from the raw beams, jitter, spike injection, timing). Interleaved runs; prints the
medians and their ratio. Not a unit test: run it by hand.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_replay import make_log

from pcavoid.core import config_grid, parse_kernel
from pcavoid.frames.spec import RunSpec
from pcavoid.jobs.sweep import SweepPlan, sweep_log

KERNELS = ("greedy", "gaussian", "gaussian:w=2", "rational", "triangular")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=20_000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    log = make_log(args.frames, 720)
    kernels = [parse_kernel(k) for k in KERNELS]
    hundred = config_grid(kernels, [0.5, 1, 2, 3, 4], [0, 1, 2, 3], [5.0])
    one = config_grid([parse_kernel("gaussian")])
    assert len(hundred) == 100
    cases = {"1 configuration": one, "100 configurations": hundred}
    times: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(args.repeats):
        for name, configs in cases.items():
            t = time.perf_counter()
            result = sweep_log(log, SweepPlan(RunSpec(configs)))
            times[name].append(time.perf_counter() - t)
            assert result.error is None and result.sums is not None
            assert int(result.sums.frames[0]) == args.frames
    base = statistics.median(times["1 configuration"])
    print(f"{args.frames} frames x 720 beams, median of {args.repeats} interleaved runs")
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"  {name:20s} {med:7.3f} s  {args.frames / med:8.0f} frames/s  ratio {med / base:5.2f}")
    print("  (grid: 5 kernels x 5 alphas x 4 betas, 5 deg sectors)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
