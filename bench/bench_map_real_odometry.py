"""``pcavoid map`` on a real log with odometry: the Malaga campus loop (docs/metrics.md, "Maps").

    python bench/convert_mrpt_rawlog.py --git GITDIR     # makes the log (see its docstring)
    python bench/bench_map_real_odometry.py [--log LOG] [--out bench/out/map_real_odometry]

Three whole ``pcavoid map LOG -o DIR`` commands (start-up included, timed): the recorded
odometry refined by scan-to-map registration (the default for TF odometry), the raw odometry
(``--no-refine``) and registration alone (``--pose-source registration``). From their
trajectory.csv and map.pgm: path lengths; the APE (after SE(2) alignment, as ``evo_ape -a``)
of registration and of the raw odometry against the refined odometry; and how single the walls
are without ground truth, as bench/bench_map.py measures the hokuyo log: the held-out
agreement (the map of the even scans at a trajectory's poses against the hits of the odd
ones, :func:`map_stats.held_out_agreement`), beside the same scans held still. The refined
map is saved as ``map.png`` in ``--out``, the figures as ``real_odometry.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

sys.path.insert(0, str(Path(__file__).resolve().parent))

from map_stats import held_out_agreement, path_length

from pcavoid.core.records import ScanBatch
from pcavoid.frames.pipeline import open_frames
from pcavoid.io.pgm import read_pgm
from pcavoid.io.tf_time import read_tf_buffer
from pcavoid.mapping import align_se2, beams_from_ranges, trajectory_error
from pcavoid.mapping.beams import Beams

DEFAULT_LOG = Path("/tmp/pcavoid-real/malaga_campus_loop.mcap")
#: The odometry's own path (m), as bench/convert_mrpt_rawlog.py chains it.
ODOMETRY_PATH_M = 76.4
RUNS = {"refined": [], "raw": ["--no-refine"], "registration": ["--pose-source", "registration"]}
RESOLUTION = 0.05
#: The held-out agreement is also measured on the returns within this range (m): far returns on
#: an open campus are sparse (0.5 degree between beams is 0.26 m at 30 m, five cells), so that
#: their cells rarely meet whatever the poses; within it the figure is about the walls.
NEAR_M = 10.0


def real_odometry_log() -> Path | None:
    """The converted log: ``$PCAVOID_REAL_ODOM_LOG`` or the converter's default path, if there."""
    path = Path(os.environ.get("PCAVOID_REAL_ODOM_LOG") or DEFAULT_LOG)
    return path if path.is_file() else None


def read_trajectory(folder: Path) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """``trajectory.csv`` of a ``pcavoid map`` folder: times (n,) ns and poses (n, 3)."""
    lines = (folder / "trajectory.csv").read_text().split()[1:]
    cells = [line.split(",") for line in lines]
    times = np.array([int(c[0]) for c in cells], dtype=np.int64)  # exact: ns overflow a float
    return times, np.array([[float(v) for v in c[1:4]] for c in cells], dtype=np.float64).reshape(-1, 3)


def sensor_beams(
    log: Path, reach: float | None = None
) -> tuple[Beams, NDArray[np.int64], tuple[float, float, float]]:
    """The log's scans as beams in the sensor frame (readings beyond ``reach`` m, if given, no
    return), their stamps, and the sensor's planar mount (x, y, yaw) in base_link (/tf_static)."""
    with open_frames(log) as frames:
        batches = [b for b in frames if isinstance(b, ScanBatch)]
        buffer = read_tf_buffer(frames.reader)
    first = batches[0]
    ranges = np.concatenate([b.ranges for b in batches]).astype(np.float64)
    angles = first.angle_min + first.angle_increment * np.arange(ranges.shape[1])
    top = first.range_max if reach is None else min(reach, first.range_max)
    beams = beams_from_ranges(ranges, angles, top, range_min=first.range_min)
    stamps = np.concatenate([b.stamp_ns for b in batches]).astype(np.int64)
    m = buffer.planar("base_link", first.frame_id, stamps[:1])
    return beams, stamps, (float(m.x[0]), float(m.y[0]), float(m.yaw[0]))


