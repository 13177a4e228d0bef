"""Do the routes in a map built from a log drive like the same routes in the true world, and how
fast is a route study? Issue 25's closed-loop agreement and speed targets (docs/metrics.md, "Maps").

    python bench/bench_routes.py [--out bench/out/routes] [--worlds 80] [--jobs 2] [--check]

Stages, each cached in ``--out`` (delete a file or folder to redo it):

1. ``logs/``: one slow run (``--v-max 0.5``: about 180 scans over BARN's 9 m) in each of the
   first ``--worlds`` shipped BARN worlds, as ``pcavoid simulate barn:SEL --kernel gaussian
   --trials 1 --noise 0.01 --dropout 0.01 --v-max 0.5 --keep-logs all`` keeps them. Worlds at
   even positions in the shipped list are the **design half** (where the settings below are
   chosen), odd ones the **check half** (reported, printed only with ``--check``).
2. ``maps/<world>/``: ``pcavoid map LOG -o DIR`` of each log (whole commands).
3. ``agree_<variant>.json``: the routes of each map (studies/routes.py: ``route_map`` with the
   variant's gap closing, ``choose_routes`` along the map's trajectory.csv) driven in the built
   map and, with the same start, goal and reference path, among the BARN world's own cylinders
   (the true world), by the same configurations (:data:`CONFIGS`) and seeds, in process
   (``run_simulation``: what ``pcavoid simulate MAP.yaml --routes TRACK`` runs). Variants
   (:data:`VARIANTS`: route lengths and the closing of beam gaps) are tried on the design half;
   the one with the smallest largest |difference| there is the one reported on the check half.
4. ``speed.json``: whole commands on design logs (start-up, map building and the study's files
   included), robot-steps per second as the sum of the runs table's ``steps`` over the wall
   time: ``pcavoid simulate LOG`` (map built first), ``pcavoid simulate MAP.yaml --routes
   TRACK``, the same routes as a worlds file of BARN cylinders, and the BARN study of the same
   configurations (``pcavoid simulate barn:IDX``).

Success per configuration pools routes x seeds; intervals are bootstrap 95 % percentiles over
worlds (a world's routes drawn together: they share a map). Not a unit test; about 10 minutes
on 2 cores from nothing cached.
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

sys.path.insert(0, str(Path(__file__).resolve().parent))

from agreement_stats import interval, resample_counts, spearman

from pcavoid.core.engine import Config, Settings
from pcavoid.core.kernels import parse_kernel
from pcavoid.frames.spec import RunSpec
from pcavoid.io.maps import map_obstacles, read_map
from pcavoid.io.tracks import read_track
from pcavoid.io.worlds import load_worlds
from pcavoid.sim.loop import Outcome, SimSettings
from pcavoid.sim.sensors import Noise
from pcavoid.sim.world import World, barn_record
from pcavoid.studies.routes import RouteOptions, choose_routes, route_map, route_worlds
from pcavoid.studies.simulate import SimPlan, run_simulation

OUT = Path(__file__).resolve().parent / "out" / "routes"
KERNELS = ["greedy", "gaussian", "triangular", "box:radius=2"]
CONFIGS = [Config(parse_kernel(k)) for k in KERNELS]
SETTINGS = Settings()
SIM = SimSettings(noise=Noise(sigma=0.01, dropout=0.01))  # the Jackal at its own 2 m/s, BARN's laser
TRIALS = 2
NOISE = ["--noise", "0.01", "--dropout", "0.01"]


@dataclass(frozen=True)
class Variant:
    """Route lengths (metres of path) and the closing of beam gaps (cells)."""

    name: str
    min_length: float
    max_length: float
    spacing: float
    gap_cells: int
    centres: bool = False  # walls through the boundary cells' centres (route_map's centres)

    def options(self) -> RouteOptions:
        return RouteOptions(self.min_length, self.max_length, self.spacing, max_routes=50)

    def flags(self) -> list[str]:
        return [
            *("--route-min", f"{self.min_length:g}", "--route-max", f"{self.max_length:g}"),
            *("--route-spacing", f"{self.spacing:g}"),
        ]


VARIANTS = [
    Variant("r2-4_g2", 2.0, 4.0, 1.0, 2),
    Variant("r3-6_g2", 3.0, 6.0, 1.0, 2),
    Variant("r2-4_g3", 2.0, 4.0, 1.0, 3),
    Variant("r2-4_g2_centres", 2.0, 4.0, 1.0, 2, centres=True),
]


def _run(cmd: list[str], cwd: Path | None = None) -> float:
    """Run a pcavoid command; its wall time (s). Exits with its stderr when it fails."""
    t0 = time.perf_counter()
    done = subprocess.run(["pcavoid", *cmd], capture_output=True, text=True, cwd=cwd, check=False)
    if done.returncode != 0:
        raise SystemExit(f"pcavoid {' '.join(cmd)}: exit {done.returncode}\n{done.stderr}")
    return time.perf_counter() - t0


def make_logs(out: Path, n: int) -> list[tuple[World, Path]]:
    """The slow run log of each of the first ``n`` shipped BARN worlds (that has one)."""
    worlds = load_worlds("barn")[:n]
    folder = out / "logs"
    if not (folder / "done").exists():
        shutil.rmtree(folder, ignore_errors=True)
        sel = f"barn:{worlds[0].index}-{worlds[-1].index}"
        wall = _run(
            [
                "simulate",
                sel,
                "--kernel",
                "gaussian",
                "--trials",
                "1",
                *NOISE,
                "--v-max",
                "0.5",
                "--keep-logs",
                "all",
                "-o",
                str(folder),
            ]
        )
        print(f"logs: {len(worlds)} worlds in {wall:.0f} s", flush=True)
        (folder / "done").write_text("")
    return [(w, folder / f"run_{w.name}_c0_s0.mcap") for w in worlds]


def make_maps(out: Path, logs: list[tuple[World, Path]]) -> dict[str, Path]:
    """``pcavoid map`` of every log: the map's folder by world name."""
    folders = {}
    t0, made = time.perf_counter(), 0
    for world, log in logs:
        folder = out / "maps" / world.name
        if not (folder / "map.yaml").exists():
            _run(["map", str(log), "-o", str(folder)])
            made += 1
        folders[world.name] = folder
    if made:
        print(f"maps: {made} built in {time.perf_counter() - t0:.0f} s", flush=True)
    return folders


