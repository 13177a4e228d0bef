"""Plots of a sweep: heat maps of the ranking metric per kernel, and the clearance/jitter trade-off."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes

from pcavoid.core.engine import Config
from pcavoid.core.kernels import format_number
from pcavoid.reports.figures import new_figure, save
from pcavoid.reports.plots import safe

AXES = ("alpha", "beta", "sector_width_deg")
AXIS_LABEL = {
    "alpha": "alpha (range exponent)",
    "beta": "beta (alignment exponent)",
    "sector_width_deg": "sector width (deg)",
}


def pareto_front(x_smaller_better: Sequence[float], y_larger_better: Sequence[float]) -> list[int]:
    """Indices of the points no other point beats on both (smaller x and larger y), by x."""
    pts = [
        (x, y, i)
        for i, (x, y) in enumerate(zip(x_smaller_better, y_larger_better, strict=True))
        if not (math.isnan(x) or math.isnan(y))
    ]
    front = []
    best_y = -math.inf
    for _x, y, i in sorted(pts, key=lambda p: (p[0], -p[1])):
        if y > best_y:
            front.append(i)
            best_y = y
    return front


def plot_heatmap(
    ax: Axes,
    values: np.ndarray,
    xs: Sequence[float],
    ys: Sequence[float],
    xname: str,
    yname: str,
    metric: str,
    larger_better: bool,
) -> None:
    """``values[j, i]`` at ``ys[j]``, ``xs[i]``, annotated; the colour scale says which way is better."""
    cmap = "viridis" if larger_better else "viridis_r"
    im = ax.imshow(values, origin="lower", cmap=cmap, aspect="auto")
    ax.set_xticks(range(len(xs)), [format_number(v) for v in xs])
    ax.set_yticks(range(len(ys)), [format_number(v) for v in ys])
    ax.set_xlabel(AXIS_LABEL[xname])
    ax.set_ylabel(AXIS_LABEL[yname])
    finite = values[np.isfinite(values)]
    mid = float(np.median(finite)) if finite.size else 0.0
    for j in range(values.shape[0]):
        for i in range(values.shape[1]):
            v = values[j, i]
            text = "-" if not np.isfinite(v) else f"{v:.3g}"
            ax.text(
                i,
                j,
                text,
                ha="center",
                va="center",
                fontsize=8,
                color="white" if (v < mid) == larger_better else "black",
            )
    ax.figure.colorbar(im, ax=ax, label=f"{metric} ({'higher' if larger_better else 'lower'} is better)")


def draw_sweep_plots(
    folder: Path,
    configs: Sequence[Config],
    values: Sequence[dict[str, float]],
    metric: str,
    larger_better: bool,
    fmt: str = "png",
) -> list[Path]:
    """Heat maps per kernel over the two grid axes with the most values, and the trade-off plot."""
    paths: list[Path] = []
    varying = sorted(AXES, key=lambda a: -len({getattr(c, a) for c in configs}))
    xname, yname = varying[0], varying[1]
    rest = varying[2]
    kernels = list(dict.fromkeys(c.kernel.label for c in configs))
    for k_i, label in enumerate(kernels):
        idx = [i for i, c in enumerate(configs) if c.kernel.label == label]
        xs = sorted({getattr(configs[i], xname) for i in idx})
        ys = sorted({getattr(configs[i], yname) for i in idx})
        grid = np.full((len(ys), len(xs)), np.nan)
        for i in idx:
            v = values[i][metric]
            if math.isnan(v):
                continue
            j, m = ys.index(getattr(configs[i], yname)), xs.index(getattr(configs[i], xname))
            old = grid[j, m]
            if math.isnan(old) or (v > old if larger_better else v < old):
                grid[j, m] = v  # best over the third axis
        fig = new_figure((6.4, 4.6))
        ax = fig.add_subplot()
        plot_heatmap(ax, grid, xs, ys, xname, yname, metric, larger_better)
        several = len({getattr(configs[i], rest) for i in idx}) > 1
        note = f"\n(best over {AXIS_LABEL[rest]})" if several else ""
        ax.set_title(safe(f"{label}: {metric} over the logs, pooled") + note, fontsize=10)
        paths.append(save(fig, folder / f"heatmap_{k_i}.{fmt}"))
    fig = new_figure((8.0, 5.2))
    ax = fig.add_subplot()
    xs_j = [v["jitter_mean_deg"] for v in values]
    ys_c = [v["clearance_mean"] for v in values]
    front = pareto_front(xs_j, ys_c)
    for k_i, label in enumerate(kernels):
        idx = [i for i, c in enumerate(configs) if c.kernel.label == label]
        ax.scatter(
            [xs_j[i] for i in idx],
            [ys_c[i] for i in idx],
            s=22,
            label=safe(label),
            alpha=0.8,
            color=f"C{k_i % 10}",
        )
    ax.plot(
        [xs_j[i] for i in front],
        [ys_c[i] for i in front],
        "-",
        color="black",
        linewidth=1.0,
        label="Pareto front",
    )
    ax.scatter(
        [xs_j[i] for i in front], [ys_c[i] for i in front], s=70, facecolors="none", edgecolors="black"
    )
    for i in front:
        ax.annotate(f"#{i}", (xs_j[i], ys_c[i]), xytext=(4, 4), textcoords="offset points", fontsize=8)
    ax.set_xlabel("jitter: mean |heading change| between frames (deg)")
    ax.set_ylabel("clearance: mean free distance along the heading (m)")
    ax.set_title(
        "Trade-off over the logs, pooled: more room (up) against steadier steering (left)", fontsize=10
    )
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    paths.append(save(fig, folder / f"tradeoff.{fmt}"))
    return paths
