"""How faithful a built map and its trajectory are: the map-fidelity figures of issue 25 and
the trajectory error as evo reports it. Pure numpy.

Map fidelity compares the occupied cells of a map with the cells the scans hit under the true
poses, on the map's lattice (:func:`map_fidelity`):

* precision: the share of occupied map cells within one cell (the 8 neighbours) of a cell hit
  at least once;
* recall: the share of the cells hit at least ``min_hits`` times (2: one stray return is not a
  surface) that lie within one cell of an occupied map cell. Unseen backs of obstacles are never
  hit, so they do not count;
* chamfer distance: the mean of the two mean nearest-neighbour distances between the occupied
  cells' centres and the hit cells' centres, metres.

A map built from registered poses is in the frame of its first scan: build it from the poses
after :func:`align_se2` onto the true ones, so that both are in one frame.

Trajectory error (:func:`trajectory_error`): APE as ``evo_ape -a`` (the estimate aligned onto
the reference by a rotation and translation, Umeyama without scale, then the RMSE of the
position differences) and RPE per step as ``evo_rpe --delta 1`` (the SE(2) error of each
relative motion, translation RMSE in metres and rotation RMSE in degrees).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pcavoid.errors import ConfigError
from pcavoid.mapping.grid import OCCUPIED_THRESH, OccupancyGrid

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: The exact nearest neighbour is searched first within this many cells (Chebyshev box); the
#: points with none that near fall back to a chunked brute force.
NEAR_CELLS: Final = 4
#: Pairwise distances per chunk of the brute-force fallback (memory bound, 8 bytes each).
PAIR_CHUNK: Final = 1 << 22


@dataclass(frozen=True)
class MapFidelity:
    """:func:`map_fidelity`'s figures: ``precision`` and ``recall`` in [0, 1] (NaN where there
    is nothing to count), ``chamfer`` in metres, and the counts behind them: ``occupied`` map
    cells, ``hit`` cells hit at least once and ``hit_twice`` cells hit ``min_hits`` times."""

    precision: float
    recall: float
    chamfer: float
    occupied: int
    hit: int
    hit_twice: int


@dataclass(frozen=True)
class TrajectoryError:
    """:func:`trajectory_error`'s figures: APE RMSE and max (m) after alignment, the APE RMSE
    as a share of the reference path ``length`` (m), and RPE per step (translation RMSE, m;
    rotation RMSE, degrees), over ``poses`` poses."""

    ape_rmse: float
    ape_max: float
    length: float
    rpe_trans: float
    rpe_rot_deg: float
    poses: int

    @property
    def ape_share(self) -> float:
        """APE RMSE over the distance travelled (0.01 is 1 %); NaN for a path of no length."""
        return self.ape_rmse / self.length if self.length > 0 else math.nan


def _keys(cells: IntArray) -> IntArray:
    """One int64 per (col, row) cell, order-preserving in row then col (|index| < 2**31)."""
    return (cells[:, 1] << 32) + cells[:, 0]


def _near_any(cells: IntArray, targets: IntArray) -> NDArray[np.bool_]:
    """For each cell, whether a target cell is within one cell (itself or an 8-neighbour)."""
    if len(targets) == 0 or len(cells) == 0:
        return np.zeros(len(cells), np.bool_)
    target_keys = np.unique(_keys(targets))
    found = np.zeros(len(cells), np.bool_)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            found |= np.isin(_keys(cells + np.array((dx, dy))), target_keys, assume_unique=False)
    return found


def _nearest(points: IntArray, targets: IntArray) -> FloatArray:
    """Exact Euclidean distance (in cells) from each lattice point to the nearest target: a
    search in the (2 NEAR_CELLS + 1)^2 box first, then brute force for the points it leaves."""
    best = np.full(len(points), np.inf)
    target_keys = np.unique(_keys(targets))
    r = NEAR_CELLS
    for dx in range(-r, r + 1):
        for dy in range(-r, r + 1):
            hit = np.isin(_keys(points + np.array((dx, dy))), target_keys)
            best[hit] = np.minimum(best[hit], math.hypot(dx, dy))
    # any target outside the box is over r away: a distance <= r found in the box is exact
    left = np.flatnonzero(best > r)
    if left.size:
        t = targets.astype(np.float64)
        rows = max(1, PAIR_CHUNK // max(1, len(t)))
        for start in range(0, left.size, rows):
            idx = left[start : start + rows]
            d = points[idx, None, :].astype(np.float64) - t[None, :, :]
            best[idx] = np.sqrt((d**2).sum(axis=2).min(axis=1))
    return best


def map_fidelity(
    grid: OccupancyGrid,
    hits: ArrayLike,
    *,
    min_hits: int = 2,
    occupied_thresh: float = OCCUPIED_THRESH,
) -> MapFidelity:
    """Precision, recall and chamfer distance of ``grid``'s occupied cells (P > ``occupied_thresh``,
    observed) against ``hits`` (M, 2): the scans' returns under the true poses, in the map frame
    (metres), one row per return. See the module docstring for the definitions."""
    if min_hits < 1:
        raise ConfigError(f"min_hits must be at least 1; got {min_hits}.")
    h = np.asarray(hits, dtype=np.float64).reshape(-1, 2)
    h = h[np.isfinite(h).all(axis=1)]
    res = grid.resolution
    rows, cols = np.nonzero(grid.observed & (grid.probability() > occupied_thresh))
    occupied = np.column_stack([cols + grid.offset[0], rows + grid.offset[1]]).astype(np.int64)
    hit_cells, counts = np.unique(np.floor(h / res).astype(np.int64), axis=0, return_counts=True)
    hit_cells = hit_cells.reshape(-1, 2)
    twice = hit_cells[counts >= min_hits]
    precision = float(_near_any(occupied, hit_cells).mean()) if len(occupied) else math.nan
    recall = float(_near_any(twice, occupied).mean()) if len(twice) else math.nan
    if len(occupied) and len(hit_cells):
        chamfer = (
            0.5 * res * float(_nearest(occupied, hit_cells).mean() + _nearest(hit_cells, occupied).mean())
        )
    else:
        chamfer = math.nan
    return MapFidelity(precision, recall, chamfer, len(occupied), len(hit_cells), len(twice))


def _wrap(a: FloatArray) -> FloatArray:
    return np.arctan2(np.sin(a), np.cos(a))


def _poses(poses: ArrayLike, name: str) -> FloatArray:
    p = np.asarray(poses, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ConfigError(f"{name} must be (n, 3) poses x, y, yaw; got shape {p.shape}.")
    if not np.isfinite(p).all():
        raise ConfigError(f"every pose of {name} must be finite.")
    return p


def align_se2(estimate: ArrayLike, reference: ArrayLike) -> tuple[FloatArray, float, FloatArray]:
    """The rotation and translation that best map the estimate's positions onto the
    reference's (least squares, Umeyama's method without scale, as ``evo_ape -a``).

    Returns ``(aligned, angle, translation)``: the estimate (n, 3) moved by it (yaw turned by
    ``angle`` radians), the angle, and the translation (2,), metres.
    """
    est, ref = _poses(estimate, "estimate"), _poses(reference, "reference")
    if est.shape != ref.shape:
        raise ConfigError(
            f"estimate and reference need the same number of poses; got {len(est)} and {len(ref)}."
        )
    a, b = est[:, :2], ref[:, :2]
    ma, mb = a.mean(axis=0), b.mean(axis=0)
    u, _, vt = np.linalg.svd((a - ma).T @ (b - mb))
    d = np.diag([1.0, float(np.sign(np.linalg.det(vt.T @ u.T))) or 1.0])
    rot = vt.T @ d @ u.T
    t = mb - rot @ ma
    angle = float(math.atan2(rot[1, 0], rot[0, 0]))
    aligned = np.column_stack([a @ rot.T + t, _wrap(est[:, 2] + angle)])
    return aligned, angle, t


def _relative(p: FloatArray) -> FloatArray:
    """Each step's motion in the frame of the pose before it, (n - 1, 3)."""
    d = p[1:, :2] - p[:-1, :2]
    c, s = np.cos(p[:-1, 2]), np.sin(p[:-1, 2])
    return np.column_stack(
        [c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], _wrap(p[1:, 2] - p[:-1, 2])]
    )