def route_pairs(world: World, folder: Path, variant: Variant) -> tuple[list[World], list[World]]:
    """The routes of one built map as worlds in that map and in the true BARN world."""
    grid = route_map(
        read_map(folder / "map.yaml", unknown_occupied=True), variant.gap_cells, centres=variant.centres
    )
    obstacles = map_obstacles(grid, folder / "map.yaml")
    options = variant.options()
    choice = choose_routes(
        read_track(folder / "trajectory.csv"), obstacles, SIM.robot.footprint, options, grid
    )
    built = route_worlds(choice.routes, obstacles, options.goal_tolerance)
    true = route_worlds(choice.routes, world.obstacles, options.goal_tolerance)
    return built, true


def _success(worlds: list[World], jobs: int) -> tuple[NDArray[np.float64], int, float]:
    """Success (C, routes) pooled over seeds, the robot-steps, the seconds."""
    from pcavoid.runs.task import Execution

    plan = SimPlan(RunSpec(CONFIGS, SETTINGS), SIM, trials=TRIALS)
    t0 = time.perf_counter()
    done = run_simulation(worlds, plan, execution=Execution(jobs=jobs))
    wall = time.perf_counter() - t0
    at = {w.name: i for i, w in enumerate(done.worlds)}
    s = np.zeros((len(CONFIGS), len(worlds)))
    for r in done.results:
        s[r.config, at[r.world]] += (r.outcome is Outcome.SUCCESS) / TRIALS
    return s, int(sum(r.steps for r in done.results)), wall


