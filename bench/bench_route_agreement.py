"""Does the sweep rank configurations as the closed loop does in the same built map? Issue 25's
"``sweep`` on the same log, compared with the closed loop in the same building" (docs/metrics.md,
"Maps", "Sweep against the closed loop in the built map").

    python bench/bench_route_agreement.py [--out bench/out/routes] [--jobs 2] [--trials 3] [--check]

It joins the two benchmarks it imports: bench/bench_routes.py's built maps and routes, and
bench/bench_agreement.py's sweep-ranking agreement (its metrics, candidates and bootstrap).
Stages, each cached (delete a file or folder to redo it):

1. ``logs/`` and ``maps/`` of bench_routes (a slow gaussian run in each of the first ``--worlds``
   BARN worlds, and ``pcavoid map`` of each log): reused as bench_routes left them.
2. ``sweep_agree/success.json`` and ``sweep_agree/logs/<world>/``: the routes of every built
   map (bench_routes' chosen variant: ``route_map`` with its gap closing, ``choose_routes``
   along the map's trajectory.csv) driven by every configuration of :data:`GRID` with seeds
   0..``--trials``-1, in process (``run_simulation``: what ``pcavoid simulate MAP.yaml --routes
   trajectory.csv --keep-logs all`` runs), and the run logs of the behaviour policies
   (:data:`POLICIES`, seeds 0-2) as ``--keep-logs all`` writes them (``record_kept``).
3. ``sweep_agree/sweep_<policy>.npz``: :data:`GRID` swept over each policy's logs as ``pcavoid
   sweep --goal-topic /goal_pose`` sweeps them (``sweep_log``), the sums pooled per map.
4. The report (``sweep_agree/report.json``, printed): every metric's (and every sweep
   ranking's) Spearman and Kendall correlation with closed-loop success in the built maps over
   the configurations, with bootstrap 95 % intervals over maps (bench_agreement.evaluate: a
   map's routes drawn together). Success per map is the mean over its routes and seeds 0-2
   (each map weighs the same). The halves are bench_routes': **design** = even positions in
   the shipped list, **check** = odd (printed only with ``--check``; nothing is chosen here:
   the ranking compared first is the sweep's default, path_contact_rate, fixed beforehand).
   With ``--trials 6`` the ceiling is the Spearman correlation of success on seeds 0-2 with
   seeds 3-5 (two closed loops that differ in their seeds only).

Not a unit test; with bench_routes' cache in place, about 2.5 minutes on 2 cores for ``--worlds 40``
(the figures in docs/metrics.md), about twice that for all 80.
"""

from __future__ import annotations

import argparse
import functools
import json
import re
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_agreement as agree
import bench_routes as routes

from pcavoid.core.engine import Config
from pcavoid.core.metrics import MetricSums
from pcavoid.frames.spec import RunSpec, Source
from pcavoid.jobs.sweep import DEFAULT_RANK, SweepPlan, sweep_log
from pcavoid.runs.processes import run_parallel
from pcavoid.runs.task import Execution
from pcavoid.sim.loop import Outcome
from pcavoid.sim.world import World
from pcavoid.studies.simulate import SimPlan, record_kept, run_simulation

#: Indices into bench_agreement's 32-configuration grid (12 of them, for time): greedy, gaussian,
#: gaussian:w=2, triangular, box:radius=2 and median at alpha = beta = 1 and 5 deg, then gaussian
#: at alpha 0.5 and 2, beta 0 and 3, and widths 2.5 and 10 deg.
PICK = [0, 1, 2, 3, 4, 5, 10, 11, 18, 19, 26, 27]
GRID: list[Config] = [agree.GRID[i] for i in PICK]
#: The behaviour policies whose run logs are swept (indices into GRID), as in bench_agreement.
POLICIES = {"greedy": 0, "gaussian": 1, "triangular": 3}
LOG_SEEDS = agree.ORACLE_SEEDS  # seeds 0-2: the closed loop compared, and the logs swept


def _variant(out: Path) -> routes.Variant:
    """The route variant bench_routes chose on its design half (its first one if not yet run)."""
    path = out / "routes.json"
    chosen = json.loads(path.read_text()).get("chosen") if path.exists() else None
    return next((v for v in routes.VARIANTS if v.name == chosen), routes.VARIANTS[0])


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", name).strip("_")


