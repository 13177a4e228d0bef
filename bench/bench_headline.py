"""The README's closed-loop headline (issue 22): "Does the paper's claim hold?" on all BARN worlds.

    python bench/bench_headline.py [--worlds barn] [--trials 3] [--jobs 2] [--keep DIR] [--reuse]

Runs five ``pcavoid simulate`` studies (the ``pcavoid`` on PATH), one after another, every one
``--keep-logs none``, alpha = beta = 1, 5 deg sectors, 180 deg field of view:

1. ``laser``: greedy, gaussian, rational, triangular, box, erosion, median, trimmed (the
   commands' defaults: gaussian w = 1, erosion k = 1, median k = 1, trimmed k = 2 cut 1),
   ``--noise 0.01 --dropout 0.01``;
2. ``sonar``: the same 8, ``--sensor sonar --noise 0.01 --specular 0.5 --crosstalk 0.05``;
3. ``corridor``: greedy, gaussian, triangular, erosion, ``--reduction corridor``, the laser's
   errors;
4. ``corridor-sonar``: greedy, gaussian, box, erosion, ``--reduction corridor``, the sonar's;
5. ``slow``: greedy, gaussian, triangular at ``--v-max 0.5``, the laser's errors (BARN's OT
   stays the A* length at 2 m/s, so there T exceeds 2 OT and the score measures time).

Then it prints, as markdown, from each folder's ``summary.csv``, ``comparisons.csv`` and
``runs.csv``: every command and its wall time; the README's table (success in % with the Wilson
95 % interval over runs, and with the percentile bootstrap 95 % interval over worlds, drawn as
``pcavoid simulate`` draws the score's, so it is exactly twice the score's interval when every
success scores 0.5); each study's rates and the paired comparisons its intervals support;
success per 50-world band of the world index; the corridor reduction against the sector
minimum, and 0.5 m/s against 2 m/s (each kernel paired over worlds, one study's runs against
the other's); and the score: whether every success scores 0.5, and T / OT of the successes.

``--keep DIR`` keeps the study folders in DIR (default: a temporary folder, removed);
``--reuse`` reads the folders already in ``--keep DIR`` instead of running the studies again;
``--only laser,sonar`` runs (or reads) only those. ``--worlds barn:1-20`` makes a quick check
(half a minute). All 250 worlds took 17 minutes on 2 shared cores, 12 of them the sonar
corridor study (its runs that stall until the time limit). Not part of CI: run it by hand; the
README's figures come from it.
"""

from __future__ import annotations

import argparse
import csv
import math
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from pcavoid.io.worlds import load_worlds
from pcavoid.sim.summary import Estimate, bootstrap_mean

EIGHT = ("greedy", "gaussian", "rational", "triangular", "box", "erosion", "median", "trimmed")
LASER = ("--noise", "0.01", "--dropout", "0.01")
SONAR = ("--sensor", "sonar", "--noise", "0.01", "--specular", "0.5", "--crosstalk", "0.05")
#: The README's name of each configuration (by kernel name).
NAMES = {
    "greedy": "greedy (argmax P, ref. [1])",
    "gaussian": "gaussian (eq. 4, w = 1)",
    "rational": "rational (eq. 5)",
    "triangular": "triangular (VFH)",
    "box": "box",
    "erosion": "erosion (k = 1)",
    "median": "median (k = 1)",
    "trimmed": "trimmed (k = 2, cut 1)",
}
BAND = 50  # worlds per band of the world index
NOT_SUPPORTED = "not supported"

Row = dict[str, str]
FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Study:
    name: str
    kernels: tuple[str, ...]
    options: tuple[str, ...]


STUDIES = (
    Study("laser", EIGHT, LASER),
    Study("sonar", EIGHT, SONAR),
    Study("corridor", ("greedy", "gaussian", "triangular", "erosion"), (*LASER, "--reduction", "corridor")),
    Study("corridor-sonar", ("greedy", "gaussian", "box", "erosion"), (*SONAR, "--reduction", "corridor")),
    Study("slow", ("greedy", "gaussian", "triangular"), (*LASER, "--v-max", "0.5")),
)


def command(study: Study, worlds: str, trials: int, jobs: int, out: Path) -> list[str]:
    kernels = [arg for k in study.kernels for arg in ("--kernel", k)]
    return [
        "pcavoid",
        "simulate",
        worlds,
        *kernels,
        "--trials",
        str(trials),
        *study.options,
        "--keep-logs",
        "none",
        "--jobs",
        str(jobs),
        "-o",
        str(out),
    ]


