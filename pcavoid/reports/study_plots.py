"""The figures of a simulation folder: outcome rates and scores per configuration, and the
trajectories in the worlds where the configurations disagree most (issue 13).

matplotlib is imported only where a figure is drawn; the plot functions take the axes first.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Final

import numpy as np

from pcavoid.core.engine import Config
from pcavoid.sim.loop import Outcome, RunResult
from pcavoid.sim.summary import SimSummary, StudyConfigSummary
from pcavoid.sim.world import World

if TYPE_CHECKING:
    from matplotlib.axes import Axes

#: Worlds drawn with their trajectories: the first, then those where the configurations disagree most.
MAX_TRAJECTORY_WORLDS: Final = 6
#: Configurations drawn per trajectory plot (the first ones; the legend says when there are more).
MAX_TRACES: Final = 10

OUTCOME_COLORS: Final = {"success": "tab:green", "collision": "tab:red", "timeout": "tab:gray"}


# -- which worlds to draw -------------------------------------------------------------------------


def select_worlds(
    results: Sequence[RunResult], n_configs: int, limit: int = MAX_TRAJECTORY_WORLDS
) -> list[str]:
    """The first world (smallest index), then the worlds where the configurations disagree most:
    the largest spread (max - min over configurations) of the success rate, then of the mean score."""
    if not results or limit < 1:
        return []
    names = list(dict.fromkeys(r.world for r in results))
    where = {n: i for i, n in enumerate(names)}
    w = np.array([where[r.world] for r in results])
    c = np.array([r.config for r in results])
    flat = w * n_configs + c
    size = len(names) * n_configs
    counts = np.bincount(flat, minlength=size).reshape(len(names), n_configs)
    ok = np.bincount(flat, weights=[r.outcome is Outcome.SUCCESS for r in results], minlength=size)
    score = np.bincount(flat, weights=[r.score for r in results], minlength=size)
    ran = counts > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        rate = ok.reshape(counts.shape) / counts
        mean = score.reshape(counts.shape) / counts

    def spread(v: np.ndarray) -> np.ndarray:
        hi = np.where(ran, v, -np.inf).max(axis=1)
        lo = np.where(ran, v, np.inf).min(axis=1)
        return np.asarray(hi - lo)

    index = {r.world: r.world_index for r in results}
    first = min(names, key=lambda n: (index[n], n))
    order = np.lexsort((np.arange(len(names)), -spread(mean), -spread(rate)))
    rest = [names[i] for i in order.tolist() if names[i] != first]
    return [first, *rest][:limit]


def world_slugs(names: Sequence[str]) -> dict[str, str]:
    """A file-name part per world name: ASCII letters and digits, runs of anything else as one
    ``_``; unique (``_2``, ``_3`` after a name already taken)."""
    out: dict[str, str] = {}
    for name in names:
        base = re.sub(r"[^A-Za-z0-9]+", "_", name)[:40].strip("_") or "world"
        slug, k = base, 1
        while slug in out.values():
            k += 1
            slug = f"{base}_{k}"
        out[name] = slug
    return out


# -- figures --------------------------------------------------------------------------------------


def plot_rates(ax: Axes, summaries: Sequence[StudyConfigSummary]) -> None:
    """Success, collision and timeout rates per configuration, Wilson 95 % intervals as error bars."""
    n = len(summaries)
    x = np.arange(n, dtype=np.float64)
    width = 0.27
    for k, name in enumerate(("success", "collision", "timeout")):
        rates = [getattr(s, name) for s in summaries]
        value = np.array([r.rate for r in rates])
        err = np.array([[r.rate - r.low for r in rates], [r.high - r.rate for r in rates]])
        ax.bar(
            x + (k - 1) * width,
            np.nan_to_num(value),
            width,
            yerr=np.nan_to_num(err),
            capsize=2,
            color=OUTCOME_COLORS[name],
            label=name,
            error_kw={"linewidth": 0.8},
        )
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("rate of runs (Wilson 95 % interval)")
    _config_axis(ax, n)
    ax.set_xlabel("")
    ax.legend(fontsize=8, loc="best")
    ax.grid(True, axis="y", alpha=0.3)


def plot_scores(ax: Axes, summaries: Sequence[StudyConfigSummary]) -> None:
    """The mean BARN score per configuration with its bootstrap 95 % interval over worlds."""
    from pcavoid.reports.plots import color

    n = len(summaries)
    score = [s.score for s in summaries]
    value = np.array([e.value for e in score])
    err = np.array([[e.value - e.low for e in score], [e.high - e.value for e in score]])
    ax.errorbar(
        np.arange(n),
        value,
        yerr=np.nan_to_num(err),
        fmt="none",
        ecolor="black",
        capsize=3,
        linewidth=0.9,
    )
    ax.scatter(np.arange(n), value, s=30, c=[color(i) for i in range(n)], zorder=3)
    ax.set_ylabel("mean BARN score (bootstrap 95 % over worlds)")
    ax.set_ylim(-0.01, 0.52)  # BARN's score is at most 0.5
    _config_axis(ax, n)
    ax.grid(True, axis="y", alpha=0.3)


def _config_axis(ax: Axes, n: int) -> None:
    step = max(1, math.ceil(n / 40))
    ax.set_xticks(range(0, n, step), [f"#{i}" for i in range(0, n, step)], rotation=90 if n > 12 else 0)
    ax.set_xlim(-0.6, n - 0.4)
    ax.set_xlabel("configuration (numbered as in the table)")


def draw_rates(path: Path, summary: SimSummary) -> Path:
    from pcavoid.reports.figures import new_figure, save

    n = len(summary.configs)
    fig = new_figure((min(30.0, max(8.0, 0.45 * n + 2.0)), 7.2))
    top, bottom = fig.subplots(2, 1, sharex=True)
    plot_rates(top, summary.configs)
    top.set_title("Outcomes per configuration (runs)", fontsize=10)
    plot_scores(bottom, summary.configs)
    bottom.set_title("Mean BARN score per configuration (worlds)", fontsize=10)
    return save(fig, path)


def plot_world(ax: Axes, world: World) -> None:
    """The obstacles (circles as one collection, segments as another), the start and the goal
    with its tolerance circle."""
    from matplotlib.collections import EllipseCollection, LineCollection
    from matplotlib.patches import Circle

    ob = world.obstacles
    if ob.radii.size:
        d = 2 * ob.radii
        ax.add_collection(
            EllipseCollection(
                d,
                d,
                np.zeros_like(d),
                units="xy",
                offsets=ob.centers,
                offset_transform=ax.transData,
                facecolors="0.35",
                edgecolors="none",
            )
        )
    if ob.segments.shape[0]:
        ax.add_collection(LineCollection(list(ob.segments), colors="0.2", linewidths=1.0))
    sx, sy, yaw = world.start
    ax.plot([sx], [sy], marker="o", color="black", markersize=6, linestyle="none", label="start")
    ax.annotate(
        "",
        xy=(sx + 0.6 * math.cos(yaw), sy + 0.6 * math.sin(yaw)),
        xytext=(sx, sy),
        arrowprops={"arrowstyle": "->", "color": "black"},
    )
    gx, gy = world.goal
    ax.add_patch(Circle((gx, gy), world.goal_tolerance, fill=False, edgecolor="tab:green", linestyle="--"))
    ax.plot([gx], [gy], marker="*", color="tab:green", markersize=11, linestyle="none", label="goal")


def draw_trajectories(
    path: Path, world: World, results: Sequence[RunResult], configs: Sequence[Config]
) -> Path:
    """The world and one trajectory per configuration (its first seed); every collision of the
    drawn configurations marked with an x (large: the drawn run's)."""
    from pcavoid.reports.figures import new_figure, save
    from pcavoid.reports.plots import color, safe

    here = [r for r in results if r.world == world.name]
    shown = sorted({r.config for r in here})
    more = len(shown) - MAX_TRACES
    shown = shown[:MAX_TRACES]
    fig = new_figure((7.5, 8.0))
    ax = fig.add_subplot()
    plot_world(ax, world)
    xmin, xmax, ymin, ymax = world.bounds()
    first_seed = min((r.seed for r in here), default=0)
    for c in shown:
        runs = [r for r in here if r.config == c]
        drawn = min(runs, key=lambda r: r.seed)
        trace = np.asarray(drawn.trace, dtype=np.float64).reshape(-1, 3)
        col = color(c)
        label = safe(f"#{c} {configs[c].label}: {Outcome(drawn.outcome).value}")
        ax.plot(trace[:, 0], trace[:, 1], "-", color=col, linewidth=1.4, label=label)
        if trace.size:
            xmin, xmax = min(xmin, float(trace[:, 0].min()) - 0.5), max(xmax, float(trace[:, 0].max()) + 0.5)
            ymin, ymax = min(ymin, float(trace[:, 1].min()) - 0.5), max(ymax, float(trace[:, 1].max()) + 0.5)
        for r in runs:
            if r.contact is not None:
                big = r is drawn
                ax.plot(
                    [r.contact[0]],
                    [r.contact[1]],
                    marker="x",
                    color=col,
                    markersize=11 if big else 6,
                    markeredgewidth=2.2 if big else 1.0,
                    linestyle="none",
                )
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, alpha=0.2)
    note = f"; {more} more configurations not drawn" if more > 0 else ""
    ax.set_title(
        safe(f"{world.name} (world {world.index}): seed {first_seed}")
        + f"\nx: collisions (large: the run drawn){note}",
        fontsize=10,
    )
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.07), ncols=1 if len(shown) <= 5 else 2)
    return save(fig, path)
