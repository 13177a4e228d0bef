"""What a report costs beyond the replay it needs, for a short and a ten times longer log.

    python bench/bench_report.py [--frames 2000] [--factor 10] [--repeats 3]

For each log (720-beam MCAPs under ``bench/out/``), times ``pcavoid.jobs.replay.replay`` with six
configurations and ``pcavoid.reports.report.build_report`` with the same configurations,
interleaved; prints the medians and the difference (the drawing), which should not grow with
the log's length. Not a unit test: run it by hand.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_replay import make_log

from pcavoid.core import Settings, config_grid, parse_kernel
from pcavoid.frames.spec import RunSpec
from pcavoid.jobs.replay import replay
from pcavoid.reports.report import build_report


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--factor", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    configs = config_grid([parse_kernel(k) for k in ("greedy", "gaussian", "rational")], alphas=[1.0, 2.0])
    settings = Settings()
    rows = []
    for frames in (args.frames, args.frames * args.factor):
        log = make_log(frames, 720)
        rep_t, rpt_t = [], []
        for _ in range(args.repeats + 1):
            t = time.perf_counter()
            replay(log, RunSpec(configs, settings))
            rep_t.append(time.perf_counter() - t)
            with tempfile.TemporaryDirectory() as tmp:
                t = time.perf_counter()
                result = build_report(log, Path(tmp), RunSpec(configs, settings))
                rpt_t.append(time.perf_counter() - t)
                n_files = len(result.files)
        rep, rpt = statistics.median(rep_t[1:]), statistics.median(rpt_t[1:])  # first run warms up
        rows.append((frames, rep, rpt, n_files))
    print(f"{len(configs)} configurations, median of {args.repeats} runs")
    for frames, rep, rpt, n_files in rows:
        print(
            f"  {frames:>6} frames: replay {rep:6.3f} s  report {rpt:6.3f} s  "
            f"beyond replay {rpt - rep:6.3f} s  ({n_files} files)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
