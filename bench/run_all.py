"""The performance harness: every target of the "fast" issue, each as a ratio measured in one run.

    python bench/run_all.py [--frames 50000] [--repeats 5]

Generates its logs under ``bench/out/`` (once; 720-beam simulated scans), runs each comparison
several times interleaved, and prints medians and ratios:

1. replay of a plain MCAP (two kernels) against a bare ``mcap`` ``iter_messages`` loop;
2. replay of a ROS 1 bag of the same scans against a rosbags ``AnyReader`` loop that only
   deserializes each message;
3. a sweep of 100 configurations against a sweep of one;
4. peak RSS of replay on a log ten times longer;
5. start-up: what ``pcavoid --help`` and ``pcavoid info`` import, and how long they take.

Not a unit test: run it by hand (it takes a few minutes, most of it making the logs once).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_memory import peak_rss_kb
from bench_replay import OUT, bare_mcap, make_log, pcavoid_replay

from pcavoid.core import Settings, config_grid, parse_kernel
from pcavoid.core.metrics import MetricOptions
from pcavoid.io.sources import open_log
from pcavoid.io.writers import write_ros1_bag
from pcavoid.sweep import sweep_log


def ros1_twin(mcap: Path) -> Path:
    """A ROS 1 bag holding exactly the scans of ``mcap`` (written once, by rosbags)."""
    path = mcap.with_suffix(".bag")
    if not path.exists():
        from pcavoid.io.scans import iter_scans, select_topics

        tmp = path.with_suffix(".partial")
        tmp.unlink(missing_ok=True)
        with open_log(mcap) as reader:
            write_ros1_bag(tmp, iter_scans(reader, select_topics(reader)))
        tmp.rename(path)
    return path


def anyreader_deserialize(path: Path) -> int:
    from rosbags.highlevel import AnyReader

    n = 0
    with AnyReader([path]) as reader:
        for conn, _t, raw in reader.messages(connections=reader.connections):
            reader.deserialize(raw, conn.msgtype)
            n += 1
    return n


def interleaved(cases: dict[str, Callable[[], object]], repeats: int) -> dict[str, float]:
    for fn in cases.values():
        fn()  # warm up: imports, caches
    times: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(repeats):
        for name, fn in cases.items():
            t = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t)
    return {k: statistics.median(v) for k, v in times.items()}


def row(label: str, seconds: float, frames: int, ratio: float | None = None) -> str:
    text = f"  {label:32s} {seconds:7.3f} s  {frames / seconds:9.0f} frames/s"
    return text if ratio is None else f"{text}  ratio {ratio:.2f}"


HEAVY = ("matplotlib", "pcavoid.sweep", "pcavoid.report", "pcavoid.core.metrics")


def startup() -> list[str]:
    lines = []
    sample = Path(__file__).resolve().parents[1] / "sample_logs" / "corridor.mcap"
    for args in (["--help"], ["info", str(sample)]):
        code = (
            "import sys, time\n"
            "t = time.perf_counter()\n"
            "from pcavoid_cli.main import main\n"
            "try:\n"
            f"    main({args!r})\n"
            "except SystemExit:\n"
            "    pass\n"
            f"heavy = sorted(m for m in {HEAVY!r} if m in sys.modules)\n"
            "print(f'{time.perf_counter() - t:.3f}', ','.join(heavy) or 'none', file=sys.stderr)\n"
        )
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
        seconds, heavy = out.stderr.strip().splitlines()[-1].split()
        lines.append(f"  pcavoid {args[0]:6s} {seconds} s in-process; loads of {', '.join(HEAVY)}: {heavy}")
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=50_000)
    ap.add_argument("--sweep-frames", type=int, default=20_000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    cpu = platform.processor() or platform.machine()
    print(f"machine: {cpu}, {os.cpu_count()} cores, Python {sys.version.split()[0]}, {platform.system()}")

    log = make_log(args.frames, 720)
    t = interleaved(
        {
            "bare": lambda: bare_mcap(log),
            "csv": lambda: pcavoid_replay(log),
            "summary": lambda: pcavoid_replay(log, with_output=False),
        },
        args.repeats,
    )
    print(f"\n1. MCAP, {args.frames} frames x 720 beams, 2 kernels (median of {args.repeats})")
    print(row("bare mcap iter_messages", t["bare"], args.frames))
    print(row("replay, CSV out", t["csv"], args.frames, t["bare"] / t["csv"]))
    print(row("replay, summary only", t["summary"], args.frames, t["bare"] / t["summary"]))

    bag = ros1_twin(log)
    t = interleaved(
        {
            "anyreader": lambda: anyreader_deserialize(bag),
            "csv": lambda: pcavoid_replay(bag),
            "summary": lambda: pcavoid_replay(bag, with_output=False),
        },
        3,
    )
    print("\n2. ROS 1 bag of the same scans (median of 3)")
    print(row("rosbags AnyReader + deserialize", t["anyreader"], args.frames))
    print(row("replay, CSV out", t["csv"], args.frames, t["anyreader"] / t["csv"]))
    print(row("replay, summary only", t["summary"], args.frames, t["anyreader"] / t["summary"]))

    slog = make_log(args.sweep_frames, 720)
    kernels = [parse_kernel(k) for k in ("greedy", "gaussian", "gaussian:w=2", "rational", "triangular")]
    hundred = config_grid(kernels, [0.5, 1, 2, 3, 4], [0, 1, 2, 3], [5.0])
    one = config_grid([parse_kernel("gaussian")])
    t = interleaved(
        {
            "one": lambda: sweep_log(slog, one, Settings(), MetricOptions()),
            "hundred": lambda: sweep_log(slog, hundred, Settings(), MetricOptions()),
        },
        3,
    )
    print(f"\n3. sweep, {args.sweep_frames} frames (median of 3)")
    print(f"  1 configuration     {t['one']:7.3f} s")
    print(f"  100 configurations  {t['hundred']:7.3f} s  ratio {t['hundred'] / t['one']:.2f}")

    small = make_log(args.frames // 10, 720)
    a, b = peak_rss_kb(small), peak_rss_kb(log)
    print("\n4. peak RSS of `pcavoid replay -o d.csv`")
    print(f"  {args.frames // 10:>6} frames {a / 1024:6.1f} MiB")
    print(f"  {args.frames:>6} frames {b / 1024:6.1f} MiB  growth {100 * (b - a) / a:+.1f} %")

    print("\n5. start-up")
    for line in startup():
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
