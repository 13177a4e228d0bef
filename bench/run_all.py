"""The performance harness: every target of the "fast" issue, each as a ratio measured in one run.

    python bench/run_all.py [--frames 50000] [--repeats 5]

Generates its logs under ``bench/out/`` (once; 720-beam simulated scans), runs each comparison
several times interleaved, and prints medians and ratios:

1. replay of a plain MCAP (two kernels) against a bare ``mcap`` ``iter_messages`` loop;
2. replay of a ROS 1 bag of the same scans against a rosbags ``AnyReader`` loop that only
   deserializes each message;
3. a sweep of 100 configurations against a sweep of one;
4. peak RSS of replay on a log ten times longer;
5. start-up: what ``pcavoid --help`` and ``pcavoid info`` import, and how long they take;
6. whole processes, as a user runs them (``--whole`` runs only this part): the installed
   ``pcavoid`` console script, wall clock, start-up included:

   a. start-up: ``pcavoid replay`` on a 10-frame log (``sample_logs/paper_profile.mcap``),
      beside what ``python -c pass`` and ``python -c "import numpy"`` cost on the machine; the
      figure to hold (within 50 ms) is PAIRED: ``pcavoid replay`` and ``python -c "import
      numpy"`` run back to back as whole processes, many pairs (which goes first alternates),
      and the median of the pair differences with its 25-75 % range, so that the machine's
      drift (load, frequency, cache) cancels instead of landing in one median but not the
      other (``--startup`` runs only this);
   b. ``pcavoid replay LOG -o out.csv`` (two kernels) against a ``python -c`` process that opens
      LOG with the ``mcap`` library and iterates its messages;
   c. ``pcavoid sweep`` of 100 configurations (gaussian, 5 alphas x 5 betas x 4 widths) against
      one, on the 20,000-frame log.

   The environment is the caller's without the BLAS/OpenMP thread variables (what a user who
   set none gets: the console script then picks one thread, see ``pcavoid_cli/launch.py``).
   The installed package's bytecode is compiled first, as ``pip install`` does (an editable
   install under ``PYTHONDONTWRITEBYTECODE`` would otherwise compile every module every run).

Not a unit test: run it by hand (it takes a few minutes, most of it making the logs once).
"""

from __future__ import annotations

import argparse
import compileall
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NamedTuple

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_memory import peak_rss_kb
from bench_replay import OUT, bare_mcap, make_log, pcavoid_replay
from pcavoid_cli.launch import THREAD_VARIABLES

from pcavoid.core import config_grid, parse_kernel
from pcavoid.frames.spec import RunSpec
from pcavoid.io.sources import open_log
from pcavoid.io.writers import write_ros1_bag
from pcavoid.jobs.sweep import SweepPlan, sweep_log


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


HEAVY = ("matplotlib", "pcavoid.jobs.sweep", "pcavoid.reports", "pcavoid.core.metrics")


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


SAMPLE_LOGS = Path(__file__).resolve().parents[1] / "sample_logs"
BARE_MCAP = (
    "import sys\n"
    "from mcap.reader import make_reader\n"
    "with open(sys.argv[1], 'rb') as f:\n"
    "    n = sum(1 for _ in make_reader(f).iter_messages())\n"
    "print(n)\n"
)
SWEEP_100 = ["--alpha", "0.5,1,1.5,2,3", "--beta", "0,0.5,1,2,3", "--sector-width", "2,3,4,5"]
SWEEP_1 = ["--alpha", "1", "--beta", "1", "--sector-width", "5"]


def console_script() -> str:
    """The installed ``pcavoid`` command of this interpreter's environment."""
    beside = Path(sys.executable).with_name("pcavoid")
    found = str(beside) if beside.is_file() else shutil.which("pcavoid")
    if not found:
        raise SystemExit("no installed pcavoid console script: python -m pip install .")
    return found


def user_env() -> dict[str, str]:
    """The caller's environment without thread variables: what a user who set none runs with."""
    return {k: v for k, v in os.environ.items() if k not in THREAD_VARIABLES}


