"""ROS map_server maps (``map.yaml`` + a PGM image) as worlds: occupied cells, walls, a start and a goal.

A map's occupied cells become line segments: every edge between an occupied cell and a free (or
outside-the-map) one, merged into maximal straight runs along the rows and columns. Casting a
ray against these segments exactly (:func:`pcavoid.sim.geometry.cast_rays`) gives the distance
at which an exact grid march would enter the first occupied cell, and the footprint contact test
sees the same walls. A cell is occupied as map_server reads it: with ``p = (maxval - value) /
maxval`` (``value / maxval`` when ``negate``), the cell is occupied when ``p > occupied_thresh``;
for 8-bit images ``maxval`` is 255, as in map_server. Unknown cells count as free, except
with ``unknown_occupied`` (the maps of a route study, ``pcavoid simulate MAP.yaml --routes``):
then only a free cell (``p < free_thresh``) is passable and every other cell is a wall. A route
study's walls run through its boundary cells' centres instead (:func:`centre_segments`).

Bounds (docs/bad-inputs.md): the image's cells and bytes (:mod:`pcavoid.io.pgm`), and the
segments its cells make, at most ``max_obstacles`` (``--max-obstacles``), counted in stripes of
the map before any segment beyond the limit is kept. A map costs about 3 bytes a cell while it
is read (the image, the occupancy and a stripe's work), whatever its content; 4 with
``unknown_occupied`` (the unknown cells too).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
from numpy.typing import NDArray

from pcavoid.errors import ConfigError, LogError
from pcavoid.io.pgm import read_pixels
from pcavoid.io.yamlfile import kind, read_yaml
from pcavoid.io.yamlparse import brief
from pcavoid.sim.geometry import FloatArray
from pcavoid.sim.obstacles import Obstacles
from pcavoid.sim.world import MAX_OBSTACLES, MAX_WORLD_INDEX, World

#: The goal tolerance of a map world unless the caller gives one (BARN's, metres).
DEFAULT_GOAL_TOLERANCE: Final = 1.0
#: map_server's default threshold (nav2's default; ROS 1 requires the key).
DEFAULT_OCCUPIED_THRESH: Final = 0.65
#: The free threshold when a map's YAML has none: ROS 1 map_saver's (and ``pcavoid map``'s), under
#: which the unknown value 205 (p = 0.196078) is not free.
DEFAULT_FREE_THRESH: Final = 0.196
#: Cells per stripe when the segments are found (a few MB of work at a time).
STRIPE_CELLS: Final = 1 << 22


class TooManySegmentsError(ValueError):
    """A map's cells make more segments than the limit; ``count`` is how many they make."""

    def __init__(self, count: int, limit: int) -> None:
        super().__init__(f"{count:,} segments, more than {limit:,}")
        self.count = count
        self.limit = limit


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


@dataclass(frozen=True)
class OccupancyMap:
    """A map_server map read as occupied cells.

    ``occupied`` (H, W) has row 0 at the bottom (the lowest y), as a ROS ``OccupancyGrid``
    stores it: cell ``(j, i)`` covers ``[i, i + 1] x [j, j + 1]`` in cells from ``origin``,
    rotated by ``origin[2]`` (radians, counter-clockwise) about the map's lower-left corner.
    """

    occupied: NDArray[np.bool_]
    resolution: float  # metres per cell
    origin: tuple[float, float, float]  # x, y (metres), yaw (radians) of the lower-left corner
    unknown: NDArray[np.bool_] | None = None  # read with unknown_occupied: the unknown cells (occupied too)
    centres: bool = False  # walls through the boundary cells' centres (:func:`centre_segments`)

    def to_world(self, grid: FloatArray) -> FloatArray:
        """Points in cell units (..., 2) to the world frame (metres)."""
        c, s = math.cos(self.origin[2]), math.sin(self.origin[2])
        if self.origin[2] == 0.0:
            c, s = 1.0, 0.0
        g = np.asarray(grid, dtype=np.float64) * self.resolution
        out: FloatArray = np.stack(
            [self.origin[0] + c * g[..., 0] - s * g[..., 1], self.origin[1] + s * g[..., 0] + c * g[..., 1]],
            axis=-1,
        )
        return out

    def to_grid(self, points: FloatArray) -> FloatArray:
        """World points (..., 2) in metres to cell units."""
        c, s = math.cos(self.origin[2]), math.sin(self.origin[2])
        if self.origin[2] == 0.0:
            c, s = 1.0, 0.0
        p = np.asarray(points, dtype=np.float64)
        dx, dy = p[..., 0] - self.origin[0], p[..., 1] - self.origin[1]
        out: FloatArray = np.stack([c * dx + s * dy, -s * dx + c * dy], axis=-1) / self.resolution
        return out

    def is_occupied(self, x: float, y: float) -> bool:
        """Whether the point lies in an occupied cell (outside the map is free)."""
        gx, gy = self.to_grid(np.array([x, y]))
        i, j = math.floor(gx), math.floor(gy)
        h, w = self.occupied.shape
        return 0 <= i < w and 0 <= j < h and bool(self.occupied[j, i])

    def segments(self, max_segments: int | None = None) -> FloatArray:
        """The map's walls as segments (S, 2, 2), metres: see :func:`occupancy_segments`, or
        :func:`centre_segments` with ``centres``."""
        make = centre_segments if self.centres else occupancy_segments
        return self.to_world(make(self.occupied, max_segments))