def drive(
    out: Path,
    logs: list[tuple[World, Path]],
    maps: dict[str, Path],
    variant: routes.Variant,
    trials: int,
    jobs: int,
) -> dict[str, Any]:
    """Per map: success (C, trials) averaged over its routes; the policies' logs written."""
    path = out / "sweep_agree" / "success.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    cache: dict[str, Any] = json.loads(path.read_text()) if path.exists() else {}
    labels = [c.label for c in GRID]
    for name, v in list(cache.items()):  # driven with another variant, fewer seeds or configurations: again
        if v.get("variant") != variant.name or (
            v["routes"] and (len(v["success"][0]) < trials or not set(labels) <= set(v["configs"]))
        ):
            del cache[name]
    plan = SimPlan(RunSpec(GRID, routes.SETTINGS), routes.SIM, trials=trials)
    t0, steps, made = time.perf_counter(), 0, 0
    for world, _log in logs:
        if world.name in cache:
            continue
        built, _true = routes.route_pairs(world, maps[world.name], variant)
        if not built:
            cache[world.name] = {"routes": 0, "variant": variant.name}
            continue
        done = run_simulation(built, plan, execution=Execution(jobs=jobs))
        s = np.zeros((len(GRID), trials))
        for r in done.results:
            s[r.config, r.seed] += r.outcome is Outcome.SUCCESS
        keep = [r for r in done.results if r.config in POLICIES.values() and r.seed < LOG_SEEDS]
        folder = out / "sweep_agree" / "logs" / _slug(world.name)
        folder.mkdir(parents=True, exist_ok=True)
        record_kept(done, folder, keep, jobs)
        steps += done.steps
        made += 1
        cache[world.name] = {
            "routes": len(built),
            "variant": variant.name,
            "configs": labels,
            "success": (s / len(built)).tolist(),
            "steps": done.steps,
            "runs": len(done.results),
        }
        path.write_text(json.dumps(cache))
    if made:
        print(
            f"closed loop: {made} maps, {steps} robot-steps in {time.perf_counter() - t0:.0f} s"
            " (runs and the policies' logs)",
            flush=True,
        )
    return cache


def _rows(entry: dict[str, Any]) -> NDArray[np.float64]:
    """A map's success (C, seeds) in GRID's order (a cached map may hold more configurations)."""
    at = {label: i for i, label in enumerate(entry["configs"])}
    return np.asarray(entry["success"])[[at[c.label] for c in GRID]]


def policy_logs(out: Path, world: str, policy: int) -> list[Path]:
    """The kept logs of one policy in one map (seeds 0-2 of each route)."""
    folder = out / "sweep_agree" / "logs" / _slug(world)
    return sorted(
        p for p in folder.glob(f"run_*_c{policy}_s*.mcap") if int(p.stem.rsplit("_s", 1)[1]) < LOG_SEEDS
    )


def sweep_policy(out: Path, name: str, worlds: list[str], variant: str, jobs: int) -> dict[str, NDArray[Any]]:
    """The sweep's sums of every map (stacked: (W, C, ...)) over one policy's logs."""
    path = out / "sweep_agree" / f"sweep_{name}.npz"
    key = [*worlds, variant, *(c.label for c in GRID)]  # what the cached sums were made of
    if path.exists():
        data = np.load(path)
        if "_key" in data.files and [str(n) for n in data["_key"]] == key:
            return {k: data[k] for k in data.files if k != "_key"}
    plan = SweepPlan(RunSpec(GRID, routes.SETTINGS), Source(goal_topic="/goal_pose"))
    logs = [(w, p) for w in worlds for p in policy_logs(out, w, POLICIES[name])]
    per_world: dict[str, MetricSums] = {}
    t0 = time.perf_counter()
    sweep = functools.partial(sweep_log, plan=plan)
    for (w, log), res in zip(logs, run_parallel(sweep, [p for _w, p in logs], jobs), strict=True):
        if res.sums is None:
            raise SystemExit(f"{log}: {res.error}")
        per_world[w] = per_world[w] + res.sums if w in per_world else res.sums
    print(f"sweep {name}: {len(logs)} logs in {time.perf_counter() - t0:.0f} s", flush=True)
    arrays: dict[str, Any] = agree._stack([per_world[w] for w in worlds])
    np.savez(path, **{"_key": np.array(key), **arrays})
    return arrays


def _fmt(k: str, r: dict[str, Any]) -> str:
    lo, hi = r["spearman_ci"]
    klo, khi = r["kendall_ci"]
    top = "yes" if r["best_in_top3"] else "no"
    return (
        f"| {k} | {r['spearman']:+.2f} [{lo:+.2f}, {hi:+.2f}] | {r['kendall']:+.2f} [{klo:+.2f}, {khi:+.2f}]"
        f" | {GRID[r['best']].label} ({top}) |"
    )


