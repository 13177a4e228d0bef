"""Plot functions: each takes the axes first, draws into them, and returns what it drew.

No pyplot, no global state: callers make a :class:`matplotlib.figure.Figure` and pass its axes.
Returned artists let tests check the data drawn (``line.get_ydata()``, ``text.xy``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import PatchCollection
from matplotlib.lines import Line2D
from matplotlib.patches import FancyArrow, Wedge
from matplotlib.text import Annotation
from numpy.typing import NDArray

from pcavoid.core.kernels import Kernel
from pcavoid.core.sectors import SectorGrid

FloatArray = NDArray[np.float64]

#: The paper draws P solid blue and Q broken red (figure 3).
P_STYLE = {"color": "tab:blue", "linestyle": "-", "marker": "o", "markersize": 3.5, "linewidth": 1.6}
Q_STYLE = {"color": "tab:red", "linestyle": "--", "marker": "s", "markersize": 3.0, "linewidth": 1.6}
DASHES = ["-", "--", "-.", ":"]
COLORS = [
    "tab:blue",
    "tab:red",
    "tab:green",
    "tab:orange",
    "tab:purple",
    "tab:brown",
    "tab:pink",
    "tab:olive",
    "tab:cyan",
    "tab:gray",
]


def safe(text: str) -> str:
    """Text from a log, made literal for matplotlib (``$`` would start mathtext)."""
    return text.replace("\\", "\\\\").replace("$", r"\$")


def color(i: int) -> str:
    return COLORS[i % len(COLORS)]


@dataclass(frozen=True)
class Drawn:
    """What a plot function drew: its lines by role, and its labelled points by label."""

    lines: dict[str, Line2D]
    points: dict[str, Annotation]


def _label_point(ax: Axes, label: str, x: float, y: float, dy: float, color: str) -> Annotation:
    return ax.annotate(
        label,
        xy=(x, y),
        xytext=(0, dy),
        textcoords="offset points",
        ha="center",
        fontsize=11,
        fontweight="bold",
        color=color,
        arrowprops={"arrowstyle": "-", "color": color, "linewidth": 0.8},
    )


def _sector_axis(ax: Axes, n: int) -> None:
    ax.set_xlabel("sector x (0 = rightmost)")
    ax.set_xlim(-0.5, n - 0.5)
    step = max(1, round(n / 12))
    ax.set_xticks(range(0, n, step))
    ax.grid(True, alpha=0.3)


def plot_clearance(ax: Axes, p: FloatArray, *, label_peak: str | None = "A", label: str = "P(x)") -> Drawn:
    """Figure 1: P over sectors, its (isolated) maximum labelled."""
    x = np.arange(p.size)
    (line,) = ax.plot(x, p, label=label, **P_STYLE)  # type: ignore[arg-type]
    points = {}
    if label_peak and p.any():
        i = int(np.argmax(p))
        points[label_peak] = _label_point(ax, label_peak, float(i), float(p[i]), 12, "tab:blue")
    _sector_axis(ax, p.size)
    ax.set_ylabel("probabilistic clearance (share, sums to 1)")
    ax.set_ylim(0, max(float(p.max()) * 1.2, 1e-9))
    return Drawn({"P": line}, points)


def plot_p_and_q(
    ax: Axes,
    p: FloatArray,
    q: FloatArray,
    *,
    chosen: int | None = None,
    greedy: int | None = None,
    label_points: bool = True,
    q_label: str = "Q(x)",
) -> Drawn:
    """Figure 3: P solid, Q broken; A = P's maximum, B = Q at A's sector, D = Q's maximum."""
    x = np.arange(p.size)
    (lp,) = ax.plot(x, p, label="P(x)", **P_STYLE)  # type: ignore[arg-type]
    (lq,) = ax.plot(x, q, label=q_label, **Q_STYLE)  # type: ignore[arg-type]
    points: dict[str, Annotation] = {}
    top = max(float(p.max()), float(q.max()), 1e-9)
    if label_points and p.any():
        a = int(np.argmax(p)) if greedy is None else greedy
        d = int(np.argmax(q)) if chosen is None else chosen
        points["A"] = _label_point(ax, "A = D" if d == a else "A", float(a), float(p[a]), 12, "tab:blue")
        if d != a:
            points["B"] = ax.annotate(
                "B",
                xy=(float(a), float(q[a])),
                xytext=(16, 0),
                textcoords="offset points",
                ha="left",
                va="center",
                fontsize=11,
                fontweight="bold",
                color="tab:red",
                arrowprops={"arrowstyle": "-", "color": "tab:red", "linewidth": 0.8},
            )
            points["D"] = _label_point(ax, "D", float(d), float(q[d]), 12, "tab:red")
        else:
            points["D"] = points["A"]
    _sector_axis(ax, p.size)
    ax.set_ylabel("clearance (share, sums to 1)")
    ax.set_ylim(0, top * 1.25)
    ax.legend(loc="upper right", fontsize=9)
    return Drawn({"P": lp, "Q": lq}, points)