def agreement(
    out: Path,
    logs: list[tuple[World, Path]],
    maps: dict[str, Path],
    variant: Variant,
    jobs: int,
    positions: NDArray[np.intp],
) -> dict[str, Any]:
    """Per route: success of every configuration in the built map and in the true world."""
    path = out / f"agree_{variant.name}.json"
    cache: dict[str, Any] = json.loads(path.read_text()) if path.exists() else {}
    todo = [logs[i] for i in positions if logs[i][0].name not in cache]
    for world, _log in todo:
        built, true = route_pairs(world, maps[world.name], variant)
        if not built:
            cache[world.name] = {"routes": 0}
            continue
        sb, steps_b, wall_b = _success(built, jobs)
        st, steps_t, wall_t = _success(true, jobs)
        cache[world.name] = {
            "routes": len(built),
            "segments": int(built[0].obstacles.segments.shape[0]),
            "built": sb.tolist(),
            "true": st.tolist(),
            "speed": [steps_b, wall_b, steps_t, wall_t],
        }
        path.write_text(json.dumps(cache))
    return {logs[i][0].name: cache[logs[i][0].name] for i in positions}


def report(per_world: dict[str, Any], draws: int, seed: int = 0) -> dict[str, Any]:
    """Per configuration: success in each, the difference, with bootstrap intervals over worlds."""
    used = [v for v in per_world.values() if v["routes"]]
    built = [np.asarray(v["built"]) for v in used]
    true = [np.asarray(v["true"]) for v in used]
    sums_b = np.stack([b.sum(axis=1) for b in built])  # (W, C)
    sums_t = np.stack([t.sum(axis=1) for t in true])
    n = np.array([v["routes"] for v in used], dtype=np.float64)
    rate_b, rate_t = sums_b.sum(0) / n.sum(), sums_t.sum(0) / n.sum()
    boots: list[list[float]] = [[] for _ in CONFIGS]
    boots_b: list[list[float]] = [[] for _ in CONFIGS]
    boots_t: list[list[float]] = [[] for _ in CONFIGS]
    for counts in resample_counts(len(used), draws, seed):
        total = float(counts @ n)
        rb, rt = counts @ sums_b / total, counts @ sums_t / total
        for c in range(len(CONFIGS)):
            boots[c].append(float(rb[c] - rt[c]))
            boots_b[c].append(float(rb[c]))
            boots_t[c].append(float(rt[c]))
    configs: list[dict[str, Any]] = []
    for c, k in enumerate(KERNELS):
        diff = float(rate_b[c] - rate_t[c])
        configs.append(
            {
                "config": k,
                "built": float(rate_b[c]),
                "built_ci": interval(boots_b[c]),
                "true": float(rate_t[c]),
                "true_ci": interval(boots_t[c]),
                "diff": diff,
                "diff_ci": interval(boots[c]),
                "within_10": abs(diff) <= 0.10,
            }
        )
    steps_b = sum(v["speed"][0] for v in used)
    steps_t = sum(v["speed"][2] for v in used)
    return {
        "worlds": len(used),
        "routes": int(n.sum()),
        "runs_per_side": int(n.sum()) * len(CONFIGS) * TRIALS,
        "configs": configs,
        "all_within_10": all(c["within_10"] for c in configs),
        "largest_abs_diff": max(abs(c["diff"]) for c in configs),
        "spearman": spearman(rate_b, rate_t),
        "segments_median": float(np.median([v["segments"] for v in used])),
        "in_process_steps_per_s": {
            "built": steps_b / sum(v["speed"][1] for v in used),
            "true": steps_t / sum(v["speed"][3] for v in used),
        },
    }


def _steps(folder: Path) -> int:
    with (folder / "runs.csv").open() as f:
        return sum(int(r["steps"]) for r in csv.DictReader(f))