def compile_installed() -> None:
    """Compile the installed pcavoid's bytecode, as ``pip install`` does (a no-op when current)."""
    code = "import pcavoid, pcavoid_cli; print(pcavoid.__path__[0]); print(pcavoid_cli.__path__[0])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd="/")
    for folder in out.stdout.split():
        compileall.compile_dir(folder, quiet=1)


def wall(cmd: Sequence[str], env: dict[str, str] | None = None, fresh: str | None = None) -> float:
    """Wall time of one process (its output discarded; its errors shown if it fails).

    ``fresh``: a file removed first (untimed), so that each run writes a new output file.
    """
    if fresh:
        Path(fresh).unlink(missing_ok=True)
    t = time.perf_counter()
    proc = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env or user_env())
    took = time.perf_counter() - t
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} exited {proc.returncode}: {proc.stderr.decode()[-2000:]}")
    return took


def interleaved_processes(cases: dict[str, Callable[[], float]], repeats: int) -> dict[str, float]:
    """Median wall time of each case, run in turn ``repeats`` times after one warm-up round."""
    for fn in cases.values():
        fn()  # warm up: the page cache, bytecode
    times: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(repeats):
        for name, fn in cases.items():
            times[name].append(fn())
    return {k: statistics.median(v) for k, v in times.items()}


class Paired(NamedTuple):
    """The differences of pairs ``a - b``: median and 25 % / 75 % quantiles, seconds."""

    median: float
    q1: float
    q3: float

    @classmethod
    def of(cls, diffs: Sequence[float]) -> Paired:
        q1, _, q3 = statistics.quantiles(diffs, n=4)
        return cls(statistics.median(diffs), q1, q3)

    def __str__(self) -> str:
        return f"{self.median * 1e3:4.0f} ms (25-75 %: {self.q1 * 1e3:.0f} to {self.q3 * 1e3:.0f} ms)"


def paired_difference(
    a: Callable[[], float], b: Callable[[], float], pairs: int
) -> tuple[Paired, float, float]:
    """``a() - b()`` over ``pairs`` back-to-back pairs (:class:`Paired`), and the median of ``a``
    and of ``b`` themselves.

    One warm-up pair first; the order within a pair alternates, so that neither side always
    runs on the heels of the other.
    """
    a(), b()
    runs: list[tuple[float, float]] = []
    for i in range(pairs):
        if i % 2:
            tb, ta = b(), a()
        else:
            ta, tb = a(), b()
        runs.append((ta, tb))
    diffs = Paired.of([ta - tb for ta, tb in runs])
    return diffs, statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs)


def paired_startup(pairs: int) -> None:
    """Part 6a's figure: ``pcavoid replay`` on the 10-frame log minus ``python -c "import numpy"``
    (the issue's bar), and minus the same with ``OPENBLAS_NUM_THREADS=1``: the console script
    runs with one BLAS thread (``pcavoid_cli/launch.py``), and plain numpy's thread start-up on a
    busy machine of few cores makes its time bimodal, one mode some 50 ms above the other."""
    compile_installed()
    pcavoid = console_script()
    tiny = SAMPLE_LOGS / "paper_profile.mcap"
    one_thread = {**user_env(), "OPENBLAS_NUM_THREADS": "1"}
    with tempfile.TemporaryDirectory() as tmp:
        out = str(Path(tmp) / "d.csv")
        for label, env in (("import numpy", None), ("the same, 1 BLAS thread", one_thread)):
            diffs, replay, numpy = paired_difference(
                lambda: wall([pcavoid, "replay", str(tiny), "-o", out], fresh=out),
                lambda env=env: wall([sys.executable, "-c", "import numpy"], env),  # type: ignore[misc]
                pairs,
            )
            print(
                f"     paired, {pairs} pairs: replay - {label:24s} {diffs}  (target <= 50 ms;"
                f" medians {replay:.3f} s, {numpy:.3f} s)"
            )


