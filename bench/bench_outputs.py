"""Whole ``pcavoid replay`` commands by output format, start-up included.

    python bench/bench_outputs.py [--frames 50000] [--beams 720] [--repeats 3]

On the benchmark log of ``bench_replay.make_log`` (simulated 720-beam scans, written once under
``bench/out/``), times ``pcavoid replay LOG --kernel greedy --kernel gaussian`` as subprocesses,
interleaved and repeated: without output, and with ``-o d.csv``, ``-o d.parquet``, ``-o d.mcap``,
each from the same state (:func:`settle`: a first write, not an overwrite).
Prints the medians (and ranges), the MCAP's cost over the replay's own time,
``(mcap - none) / none`` (the target: at most 2), and Parquet against CSV, each also as the
median of the rounds' own ratios (a round's runs ran next to each other, under the same load:
this machine's speed drifts by a third within minutes). Not a unit test.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_replay import make_log

OUTPUTS = ("none", "csv", "parquet", "mcap")


def pcavoid_command() -> list[str]:
    found = shutil.which("pcavoid")
    return [found] if found else [sys.executable, "-m", "pcavoid_cli.launch"]


def settle(target: Path) -> None:
    """Each run starts from the same state: the previous output removed (deleting a 180 MB file,
    which a rename over it does, took 0.05 to 0.35 s here) and the kernel's dirty pages written
    out (the previous run's writeback otherwise competes with this run for the CPU)."""
    target.unlink(missing_ok=True)
    os.sync()
    time.sleep(0.2)


def timed(command: list[str]) -> float:
    t = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=50_000)
    parser.add_argument("--beams", type=int, default=720)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    log = make_log(args.frames, args.beams)
    base = [*pcavoid_command(), "replay", str(log), "--kernel", "greedy", "--kernel", "gaussian"]
    times: dict[str, list[float]] = {name: [] for name in OUTPUTS}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeats):
            for name in OUTPUTS:
                target = Path(tmp) / f"d.{name}"
                extra = [] if name == "none" else ["-o", str(target)]
                settle(target)
                times[name].append(timed(base + extra))
        sizes = {name: (Path(tmp) / f"d.{name}").stat().st_size for name in OUTPUTS[1:]}
    med = {name: statistics.median(ts) for name, ts in times.items()}
    print(f"pcavoid replay {log.name} (greedy + gaussian), whole commands, median of {args.repeats}:")
    for name in OUTPUTS:
        size = f"  {sizes[name] / 1e6:.1f} MB" if name in sizes else ""
        print(
            f"  {name:8s} {med[name]:.3f} s  (range {min(times[name]):.3f} to {max(times[name]):.3f}){size}"
        )
    # paired: the runs of one round ran next to each other, under the same load on the machine
    mcap_cost = [(m - n) / n for m, n in zip(times["mcap"], times["none"], strict=True)]
    parquet_csv = [p / c for p, c in zip(times["parquet"], times["csv"], strict=True)]
    print(
        f"MCAP's cost over the replay: (mcap - none) / none = {(med['mcap'] - med['none']) / med['none']:.2f}"
        f" of the medians, {statistics.median(mcap_cost):.2f} the median of the rounds'"
        f" ({min(mcap_cost):.2f} to {max(mcap_cost):.2f}; target <= 2)"
    )
    print(
        f"Parquet against CSV: {med['parquet'] / med['csv']:.2f}x the time of the medians,"
        f" {statistics.median(parquet_csv):.2f}x the median of the rounds'"
        f" ({min(parquet_csv):.2f} to {max(parquet_csv):.2f}; target <= 1)"
    )


if __name__ == "__main__":
    main()