def speed(
    out: Path,
    logs: list[tuple[World, Path]],
    maps: dict[str, Path],
    variant: Variant,
    picks: list[int],
    tag: str,
) -> dict[str, Any]:
    """Whole commands on the logs at ``picks``: robot-steps per second of each kind of study."""
    path = out / f"speed_{tag}.json"
    if path.exists():
        result: dict[str, Any] = json.loads(path.read_text())
        return result
    work = out / "speed_work"
    common = [*(f for k in KERNELS for f in ("--kernel", k)), "--trials", str(TRIALS), *NOISE]
    kinds: dict[str, list[float]] = {k: [0.0, 0.0] for k in ("log", "map_routes", "true_routes", "barn")}
    for i in picks:
        world, log = logs[i]
        folder = maps[world.name]
        _built, true = route_pairs(world, folder, variant)
        worlds_file = work / f"true_{world.name}.json"
        worlds_file.parent.mkdir(parents=True, exist_ok=True)
        worlds_file.write_text(json.dumps({w.name: barn_record(w) for w in true}))
        cmds = {
            "log": ["simulate", str(log), *variant.flags()],
            "map_routes": [
                "simulate",
                str(folder / "map.yaml"),
                "--routes",
                str(folder / "trajectory.csv"),
                *variant.flags(),
            ],
            "true_routes": ["simulate", str(worlds_file)],
            "barn": ["simulate", f"barn:{world.index}"],
        }
        for kind, cmd in cmds.items():
            dest = work / f"{kind}_{world.name}"
            shutil.rmtree(dest, ignore_errors=True)
            wall = _run([*cmd, *common, "-o", str(dest)])
            kinds[kind][0] += _steps(dest)
            kinds[kind][1] += wall
    result = {k: {"steps": int(s), "seconds": w, "steps_per_s": s / w} for k, (s, w) in kinds.items()}
    result["worlds"] = [logs[i][0].name for i in picks]
    path.write_text(json.dumps(result, indent=1))
    return result


def _fmt_ci(v: float, ci: tuple[float, float] | list[float], scale: float = 100) -> str:
    return f"{v * scale:5.1f} [{ci[0] * scale:5.1f}, {ci[1] * scale:5.1f}]"


def show(name: str, r: dict[str, Any]) -> str:
    lines = [
        f"{name}: {r['worlds']} worlds, {r['routes']} routes, {r['runs_per_side']} runs a side;"
        f" wall segments (median) {r['segments_median']:.0f}"
    ]
    lines.append("  config          built %               true %                built - true (points)")
    for c in r["configs"]:
        lines.append(
            f"  {c['config']:<14} {_fmt_ci(c['built'], c['built_ci'])}  {_fmt_ci(c['true'], c['true_ci'])}"
            f"  {_fmt_ci(c['diff'], c['diff_ci'])}  {'ok' if c['within_10'] else 'MISS'}"
        )
    lines.append(
        f"  every configuration within 10 points: {r['all_within_10']}; largest |diff|"
        f" {100 * r['largest_abs_diff']:.1f}; Spearman of the rates {r['spearman']:.2f};"
        f" in-process robot-steps/s built {r['in_process_steps_per_s']['built']:.0f},"
        f" true {r['in_process_steps_per_s']['true']:.0f}"
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=OUT)
    p.add_argument("--worlds", type=int, default=80, help="the first N shipped BARN worlds")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--draws", type=int, default=1000)
    p.add_argument("--speed-tag", default="now", help="names speed_<tag>.json (before/after a change)")
    p.add_argument("--check", action="store_true", help="also report the check half (choose nothing by it)")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    logs = make_logs(args.out, args.worlds)
    logs = [(w, log) for w, log in logs if log.exists()]
    maps = make_maps(args.out, logs)
    design = np.arange(0, len(logs), 2)
    results: dict[str, Any] = {"design": {}}
    for v in VARIANTS:
        r = report(agreement(args.out, logs, maps, v, args.jobs, design), args.draws)
        results["design"][v.name] = r
        print(show(f"design {v.name}", r), flush=True)
    chosen = min(VARIANTS, key=lambda v: results["design"][v.name]["largest_abs_diff"])
    results["chosen"] = chosen.name
    print(f"chosen on the design half: {chosen.name}", flush=True)
    if args.check:
        check = np.arange(1, len(logs), 2)
        results["check"] = report(agreement(args.out, logs, maps, chosen, args.jobs, check), args.draws)
        print(show(f"CHECK {chosen.name}", results["check"]), flush=True)
    sp = speed(args.out, logs, maps, chosen, [int(i) for i in design[:6]], args.speed_tag)
    results["speed"] = sp
    for k in ("log", "map_routes", "true_routes", "barn"):
        print(
            f"speed {k:<12} {sp[k]['steps']:>7} robot-steps in {sp[k]['seconds']:6.1f} s:"
            f" {sp[k]['steps_per_s']:6.0f}/s"
        )
    print(
        "speed ratio (map routes / BARN study):",
        f"{sp['map_routes']['steps_per_s'] / sp['barn']['steps_per_s']:.2f}",
    )
    (args.out / "routes.json").write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
