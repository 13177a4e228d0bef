"""Does the sweep's ranking predict the closed loop? The agreement benchmark of docs/metrics.md.

    python bench/bench_agreement.py [--out bench/out/agreement] [--jobs 2] [--draws 1000] [--check]

The oracle is pcavoid's own simulator, with fixed settings: BARN's 250 shipped worlds, the
Jackal, BARN's laser, a 180 deg view, ``--noise 0.01 --dropout 0.01``, three seeds per world
(``--trials 3``). Stages, each cached in ``--out`` (delete a file to redo its stage):

1. ``oracle.npz``: every configuration of :data:`GRID` (32: kernels, alpha, beta and sector
   width) on every world with seeds 0-5: closed-loop success per (configuration, world, seed).
   Seeds 0-2 are the oracle; seeds 3-5 only measure its noise (the ceiling below).
2. ``logs/``: the run logs of the behaviour policies (:data:`POLICIES`: greedy, gaussian and
   triangular at alpha = beta = 1, 5 deg), seeds 0-2, as ``simulate --keep-logs all`` keeps them.
3. ``sweep_<policy>.npz``: :data:`GRID` swept over each policy's logs as ``pcavoid sweep
   --goal-topic /goal_pose`` sweeps them (``pcavoid.jobs.sweep.sweep_log``), the figures' sums
   pooled per world.
4. The report (``agreement.json``, ``agreement.md``, printed): for the logs of each policy
   and of their mixture, every metric's Spearman and Kendall correlation with closed-loop
   success over the configurations, and those of the candidate rankings, with bootstrap 95 %
   intervals over worlds (worlds resampled with replacement; the metric's sums and the
   success both pooled over the resample). Worlds are split interleaved: the **design half**
   (even positions in the shipped list) is where rankings are chosen, the **check half** (odd)
   is reported, and only with ``--check`` (so that designing never shows it). The oracle's
   ceiling: the Spearman correlation of success on seeds 0-2 with success on seeds 3-5 (two
   oracles that differ in their seeds only; the uncertainty over worlds is the bootstrap's).
   Intervals are bootstrap percentiles, which can sit slightly below a point estimate when
   the pooled rates are skewed.

Not a unit test; it takes about 20 minutes on 2 cores (11 of them simulating).
"""

from __future__ import annotations

import argparse
import dataclasses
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

from agreement_stats import in_top, interval, kendall, resample_counts, spearman

from pcavoid.core.engine import Config, Settings
from pcavoid.core.kernels import parse_kernel
from pcavoid.core.metrics import METRICS, MetricSums, ranking
from pcavoid.frames.spec import RunSpec, Source
from pcavoid.io.worlds import load_worlds
from pcavoid.jobs.sweep import SweepPlan, sweep_log
from pcavoid.runs.processes import run_parallel
from pcavoid.sim.loop import Outcome, SimSettings
from pcavoid.sim.sensors import Noise
from pcavoid.studies.simulate import KeepLogs, SimPlan, record_kept, run_simulation

OUT = Path(__file__).resolve().parent / "out" / "agreement"


def _grid() -> list[Config]:
    k = parse_kernel
    base = [
        "greedy",
        "gaussian",
        "gaussian:w=2",
        "triangular",
        "box:radius=2",
        "median",
        "erosion",
        "rational",
    ]
    four = ["greedy", "gaussian", "triangular", "box:radius=2"]
    out = [Config(k(s)) for s in base]
    out += [Config(k(s), alpha=a) for s in four for a in (0.5, 2.0)]
    out += [Config(k(s), beta=b) for s in four for b in (0.0, 3.0)]
    out += [Config(k(s), sector_width_deg=wd) for s in four for wd in (2.5, 10.0)]
    return out