def occupancy_segments(occupied: NDArray[np.bool_], max_segments: int | None = None) -> FloatArray:
    """The boundary of the occupied cells as segments (S, 2, 2) in cell units.

    ``occupied`` (H, W): cell ``(j, i)`` covers ``[i, i + 1] x [j, j + 1]``. Every cell edge with
    an occupied cell on one side and a free cell or the outside of the map on the other is part
    of a segment; edges on one grid line that follow each other form one segment (a wall is one
    segment, whichever side of it the occupied cells are on). Horizontal segments come first,
    by line and then x; then the vertical ones, by line and then y.

    The map is gone through in stripes of lines; with ``max_segments``, no more are kept than
    that, and :class:`TooManySegmentsError` says how many there are when they are more.
    """
    occ = np.asarray(occupied, dtype=bool)
    parts: list[NDArray[np.intp]] = []
    total = 0
    for lines, lo, hi, horizontal in _stripe_runs(occ):
        total += lines.size
        if max_segments is not None and total > max_segments:
            parts = []  # only counted from here on
            continue
        if horizontal:
            parts.append(np.stack([np.column_stack([lo, lines]), np.column_stack([hi, lines])], axis=1))
        else:
            parts.append(np.stack([np.column_stack([lines, lo]), np.column_stack([lines, hi])], axis=1))
    if max_segments is not None and total > max_segments:
        raise TooManySegmentsError(total, max_segments)
    if not parts:
        return np.zeros((0, 2, 2))
    out: FloatArray = np.concatenate(parts).astype(np.float64).reshape(-1, 2, 2)
    return out


