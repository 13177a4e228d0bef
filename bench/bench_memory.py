"""Peak memory of ``pcavoid replay`` as the log grows tenfold (run by hand, not by pytest).

    python bench/bench_memory.py [--frames 2000] [--factor 10]

Writes two 720-beam MCAP logs (N and factor x N frames) under ``bench/out/``, replays each in a
fresh process with two kernels writing CSV, and prints each run's peak RSS and their ratio.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_replay import make_log


def peak_rss_kb(log: Path) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        code = (
            "import sys\n"
            "from pcavoid_cli.main import main\n"
            "try:\n"
            f"    main(['replay', {str(log)!r}, '--no-return', 'nan', '-o', {tmp + '/d.csv'!r}])\n"
            "except SystemExit:\n"
            "    pass\n"
            # VmHWM: this process's own peak (ru_maxrss would carry the parent's over fork+exec)
            "hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM:')][0].split()[1]\n"
            "print(hwm, file=sys.stderr)\n"
        )
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return int(out.stderr.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--factor", type=int, default=10)
    args = ap.parse_args()
    small = make_log(args.frames, 720)
    large = make_log(args.frames * args.factor, 720)
    a, b = peak_rss_kb(small), peak_rss_kb(large)
    print(f"{args.frames:>7} frames: peak RSS {a / 1024:.1f} MiB")
    print(f"{args.frames * args.factor:>7} frames: peak RSS {b / 1024:.1f} MiB")
    print(f"growth for a {args.factor}x longer log: {100 * (b - a) / a:+.1f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
