"""``pcavoid map``'s folder: the map_server map, the trajectory files and ``map.png``, the map
with the trajectory drawn on it, written together (all or nothing).

matplotlib is imported only when the picture is drawn (Agg: no pyplot, no display).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Final

import numpy as np
from numpy.typing import NDArray

from pcavoid.mapping.grid import OCCUPIED, UNKNOWN, map_metadata, occupancy_image
from pcavoid.outputs.files import MAP_MARKER, atomic_folder
from pcavoid.outputs.map_files import (
    write_map_yaml,
    write_pgm,
    write_trajectory_csv,
    write_trajectory_mcap,
    write_trajectory_tum,
)

if TYPE_CHECKING:
    from pcavoid.jobs.map import MapResult

#: The longest side of ``map.png``, pixels (a large map is drawn smaller, never larger than 1:1
#: by more than this allows).
MAX_SIDE_PX: Final = 2000
#: Gray levels of the picture: free, unknown, occupied.
GRAY: Final = {"free": 1.0, "unknown": 0.72, "occupied": 0.0}


def reduced(image: NDArray[np.uint8], side: int) -> tuple[NDArray[np.uint8], int]:
    """``image`` (map_server values, rows top-down) in blocks of k x k cells, at most ``side``
    a side, each block its lowest value (occupied 0 before unknown 205 before free 254, so that a
    thin wall stays drawn), and k. matplotlib resamples a large image in float copies of it
    (about 80 bytes a cell: 750 MB for a 9 M-cell map); the blocks keep the picture's memory
    small. The image is padded at the top and on the right (the origin is its lower-left
    corner), with 255, which no block of cells takes as its minimum."""
    h, w = image.shape
    k = max(1, -(-max(h, w) // max(side, 1)))
    if k == 1:
        return image, 1
    hp, wp = -(-h // k) * k, -(-w // k) * k
    padded = np.full((hp, wp), 255, np.uint8)
    padded[hp - h :, :w] = image
    blocks: NDArray[np.uint8] = padded.reshape(hp // k, k, wp // k, k).min(axis=(1, 3))
    return blocks, k


def draw_map_png(
    path: Path,
    image: NDArray[np.uint8],
    origin: tuple[float, float],
    resolution: float,
    poses: NDArray[np.float64],
    title: str = "",
) -> None:
    """The map ``image`` (map_server values, rows top-down) in gray (free white, occupied black,
    unknown gray) with the trajectory ``poses`` (n, 3) drawn, start and end marked."""
    from matplotlib.figure import Figure

    from pcavoid.reports.figures import save
    from pcavoid.reports.plots import safe

    h, w = image.shape
    side = min(MAX_SIDE_PX, max(600, max(h, w)))  # about one pixel a cell, within bounds
    scale = side / max(h, w, 1)
    shown, k = reduced(image, side)
    gray = np.full(shown.shape, GRAY["free"], np.float32)
    gray[shown == UNKNOWN] = GRAY["unknown"]
    gray[shown == OCCUPIED] = GRAY["occupied"]
    x0, y0 = origin
    extent = (x0, x0 + shown.shape[1] * k * resolution, y0, y0 + shown.shape[0] * k * resolution)
    dpi = 100
    fig = Figure(
        figsize=(max(w * scale, 300) / dpi + 0.8, max(h * scale, 300) / dpi + 0.6),
        dpi=dpi,
        layout="constrained",
    )
    ax = fig.add_subplot()
    ax.imshow(gray, cmap="gray", vmin=0.0, vmax=1.0, extent=extent, interpolation="nearest", origin="upper")
    if len(poses):
        ax.plot(poses[:, 0], poses[:, 1], color="tab:red", linewidth=1.2, label="trajectory")
        ax.plot(poses[0, 0], poses[0, 1], "o", color="tab:green", markersize=5, label="start")
        ax.plot(poses[-1, 0], poses[-1, 1], "s", color="tab:blue", markersize=5, label="end")
        ax.legend(loc="upper right", fontsize="small", framealpha=0.8)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title:
        ax.set_title(safe(title), fontsize="small")
    save(fig, path)


def write_map_folder(out: Path, result: MapResult) -> list[str]:
    """``out``'s files from ``result``, atomically (:func:`atomic_folder`, manifest
    ``pcavoid-map.json``): the names written."""
    grid = result.grid
    image = occupancy_image(grid)
    metadata = map_metadata(grid)
    info: dict[str, object] = {
        "pose_source": result.pose_source,
        "refined": result.refined,
        "scans": len(result.poses),
    }
    q = result.quality
    if q is not None:  # registration's figures, and whether the map's geometry can be trusted
        info["registration"] = {
            "scans": q.scans,
            "registered": q.registered,
            "weakly_constrained": q.weak,
            "weak_share": round(q.weak_share, 4),
            "correction_max_m": round(q.correction_max, 4) if q.correction_max == q.correction_max else None,
            "step_max_m": round(q.step_max, 4),
        }
        info["trustworthy"] = not result.untrusted
        if result.untrusted:
            info["untrusted"] = result.untrusted
    with atomic_folder(out, MAP_MARKER, info=info) as tmp:
        write_pgm(tmp / "map.pgm", image)
        write_map_yaml(tmp / "map.yaml", metadata, "map.pgm")
        write_trajectory_csv(tmp / "trajectory.csv", result.time_ns, result.poses)
        write_trajectory_tum(tmp / "trajectory.tum", result.time_ns, result.poses)
        write_trajectory_mcap(tmp / "trajectory.mcap", result.time_ns, result.poses)
        title = f"{result.path.name}: poses from {result.pose_source}{', refined' if result.refined else ''}"
        draw_map_png(tmp / "map.png", image, grid.origin, grid.resolution, result.poses, title)
        names = sorted(p.name for p in tmp.iterdir())
    return names