#: The 32 configurations: 8 kernels at alpha = beta = 1 and 5 deg, then greedy, gaussian,
#: triangular and box:radius=2 each at alpha 0.5 and 2, beta 0 and 3, and widths 2.5 and 10 deg.
GRID = _grid()
#: The behaviour policies whose logs are swept (indices into GRID).
POLICIES = {"greedy": 0, "gaussian": 1, "triangular": 3}
SETTINGS = Settings()  # 180 deg, truncate, min reduction, unknown blocked
SIM = SimSettings(noise=Noise(sigma=0.01, dropout=0.01))  # the Jackal, BARN's laser
ORACLE_SEEDS = 3


def oracle(out: Path, jobs: int, spec: str) -> tuple[list[str], NDArray[np.float64]]:
    """Success (C, W, 6) of every configuration, world and seed 0-5."""
    path = out / "oracle.npz"
    if not path.exists():
        from pcavoid.runs.tasks import Execution

        worlds = load_worlds(spec)
        plan = SimPlan(RunSpec(GRID, SETTINGS), SIM, trials=2 * ORACLE_SEEDS)
        t0 = time.perf_counter()
        done = run_simulation(worlds, plan, execution=Execution(jobs=jobs))
        print(f"oracle: {len(done.results)} runs in {time.perf_counter() - t0:.0f} s", flush=True)
        names = [w.name for w in done.worlds]
        success = np.zeros((len(GRID), len(names), 2 * ORACLE_SEEDS))
        at = {n: i for i, n in enumerate(names)}
        for r in done.results:
            success[r.config, at[r.world], r.seed] = r.outcome is Outcome.SUCCESS
        np.savez(path, names=np.array(names), success=success)
    data = np.load(path)
    return [str(n) for n in data["names"]], data["success"]


def policy_logs(out: Path, jobs: int, spec: str) -> dict[str, list[Path]]:
    """The kept run logs (seeds 0-2) of every policy, by world order."""
    folder = out / "logs"
    if not (folder / "done").exists():
        folder.mkdir(parents=True, exist_ok=True)
        configs = [GRID[i] for i in POLICIES.values()]
        from pcavoid.runs.task import Execution

        plan = SimPlan(RunSpec(configs, SETTINGS), SIM, trials=ORACLE_SEEDS)
        t0 = time.perf_counter()
        done = run_simulation(load_worlds(spec), plan, execution=Execution(jobs=jobs))
        paths = record_kept(done, folder, done.kept(KeepLogs.ALL), jobs)
        print(f"logs: {len(paths)} run logs in {time.perf_counter() - t0:.0f} s", flush=True)
        (folder / "done").write_text("")
    logs: dict[str, list[Path]] = {}
    for c, name in enumerate(POLICIES):
        logs[name] = sorted(folder.glob(f"run_*_c{c}_s*.mcap"))
    return logs


def _world_of(path: Path) -> str:
    m = re.match(r"run_(.+)_c\d+_s\d+\.mcap$", path.name)
    assert m, path
    return m.group(1)


def _stack(sums: list[MetricSums]) -> dict[str, NDArray[Any]]:
    return {
        f.name: np.stack([np.asarray(getattr(s, f.name)) for s in sums])
        for f in dataclasses.fields(MetricSums)
    }


def sweep_policy(
    out: Path, name: str, logs: list[Path], worlds: list[str], jobs: int
) -> dict[str, NDArray[Any]]:
    """The sweep's sums of every world (stacked: (W, C, ...)) over one policy's logs."""
    path = out / f"sweep_{name}.npz"
    if not path.exists():
        plan = SweepPlan(RunSpec(GRID, SETTINGS), Source(goal_topic="/goal_pose"))
        per_world: dict[str, MetricSums] = {}
        slug = {re.sub(r"[^A-Za-z0-9]+", "_", w).strip("_"): w for w in worlds}
        t0 = time.perf_counter()
        for start in range(0, len(logs), 60):
            chunk = logs[start : start + 60]
            for log, res in zip(
                chunk, run_parallel(functools.partial(sweep_log, plan=plan), chunk, jobs), strict=True
            ):
                if res.sums is None:
                    raise SystemExit(f"{log}: {res.error}")
                w = slug[_world_of(log)]
                per_world[w] = per_world[w] + res.sums if w in per_world else res.sums
        print(f"sweep {name}: {len(logs)} logs in {time.perf_counter() - t0:.0f} s", flush=True)
        arrays: dict[str, Any] = _stack([per_world[w] for w in worlds])
        np.savez(path, **arrays)
    data = np.load(path)
    return {k: data[k] for k in data.files}


