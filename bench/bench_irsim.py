"""IR-SIM's step rate against pcavoid.sim's on one BARN world with a 720-beam laser (run by hand).

    python bench/bench_irsim.py [--world 1] [--steps 300] [--irsim-steps 30] [--robots 50]

Both simulate a robot on BARN world N (all its cylinders) sensing with BARN's Hokuyo (720 beams
over 270 deg, 0.1-30 m, no noise) and checking contact with a 0.2 m circle each step, driving
straight from the start at 0.5 m/s with 0.1 s steps. IR-SIM: ``env.step`` (motion, lidar,
collision). pcavoid: ``cast_rays`` + ``first_contact`` for one robot, and for ``--robots`` at
once (its calls are vectorised over the robots of a world). Prints steps/s of each; exits 0
with a note when ir-sim is not installed (it is pinned in the test extra).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from pcavoid.core.robot import Footprint
from pcavoid.sim.geometry import cast_rays, first_contact
from pcavoid.sim.obstacles import Obstacles
from pcavoid.sim.sensors import Laser

WORLDS = Path(__file__).resolve().parents[1].parent / "shared" / "barn" / "worlds.json"
SPEED, DT, RADIUS = 0.5, 0.1, 0.2


def irsim_rate(cylinders: list[list[float]], radius: float, start: list[float], steps: int) -> float:
    """IR-SIM's env.step calls per second (the import and the world's set-up not counted)."""
    import yaml

    irsim = importlib.import_module("irsim")
    laser = Laser()
    world = {
        "world": {
            "height": 30,
            "width": 30,
            "offset": [-15, -5],
            "step_time": DT,
            "collision_mode": "unobstructed",
        },
        "robot": [
            {
                "kinematics": {"name": "diff"},
                "shape": {"name": "circle", "radius": RADIUS},
                "state": start,
                "vel_min": [-1.0, -1.0],
                "vel_max": [1.0, 1.0],
                "sensors": [
                    {
                        "type": "lidar2d",
                        "range_min": laser.range_min,
                        "range_max": laser.range_max,
                        "angle_range": math.radians(laser.fov_deg),
                        "number": laser.beams,
                        "noise": False,
                    }
                ],
            }
        ],
        "obstacle": [
            {"shape": {"name": "circle", "radius": radius}, "state": [x, y, 0.0]} for x, y in cylinders
        ],
    }
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "world.yaml"
        path.write_text(yaml.safe_dump(world))
        env = irsim.make(str(path), headless=True, log_level="ERROR")
    env.step([SPEED, 0.0])  # warm-up
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step([SPEED, 0.0])
    elapsed = time.perf_counter() - t0
    env.end()
    return steps / elapsed


def pcavoid_rate(obstacles: Obstacles, start: list[float], steps: int, robots: int) -> float:
    """Robot-steps per second of pcavoid's laser + contact check, ``robots`` at a time."""
    laser, footprint = Laser(), Footprint(radius=RADIUS)
    poses = np.tile(np.asarray(start, dtype=float), (robots, 1))
    poses[:, 0] += np.linspace(-0.5, 0.5, robots)  # side by side across the start corridor
    step = SPEED * DT * np.column_stack([np.cos(poses[:, 2]), np.sin(poses[:, 2]), np.zeros(robots)])
    t0 = time.perf_counter()
    for _ in range(steps):
        nxt = poses + step
        first_contact(obstacles, poses, nxt[:, None, :], footprint)
        cast_rays(obstacles, nxt, laser.angle_min, laser.increment, laser.beams, laser.range_max)
        poses = nxt
    elapsed = time.perf_counter() - t0
    return steps * robots / elapsed


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--world", type=int, default=1)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--irsim-steps", type=int, default=30, help="IR-SIM's steps (about 1/3 s each)")
    ap.add_argument("--robots", type=int, default=50)
    args = ap.parse_args()
    if not WORLDS.exists():
        print(f"skipped: {WORLDS} is absent")
        return 0
    world: dict[str, Any] = json.loads(WORLDS.read_text())[f"world_{args.world}"]
    cylinders, radius, start = world["cylinders"], float(world["radius"]), list(world["start"])
    obstacles = Obstacles(np.array(cylinders), np.full(len(cylinders), radius))
    print(f"BARN world {args.world}: {len(cylinders)} cylinders, 720 beams, {args.steps} steps of {DT} s")
    one = pcavoid_rate(obstacles, start, args.steps, 1)
    many = pcavoid_rate(obstacles, start, args.steps, args.robots)
    print(f"pcavoid.sim, 1 robot:       {one:9.0f} steps/s")
    print(f"pcavoid.sim, {args.robots} robots:    {many:9.0f} robot-steps/s")
    if importlib.util.find_spec("irsim") is None:
        print("skipped IR-SIM: ir-sim is not installed (pip install '.[test]')")
        return 0
    theirs = irsim_rate(cylinders, radius, start, args.irsim_steps)
    print(f"IR-SIM 2.12, 1 robot:       {theirs:9.1f} steps/s ({args.irsim_steps} steps)")
    print(f"pcavoid / IR-SIM: {one / theirs:.1f}x (1 robot), {many / theirs:.1f}x ({args.robots} robots)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
