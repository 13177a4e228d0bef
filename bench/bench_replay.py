"""Replay throughput against a bare ``mcap`` iteration over the same file, in one run.

    python bench/bench_replay.py [--frames 20000] [--beams 720] [--repeats 5]

Writes (once) a plain MCAP of simulated 720-beam LaserScans under ``bench/out/``, then times,
interleaved and repeated: (a) a bare ``mcap`` ``iter_messages`` loop that decodes nothing, and
(b) ``pcavoid.jobs.replay.replay`` with the greedy and Gaussian kernels writing the CSV decision table.
Prints the medians (frames/s) and their ratio. Not a unit test: run it by hand.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from mcap.reader import make_reader

from pcavoid.core import config_grid, parse_kernel
from pcavoid.frames.spec import RunSpec
from pcavoid.io.writers import write_mcap
from pcavoid.jobs.replay import replay
from pcavoid.outputs.decision_table import DecisionWriter
from pcavoid.outputs.files import atomic_output
from pcavoid.sim.scenes import LidarModel, corridor_run

OUT = Path(__file__).resolve().parent / "out"


def make_log(frames: int, beams: int) -> Path:
    path = OUT / f"scans{beams}_{frames}.mcap"
    if not path.exists():
        OUT.mkdir(parents=True, exist_ok=True)
        lidar = LidarModel(beams=beams, fov_deg=360.0)
        tmp = path.with_suffix(".partial")
        t = time.perf_counter()
        write_mcap(tmp, corridor_run(frames, lidar=lidar, seed=1))
        tmp.rename(path)
        print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB) in {time.perf_counter() - t:.1f} s")
    return path


def bare_mcap(path: Path) -> int:
    n = 0
    with path.open("rb") as f:
        for _schema, _channel, _message in make_reader(f).iter_messages():
            n += 1
    return n


def pcavoid_replay(path: Path, with_output: bool = True) -> int:
    run = RunSpec(config_grid([parse_kernel("greedy"), parse_kernel("gaussian")]))
    if not with_output:
        return replay(path, run).frames
    with tempfile.TemporaryDirectory() as tmp, atomic_output(Path(tmp) / "d.csv") as stream:
        writer = DecisionWriter(stream, "csv", run.configs)
        outcome = replay(path, run, sinks=[writer.write])
    return outcome.frames


def timed(fn: Callable[[], int]) -> tuple[float, int]:
    t = time.perf_counter()
    n = fn()
    return time.perf_counter() - t, n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=20_000)
    ap.add_argument("--beams", type=int, default=720)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    path = make_log(args.frames, args.beams)
    cpu = platform.processor() or platform.machine()
    print(f"machine: {cpu}, {os.cpu_count()} cores, Python {sys.version.split()[0]}")
    cases: dict[str, Callable[[], int]] = {
        "bare mcap iter_messages": lambda: bare_mcap(path),
        "pcavoid replay (2 kernels, CSV out)": lambda: pcavoid_replay(path),
        "pcavoid replay (2 kernels, summary only)": lambda: pcavoid_replay(path, with_output=False),
    }
    for fn in cases.values():  # warm caches and imports once
        fn()
    times: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(args.repeats):
        for name, fn in cases.items():
            dt, n = timed(fn)
            assert n == args.frames, (name, n)
            times[name].append(dt)
    base = statistics.median(times["bare mcap iter_messages"])
    print(f"{args.frames} frames x {args.beams} beams, median of {args.repeats} interleaved runs")
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"  {name:42s} {med:7.3f} s  {args.frames / med:9.0f} frames/s  ratio {base / med:5.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