def _stripe_runs(
    occ: NDArray[np.bool_],
) -> Iterator[tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp], bool]]:
    """(line, first, end, horizontal) of the boundary runs, a stripe of lines at a time: the
    lines y = j (edges below row j) in order, then the lines x = i (edges left of column i)."""
    h, w = occ.shape
    step = max(1, STRIPE_CELLS // max(w, 1))
    for j0 in range(0, h + 1, step):
        j1 = min(j0 + step, h + 1)
        rows = np.zeros((j1 - j0 + 1, w), dtype=bool)  # rows j0 - 1 .. j1 - 1, False outside
        a, b = max(j0 - 1, 0), min(j1, h)
        rows[a - (j0 - 1) : b - (j0 - 1)] = occ[a:b]
        line, lo, hi = _runs(rows[:-1] != rows[1:])
        yield line + j0, lo, hi, True
    step = max(1, STRIPE_CELLS // max(h, 1))
    for i0 in range(0, w + 1, step):
        i1 = min(i0 + step, w + 1)
        cols = np.zeros((i1 - i0 + 1, h), dtype=bool)  # columns i0 - 1 .. i1 - 1, transposed
        a, b = max(i0 - 1, 0), min(i1, w)
        cols[a - (i0 - 1) : b - (i0 - 1)] = occ[:, a:b].T
        line, lo, hi = _runs(cols[:-1] != cols[1:])
        yield line + i0, lo, hi, False


def _runs(mask: NDArray[np.bool_]) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
    """The maximal runs of True along each row of ``mask``: (row, first, end) with ``end``
    one past the last (row-major order)."""
    n_rows, n = mask.shape
    edges = np.zeros((n_rows, n + 2), dtype=np.int8)
    edges[:, 1:-1] = mask
    step = np.diff(edges, axis=1)
    row, first = np.nonzero(step == 1)
    _, end = np.nonzero(step == -1)
    return row.astype(np.intp), first.astype(np.intp), end.astype(np.intp)


def centre_segments(occupied: NDArray[np.bool_], max_segments: int | None = None) -> FloatArray:
    """The outline of the occupied cells inset by half a cell, as segments (S, 2, 2) in cell
    units: walls through the centres of the boundary cells rather than along their outer edges.

    A map's occupied cell is where something was seen somewhere inside it, so its outer edge
    stands up to a cell in front of the surface (a 0.15 m cylinder mapped at 0.05 m becomes a
    blob about 0.25 m across); the inset outline is the rectilinear offset of the cells' outline
    by half a cell inwards. A row's boundary cells (an occupied cell with a free cell, or the
    map's outside, above or below) make one segment per run on the row's centre line, shortened
    by half a cell at a free end and lengthened by half a cell at an occupied one (a corner that
    turns into the wall); columns alike. A wall one cell thick is its centre line. Cells that
    touch only at a corner are joined by a diagonal segment through their centres (else beams
    would pass between them), runs of those merged along the diagonal; a cell with no occupied
    cell among its 8 neighbours is its two centre lines. Horizontal segments come first, by row
    and then x, then the vertical ones, then the diagonal ones. Memory as
    :func:`occupancy_segments` (in stripes); ``max_segments`` likewise.
    """
    occ = np.asarray(occupied, dtype=bool)
    parts: list[FloatArray] = []
    total = 0

    def keep(piece: FloatArray) -> None:
        nonlocal total, parts
        total += piece.shape[0]
        if max_segments is not None and total > max_segments:
            parts = []
        elif piece.shape[0]:
            parts.append(piece)

    for transposed in (False, True):
        grid = occ.T if transposed else occ
        n_lines, n = grid.shape
        step = max(1, STRIPE_CELLS // max(n, 1))
        for r0 in range(0, n_lines, step):
            r1 = min(r0 + step, n_lines)
            band = np.zeros((r1 - r0 + 2, n + 2), dtype=bool)  # lines r0 - 1 .. r1, one cell of border
            a, b = max(r0 - 1, 0), min(r1 + 1, n_lines)
            band[a - (r0 - 1) : b - (r0 - 1), 1:-1] = grid[a:b]
            mid = band[1:-1]
            edge = mid[:, 1:-1] & ~(band[:-2, 1:-1] & band[2:, 1:-1])
            line, first, end = _runs(edge)
            lo = first + np.where(mid[line, first], -0.5, 0.5)  # mid's column first is cell first - 1
            hi = end + np.where(mid[line, end + 1], 0.5, -0.5)
            long = hi > lo
            y = (line + r0 + 0.5)[long].astype(np.float64)
            lo, hi = lo[long], hi[long]
            ends = (np.column_stack([lo, y]), np.column_stack([hi, y]))
            if transposed:
                ends = (ends[0][:, ::-1], ends[1][:, ::-1])
            keep(np.stack(ends, axis=1))
    keep(_isolated_crosses(occ))
    keep(_diagonal_joins(occ))
    if max_segments is not None and total > max_segments:
        raise TooManySegmentsError(total, max_segments)
    if not parts:
        return np.zeros((0, 2, 2))
    out: FloatArray = np.concatenate(parts).reshape(-1, 2, 2)
    return out


def _isolated_crosses(occ: NDArray[np.bool_]) -> FloatArray:
    """The two centre lines of each occupied cell with no occupied cell among its 8 neighbours."""
    h, w = occ.shape
    rows: list[FloatArray] = []
    step = max(1, STRIPE_CELLS // max(w, 1))
    for r0 in range(0, h, step):
        r1 = min(r0 + step, h)
        band = np.zeros((r1 - r0 + 2, w + 2), dtype=bool)
        a, b = max(r0 - 1, 0), min(r1 + 1, h)
        band[a - (r0 - 1) : b - (r0 - 1), 1:-1] = occ[a:b]
        near = np.zeros((r1 - r0, w), dtype=bool)
        for dj in (0, 1, 2):
            for di in (0, 1, 2):
                if (dj, di) != (1, 1):
                    near |= band[dj : dj + r1 - r0, di : di + w]
        j, i = np.nonzero(band[1:-1, 1:-1] & ~near)
        j, i = (j + r0).astype(np.float64), i.astype(np.float64)
        rows.append(np.stack([np.column_stack([i, j + 0.5]), np.column_stack([i + 1, j + 0.5])], axis=1))
        rows.append(np.stack([np.column_stack([i + 0.5, j]), np.column_stack([i + 0.5, j + 1])], axis=1))
    return np.concatenate(rows).reshape(-1, 2, 2) if rows else np.zeros((0, 2, 2))


def _diagonal_joins(occ: NDArray[np.bool_]) -> FloatArray:
    """Segments through the centres of occupied cells that touch only at a corner, merged along
    each diagonal: ``/`` pairs (cells (j, i) and (j + 1, i + 1)) first, then ``\\`` pairs."""
    out: list[FloatArray] = []
    h, w = occ.shape
    if h < 2 or w < 2:
        return np.zeros((0, 2, 2))
    for rising in (True, False):
        js: list[NDArray[np.intp]] = []
        is_: list[NDArray[np.intp]] = []
        step = max(1, STRIPE_CELLS // max(w, 1))
        for r0 in range(0, h - 1, step):
            r1 = min(r0 + step, h - 1)
            lo, up = occ[r0:r1], occ[r0 + 1 : r1 + 1]
            if rising:
                pair = lo[:, :-1] & up[:, 1:] & ~lo[:, 1:] & ~up[:, :-1]
            else:
                pair = lo[:, 1:] & up[:, :-1] & ~lo[:, :-1] & ~up[:, 1:]
            j, i = np.nonzero(pair)  # the pair's lower-left cell is (j, i)
            js.append(j + r0)
            is_.append(i)
        j = np.concatenate(js)
        i = np.concatenate(is_)
        if not j.size:
            continue
        d = i - j if rising else i + j  # constant along a diagonal
        order = np.lexsort((j, d))
        j, i, d = j[order], i[order], d[order]
        start = np.concatenate([[True], (d[1:] != d[:-1]) | (j[1:] != j[:-1] + 1)])
        first = np.flatnonzero(start)
        last = np.concatenate([first[1:], [j.size]]) - 1
        j0, j1 = j[first].astype(np.float64), j[last].astype(np.float64) + 1
        i0 = i[first].astype(np.float64)
        i1 = i[last].astype(np.float64)
        if rising:
            a = np.column_stack([i0 + 0.5, j0 + 0.5])
            b = np.column_stack([i1 + 1.5, j1 + 0.5])
        else:
            a = np.column_stack([i0 + 1.5, j0 + 0.5])
            b = np.column_stack([i1 + 0.5, j1 + 0.5])
        out.append(np.stack([a, b], axis=1))
    return np.concatenate(out) if out else np.zeros((0, 2, 2))


def read_map(path: Path, *, unknown_occupied: bool = False) -> OccupancyMap:
    """The map_server map of a YAML file (``image``, ``resolution``, ``origin``, ``negate``,
    ``occupied_thresh``, ``mode``) and the PGM image it names (relative to the YAML's folder).
    With ``unknown_occupied``, a cell is occupied unless it is free (``p < free_thresh``)."""
    doc = read_yaml(path, error=LogError, what="a map_server map file")
    if not isinstance(doc, dict):
        raise LogError(f"{path}: not a map_server map file: expected a mapping, got {kind(doc)}")
    for key in ("image", "resolution", "origin"):
        if key not in doc:
            raise LogError(f"{path}: not a map_server map file: the key '{key}' is missing")
    image = doc["image"]
    if not isinstance(image, str) or not image:
        raise LogError(f"{path}: 'image' must name the map's PGM file, got {brief(image)}")
    resolution = doc["resolution"]
    if not (_is_number(resolution) and math.isfinite(resolution) and resolution > 0):
        raise LogError(
            f"{path}: 'resolution' must be a positive number of metres per cell, got {brief(resolution)}"
        )
    origin = doc["origin"]
    if not (
        isinstance(origin, list)
        and len(origin) in (2, 3)
        and all(_is_number(v) and math.isfinite(v) for v in origin)
    ):
        raise LogError(f"{path}: 'origin' must be [x, y, yaw] (metres, radians), got {brief(origin)}")
    negate = doc.get("negate", 0)
    if not ((_is_number(negate) or isinstance(negate, bool)) and negate in (0, 1)):
        raise LogError(f"{path}: 'negate' must be 0 or 1, got {brief(negate)}")
    thresh = doc.get("occupied_thresh", DEFAULT_OCCUPIED_THRESH)
    if not (_is_number(thresh) and 0.0 <= thresh <= 1.0):
        raise LogError(f"{path}: 'occupied_thresh' must be a number in [0, 1], got {brief(thresh)}")
    free = doc.get("free_thresh", DEFAULT_FREE_THRESH)
    if unknown_occupied and not (_is_number(free) and 0.0 <= free <= 1.0):
        raise LogError(f"{path}: 'free_thresh' must be a number in [0, 1], got {brief(free)}")
    mode = doc.get("mode", "trinary")
    if mode not in ("trinary", "scale"):
        raise LogError(
            f"{path}: 'mode' {brief(mode)} is not supported (pcavoid reads trinary and scale maps)"
        )
    pixels, maxval = read_pixels(path.parent / image)
    # whether each possible value is occupied, by map_server's rule (the same arithmetic per value)
    value = np.arange(maxval + 1, dtype=np.float64)
    p = value / maxval if negate else (maxval - value) / maxval
    blocked = (p > thresh) | (p >= free) if unknown_occupied else p > thresh
    occupied = blocked[pixels[::-1]]  # row 0 at the bottom, contiguous
    unknown = ((p >= free) & ~(p > thresh))[pixels[::-1]] if unknown_occupied else None
    del pixels
    occupied.setflags(write=False)
    yaw = float(origin[2]) if len(origin) == 3 else 0.0
    return OccupancyMap(occupied, float(resolution), (float(origin[0]), float(origin[1]), yaw), unknown)


def load_map_world(
    path: Path,
    *,
    start: tuple[float, float, float] | None,
    goal: tuple[float, float] | None,
    goal_tolerance: float | None = None,
    max_obstacles: int = MAX_OBSTACLES,
) -> World:
    """The world of a map_server map: its walls as segments, the given start and goal.

    ``name`` is the YAML's stem and ``index`` the number it ends with (``world_12`` -> 12; 0
    when none). Raises :class:`ConfigError` without a start or goal, or with a start inside an
    occupied cell; :class:`LogError` when its cells make more than ``max_obstacles`` segments.
    """
    if start is None or goal is None:
        missing = " and ".join(n for n, v in (("--start x,y,yaw", start), ("--goal x,y", goal)) if v is None)
        raise ConfigError(f"{path}: a map has no start or goal of its own: give {missing}")
    number = re.search(r"(\d+)$", path.stem)
    index = int(number.group(1)) if number else 0
    if index > MAX_WORLD_INDEX:
        raise ConfigError(
            f"{path}: the world index {index} (the number the name ends with) is above"
            f" {MAX_WORLD_INDEX:,}, the largest a world may have: rename the file"
        )
    grid = read_map(path)
    if grid.is_occupied(start[0], start[1]):
        raise ConfigError(
            f"{path}: the start ({start[0]:g}, {start[1]:g}) lies in an occupied cell of the map"
        )
    return World(
        name=path.stem,
        index=index,
        obstacles=map_obstacles(grid, path, max_obstacles),
        start=(float(start[0]), float(start[1]), float(start[2])),
        goal=(float(goal[0]), float(goal[1])),
        goal_tolerance=DEFAULT_GOAL_TOLERANCE if goal_tolerance is None else float(goal_tolerance),
    )


def map_obstacles(grid: OccupancyMap, path: Path, max_obstacles: int = MAX_OBSTACLES) -> Obstacles:
    """The walls of ``grid`` (read from ``path``) as obstacles; :class:`LogError` when its cells
    make more than ``max_obstacles`` segments."""
    try:
        segments = grid.segments(max_obstacles)
    except TooManySegmentsError as err:
        raise LogError(
            f"{path}: its occupied cells make {err.count:,} wall segments, more than the {err.limit:,}"
            " obstacles a world may have (--max-obstacles raises the limit)"
        ) from None
    return Obstacles(segments=segments)