def whole_processes(log: Path, slog: Path, frames: int, sweep_frames: int, repeats: int, pairs: int) -> None:
    compile_installed()
    pcavoid = console_script()
    py = sys.executable
    tiny = SAMPLE_LOGS / "paper_profile.mcap"
    one_thread = {**user_env(), "OPENBLAS_NUM_THREADS": "1"}
    with tempfile.TemporaryDirectory() as tmp:
        out = str(Path(tmp) / "d.csv")
        n = max(11, 4 * repeats + 1)
        t = interleaved_processes(
            {
                "pass": lambda: wall([py, "-c", "pass"]),
                "numpy": lambda: wall([py, "-c", "import numpy"]),
                "numpy1": lambda: wall([py, "-c", "import numpy"], one_thread),
                "help": lambda: wall([pcavoid, "--help"]),
                "replay": lambda: wall([pcavoid, "replay", str(tiny), "-o", out], fresh=out),
            },
            n,
        )
        print(f"\n6. whole processes: {pcavoid}, wall clock, start-up included")
        print(f"  a. start-up (median of {n})")
        print(f"     python -c pass                         {t['pass']:7.3f} s")
        print(f"     python -c 'import numpy'               {t['numpy']:7.3f} s")
        print(f"     the same, OPENBLAS_NUM_THREADS=1       {t['numpy1']:7.3f} s")
        print(f"     pcavoid --help                         {t['help']:7.3f} s")
        print(f"     pcavoid replay {tiny.name} -o d.csv {t['replay']:7.3f} s  (target <= 0.12 s)")
        paired_startup(pairs)

        t = interleaved_processes(
            {
                "bare": lambda: wall([py, "-c", BARE_MCAP, str(log)]),
                "replay": lambda: wall([pcavoid, "replay", str(log), "-o", out], fresh=out),
            },
            repeats,
        )
        print(f"  b. {log.name}: {frames} frames x 720 beams (median of {repeats})")
        print(row("python -c: mcap iter_messages", t["bare"], frames))
        print(row("pcavoid replay -o d.csv", t["replay"], frames, t["bare"] / t["replay"]) + "  (>= 0.9)")

        def sweep(grid: list[str]) -> float:
            folder = Path(tmp) / "sweep"  # a new folder each time, as a first sweep makes it
            try:
                return wall([pcavoid, "sweep", str(slog), "-o", str(folder), "--kernel", "gaussian", *grid])
            finally:
                shutil.rmtree(folder, ignore_errors=True)

        t = interleaved_processes({"one": lambda: sweep(SWEEP_1), "hundred": lambda: sweep(SWEEP_100)}, 3)
        print(f"  c. pcavoid sweep, {slog.name}: {sweep_frames} frames (median of 3)")
        print(f"     1 configuration (--alpha 1 --beta 1 --sector-width 5)  {t['one']:7.3f} s")
        print(
            f"     100 configurations (5 alphas x 5 betas x 4 widths)     {t['hundred']:7.3f} s"
            f"  ratio {t['hundred'] / t['one']:.2f}  (<= 2)"
        )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=50_000)
    ap.add_argument("--sweep-frames", type=int, default=20_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--whole", action="store_true", help="run only part 6, the whole-process timings")
    ap.add_argument("--startup", action="store_true", help="run only part 6a's paired start-up figure")
    ap.add_argument("--pairs", type=int, default=41, help="pairs of processes for the start-up figure")
    args = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    cpu = platform.processor() or platform.machine()
    print(f"machine: {cpu}, {os.cpu_count()} cores, Python {sys.version.split()[0]}, {platform.system()}")

    if args.startup:
        print("6a. start-up, whole processes, wall clock")
        paired_startup(args.pairs)
        return 0
    log = make_log(args.frames, 720)
    if args.whole:
        slog = make_log(args.sweep_frames, 720)
        whole_processes(log, slog, args.frames, args.sweep_frames, args.repeats, args.pairs)
        return 0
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
            "one": lambda: sweep_log(slog, SweepPlan(RunSpec(one))),
            "hundred": lambda: sweep_log(slog, SweepPlan(RunSpec(hundred))),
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

    whole_processes(log, slog, args.frames, args.sweep_frames, args.repeats, args.pairs)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