def report(
    names: list[str],
    parity: NDArray[np.intp],
    success: NDArray[np.float64],
    sweeps: dict[str, dict[str, NDArray[Any]]],
    n_routes: NDArray[np.int64],
    check: bool,
    draws: int,
) -> dict[str, Any]:
    """Agreement of every candidate with closed-loop success on each half, printed as tables."""
    halves = {"design": np.flatnonzero(parity == 0)}
    if check:  # the held-out half: reported, never used to choose
        halves["check"] = np.flatnonzero(parity == 1)
    out: dict[str, Any] = {"grid": [c.label for c in GRID], "halves": {}}
    for hname, half in halves.items():
        entry: dict[str, Any] = {
            "maps": [names[i] for i in half],
            "routes": int(n_routes[half].sum()),
            "success": success[:, half, :LOG_SEEDS].mean(axis=(1, 2)).tolist(),
            "policies": {},
        }
        head = f"\n## {hname} half: {len(half)} built maps, {entry['routes']} routes"
        if success.shape[2] >= 2 * LOG_SEEDS:
            entry["ceiling"] = c = agree.ceiling(success, half, draws, 1)
            head += (
                f"; ceiling (seeds 0-2 vs 3-5): Spearman {c['spearman']:+.2f}"
                f" [{c['spearman_ci'][0]:+.2f}, {c['spearman_ci'][1]:+.2f}]"
            )
        print(head, flush=True)
        for pname, stacked in sweeps.items():
            res = agree.evaluate(stacked, success, half, draws, 2)
            entry["policies"][pname] = res
            first = [DEFAULT_RANK, f"rank:{DEFAULT_RANK}"]
            rest = sorted(
                (k for k in res if k not in first), key=lambda k: -np.nan_to_num(res[k]["spearman"], nan=-9)
            )
            print(f"\n### sweep of {pname}'s logs\n")
            print("| candidate | Spearman [95% CI] | Kendall [95% CI] | its #1 (in the loop's top 3?) |")
            print("|---|---|---|---|")
            print("\n".join(_fmt(k, res[k]) for k in first + rest), flush=True)
        loop = np.asarray(entry["success"])
        print(f"\nclosed-loop success in the built maps ({hname} half):")
        print("  " + ", ".join(f"{GRID[i].label} {100 * loop[i]:.1f}" for i in np.argsort(-loop)))
        out["halves"][hname] = entry
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=routes.OUT, help="bench_routes' folder (its cache)")
    p.add_argument("--worlds", type=int, default=80, help="the first N shipped BARN worlds")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--trials", type=int, default=3, help="seeds per route (6: 0-2 compared, 3-5 the ceiling)")
    p.add_argument("--draws", type=int, default=1000)
    p.add_argument("--check", action="store_true", help="also report the check half (choose nothing by it)")
    args = p.parse_args(argv)
    if args.trials < LOG_SEEDS:
        raise SystemExit(f"--trials must be at least {LOG_SEEDS}")
    t0 = time.perf_counter()
    args.out.mkdir(parents=True, exist_ok=True)
    logs = routes.make_logs(args.out, args.worlds)
    logs = [(w, log) for w, log in logs if log.exists()]
    at = {w.name: i for i, (w, _log) in enumerate(logs)}  # bench_routes' positions (its halves)
    maps = routes.make_maps(args.out, logs)
    variant = _variant(args.out)
    per_map = drive(args.out, logs, maps, variant, args.trials, args.jobs)
    names = [w.name for w, _ in logs if per_map[w.name]["routes"]]
    parity = np.array([at[n] % 2 for n in names], dtype=np.intp)
    per_seed = [_rows(per_map[n])[:, : args.trials] for n in names]
    success = np.stack(per_seed, axis=1)  # (C, W, seeds)
    n_routes = np.array([per_map[n]["routes"] for n in names], dtype=np.int64)
    sweeps = {name: sweep_policy(args.out, name, names, variant.name, args.jobs) for name in POLICIES}
    first = next(iter(sweeps.values()))
    sweeps["mixture"] = {k: np.sum([s[k] for s in sweeps.values()], axis=0) for k in first}
    sweeps = {name: agree.trimmed(s) for name, s in sweeps.items()}
    print(
        f"variant {variant.name}; {len(names)} of {len(logs)} built maps have routes;"
        f" {len(GRID)} configurations x {args.trials} seeds",
        flush=True,
    )
    result = report(names, parity, success, sweeps, n_routes, args.check, args.draws)
    result["variant"] = variant.name
    result["trials"] = args.trials
    result["seconds"] = time.perf_counter() - t0
    (args.out / "sweep_agree" / "report.json").write_text(json.dumps(result, indent=1, default=float))
    print(f"\n{result['seconds']:.0f} s; wrote {args.out / 'sweep_agree' / 'report.json'}")


if __name__ == "__main__":
    main()
