"""``pcavoid info`` on a log of many LaserScan topics (run by hand, not by pytest).

    python bench/bench_info_topics.py [--topics 30000,65000] [--repeats 3]

Writes, with the ``mcap`` library, an MCAP of N ``sensor_msgs/msg/LaserScan`` topics of one
36-beam message each (``/scan0`` .. ``/scanN-1``: the corpus entry of
``tests/io/test_hostile_readers.py``) under ``bench/out/``, runs the installed ``pcavoid info LOG``
in a fresh process ``--repeats`` times, and prints for each N the wall time, the CPU time (user +
system, from ``wait4``) and the peak RSS of each run, with their medians. The machine's load
average is printed too: on a shared machine the wall time is the CPU time plus the waiting.
The figures in docs/bad-inputs.md ("info on 30,000 scan topics") are this script's.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

OUT = Path(__file__).resolve().parent / "out"
T0 = 1_700_000_000_000_000_000


def many_topics_mcap(path: Path, n: int) -> Path:
    """An MCAP of ``n`` LaserScan topics, one message each, written by the ``mcap`` library."""
    import numpy as np
    from mcap.writer import Writer

    from pcavoid.io.writers import LaserScanSerializer
    from pcavoid.sim.scenes import profile_scan

    ser = LaserScanSerializer("cdr")
    data = ser(profile_scan(np.linspace(1.0, 6.0, 36), time_ns=T0))
    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="bench_info_topics")
        sid = w.register_schema("sensor_msgs/msg/LaserScan", "ros2msg", ser.msgdef.encode())
        for k in range(n):
            cid = w.register_channel(f"/scan{k}", "cdr", sid)
            w.add_message(cid, log_time=T0 + k, data=data, publish_time=T0 + k)
        w.finish()  # type: ignore[no-untyped-call]
    return path


def pcavoid_command() -> list[str]:
    script = shutil.which("pcavoid") or str(Path(sys.executable).parent / "pcavoid")
    return [script] if Path(script).is_file() else [sys.executable, "-m", "pcavoid_cli.launch"]


def run_info(log: Path) -> tuple[int, float, float, float, int]:
    """Exit code, wall s, CPU s (user + system), peak RSS MiB, lines printed of ``pcavoid info LOG``."""
    out = log.with_suffix(".info.txt")
    t = time.perf_counter()
    with out.open("wb") as fo:
        proc = subprocess.Popen([*pcavoid_command(), "info", str(log)], stdout=fo, stderr=subprocess.PIPE)
        _pid, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    assert proc.stderr is not None
    proc.stderr.close()
    lines = out.read_bytes().count(b"\n")
    code = os.waitstatus_to_exitcode(status)
    return code, wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024, lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--topics", default="30000,65000", help="topic counts, comma-separated")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    OUT.mkdir(exist_ok=True)
    print(f"{os.cpu_count()} CPUs; load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    for n in (int(x) for x in args.topics.split(",")):
        log = OUT / f"topics{n}.mcap"
        if not log.is_file():
            many_topics_mcap(log, n)
        walls, cpus, peaks = [], [], []
        for _ in range(args.repeats):
            code, wall, cpu, peak, lines = run_info(log)
            assert code == 0, f"pcavoid info exited {code}"
            walls.append(wall)
            cpus.append(cpu)
            peaks.append(peak)
            print(f"{n:>7} topics: {wall:5.1f} s wall, {cpu:5.1f} s CPU, {peak:4.0f} MiB peak, {lines} lines")
        print(
            f"{n:>7} topics, median of {args.repeats}: {statistics.median(walls):.1f} s wall"
            f" ({min(walls):.1f}-{max(walls):.1f}), {statistics.median(cpus):.1f} s CPU"
            f" ({min(cpus):.1f}-{max(cpus):.1f}), {statistics.median(peaks):.0f} MiB"
        )
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