def trimmed(stacked: dict[str, NDArray[Any]]) -> dict[str, NDArray[Any]]:
    """The histograms without their empty tail (their quantiles stay the same; pooling is faster)."""
    out = dict(stacked)
    for k, a in out.items():
        if k.endswith("_hist"):
            used = np.flatnonzero(a.any(axis=(0, 1)))
            out[k] = a[:, :, : (used[-1] + 1 if used.size else 1)]
    return out


def pooled(stacked: dict[str, NDArray[Any]], weights: NDArray[np.int64]) -> MetricSums:
    """The sums over worlds drawn ``weights`` times each."""
    fields: dict[str, Any] = {}
    for k, a in stacked.items():
        value = np.tensordot(weights, a, axes=(0, 0))
        fields[k] = int(value) if a.ndim == 1 and k == "compute_frames" else value
    return MetricSums(**fields)


def candidates(sums: MetricSums) -> dict[str, NDArray[np.float64]]:
    """Every metric oriented so that larger is better, and the ranking each gives (as -position)."""
    n = sums.frames.shape[0]
    values = [sums.values(i) for i in range(n)]
    out: dict[str, NDArray[np.float64]] = {}
    for m, higher in METRICS.items():
        if m == "compute_us":
            continue
        v = np.array([values[i][m] for i in range(n)])
        v = v if higher else -v
        out[m] = np.nan_to_num(v, nan=-1e300)  # not measurable: worst, as the sweep ranks it
    for m in ("clearance_p5", "contact_rate", "path_contact_rate", "ttc_p5_s"):
        order = ranking(sums, m)
        pos = np.empty(n)
        pos[order] = np.arange(n)
        out[f"rank:{m}"] = -pos
    return out


def evaluate(
    stacked: dict[str, NDArray[Any]],
    success: NDArray[np.float64],
    half: NDArray[np.intp],
    draws: int,
    seed: int,
) -> dict[str, dict[str, Any]]:
    """Every candidate's agreement with success on the worlds ``half``: point estimates and intervals."""
    w = np.zeros(success.shape[1], dtype=np.int64)
    w[half] = 1
    target = success[:, half, :ORACLE_SEEDS].mean(axis=(1, 2))
    point = candidates(pooled(stacked, w))
    boots: dict[str, dict[str, list[float]]] = {k: {"spearman": [], "kendall": []} for k in point}
    for counts in resample_counts(half.size, draws, seed):
        wb = np.zeros(success.shape[1], dtype=np.int64)
        wb[half] = counts
        s = (success[:, :, :ORACLE_SEEDS].mean(axis=2) * wb).sum(axis=1) / wb.sum()
        for k, v in candidates(pooled(stacked, wb)).items():
            boots[k]["spearman"].append(spearman(v, s))
            boots[k]["kendall"].append(kendall(v, s))
    report = {}
    for k, v in point.items():
        best = int(np.nanargmax(np.where(np.isnan(v), -np.inf, v)))
        report[k] = {
            "spearman": spearman(v, target),
            "spearman_ci": interval(boots[k]["spearman"]),
            "kendall": kendall(v, target),
            "kendall_ci": interval(boots[k]["kendall"]),
            "best": best,
            "best_in_top3": in_top(best, target),
        }
    return report


