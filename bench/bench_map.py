"""How faithful and how fast the maps of issue 25 are: the "Maps" benchmark of docs/metrics.md.

    python bench/bench_map.py [--out bench/out/map] [--worlds barn:1-40] [--check]

pcavoid.mapping is used directly (the grid, kiss-icp registration, the fidelity figures), on
scans read by pcavoid's own reader (pcavoid.frames.pipeline.open_frames) and true poses from
the logs' /tf. Stages, each cached in ``--out`` (delete a file or folder to redo it):

1. ``logs/``: one run per BARN world, as ``pcavoid simulate WORLDS --kernel gaussian --trials 1
   --noise 0.01 --dropout 0.01 --keep-logs all`` keeps them (10 Hz, 720 beams, 0.1-30 m).
   Worlds of even index are the **design half**, where the one tuned setting (kiss-icp's voxel,
   :data:`VOXELS`) is chosen; the odd ones the **check half**, reported (printed only with
   ``--check``, so that choosing never sees it). The map's resolution (0.05 m, the target's) and
   the log-odds model (OctoMap's defaults) are not tuned.
2. ``fidelity_v<voxel>.json``: for each log, the map with the true poses and the map with the
   poses by registration (aligned onto the true ones, SE(2), as evo_ape -a), each compared
   with the returns under the true poses (pcavoid.mapping.map_fidelity: precision, recall,
   chamfer), and the registered trajectory's APE (aligned) and RPE (per scan).
   ``command_fidelity.json``: the same figures of ``pcavoid map LOG --pose-source registration``
   (its map.pgm and trajectory.csv), when the command exists.
3. ``evo.json``: the APE and RPE of one check log recomputed by evo's own API (evo 1.38.1 in
   /tmp/venv-reg, or ``--evo-python``), against pcavoid.mapping.trajectory_error.
4. ``speed/``: a long run (``--v-max 0.25``: about 40 s at 10 Hz, 720 beams) timed from
   opening the log to the finished grid, registration included, in this process (interpreter
   start-up and imports left out), with the free range the sensor's 30 m and 10 m; and the
   whole ``pcavoid map LOG -o DIR`` command, start-up included, when the command exists.
5. ``real/``: the shared real log without odometry (ros1/hokuyo_scan_matcher_demo.bag) by
   registration: map.png and its figures (path, largest step, registered share, held-out
   agreement of the scans with each other, against the same scans held still).

The report is printed and written to ``map.json`` and ``map.md``. Not a unit test; about five
minutes on 2 cores from nothing cached.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

sys.path.insert(0, str(Path(__file__).resolve().parent))

from map_stats import (
    COMMAND_FIGURES,
    choose_voxel,
    grid_from_image,
    half,
    held_out_agreement,
    into_frame,
    max_step,
    path_length,
    summarise,
    table,
    world_hits,
    write_tum,
)

from pcavoid.core.records import ScanBatch
from pcavoid.frames.pipeline import open_frames
from pcavoid.io.pgm import read_pgm
from pcavoid.io.tf_time import read_tf_buffer
from pcavoid.mapping import (
    Beams,
    OccupancyGrid,
    align_se2,
    beams_from_ranges,
    build_grid,
    map_fidelity,
    register_scans,
    trajectory_error,
)
from pcavoid.mapping.grid import OCCUPIED_THRESH

OUT = Path(__file__).resolve().parent / "out" / "map"
REAL_LOG = Path("/work/shared/real_logs/ros1/hokuyo_scan_matcher_demo.bag")
EVO_PYTHON = Path("/tmp/venv-reg/bin/python")
#: The map's resolution (m): the targets' 0.05 m.
RESOLUTION = 0.05
#: kiss-icp voxels tried on the design half (m).
VOXELS = (0.05, 0.075, 0.10)
SIM = ["--kernel", "gaussian", "--trials", "1", "--noise", "0.01", "--dropout", "0.01", "--keep-logs", "all"]


@dataclass(frozen=True)
class LogScans:
    """One log's scans (one LaserScan topic) as beams, their returns as points in the sensor
    frame, the times, the sensor's limits, and the sensor's true poses (None without TF)."""

    beams: Beams
    points: list[NDArray[np.float64]]
    time_ns: NDArray[np.int64]
    range_min: float
    range_max: float
    true: NDArray[np.float64] | None

    @property
    def duration(self) -> float:
        """Seconds from the first scan to one period after the last (the log's scan time)."""
        t = self.time_ns.astype(np.float64) / 1e9
        return float(t[-1] - t[0] + (t[1] - t[0] if len(t) > 1 else 0.0))


def read_log(path: Path, *, free_range: float | None = None, tf: bool = True) -> LogScans:
    """``path``'s scans by open_frames, and with ``tf`` the sensor's pose in the root of its TF
    chain (odom in a simulated run: the true pose) at each scan's stamp."""
    with open_frames(path) as frames:
        batches = [b for b in frames if isinstance(b, ScanBatch)]
        buffer = read_tf_buffer(frames.reader) if tf else None
    first = batches[0]
    ranges = np.concatenate([b.ranges for b in batches]).astype(np.float64)
    angles = first.angle_min + first.angle_increment * np.arange(ranges.shape[1]) + first.yaw
    beams = beams_from_ranges(
        ranges, angles, first.range_max, range_min=first.range_min, free_range=free_range
    )
    ex, ey = beams.ends[..., 0], beams.ends[..., 1]
    points = [np.column_stack([ex[i][beams.hit[i]], ey[i][beams.hit[i]]]) for i in range(len(beams))]
    stamps = np.concatenate([b.stamp_ns for b in batches])
    true = None
    if buffer is not None:
        root = buffer.chain(first.frame_id)[-1]
        p = buffer.planar(root, first.frame_id, stamps)
        true = np.column_stack([p.x, p.y, p.yaw])
    times = np.concatenate([b.time_ns for b in batches])
    return LogScans(beams, points, times, first.range_min, first.range_max, true)


def occupied(grid: OccupancyGrid) -> int:
    """Occupied cells of a map (observed, P above map_server's 0.65)."""
    return int(np.count_nonzero(grid.observed & (grid.probability() > OCCUPIED_THRESH)))


def run_simulate(worlds: str, out: Path, extra: list[str]) -> None:
    """``pcavoid simulate`` into ``out`` (via a temporary folder, so a failed run leaves none)."""
    exe = Path(sys.executable).with_name("pcavoid")
    tmp = out.with_name(out.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    cmd = [str(exe), "simulate", worlds, *SIM, *extra, "-o", str(tmp)]
    print("$", " ".join(cmd[1:]), flush=True)
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    tmp.rename(out)


def fidelity_stage(logs: list[Path], voxel: float, out: Path) -> list[dict[str, Any]]:
    """Stage 2 for one voxel: one record per log (cached in ``out``)."""
    if out.is_file():
        cached: list[dict[str, Any]] = json.loads(out.read_text())
        return cached
    rows = []
    for path in logs:
        log = read_log(path)
        assert log.true is not None
        hits = world_hits(log.beams, log.true)
        truth = map_fidelity(build_grid(log.beams, log.true, RESOLUTION), hits)
        reg = register_scans(log.points, max_range=log.range_max, min_range=log.range_min, voxel_size=voxel)
        aligned = align_se2(reg.poses, log.true)[0]
        by_reg = map_fidelity(build_grid(log.beams, aligned, RESOLUTION), hits)
        err = trajectory_error(reg.poses, log.true)
        rows.append(
            {
                "log": path.name,
                "half": half(path.name),
                "scans": len(log.beams),
                "seconds": log.duration,
                "true": asdict(truth),
                "registered": asdict(by_reg),
                "trajectory": {**asdict(err), "ape_share": err.ape_share},
                "quality": {**asdict(reg.quality), "registered_share": reg.quality.registered_share},
            }
        )
        print(
            f"  {path.name}: voxel {voxel}: recall {by_reg.recall:.3f}, APE {100 * err.ape_share:.2f} %",
            flush=True,
        )
    out.write_text(json.dumps(rows, indent=1))
    return rows


EVO_CODE = """
import json, sys
from evo.core import metrics
from evo.core.metrics import PoseRelation, Unit
from evo.tools import file_interface
ref = file_interface.read_tum_trajectory_file(sys.argv[1])
est = file_interface.read_tum_trajectory_file(sys.argv[2])
rpe_t = metrics.RPE(PoseRelation.translation_part, 1, Unit.frames, all_pairs=False)
rpe_r = metrics.RPE(PoseRelation.rotation_angle_deg, 1, Unit.frames, all_pairs=False)
rpe_t.process_data((ref, est)); rpe_r.process_data((ref, est))
est.align(ref, correct_scale=False)
ape = metrics.APE(PoseRelation.translation_part); ape.process_data((ref, est))
print(json.dumps({"ape_rmse": ape.get_statistic(metrics.StatisticsType.rmse),
    "ape_max": ape.get_statistic(metrics.StatisticsType.max),
    "rpe_trans": rpe_t.get_statistic(metrics.StatisticsType.rmse),
    "rpe_rot_deg": rpe_r.get_statistic(metrics.StatisticsType.rmse)}))
"""


def evo_stage(log_path: Path, voxel: float, evo_python: Path, out: Path) -> dict[str, Any]:
    """Stage 3: one log's APE and RPE by evo's API and by pcavoid (cached in ``out``)."""
    if out.is_file():
        cached: dict[str, Any] = json.loads(out.read_text())
        return cached
    log = read_log(log_path)
    assert log.true is not None
    reg = register_scans(log.points, max_range=log.range_max, min_range=log.range_min, voxel_size=voxel)
    ours = asdict(trajectory_error(reg.poses, log.true))
    result: dict[str, Any] = {"log": log_path.name, "voxel": voxel, "pcavoid": ours}
    if evo_python.is_file():
        with tempfile.TemporaryDirectory() as tmp:
            ref, est = Path(tmp, "ref.tum"), Path(tmp, "est.tum")
            write_tum(ref, log.time_ns, log.true)
            write_tum(est, log.time_ns, reg.poses)
            done = subprocess.run(
                [str(evo_python), "-c", EVO_CODE, str(ref), str(est)],
                capture_output=True,
                text=True,
                check=True,
            )
            result["evo"] = json.loads(done.stdout)
    out.write_text(json.dumps(result, indent=1))
    return result


def map_seconds(path: Path, voxel: float, free_range: float | None) -> float:
    """Seconds from opening the log to the finished grid: reading, registration, mapping."""
    start = time.perf_counter()
    log = read_log(path, free_range=free_range, tf=False)
    reg = register_scans(log.points, max_range=log.range_max, min_range=log.range_min, voxel_size=voxel)
    build_grid(log.beams, reg.poses, RESOLUTION)
    return time.perf_counter() - start


def pcavoid_exe() -> str | None:
    """The ``pcavoid`` beside this interpreter, if it has the ``map`` command."""
    exe = str(Path(sys.executable).with_name("pcavoid"))
    done = subprocess.run([exe, "map", "--help"], capture_output=True, check=False)
    return exe if done.returncode == 0 else None


def run_map(exe: str, log: Path, out: Path, extra: list[str]) -> tuple[float, float]:
    """One whole ``pcavoid map LOG -o OUT`` process: (wall seconds, its CPU seconds)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run([exe, "map", str(log), "-o", str(out), *extra], check=True, capture_output=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def read_map_yaml(path: Path) -> tuple[float, tuple[float, float]]:
    """(resolution, origin x, y) of a map.yaml as pcavoid map writes it."""
    meta = dict(line.partition(": ")[::2] for line in path.read_text().splitlines())
    x, y = (float(v) for v in meta["origin"].strip("[]").split(",")[:2])
    return float(meta["resolution"]), (x, y)


def command_fidelity_stage(exe: str, logs: list[Path], out: Path) -> list[dict[str, Any]]:
    """Stage 2b: ``pcavoid map LOG --pose-source registration`` on each log; its map.pgm scored
    against the true returns taken into its frame, its trajectory.csv against the true poses."""
    if out.is_file():
        cached: list[dict[str, Any]] = json.loads(out.read_text())
        return cached
    rows = []
    for path in logs:
        log = read_log(path)
        assert log.true is not None
        with tempfile.TemporaryDirectory() as tmp:
            folder = Path(tmp, "m")
            run_map(exe, path, folder, ["--pose-source", "registration"])
            traj = np.loadtxt(folder / "trajectory.csv", delimiter=",", skiprows=1, ndmin=2)
            resolution, origin = read_map_yaml(folder / "map.yaml")
            image = read_pgm(folder / "map.pgm")[0]
        rows_ns = traj[:, 0].astype(np.int64)
        est, true = traj[np.isin(rows_ns, log.time_ns), 1:4], log.true[np.isin(log.time_ns, rows_ns)]
        _, angle, shift = align_se2(est, true)
        hits = into_frame(world_hits(log.beams, log.true), angle, shift)
        fid = map_fidelity(grid_from_image(image, resolution, origin), hits)
        err = trajectory_error(est, true)
        rows.append(
            {
                "log": path.name,
                "half": half(path.name),
                "poses": len(est),
                "registered": asdict(fid),
                "trajectory": {**asdict(err), "ape_share": err.ape_share},
            }
        )
        print(
            f"  pcavoid map {path.name}: recall {fid.recall:.3f}, APE {100 * err.ape_share:.2f} %", flush=True
        )
    out.write_text(json.dumps(rows, indent=1))
    return rows


def speed_stage(root: Path, voxel: float, repeats: int) -> dict[str, Any]:
    """Stage 4: the long log's real-time factors (not cached: timings are of this machine now)."""
    logs = root / "speed"
    if not logs.is_dir():
        run_simulate("barn:1", logs, ["--v-max", "0.1", "--time-limit", "120"])
    path = sorted(logs.glob("*.mcap"))[0]
    log = read_log(path, tf=False)
    result: dict[str, Any] = {
        "log": str(path.relative_to(root)),
        "scans": len(log.beams),
        "seconds": log.duration,
    }
    result["beams"] = int(log.beams.ends.shape[1])
    result["load_average_1min"] = os.getloadavg()[0]
    for label, free in (("in-process, free range 30 m", None), ("in-process, free range 10 m", 10.0)):
        times = [map_seconds(path, voxel, free) for _ in range(repeats)]
        result[label] = {
            "wall_s": float(np.median(times)),
            "x_real_time": log.duration / float(np.median(times)),
        }
    exe = pcavoid_exe()
    if exe is None:
        return result
    commands = {
        "pcavoid map --pose-source registration": ["--pose-source", "registration"],
        "pcavoid map": [],
    }
    for label, extra in commands.items():
        runs = []
        for _ in range(repeats):
            with tempfile.TemporaryDirectory() as tmp:
                runs.append(run_map(exe, path, Path(tmp, "m"), extra))
        wall, cpu = (float(np.median([r[i] for r in runs])) for i in (0, 1))
        result[label] = {"wall_s": wall, "cpu_s": cpu, "x_real_time": log.duration / wall}
        result[label]["x_real_time_cpu"] = log.duration / cpu
    result["load_average_1min_after"] = os.getloadavg()[0]
    return result


def real_stage(path: Path, voxel: float, out: Path) -> dict[str, Any]:
    """Stage 5: the real log by registration, its map.png and figures (cached in ``out``)."""
    figures = out / "real.json"
    if figures.is_file():
        cached: dict[str, Any] = json.loads(figures.read_text())
        return cached
    log = read_log(path, tf=False)
    reg = register_scans(log.points, max_range=log.range_max, min_range=log.range_min, voxel_size=voxel)
    grid = build_grid(log.beams, reg.poses, RESOLUTION)
    still = np.zeros_like(reg.poses)
    q = reg.quality
    result = {
        "log": str(path),
        "scans": len(log.beams),
        "seconds": log.duration,
        "voxel": voxel,
        "path_m": path_length(reg.poses),
        "max_step_m": max_step(reg.poses),
        "registered_share": q.registered_share,
        "weak_share": q.weak_share,
        "correction_median_m": q.correction_median,
        "correction_max_m": q.correction_max,
        "occupied_cells": occupied(grid),
        "occupied_cells_held_still": occupied(build_grid(log.beams, still, RESOLUTION)),
        "held_out_agreement": held_out_agreement(log.beams, reg.poses, RESOLUTION),
        "held_out_agreement_held_still": held_out_agreement(log.beams, still, RESOLUTION),
    }
    out.mkdir(parents=True, exist_ok=True)
    draw(grid, reg.poses, out / "map.png", f"{path.name}: {len(log.beams)} scans by registration")
    figures.write_text(json.dumps(result, indent=1))
    return result


def draw(grid: OccupancyGrid, poses: NDArray[np.float64], path: Path, title: str) -> None:
    """The map (occupied black, free white, unknown grey) with the trajectory, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pcavoid.mapping import occupancy_image

    image = occupancy_image(grid)
    (x0, y0), (h, w) = grid.origin, grid.shape
    extent = (x0, x0 + w * grid.resolution, y0, y0 + h * grid.resolution)
    fig, ax = plt.subplots(figsize=(7, 7))
    ax.imshow(image, cmap="gray", vmin=0, vmax=255, extent=extent, interpolation="nearest")
    ax.plot(poses[:, 0], poses[:, 1], "-", color="tab:red", lw=1.2, label="trajectory")
    ax.plot(poses[:1, 0], poses[:1, 1], "o", color="tab:green", label="start")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--worlds", default="barn:1-40")
    ap.add_argument("--check", action="store_true", help="report the check half (after choosing)")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per speed figure (median)")
    ap.add_argument("--evo-python", type=Path, default=EVO_PYTHON)
    ap.add_argument("--real-log", type=Path, default=REAL_LOG)
    args = ap.parse_args()
    root: Path = args.out
    root.mkdir(parents=True, exist_ok=True)
    if not (root / "logs").is_dir():
        run_simulate(args.worlds, root / "logs", [])
    logs = sorted((root / "logs").glob("*.mcap"))
    by_voxel = {v: fidelity_stage(logs, v, root / f"fidelity_v{v:g}.json") for v in VOXELS}
    voxel = choose_voxel(by_voxel)
    report: dict[str, Any] = {
        "worlds": args.worlds,
        "logs": len(logs),
        "resolution": RESOLUTION,
        "voxel": voxel,
    }
    report["design"] = {f"{v:g}": summarise(by_voxel[v], "design") for v in VOXELS}
    lines = [f"design half, chosen voxel {voxel:g} m (of {', '.join(f'{v:g}' for v in VOXELS)}):"]
    lines += table(report["design"][f"{voxel:g}"])
    if args.check:
        report["check"] = summarise(by_voxel[voxel], "check")
        lines += ["", f"check half, voxel {voxel:g} m:", *table(report["check"])]
        first = next(p for p in logs if half(p.name) == "check")
        report["evo"] = evo_stage(first, voxel, args.evo_python, root / "evo.json")
        lines += ["", f"evo cross-check ({first.name}): " + json.dumps(report["evo"])]
    exe = pcavoid_exe()
    if exe is not None:
        cmd_rows = command_fidelity_stage(exe, logs, root / "command_fidelity.json")
        which = "check" if args.check else "design"
        report[f"command_{which}"] = summarise(cmd_rows, which, COMMAND_FIGURES)
        lines += ["", f"{which} half, pcavoid map --pose-source registration:"]
        lines += table(report[f"command_{which}"], COMMAND_FIGURES)
    report["speed"] = speed_stage(root, voxel, args.repeats)
    lines += ["", "speed: " + json.dumps(report["speed"])]
    if args.real_log.is_file():
        report["real"] = real_stage(args.real_log, voxel, root / "real")
        lines += ["", "real log: " + json.dumps(report["real"])]
    (root / "map.json").write_text(json.dumps(report, indent=1))
    (root / "map.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