def run(cmd: Sequence[str]) -> float:
    """Run ``cmd`` (its output kept back unless it fails); its wall time in seconds."""
    exe = shutil.which(cmd[0])
    if exe is None:
        raise SystemExit(f"no {cmd[0]} command on PATH")
    t0 = time.perf_counter()
    proc = subprocess.run([exe, *cmd[1:]], capture_output=True, text=True, check=False)
    dt = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{shlex.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    return dt


def read(path: Path) -> list[Row]:
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def short(kernel: str) -> str:
    """``gaussian:w=1,radius=4`` -> ``gaussian``."""
    return kernel.split(":", 1)[0]


def pct(value: float) -> str:
    return f"{100 * value:.1f}"


def interval(value: float, low: float, high: float, signed: bool = False) -> str:
    if signed:
        return f"{100 * value:+.1f} [{100 * low:+.1f}, {100 * high:+.1f}]"
    return f"{pct(value)} [{pct(low)}, {pct(high)}]"


def row_interval(row: Row, value: str, low: str, high: str, signed: bool = False) -> str:
    """A rate (or difference) of a CSV row and its interval, in %."""
    return interval(float(row[value]), float(row[low]), float(row[high]), signed)


def score_cell(row: Row, value: str, low: str, high: str, sign: str = "") -> str:
    """A score and its interval, to 3 decimals (``sign="+"``: signed)."""
    v, lo, hi = (float(row[k]) for k in (value, low, high))
    return f"{v:{sign}.3f} [{lo:{sign}.3f}, {hi:{sign}.3f}]"


@dataclass(frozen=True)
class Results:
    """One study's folder, read."""

    summary: list[Row]
    comparisons: list[Row]
    runs: list[Row]

    @classmethod
    def of(cls, folder: Path) -> Results:
        return cls(read(folder / "summary.csv"), read(folder / "comparisons.csv"), read(folder / "runs.csv"))

    def kernel(self, config: int) -> str:
        return short(self.summary[config]["kernel"])

    def worlds(self) -> list[str]:
        """World names in ``pcavoid simulate``'s order (by world index)."""
        index = {r["world"]: int(r["world_index"]) for r in self.runs}
        return sorted(index, key=lambda n: (index[n], n))

    def per_world(self, config: int, column: str = "outcome") -> FloatArray:
        """Per world (in :meth:`worlds` order) the share of the configuration's runs that
        succeeded (``outcome``), or the mean of a numeric column."""
        where = {n: i for i, n in enumerate(self.worlds())}
        sums = np.zeros(len(where))
        counts = np.zeros(len(where))
        for r in self.runs:
            if int(r["config"]) != config:
                continue
            i = where[r["world"]]
            sums[i] += (r["outcome"] == "success") if column == "outcome" else float(r[column])
            counts[i] += 1
        seen = counts > 0
        out: FloatArray = sums[seen] / counts[seen]
        return out

    def success_over_worlds(self, config: int, seed: int = 0) -> Estimate:
        """The success rate with the percentile bootstrap over worlds, drawn as ``pcavoid
        simulate`` draws the mean score's interval (``default_rng([seed, config])``)."""
        return bootstrap_mean(self.per_world(config), np.random.default_rng([seed, config]))


def table(laser: Results, sonar: Results) -> list[str]:
    lines = [
        "| configuration | laser, light noise: success % (runs) | (worlds) "
        "| 16-sonar ring, specular + crosstalk: success % (runs) | (worlds) |",
        "|---|---|---|---|---|",
    ]
    for c, row in enumerate(laser.summary):
        cells = [NAMES.get(laser.kernel(c), row["label"])]
        for res in (laser, sonar):
            s = res.summary[c]
            assert laser.kernel(c) == res.kernel(c), "the two studies list other configurations"
            cells.append(row_interval(s, "success_rate", "success_low", "success_high"))
            w = res.success_over_worlds(c)
            cells.append(f"[{pct(w.low)}, {pct(w.high)}]")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def rates(res: Results) -> list[str]:
    lines = ["| configuration | success % | collision % | timeout % | score |", "|---|---|---|---|---|"]
    for c, s in enumerate(res.summary):
        cells = [NAMES.get(res.kernel(c), s["label"])]
        for what in ("success", "collision", "timeout"):
            cells.append(row_interval(s, f"{what}_rate", f"{what}_low", f"{what}_high"))
        cells.append(score_cell(s, "score_mean", "score_low", "score_high"))
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def supported(res: Results) -> list[str]:
    """The paired comparisons of ``comparisons.csv`` whose success difference is supported."""
    lines = []
    for r in res.comparisons:
        if r["success_verdict"] in (NOT_SUPPORTED, "not compared"):
            continue
        a, b = res.kernel(int(r["a"])), res.kernel(int(r["b"]))
        d = row_interval(r, "success_diff", "success_diff_low", "success_diff_high", signed=True)
        q = score_cell(r, "score_diff", "score_diff_low", "score_diff_high", "+")
        lines.append(f"- {a} - {b}: success {d} points; score {q}")
    not_supported = sum(r["success_verdict"] == NOT_SUPPORTED for r in res.comparisons)
    lines.append(f"- ({not_supported} of {len(res.comparisons)} pairs: success difference not supported)")
    return lines


def bands(res: Results) -> list[str]:
    index = {r["world"]: int(r["world_index"]) for r in res.runs}
    edges = sorted({i // BAND for i in index.values()})
    names = [f"{max(e * BAND, min(index.values()))}-{e * BAND + BAND - 1}" for e in edges]
    counts = [sum(i // BAND == e for i in index.values()) for e in edges]
    head = [f"{n} ({k} worlds)" for n, k in zip(names, counts, strict=True)]
    lines = ["| success % | " + " | ".join(head) + " |", "|---" * (len(head) + 1) + "|"]
    for c, s in enumerate(res.summary):
        ok = np.zeros(len(edges))
        n = np.zeros(len(edges))
        for r in res.runs:
            if int(r["config"]) == c:
                b = edges.index(int(r["world_index"]) // BAND)
                ok[b] += r["outcome"] == "success"
                n[b] += 1
        cells = [f"{100 * k / m:.0f}" for k, m in zip(ok, n, strict=True)]
        lines.append(f"| {NAMES.get(res.kernel(c), s['label'])} | " + " | ".join(cells) + " |")
    return lines


def paired(study: Results, base: Results) -> list[str]:
    """Each configuration of ``study`` against the same kernel in ``base``, paired over worlds
    (the two studies ran the same worlds and seeds): the success difference, study - base."""
    lines = []
    kernels = [base.kernel(c) for c in range(len(base.summary))]
    assert study.worlds() == base.worlds(), "the two studies ran other worlds"
    for c in range(len(study.summary)):
        k = study.kernel(c)
        b = kernels.index(k)
        diff = study.per_world(c) - base.per_world(b)
        est = bootstrap_mean(diff, np.random.default_rng([0, c, b, 2]))
        verdict = "supported" if est.excludes_zero() else NOT_SUPPORTED
        d = interval(est.value, est.low, est.high, signed=True)
        lines.append(f"- {k}: success {d} points ({verdict})")
    return lines


def score(res: Results, ot: dict[str, float], name: str) -> list[str]:
    """Whether every success scores 0.5; T / OT of the successes per configuration."""
    ok = [r for r in res.runs if r["outcome"] == "success"]
    half = sum(abs(float(r["score"]) - 0.5) < 1e-9 for r in ok)
    ratios = [float(r["time_s"]) / ot[r["world"]] for r in ok]
    lines = [
        f"- {name}: {len(ok)} successes, {half} of them score 0.5; T / OT of the successes "
        f"{min(ratios, default=math.nan):.2f} to {max(ratios, default=math.nan):.2f}"
    ]
    for c in range(len(res.summary)):
        rs = np.array([float(r["time_s"]) / ot[r["world"]] for r in ok if int(r["config"]) == c])
        if rs.size:
            q10, q50, q90 = np.quantile(rs, [0.1, 0.5, 0.9])
            over8 = int((rs > 8).sum())
            lines.append(
                f"  - {res.kernel(c)}: T / OT median {q50:.2f} (10-90 %: {q10:.2f}-{q90:.2f}), "
                f"{over8} above 8 OT; mean score of a success {float(np.mean(1 / np.clip(rs, 2, 8))):.3f}"
            )
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worlds", default="barn", help="worlds of every study [barn: all 250]")
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--keep", type=Path, help="keep the study folders here")
    ap.add_argument("--reuse", action="store_true", help="read the folders in --keep, run nothing")
    ap.add_argument("--only", help="comma list of the studies to run (or read, with --reuse) [all]")
    args = ap.parse_args()
    if args.reuse and args.keep is None:
        ap.error("--reuse needs --keep DIR")
    only = set(args.only.split(",")) if args.only else {s.name for s in STUDIES}
    with tempfile.TemporaryDirectory() as tmp:
        root: Path = args.keep if args.keep is not None else Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
        results: dict[str, Results] = {}
        print("## commands (wall time, this machine)\n")
        for study in STUDIES:
            if study.name not in only:
                continue
            folder = root / study.name
            cmd = command(study, args.worlds, args.trials, args.jobs, folder)
            if args.reuse:
                print(f"- `{shlex.join(cmd)}` (read from {folder})")
            else:
                if folder.exists():
                    shutil.rmtree(folder)
                print(f"- `{shlex.join(cmd)}`: {run(cmd):.1f} s", flush=True)
            results[study.name] = Results.of(folder)
        laser, sonar = results.get("laser"), results.get("sonar")
        if laser is not None and sonar is not None:
            print("\n## the table (success: Wilson 95 % over runs; bootstrap 95 % over worlds)\n")
            print("\n".join(table(laser, sonar)))
        ot = {w.name: w.optimal_time for w in load_worlds(args.worlds)}
        for name, res in results.items():
            print(f"\n## {name}: rates (Wilson over runs), score (bootstrap over worlds)\n")
            print("\n".join(rates(res)))
            print(f"\n{name}: paired comparisons (comparisons.csv), success supported:\n")
            print("\n".join(supported(res)))
            print(f"\n{name}: success by band of the world index\n")
            print("\n".join(bands(res)))
        for name, base in (("corridor", "laser"), ("corridor-sonar", "sonar"), ("slow", "laser")):
            if name in results and base in results:
                print(f"\n## {name} - {base}, the same kernel, paired over worlds\n")
                print("\n".join(paired(results[name], results[base])))
        print("\n## the score\n")
        for name, res in results.items():
            print("\n".join(score(res, ot, name)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