def trajectory_error(estimate: ArrayLike, reference: ArrayLike, *, align: bool = True) -> TrajectoryError:
    """APE (after :func:`align_se2` unless ``align`` is False) and per-step RPE of ``estimate``
    against ``reference``, both (n, 3) x, y, yaw, pose i of one at the time of pose i of the
    other. RPE is evo's: the error of step i is ``inv(Q_i^-1 Q_i+1) (P_i^-1 P_i+1)`` (Q the
    reference, P the estimate), its translation's norm and its angle."""
    est, ref = _poses(estimate, "estimate"), _poses(reference, "reference")
    if est.shape != ref.shape or len(est) < 2:
        raise ConfigError(f"need two or more poses in each, as many; got {len(est)} and {len(ref)}.")
    moved = align_se2(est, ref)[0] if align else est
    err = np.hypot(*(moved[:, :2] - ref[:, :2]).T)
    de, dr = _relative(est), _relative(ref)
    # inv(dr) o de, in SE(2): rotate the translation difference into dr's frame
    c, s = np.cos(dr[:, 2]), np.sin(dr[:, 2])
    dx, dy = de[:, 0] - dr[:, 0], de[:, 1] - dr[:, 1]
    trans = np.hypot(c * dx + s * dy, -s * dx + c * dy)
    rot = _wrap(de[:, 2] - dr[:, 2])
    return TrajectoryError(
        ape_rmse=float(np.sqrt(np.mean(err**2))),
        ape_max=float(err.max()),
        length=float(np.hypot(*np.diff(ref[:, :2], axis=0).T).sum()),
        rpe_trans=float(np.sqrt(np.mean(trans**2))),
        rpe_rot_deg=math.degrees(float(np.sqrt(np.mean(rot**2)))),
        poses=len(est),
    )
