"""A log-odds occupancy grid built from range scans with known poses, and its ROS map_server
image.

A batch of scans becomes :class:`Beams` (:func:`beams_from_ranges`, :func:`beams_from_points`):
one end point per beam in the sensor frame, and whether it is a return. :func:`integrate` folds
a batch into an :class:`OccupancyGrid` (a frozen record; each call returns a new one):

* **Free space by exact traversal.** The cells a beam crosses are its first cell and the cell
  it enters at each grid line it crosses (what an Amanatides-Woo walk visits). Each crossing
  is computed on its own (line j of a beam: one multiply-add and one ``floor``), so all the
  beams of a chunk of scans are done at once, with no per-beam loop and no lockstep walk (which
  would iterate as often as the longest beam has cells while the short ones idle, and hold a
  steps x beams buffer). Sampling every half cell was the other choice: 1.6 times more points
  for a cell length of beam, and it can miss a cell that the beam clips at a corner. Measured
  speed: docs/decisions.md, "The occupancy grid".
* **Occupied at returns**; a beam with no return (``+inf`` or a reading at ``range_max``) is
  free up to ``free_range`` and marks nothing occupied.
* **One update per cell per scan, and a return wins** (as OctoMap's ``insertPointCloud``): a
  cell that several beams of one scan cross gets one miss, and a cell that one beam hits and
  another crosses (a wall seen at a grazing angle) gets the hit only. So the many beams near the
  sensor do not count as many scans, and thin walls are not eroded by grazing beams.
* **Log-odds with clamping** (:class:`LogOddsModel`: OctoMap's defaults, hit 0.7, miss 0.4,
  clamped to 0.12-0.97). The clamp is applied after each chunk of scans (``chunk_cells``), not
  after each scan; inside a chunk the updates add.

The grid grows to the bounds the batch needs (in steps of :data:`GROW_MARGIN` cells), within
``max_cells`` (:class:`~pcavoid.errors.ConfigError` beyond it). Cells lie on the lattice of
multiples of the resolution from the map frame's origin, so grids of one resolution line up.
Memory per chunk is about 50 bytes per cell crossed and 2 bytes per bin of ``scans x window``
cells, both bounded (:data:`CHUNK_CELLS`, :data:`CHUNK_BINS`).

:func:`occupancy_image` gives the map_server trinary image (occupied 0, free 254, unknown 205,
never-observed cells unknown, rows top-down as PGM stores them); :func:`map_metadata` the
values of its YAML file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pcavoid.errors import ConfigError
from pcavoid.mapping.beams import Beams

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

#: map_server trinary values (negate 0): occupied, free, unknown.
OCCUPIED: Final = 0
FREE: Final = 254
UNKNOWN: Final = 205
#: map_server thresholds on p = (255 - value) / 255: occupied above, free below.
OCCUPIED_THRESH: Final = 0.65
FREE_THRESH: Final = 0.196
#: Cells added beyond the needed bounds when the grid grows (fewer reallocations).
GROW_MARGIN: Final = 64
#: Default and hard limits on the number of cells (5 bytes each: float32 log-odds and a bool).
DEFAULT_MAX_CELLS: Final = 1 << 24
MAX_CELLS_LIMIT: Final = 1 << 28
#: Finest and coarsest resolution accepted (metres per cell).
MIN_RESOLUTION: Final = 0.005
MAX_RESOLUTION: Final = 10.0
#: Beam-cell crossings and (scans x window) bins per chunk: the memory bound of :func:`integrate`.
CHUNK_CELLS: Final = 1 << 22
CHUNK_BINS: Final = 1 << 22


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


@dataclass(frozen=True)
class LogOddsModel:
    """The inverse sensor model: the probability that a cell is occupied given a return in it
    (``p_hit``) and given a beam through it (``p_miss``), and the clamp ``[p_min, p_max]`` that
    keeps a cell able to change within a few scans (OctoMap's defaults: 0.7, 0.4, 0.12, 0.97).

    With these, one return makes a cell occupied (0.7 > 0.65) and four misses make a new cell
    free (0.4 ** 4 odds: p 0.16 < 0.196); a cell at the upper clamp needs 6 misses to turn free.
    """

    p_hit: float = 0.7
    p_miss: float = 0.4
    p_min: float = 0.12
    p_max: float = 0.97

    def __post_init__(self) -> None:
        ok = 0.5 < self.p_hit < 1.0 and 0.0 < self.p_miss < 0.5 and 0.0 < self.p_min < 0.5 < self.p_max < 1.0
        if not ok:
            raise ConfigError(
                "the log-odds model needs 0.5 < p_hit < 1, 0 < p_miss < 0.5 and 0 < p_min < 0.5 < p_max < 1"
                f" (got p_hit {self.p_hit}, p_miss {self.p_miss}, p_min {self.p_min}, p_max {self.p_max})."
            )

    @property
    def l_hit(self) -> float:
        """Log-odds added by a return."""
        return _logit(self.p_hit)

    @property
    def l_miss(self) -> float:
        """Log-odds added by a beam through the cell (negative)."""
        return _logit(self.p_miss)

    @property
    def l_min(self) -> float:
        """Lower clamp of the log-odds."""
        return _logit(self.p_min)

    @property
    def l_max(self) -> float:
        """Upper clamp of the log-odds."""
        return _logit(self.p_max)


@dataclass(frozen=True)
class OccupancyGrid:
    """Log-odds occupancy on a regular lattice of the map frame.

    ``log_odds`` (H, W) float32 and ``observed`` (H, W) bool, row 0 the lowest y (the map
    frame's orientation; :func:`occupancy_image` flips it for PGM). Cell ``(row, col)`` covers
    ``x in [(offset[0] + col) * resolution, + resolution)`` and the same in y with ``offset[1]
    + row``. A cell is unknown until a beam has observed it. Arrays are read-only.
    """

    log_odds: NDArray[np.float32]
    observed: BoolArray
    resolution: float
    offset: tuple[int, int] = (0, 0)
    model: LogOddsModel = field(default_factory=LogOddsModel)
    max_cells: int = DEFAULT_MAX_CELLS

    def __post_init__(self) -> None:
        for name in ("log_odds", "observed"):
            getattr(self, name).setflags(write=False)

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns)."""
        return (int(self.log_odds.shape[0]), int(self.log_odds.shape[1]))

    @property
    def origin(self) -> tuple[float, float]:
        """The lower-left corner of cell (0, 0) in the map frame, metres (map_server's origin)."""
        return (self.offset[0] * self.resolution, self.offset[1] * self.resolution)

    def probability(self) -> NDArray[np.float64]:
        """P(occupied) per cell, (H, W); 0.5 where never observed."""
        return 1.0 / (1.0 + np.exp(-self.log_odds.astype(np.float64)))


def empty_grid(
    resolution: float, *, model: LogOddsModel | None = None, max_cells: int = DEFAULT_MAX_CELLS
) -> OccupancyGrid:
    """A grid with no cell yet, which :func:`integrate` grows.

    ``resolution`` must lie in [:data:`MIN_RESOLUTION`, :data:`MAX_RESOLUTION`] metres and
    ``max_cells`` in [1, :data:`MAX_CELLS_LIMIT`] (at 5 bytes a cell, the default 16.8 M cells
    is 84 MB: 205 m square at 0.05 m).
    """
    if not (isinstance(resolution, (int, float)) and MIN_RESOLUTION <= resolution <= MAX_RESOLUTION):
        raise ConfigError(
            f"the map resolution must be {MIN_RESOLUTION}-{MAX_RESOLUTION} m per cell; got {resolution}."
        )
    if not (isinstance(max_cells, int) and 1 <= max_cells <= MAX_CELLS_LIMIT):
        raise ConfigError(f"max_cells must be an integer in 1..{MAX_CELLS_LIMIT}; got {max_cells}.")
    return OccupancyGrid(
        np.zeros((0, 0), np.float32),
        np.zeros((0, 0), np.bool_),
        float(resolution),
        (0, 0),
        model or LogOddsModel(),
        max_cells,
    )


def _grown(grid: OccupancyGrid, lo: tuple[int, int], hi: tuple[int, int]) -> tuple[OccupancyGrid, bool]:
    """``grid`` covering the global cells ``lo..hi`` (inclusive, (col, row)), and whether it was
    reallocated (a grown grid's arrays are fresh, so :func:`integrate` need not copy them)."""
    h, w = grid.shape
    (ox, oy), empty = grid.offset, h == 0 or w == 0
    need_lo = lo if empty else (min(lo[0], ox), min(lo[1], oy))
    need_hi = hi if empty else (max(hi[0], ox + w - 1), max(hi[1], oy + h - 1))
    if not empty and need_lo == (ox, oy) and need_hi == (ox + w - 1, oy + h - 1):
        return grid, False
    cols, rows = need_hi[0] - need_lo[0] + 1, need_hi[1] - need_lo[1] + 1
    if cols * rows > grid.max_cells:
        raise ConfigError(
            f"the map would need {cols} x {rows} cells ({cols * rows:,}) at {grid.resolution:g} m, over"
            f" the limit of {grid.max_cells:,} (max_cells): use a coarser resolution, a shorter free"
            " range, a shorter time window or a larger max_cells."
        )
    # margins only on the sides that grow, and only while they fit
    m = GROW_MARGIN
    pad_lo = (m if empty or need_lo[0] < ox else 0, m if empty or need_lo[1] < oy else 0)
    pad_hi = (m if empty or need_hi[0] > ox + w - 1 else 0, m if empty or need_hi[1] > oy + h - 1 else 0)
    if (cols + pad_lo[0] + pad_hi[0]) * (rows + pad_lo[1] + pad_hi[1]) > grid.max_cells:
        pad_lo = pad_hi = (0, 0)
    new_lo = (need_lo[0] - pad_lo[0], need_lo[1] - pad_lo[1])
    cols, rows = cols + pad_lo[0] + pad_hi[0], rows + pad_lo[1] + pad_hi[1]
    log_odds = np.zeros((rows, cols), np.float32)
    observed = np.zeros((rows, cols), np.bool_)
    if not empty:
        r0, c0 = oy - new_lo[1], ox - new_lo[0]
        log_odds[r0 : r0 + h, c0 : c0 + w] = grid.log_odds
        observed[r0 : r0 + h, c0 : c0 + w] = grid.observed
    out = OccupancyGrid(log_odds, observed, grid.resolution, new_lo, grid.model, grid.max_cells)
    return out, True


def _world(beams: Beams, poses: FloatArray) -> FloatArray:
    """The beams' ends in the map frame, (S, B, 2)."""
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    bx, by = beams.ends[..., 0], beams.ends[..., 1]
    return np.stack([poses[:, :1] + c * bx - s * by, poses[:, 1:2] + s * bx + c * by], axis=-1)


def _cells(xy: FloatArray, resolution: float) -> IntArray:
    """Global lattice indices (col, row) of points, (..., 2)."""
    return np.floor(xy / resolution).astype(np.int64)


def integrate(
    grid: OccupancyGrid,
    beams: Beams,
    poses: ArrayLike,
    *,
    chunk_cells: int = CHUNK_CELLS,
) -> OccupancyGrid:
    """``grid`` with the scans of ``beams`` taken at ``poses`` (S, 3: sensor x, y, yaw in the
    map frame, metres and radians) folded in; a new record (the input is not changed).

    Raises ConfigError when the scans and poses disagree in number, a pose is not finite, or
    the map would exceed ``grid.max_cells``.
    """
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    if p.shape[0] != len(beams):
        raise ConfigError(f"{len(beams)} scans but {p.shape[0]} poses.")
    if not np.isfinite(p).all():
        raise ConfigError("every pose must be finite (x, y, yaw).")
    if len(beams) == 0 or beams.ends.shape[1] == 0:
        return grid
    res = grid.resolution
    ends = _world(beams, p)
    valid: BoolArray = np.asarray(np.isfinite(ends).all(axis=2), dtype=np.bool_)
    if not valid.any():
        return grid
    ends_cells = _cells(ends[valid], res)
    pose_cells = _cells(p[:, :2], res)
    lo = np.minimum(ends_cells.min(axis=0), pose_cells.min(axis=0))
    hi = np.maximum(ends_cells.max(axis=0), pose_cells.max(axis=0))
    grid, fresh = _grown(grid, (int(lo[0]), int(lo[1])), (int(hi[0]), int(hi[1])))
    log_odds = grid.log_odds if fresh else grid.log_odds.copy()
    observed = grid.observed if fresh else grid.observed.copy()
    log_odds.setflags(write=True)
    observed.setflags(write=True)

    # cells each beam crosses (|d col| + |d row| + 1): the chunks' sizes
    cross = np.abs(np.floor(ends / res) - np.floor(p[:, None, :2] / res)).sum(axis=2) + 1
    bounds = np.cumsum(np.where(valid, cross, 0).sum(axis=1))
    start = 0
    while start < len(beams):  # chunks of whole scans, each within chunk_cells (at least one scan)
        base = bounds[start - 1] if start else 0
        stop = max(start + 1, int(np.searchsorted(bounds, base + chunk_cells, side="right")))
        part = slice(start, stop)
        _fold(log_odds, observed, grid, ends[part], valid[part], beams.hit[part], p[part])
        start = stop
    return OccupancyGrid(log_odds, observed, res, grid.offset, grid.model, grid.max_cells)


def _crossing_keys(
    start: FloatArray, stop: FloatArray, axis: int, scan_base: FloatArray, span: tuple[int, int]
) -> IntArray:
    """The bin key (``scan_base + row * wc + col``, window cells) of every cell that a beam
    enters through a grid line of ``axis`` (0: x, 1: y), all beams at once.

    ``start`` and ``stop`` (K, 2): the beams' ends in window cell units; ``span`` the window's
    (columns, rows). With each beam's first
    cell these are exactly the cells the beam crosses (the set an Amanatides-Woo walk visits),
    in no particular order, which the per-scan update does not need. Computed in float64
    (integers exact to 2**53) from per-beam terms spread by ``repeat``, which is cheaper than
    gathering them by index.
    """
    other = 1 - axis
    lo = np.floor(start[:, axis])
    n = np.abs(np.floor(stop[:, axis]) - lo).astype(np.int64)
    total = int(n.sum())
    if total == 0:
        return np.empty(0, np.int64)
    d = stop - start
    sgn = np.where(d[:, axis] > 0, 1.0, -1.0)
    before = (np.cumsum(n) - n).astype(np.float64)
    # cell along axis of crossing j of a beam: lo + sgn (j + 1), with j = arange - before
    along = np.repeat(lo + sgn * (1.0 - before), n) + np.repeat(sgn, n) * np.arange(total, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = np.where(n > 0, d[:, other] / d[:, axis], 0.0)
    # the line crossed lies at the entered cell's coordinate, + 1 when the beam runs downward
    base = start[:, other] + ((sgn < 0) - start[:, axis]) * slope
    across = np.floor(np.repeat(base, n) + along * np.repeat(slope, n))
    np.clip(across, 0, span[other] - 1, out=across)  # rounding at a corner stays in the window
    wc = span[0]
    key = across * wc + along if axis == 0 else along * wc + across
    out: IntArray = (key + np.repeat(scan_base, n)).astype(np.int64)
    return out


def _fold(
    log_odds: NDArray[np.float32],
    observed: BoolArray,
    grid: OccupancyGrid,
    ends: FloatArray,
    valid: BoolArray,
    hit: BoolArray,
    poses: FloatArray,
) -> None:
    """One chunk of scans into ``log_odds`` and ``observed`` (in place): the cells every beam
    crosses, then one update per cell per scan, a return winning over a miss."""
    res, (ox, oy) = grid.resolution, grid.offset
    n_scans = ends.shape[0]
    scan = np.nonzero(valid)[0]
    start = (poses[:, :2] / res - (ox, oy))[scan]
    stop = (ends / res - (ox, oy))[valid]
    # one window over the chunk's cells: the (scan, cell) bins that dedupe per scan
    c0, r0 = np.floor(np.minimum(start.min(axis=0), stop.min(axis=0))).astype(np.int64)
    c1, r1 = np.floor(np.maximum(start.max(axis=0), stop.max(axis=0))).astype(np.int64)
    wc, wr = int(c1 - c0 + 1), int(r1 - r0 + 1)
    cells = wc * wr
    if n_scans > 1 and n_scans * cells > CHUNK_BINS:  # halve the chunk until its bins fit
        half = n_scans // 2
        for part in (slice(0, half), slice(half, None)):
            _fold(log_odds, observed, grid, ends[part], valid[part], hit[part], poses[part])
        return
    start -= (c0, r0)
    stop -= (c0, r0)
    scan_base = (scan * cells).astype(np.float64)
    first = np.floor(start)
    free_keys = np.concatenate(
        [
            (scan_base + first[:, 1] * wc + first[:, 0]).astype(np.int64),
            _crossing_keys(start, stop, 0, scan_base, (wc, wr)),
            _crossing_keys(start, stop, 1, scan_base, (wc, wr)),
        ]
    )
    last = np.floor(stop[hit[valid]])
    hit_keys = (scan_base[hit[valid]] + last[:, 1] * wc + last[:, 0]).astype(np.int64)
    if n_scans * cells <= CHUNK_BINS:
        hit_bin = np.zeros(n_scans * cells, np.bool_)
        hit_bin[hit_keys] = True
        free_bin = np.zeros(n_scans * cells, np.bool_)
        free_bin[free_keys] = True
        free_bin &= ~hit_bin
        n_hit = np.count_nonzero(hit_bin.reshape(n_scans, cells), axis=0)
        n_free = np.count_nonzero(free_bin.reshape(n_scans, cells), axis=0)
    else:  # one scan whose window alone is too large for bins: sort instead
        hit_u = np.unique(hit_keys)
        free_u = np.setdiff1d(np.unique(free_keys), hit_u, assume_unique=True)
        n_hit = np.bincount(hit_u, minlength=cells)
        n_free = np.bincount(free_u, minlength=cells)
    model = grid.model
    delta = (n_hit * model.l_hit + n_free * model.l_miss).reshape(wr, wc)
    seen = (n_hit + n_free).reshape(wr, wc) > 0
    window = (slice(int(r0), int(r1) + 1), slice(int(c0), int(c1) + 1))
    np.clip(log_odds[window] + delta, model.l_min, model.l_max, out=log_odds[window], casting="unsafe")
    observed[window] |= seen


def build_grid(
    beams: Beams,
    poses: ArrayLike,
    resolution: float,
    *,
    model: LogOddsModel | None = None,
    max_cells: int = DEFAULT_MAX_CELLS,
) -> OccupancyGrid:
    """:func:`integrate` into an :func:`empty_grid`: the map of one batch of scans."""
    return integrate(empty_grid(resolution, model=model, max_cells=max_cells), beams, poses)


def occupancy_image(
    grid: OccupancyGrid, *, occupied_thresh: float = OCCUPIED_THRESH, free_thresh: float = FREE_THRESH
) -> NDArray[np.uint8]:
    """The map_server trinary image, (H, W) uint8, rows top-down (row 0 the highest y, as PGM
    stores them): :data:`OCCUPIED` where P(occupied) > ``occupied_thresh``, :data:`FREE` where
    it is < ``free_thresh``, :data:`UNKNOWN` otherwise and wherever no beam has observed.
    An empty grid gives a (0, 0) image."""
    if not 0.0 < free_thresh < occupied_thresh < 1.0:
        raise ConfigError(
            f"need 0 < free_thresh < occupied_thresh < 1; got {free_thresh}, {occupied_thresh}."
        )
    prob = grid.probability()
    image = np.full(grid.shape, UNKNOWN, np.uint8)
    image[grid.observed & (prob > occupied_thresh)] = OCCUPIED
    image[grid.observed & (prob < free_thresh)] = FREE
    return np.ascontiguousarray(image[::-1])


@dataclass(frozen=True)
class MapMetadata:
    """The values of a map_server YAML file for :func:`occupancy_image`'s image: ``origin`` is
    the lower-left corner of the lower-left pixel (x, y, yaw), metres and radians."""

    resolution: float
    origin: tuple[float, float, float]
    occupied_thresh: float = OCCUPIED_THRESH
    free_thresh: float = FREE_THRESH
    negate: int = 0
    mode: str = "trinary"

    def as_dict(self, image: str) -> dict[str, object]:
        """The YAML file's keys, with ``image`` the PGM file's name."""
        return {
            "image": image,
            "mode": self.mode,
            "resolution": self.resolution,
            "origin": list(self.origin),
            "negate": self.negate,
            "occupied_thresh": self.occupied_thresh,
            "free_thresh": self.free_thresh,
        }


def map_metadata(grid: OccupancyGrid) -> MapMetadata:
    """The map_server metadata of ``grid``'s image."""
    x, y = grid.origin
    return MapMetadata(grid.resolution, (x, y, 0.0))