def ceiling(success: NDArray[np.float64], half: NDArray[np.intp], draws: int, seed: int) -> dict[str, Any]:
    """Spearman of success on seeds 0-2 against seeds 3-5 over the worlds ``half``."""
    a = success[:, half, :ORACLE_SEEDS].mean(axis=(1, 2))
    b = success[:, half, ORACLE_SEEDS:].mean(axis=(1, 2))
    boot = []
    for counts in resample_counts(half.size, draws, seed):
        wa = (success[:, half, :ORACLE_SEEDS].mean(axis=2) * counts).sum(axis=1)
        wb = (success[:, half, ORACLE_SEEDS:].mean(axis=2) * counts).sum(axis=1)
        boot.append(spearman(wa, wb))
    return {"spearman": spearman(a, b), "spearman_ci": interval(boot)}


def _fmt(r: dict[str, Any]) -> str:
    lo, hi = r["spearman_ci"]
    klo, khi = r["kendall_ci"]
    top = "yes" if r["best_in_top3"] else "no"
    return (
        f"{r['spearman']:+.2f} [{lo:+.2f}, {hi:+.2f}] | {r['kendall']:+.2f} [{klo:+.2f}, {khi:+.2f}]"
        f" | {GRID[r['best']].label} ({top})"
    )


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--worlds", default="barn", help="the worlds (a smaller set to try the script)")
    ap.add_argument(
        "--check", action="store_true", help="also evaluate the check half (report it; choose nothing by it)"
    )
    ap.add_argument("--draws", type=int, default=1000, help="bootstrap resamples")
    args = ap.parse_args(argv)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    worlds, success = oracle(out, args.jobs, args.worlds)
    logs = policy_logs(out, args.jobs, args.worlds)
    sweeps = {name: sweep_policy(out, name, logs[name], worlds, args.jobs) for name in POLICIES}
    first = next(iter(sweeps.values()))
    sweeps["mixture"] = {k: np.sum([s[k] for s in sweeps.values()], axis=0) for k in first}
    sweeps = {name: trimmed(s) for name, s in sweeps.items()}
    halves = {"design": np.arange(0, len(worlds), 2)}
    if args.check:  # the held-out half: reported, never used to choose
        halves["check"] = np.arange(1, len(worlds), 2)
    report: dict[str, Any] = {"grid": [c.label for c in GRID], "halves": {}}
    lines = []
    for hname, half in halves.items():
        entry: dict[str, Any] = {
            "worlds": len(half),
            "success": success[:, half, :ORACLE_SEEDS].mean(axis=(1, 2)).tolist(),
            "ceiling": ceiling(success, half, args.draws, 1),
            "policies": {},
        }
        c = entry["ceiling"]
        lines.append(
            f"\n## {hname} half ({len(half)} worlds); oracle ceiling (seeds 0-2 vs 3-5):"
            f" Spearman {c['spearman']:+.2f} [{c['spearman_ci'][0]:+.2f}, {c['spearman_ci'][1]:+.2f}]"
        )
        for pname, stacked in sweeps.items():
            t0 = time.perf_counter()
            res = evaluate(stacked, success, half, args.draws, 2)
            entry["policies"][pname] = res
            lines.append(f"\n### logs of {pname} ({time.perf_counter() - t0:.0f} s)\n")
            lines.append(
                "| candidate | Spearman [95% CI] | Kendall [95% CI] | its #1 (in the loop's top 3?) |"
            )
            lines.append("|---|---|---|---|")
            lines += [
                f"| {k} | {_fmt(r)} |"
                for k, r in sorted(res.items(), key=lambda kv: -np.nan_to_num(kv[1]["spearman"], nan=-9))
            ]
            print("\n".join(lines[-len(res) - 3 :]), flush=True)
        report["halves"][hname] = entry
    (out / "agreement.json").write_text(json.dumps(report, indent=1, default=float))
    (out / "agreement.md").write_text("\n".join(lines) + "\n")
    loop = success[:, :, :ORACLE_SEEDS].mean(axis=(1, 2))
    print("\nclosed-loop success, all worlds:")
    for i in np.argsort(-loop):
        print(f"  {loop[i] * 100:5.1f} %  {GRID[i].label}")
    print(f"wrote {out / 'agreement.md'} and agreement.json")


if __name__ == "__main__":
    main()