def sensor_poses(base: NDArray[np.float64], mount: tuple[float, float, float]) -> NDArray[np.float64]:
    """The sensor's poses (n, 3) for base poses (n, 3) and its mount (x, y, yaw) on the base."""
    c, s = np.cos(base[:, 2]), np.sin(base[:, 2])
    mx, my, myaw = mount
    return np.column_stack([base[:, 0] + c * mx - s * my, base[:, 1] + s * mx + c * my, base[:, 2] + myaw])


def run_map(log: Path, out: Path, extra: list[str]) -> float:
    """Run ``pcavoid map LOG -o out`` (replacing ``out``); its wall time in seconds."""
    exe = shutil.which("pcavoid") or "pcavoid"
    if out.exists():
        shutil.rmtree(out)
    t0 = time.perf_counter()
    proc = subprocess.run([exe, "map", str(log), "-o", str(out), *extra], capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"pcavoid map {' '.join(extra)} exited {proc.returncode}: {proc.stderr.strip()}")
    return seconds


def figures(log: Path, out: Path) -> dict[str, Any]:
    """Run the three maps into ``out`` and measure them (see the module docstring)."""
    seconds = {name: run_map(log, out / name, extra) for name, extra in RUNS.items()}
    traj = {name: read_trajectory(out / name) for name in RUNS}
    beams, stamps, mount = sensor_beams(log)
    near = sensor_beams(log, NEAR_M)[0]
    result: dict[str, Any] = {"log": str(log), "scans": len(stamps), "mount": mount}
    for name in RUNS:
        times, poses = traj[name]
        if not np.array_equal(times, stamps):
            raise SystemExit(f"{out / name}: trajectory.csv has not one row per scan")
        image = read_pgm(out / name / "map.pgm")[0]
        result[name] = {
            "seconds": seconds[name],
            "path_m": path_length(poses),
            "map_cells": list(image.shape),
            "occupied_cells": int(np.count_nonzero(np.asarray(image) == 0)),
            "held_out_agreement": held_out_agreement(beams, sensor_poses(poses, mount), RESOLUTION),
            "held_out_agreement_near": held_out_agreement(near, sensor_poses(poses, mount), RESOLUTION),
        }
    still = np.zeros((len(stamps), 3))
    result["held_still_agreement"] = held_out_agreement(beams, still, RESOLUTION)
    result["held_still_agreement_near"] = held_out_agreement(near, still, RESOLUTION)
    ref = traj["refined"][1]
    for name in ("registration", "raw"):
        err = trajectory_error(traj[name][1], ref)
        _aligned, angle, _t = align_se2(traj[name][1], ref)
        result[name]["ape_vs_refined"] = {
            "rmse_m": err.ape_rmse,
            "max_m": err.ape_max,
            "rpe_trans_m": err.rpe_trans,
            "rpe_rot_deg": err.rpe_rot_deg,
            "align_deg": float(np.degrees(angle)),
        }
    shutil.copyfile(out / "refined" / "map.png", out / "map.png")
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--log", type=Path, default=None)
    parser.add_argument(
        "--out", type=Path, default=Path(__file__).resolve().parent / "out" / "map_real_odometry"
    )
    args = parser.parse_args()
    log = args.log or real_odometry_log()
    if log is None:
        raise SystemExit(f"no log: run bench/convert_mrpt_rawlog.py first (it writes {DEFAULT_LOG})")
    args.out.mkdir(parents=True, exist_ok=True)
    result = figures(log, args.out)
    for name in RUNS:
        shutil.rmtree(args.out / name)  # the folders are large; map.png and the figures stay
    (args.out / "real_odometry.json").write_text(json.dumps(result, indent=1))
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
