"""The figures of bench/bench_map.py that are not pcavoid's own: a bootstrap interval of a mean
over logs, a trajectory's length and largest step, the returns of a batch of scans in the map
frame, the design/check split of simulated run logs, a map's held-out agreement (how
sharp a map is when no true poses exist), a written map image as a grid to score, and the
summaries and tables of the report. Pure numpy, on pcavoid.mapping's records.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pcavoid.mapping import FREE, OCCUPIED, UNKNOWN, Beams, OccupancyGrid, build_grid, map_fidelity

FloatArray = NDArray[np.float64]

#: A kept simulate run log's name: run_<world>_c<config>_s<seed>.mcap, the world's name ending
#: in its index (world_12).
_RUN_LOG = re.compile(r"run_.*?(\d+)_c\d+_s\d+\.mcap$")


def mean_interval(
    values: Sequence[float], *, draws: int = 2000, seed: int = 0, level: float = 0.95
) -> tuple[float, float, float]:
    """(mean, low, high): the mean of ``values`` (NaNs left out) and its percentile bootstrap
    interval, the values resampled with replacement ``draws`` times. NaN for no value; a single
    value is its own interval."""
    v = np.asarray([x for x in values if not math.isnan(x)], dtype=np.float64)
    if v.size == 0:
        return (math.nan, math.nan, math.nan)
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, v.size, size=(draws, v.size))].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, 1 - (1 - level) / 2])
    return (float(v.mean()), float(lo), float(hi))


def path_length(poses: ArrayLike) -> float:
    """The distance travelled along (n, 3) poses x, y, yaw (metres); 0 for fewer than two."""
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    return float(np.hypot(*np.diff(p[:, :2], axis=0).T).sum()) if len(p) > 1 else 0.0


def max_step(poses: ArrayLike) -> float:
    """The largest translation between consecutive poses (metres); 0 for fewer than two."""
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    return float(np.hypot(*np.diff(p[:, :2], axis=0).T).max()) if len(p) > 1 else 0.0


def world_hits(beams: Beams, poses: ArrayLike) -> FloatArray:
    """The returns of ``beams`` (S scans) taken at ``poses`` (S, 3: the sensor's x, y, yaw), in
    the map frame: (M, 2), one row per return, scan by scan."""
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    c, s = np.cos(p[:, 2])[:, None], np.sin(p[:, 2])[:, None]
    ex, ey = beams.ends[..., 0], beams.ends[..., 1]
    x = p[:, :1] + c * ex - s * ey
    y = p[:, 1:2] + s * ex + c * ey
    return np.column_stack([x[beams.hit], y[beams.hit]])


def world_index(log_name: str) -> int:
    """The world's index in a kept simulate run log's file name (run_world_12_c0_s0.mcap: 12).

    Raises ValueError for a name of another shape."""
    m = _RUN_LOG.search(log_name)
    if m is None:
        raise ValueError(f"{log_name}: not a simulate run log's name (run_<world>_c<i>_s<j>.mcap)")
    return int(m.group(1))


def half(log_name: str) -> str:
    """``"design"`` for a world of even index, ``"check"`` for an odd one: tuned settings are
    chosen on the design half only, and the check half is what is reported."""
    return "design" if world_index(log_name) % 2 == 0 else "check"


def subset(beams: Beams, index: NDArray[np.int64]) -> Beams:
    """The scans ``index`` of ``beams``."""
    return Beams(beams.ends[index], beams.hit[index])


def held_out_agreement(beams: Beams, poses: ArrayLike, resolution: float) -> float:
    """How well a trajectory's scans agree with each other, without true poses: the map of the
    even-numbered scans at ``poses`` against the returns of the odd-numbered ones, as
    :func:`pcavoid.mapping.map_fidelity`'s recall with every hit cell counted (``min_hits=1``):
    the share of the odd scans' hit cells within one cell of an occupied cell of the even map.

    A scan that was placed wrongly puts its walls beside the others', and the share drops; a
    trajectory held still (every pose the same) while the robot moved shows how low it goes.
    NaN for fewer than two scans."""
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    if len(p) < 2:
        return math.nan
    even, odd = np.arange(0, len(p), 2), np.arange(1, len(p), 2)
    grid = build_grid(subset(beams, even), p[even], resolution)
    return map_fidelity(grid, world_hits(subset(beams, odd), p[odd]), min_hits=1).recall


def grid_from_image(image: ArrayLike, resolution: float, origin: tuple[float, float]) -> OccupancyGrid:
    """A map_server trinary image (rows top-down, as PGM stores them: 0 occupied, 254 free, 205
    unknown) as an :class:`~pcavoid.mapping.OccupancyGrid` whose occupied and observed cells are
    the image's, so that :func:`pcavoid.mapping.map_fidelity` scores a map a command wrote.
    ``origin`` must lie on the lattice of ``resolution`` (pcavoid's maps do)."""
    img = np.asarray(image)[::-1]
    log_odds = np.where(img == OCCUPIED, 4.0, np.where(img == FREE, -4.0, 0.0)).astype(np.float32)
    offset = (round(origin[0] / resolution), round(origin[1] / resolution))
    return OccupancyGrid(log_odds, np.ascontiguousarray(img != UNKNOWN), resolution, offset)


def into_frame(points: ArrayLike, angle: float, translation: ArrayLike) -> FloatArray:
    """Points (M, 2) of the frame that ``p -> R(angle) p + translation`` maps into, taken back:
    ``R(-angle) (p - translation)`` (the true frame's returns in a registered map's frame, with
    :func:`pcavoid.mapping.align_se2`'s angle and translation)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2) - np.asarray(translation, dtype=np.float64)
    c, s = math.cos(angle), math.sin(angle)
    return np.column_stack([c * p[:, 0] + s * p[:, 1], -s * p[:, 0] + c * p[:, 1]])


FIGURES = {
    "true precision": ("true", "precision"),
    "true recall": ("true", "recall"),
    "true chamfer (m)": ("true", "chamfer"),
    "reg precision": ("registered", "precision"),
    "reg recall": ("registered", "recall"),
    "reg chamfer (m)": ("registered", "chamfer"),
    "APE RMSE (m)": ("trajectory", "ape_rmse"),
    "APE / distance (%)": ("trajectory", "ape_share"),
    "RPE trans (m/scan)": ("trajectory", "rpe_trans"),
    "RPE rot (deg/scan)": ("trajectory", "rpe_rot_deg"),
    "path (m)": ("trajectory", "length"),
}


COMMAND_FIGURES = {k: v for k, v in FIGURES.items() if not k.startswith("true")}


def summarise(
    rows: list[dict[str, Any]], which: str, figures: dict[str, tuple[str, str]] = FIGURES
) -> dict[str, dict[str, float]]:
    """Each of ``figures`` over the logs of one half: mean [95 % bootstrap], min, max."""
    part = [r for r in rows if r["half"] == which]
    out: dict[str, dict[str, float]] = {"logs": {"n": float(len(part))}}
    for label, (group, key) in figures.items():
        scale = 100.0 if key == "ape_share" else 1.0
        v = [scale * float(r[group][key]) for r in part]
        mean, lo, hi = mean_interval(v)
        out[label] = {
            "mean": mean,
            "lo": lo,
            "hi": hi,
            "min": float(np.nanmin(v)),
            "max": float(np.nanmax(v)),
        }
    return out


def choose_voxel(by_voxel: dict[float, list[dict[str, Any]]]) -> float:
    """The voxel of the best design-half registered map: the highest mean of min(precision,
    recall), the lower APE share breaking a tie."""

    def score(v: float) -> tuple[float, float]:
        s = summarise(by_voxel[v], "design")
        return (min(s["reg precision"]["mean"], s["reg recall"]["mean"]), -s["APE / distance (%)"]["mean"])

    return max(by_voxel, key=score)


def table(summary: dict[str, dict[str, float]], figures: dict[str, tuple[str, str]] = FIGURES) -> list[str]:
    """One half's figures as markdown rows."""
    lines = ["| figure | mean [95 % bootstrap over logs] | worst log | best log |", "|---|---|---|---|"]
    for label in figures:
        s = summary[label]
        low_is_good = not any(k in label for k in ("precision", "recall", "path"))
        worst, best = (s["max"], s["min"]) if low_is_good else (s["min"], s["max"])
        lines.append(
            f"| {label} | {s['mean']:.4f} [{s['lo']:.4f}, {s['hi']:.4f}] | {worst:.4f} | {best:.4f} |"
        )
    return lines


def write_tum(path: Path, times: ArrayLike, poses: ArrayLike) -> None:
    """(n,) times (ns) and (n, 3) planar poses as a TUM trajectory file, as evo reads it."""
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    with path.open("w") as f:
        for t, (x, y, yaw) in zip(np.asarray(times, dtype=np.int64).tolist(), p.tolist(), strict=True):
            f.write(
                f"{t / 1e9:.9f} {x:.9f} {y:.9f} 0 0 0 {math.sin(yaw / 2):.12f} {math.cos(yaw / 2):.12f}\n"
            )
