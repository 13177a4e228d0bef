"""Closed-loop simulation speed (issue 13): one robot, robots in lockstep, and a whole study.

    python bench/bench_sim.py [--worlds 20] [--study] [--study-worlds barn:1-119] [--jobs 2]

1. one robot: every run of one configuration (gaussian) and one seed on the first ``--worlds``
   BARN worlds (720 beams over 270 deg, no noise), one at a time in this process: simulation
   steps per second (sense, bin, decide, control, collision checks along the motion), one
   core (one BLAS thread).
2. lockstep: N runs of one world stepped together (N seeds with light noise, so that they
   drive apart), for N = 1 .. 64: robot-steps per second against N.
3. ``--study``: the whole ``pcavoid simulate`` command, as a user runs it, on 100 BARN worlds
   (``barn:1-119``: the shipped set lacks every 6th world) x 6 configurations x 3 trials,
   ``--jobs 2``; wall clock, start-up and writing included (the issue's 10-minute budget).

Not a unit test: run it by hand; the README's figures come from it.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from pcavoid.core.engine import Config, Settings
from pcavoid.core.kernels import parse_kernel
from pcavoid.io.worlds import load_worlds
from pcavoid.sim.loop import SimSettings, simulate_world
from pcavoid.sim.sensors import Noise

STUDY_KERNELS = "greedy,gaussian,rational,triangular,box,erosion"


def one_robot(worlds: str) -> None:
    loaded = load_worlds(worlds)
    cfg = [Config(parse_kernel("gaussian"))]
    steps, seconds = 0, 0.0
    outcomes: dict[str, int] = {}
    for world in loaded:
        t0 = time.perf_counter()
        [run] = simulate_world(world, cfg, [0], Settings(), SimSettings())
        seconds += time.perf_counter() - t0
        steps += run.steps
        outcomes[run.outcome.value] = outcomes.get(run.outcome.value, 0) + 1
    print(f"1. one robot, {len(loaded)} worlds ({worlds}), 720 beams, gaussian:")
    print(f"   {steps} steps in {seconds:.2f} s")
    print(f"   {steps / seconds:8.0f} steps/s   (target >= 500)   outcomes {outcomes}")


def lockstep(world_spec: str) -> None:
    [world] = load_worlds(world_spec)
    cfg = [Config(parse_kernel("gaussian"))]
    sim = SimSettings(noise=Noise(sigma=0.02, dropout=0.01), time_limit=20.0)
    print(f"2. lockstep on {world.name}: N seeds stepped together (light noise), 20 s limit")
    print("   N   robot-steps   seconds   robot-steps/s")
    for n in (1, 2, 4, 8, 16, 32, 64):
        t0 = time.perf_counter()
        runs = simulate_world(world, cfg, list(range(n)), Settings(), sim)
        dt = time.perf_counter() - t0
        steps = sum(r.steps for r in runs)
        print(f"   {n:<3d} {steps:11d}   {dt:7.2f}   {steps / dt:13.0f}")


def study(worlds: str, jobs: int) -> None:
    exe = shutil.which("pcavoid")
    if exe is None:
        print("3. study: no pcavoid command on PATH; skipped")
        return
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "study"
        cmd = [
            exe,
            "simulate",
            worlds,
            *(arg for k in STUDY_KERNELS.split(",") for arg in ("--kernel", k)),
            "--trials",
            "3",
            "--noise",
            "0.01",
            "--jobs",
            str(jobs),
            "-o",
            str(out),
        ]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        dt = time.perf_counter() - t0
        print(f"3. study: {' '.join(cmd[1:-2])}")
        print(f"   ({STUDY_KERNELS})")
        if proc.returncode != 0:
            print(f"   failed ({proc.returncode}): {proc.stderr.strip()[-500:]}")
            return
        print(proc.stdout.rstrip())
        print(f"   wall clock {dt:.1f} s  (target <= 600 s)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worlds", default="barn:1-23", help="worlds for part 1 [barn:1-23: 20 worlds]")
    ap.add_argument("--lockstep-world", default="barn:1")
    ap.add_argument("--study", action="store_true", help="also run part 3, the whole study (minutes)")
    ap.add_argument("--study-worlds", default="barn:1-119")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    print(f"machine: {os.uname().machine}, {os.cpu_count()} cores, Python {sys.version.split()[0]}")
    one_robot(args.worlds)
    lockstep(args.lockstep_world)
    if args.study:
        study(args.study_worlds, args.jobs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
