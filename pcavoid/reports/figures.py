"""``pcavoid figures``: the paper's figures 1-3, from ALGORITHM.md section 5's profile."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from pcavoid.core.clearance import clearance
from pcavoid.core.decision import decide
from pcavoid.core.kernels import KERNELS, Kernel
from pcavoid.core.sectors import SectorGrid
from pcavoid.core.smoothing import Edge, smooth
from pcavoid.reports.plots import plot_clearance, plot_kernels, plot_p_and_q, safe
from pcavoid.sim.scenes import paper_profile

FIGSIZE = (8.0, 4.6)
DPI = 110


def new_figure(size: tuple[float, float] = FIGSIZE) -> Figure:
    return Figure(figsize=size, dpi=DPI, layout="constrained")


def save(fig: Figure, path: Path) -> Path:
    """Write ``fig`` to ``path`` (an error while writing names it).

    Text from a log in characters the font lacks (CJK, emoji) is drawn as boxes, without
    matplotlib's warning per character on stderr.
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"Glyph \d+ .*missing from", category=UserWarning)
        warnings.filterwarnings(
            "ignore", message=r"Matplotlib currently does not support", category=UserWarning
        )
        try:
            fig.savefig(path, metadata={"Software": "pcavoid"} if path.suffix == ".png" else None)
        except OSError as err:
            if err.filename is not None:
                raise
            raise OSError(err.errno, err.strerror or str(err), str(path)) from err  # a full disk
    return path


def figure3_caption(greedy: int, chosen: int) -> str:
    """What figure 3 shows: A falling to B only when smoothing moves the choice (B is drawn then)."""
    if greedy == chosen:
        return f"A = D = sector {chosen}: Q keeps P's maximum (no B)"
    return f"A (P, sector {greedy}) falls to B; D = sector {chosen}, argmax Q"


def registry_kernels(extra: Sequence[Kernel] = ()) -> list[Kernel]:
    """One kernel of every registered type at its defaults, then ``extra`` ones not among them."""
    kernels = [Kernel(name) for name in KERNELS]
    return kernels + [k for k in extra if k not in kernels]


def paper_figures(
    out_dir: Path,
    kernel: Kernel,
    alpha: float = 1.0,
    beta: float = 0.0,
    *,
    fmt: str = "png",
    edge: Edge = Edge.TRUNCATE,
    ranges: np.ndarray | None = None,
) -> list[Path]:
    """Write figure1, figure2 and figure3 (``fmt``: png, svg or pdf) into ``out_dir``."""
    grid = SectorGrid.from_degrees(180, 5)
    r = paper_profile(grid.n) if ranges is None else np.asarray(ranges, dtype=np.float64)
    p = clearance(r, grid.centers, alpha, beta)
    q = smooth(p, kernel, edge)
    greedy = int(decide(p, grid.centers).sector)
    chosen = int(decide(q, grid.centers).sector)
    params = f"alpha={alpha:g}, beta={beta:g}, 5 deg sectors over 180 deg"
    paths = []

    fig = new_figure()
    ax = fig.add_subplot()
    plot_clearance(ax, p)
    ax.set_title(
        f"Figure 1: P(x) of the test profile (ALGORITHM.md section 5), {params}\n"
        f"A = sector {greedy}: the isolated maximum greedy heads for",
        fontsize=10,
    )
    ax.legend(loc="upper right", fontsize=9)
    paths.append(save(fig, out_dir / f"figure1.{fmt}"))

    fig = new_figure()
    ax = fig.add_subplot()
    plot_kernels(ax, registry_kernels([kernel]))
    ax.set_title("Figure 2: weighing functions G (eqs. 4-7 and peers), each cut at its radius", fontsize=10)
    paths.append(save(fig, out_dir / f"figure2.{fmt}"))

    fig = new_figure()
    ax = fig.add_subplot()
    plot_p_and_q(ax, p, q, chosen=chosen, greedy=greedy, q_label=f"Q(x), {safe(kernel.label)}")
    ax.set_title(
        f"Figure 3: P (solid) and Q (broken), {safe(kernel.label)}, {params}\n"
        + figure3_caption(greedy, chosen),
        fontsize=10,
    )
    paths.append(save(fig, out_dir / f"figure3.{fmt}"))
    return paths