def plot_kernels(ax: Axes, kernels: Sequence[Kernel], max_distance: int = 8) -> Drawn:
    """Figure 2: weighing functions over signed sector distance, as continuous curves.

    Each curve is scaled to 1 at the centre (only ``triangular``, ``l - d + 1``, needs it) and
    cut at its truncation radius; dots mark the integer distances the correlation uses.
    """
    d = np.linspace(-max_distance, max_distance, 801)
    ints = np.arange(-max_distance, max_distance + 1, dtype=np.float64)
    lines = {}
    for i, k in enumerate(kernels):
        scale = float(k(np.array([0.0]))[0]) or 1.0
        if k.name == "greedy":  # a unit spike at the centre
            d_plot, y = np.array([-max_distance, 0, 0, 0, max_distance]), np.array([0, 0, 1, 0, 0.0])
        else:
            d_plot, y = d, k(np.abs(d)) / scale
        note = "" if scale == 1.0 else f" (/{scale:g})"
        style = DASHES[i % len(DASHES)]
        (line,) = ax.plot(d_plot, y, style, color=color(i), linewidth=1.6, label=f"{k.label}{note}")
        ax.plot(ints, k(np.abs(ints)) / scale, "o", color=color(i), markersize=3)
        lines[k.label] = line
    ax.set_xlabel("distance from the centre sector, x - x_i (sectors)")
    ax.set_ylabel("weight G(x - x_i)")
    ax.set_xlim(-max_distance, max_distance)
    ax.set_ylim(-0.03, 1.08)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return Drawn(lines, {})


def plot_timeline(
    ax: Axes,
    t_s: FloatArray,
    heading_deg: NDArray[np.float64],
    blocked: NDArray[np.bool_],
    labels: Sequence[str],
    fov_deg: float,
) -> Drawn:
    """Chosen heading of each configuration over time; blocked frames as crosses on the axis.

    ``heading_deg`` and ``blocked`` have shape (C, T) for C configurations at times ``t_s``.
    """
    lines = {}
    half = fov_deg / 2
    for c, label in enumerate(labels):
        (line,) = ax.plot(
            t_s, heading_deg[c], drawstyle="steps-post", color=color(c), linewidth=1.1, label=label, alpha=0.9
        )
        lines[label] = line
        if blocked[c].any():
            y = np.full(int(blocked[c].sum()), -half - (c + 1) * fov_deg * 0.02)
            ax.plot(t_s[blocked[c]], y, "x", color=color(c), markersize=4)
    ax.set_xlabel("time since the first scan (s)")
    ax.set_ylabel("chosen heading (deg, + = left)")
    ax.set_ylim(-half - (len(labels) + 2) * fov_deg * 0.02, half)
    ax.axhline(0, color="black", linewidth=0.6)
    ax.grid(True, alpha=0.3)
    if any(b.any() for b in blocked):
        ax.plot([], [], "x", color="black", label="blocked (marks below the axis)")
    ax.legend(loc="upper right", fontsize=8, ncol=2 if len(labels) > 4 else 1)
    return Drawn(lines, {})


def plot_polar_scan(
    ax: Axes,
    angles: FloatArray,
    ranges: FloatArray,
    grid: SectorGrid,
    q: FloatArray,
    headings: Sequence[tuple[str, float | None]],
    horizon: float,
) -> Drawn:
    """Top view of one scan: beams as points, sectors shaded by Q, one arrow per configuration.

    ``angles`` (radians, robot frame) and ``ranges`` (metres, NaN where invalid) are the beams;
    ``headings`` pairs a label with a chosen heading in radians (``None`` when blocked). The
    robot is at the origin facing up (+x of the robot frame), left to the left.
    """
    ok = np.isfinite(ranges)
    r = np.minimum(ranges[ok], horizon)
    # robot frame (x ahead, y left) drawn with x up and y to the left: screen = (-y, x)
    sx, sy = -r * np.sin(angles[ok]), r * np.cos(angles[ok])
    qmax = float(q.max()) if q.size and q.max() > 0 else 1.0
    wedges = []
    for c in grid.centers:
        lo = math.degrees(c - grid.width / 2 + grid.reference) + 90
        wedges.append(Wedge((0, 0), horizon, lo, lo + math.degrees(grid.width)))
    coll = PatchCollection(wedges, cmap="Greens", alpha=0.55, edgecolor="white", linewidth=0.4)
    coll.set_array(q / qmax)
    coll.set_clim(0, 1)
    ax.add_collection(coll)
    (pts,) = ax.plot(sx, sy, ".", color="black", markersize=2.0, label="beams")
    arrows = {}
    for i, (label, heading) in enumerate(headings):
        if heading is None:
            continue
        length = horizon * (0.9 - 0.06 * i)
        dx, dy = -length * math.sin(heading), length * math.cos(heading)
        arrow = FancyArrow(
            0,
            0,
            dx,
            dy,
            width=horizon * 0.006,
            head_width=horizon * 0.04,
            length_includes_head=True,
            color=color(i),
            label=label,
        )
        ax.add_patch(arrow)
        arrows[label] = arrow
    ax.plot([0], [0], marker="^", color="black", markersize=8)
    ax.set_aspect("equal")
    ax.set_xlim(-horizon * 1.05, horizon * 1.05)
    ax.set_ylim(-horizon * 1.05 if grid.is_full_circle else -horizon * 0.15, horizon * 1.05)
    ax.set_xlabel("left <- lateral (m) -> right")
    ax.set_ylabel("ahead (m)")
    ax.grid(True, alpha=0.25)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2, fontsize=8, frameon=False)
    ax.figure.colorbar(coll, ax=ax, fraction=0.035, pad=0.02, shrink=0.75, label="Q / max Q (sector shading)")
    return Drawn({"beams": pts}, {})
