"""The worlds ``pcavoid simulate WORLDS...`` drives through, read from files into :class:`World` records.

A world spec is one of:

- ``barn`` or ``barn:SELECTION``: the 250 BARN worlds shipped with pcavoid
  (``pcavoid/data/barn_worlds.json``; attribution in ``pcavoid/data/BARN-LICENSE.md``). The name
  ``barn`` always means this copy: a file of that name is given as ``./barn``.
- ``FILE.json`` or ``FILE.json:SELECTION``: a worlds file in the same form, a JSON object mapping
  each world's name to ``{index, radius, cylinders, start, goal, goal_tolerance, astar_path}``
  (metres and radians; ``goal_tolerance`` and ``astar_path`` may be left out: 1 m and none).
  Circles become :class:`Obstacles` ``centers``/``radii``; ``astar_path`` the reference path.
- ``MAP.yaml``: a ROS map_server map (YAML + the PGM image it names), with the start and the goal
  given by the caller (the CLI's ``--start x,y,yaw`` and ``--goal x,y``).

A SELECTION picks worlds by their ``index`` field: ``1-20``, ``3,7,9``, ``1-5,9``. A range picks
the file's worlds whose index lies in it (BARN's file has no index divisible by 6: those are the
challenge's test set) and must pick at least one; a single index that the file lacks is an error.
Worlds come out sorted by index, each once.

A map's occupied cells become line segments: every edge between an occupied cell and a free (or
outside-the-map) one, merged into maximal straight runs along the rows and columns. Casting a
ray against these segments exactly (:func:`pcavoid.sim.geometry.cast_rays`) gives the distance
at which an exact grid march would enter the first occupied cell, and the footprint contact test
sees the same walls. A cell is occupied as map_server reads it: with ``p = (maxval - value) /
maxval`` (``value / maxval`` when ``negate``), the cell is occupied when ``p > occupied_thresh``;
for 8-bit images ``maxval`` is 255, as in map_server. Unknown cells count as free.

Bad files raise :class:`LogError` and bad selections or poses :class:`ConfigError`, each one line
that names the file and what is wrong.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from pcavoid.errors import ConfigError, LogError
from pcavoid.io.yamlfile import kind, read_bounded, read_yaml
from pcavoid.io.yamlparse import brief
from pcavoid.sim.geometry import FloatArray, Obstacles
from pcavoid.sim.world import World

#: The spec naming the shipped BARN worlds.
BARN: Final = "barn"
#: The largest worlds file read (the BARN file is 1.1 MB).
MAX_WORLDS_BYTES: Final = 256 << 20
#: The largest map image read, and the most cells a map may have.
MAX_IMAGE_BYTES: Final = 512 << 20
MAX_MAP_CELLS: Final = 100_000_000
#: The goal tolerance of a map world unless the caller gives one (BARN's, metres).
DEFAULT_GOAL_TOLERANCE: Final = 1.0
#: map_server's default threshold (nav2's default; ROS 1 requires the key).
DEFAULT_OCCUPIED_THRESH: Final = 0.65

_WORLD_FIELDS: Final = ("index", "radius", "cylinders", "start", "goal", "goal_tolerance", "astar_path")
_REQUIRED_FIELDS: Final = ("index", "radius", "cylinders", "start", "goal")
_SELECTION_ITEM: Final = re.compile(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?")
_BAD_SELECTION: Final = "give world indices and ranges such as 1-20, 3,7,9 or 1-5,9"


def load_worlds(
    spec: str,
    *,
    start: tuple[float, float, float] | None = None,
    goal: tuple[float, float] | None = None,
    goal_tolerance: float | None = None,
) -> list[World]:
    """The worlds of one spec (see the module's docstring), sorted by index.

    Args:
        spec: ``barn[:SELECTION]``, ``FILE[:SELECTION]`` (a worlds JSON file) or ``MAP.yaml``.
        start: ``(x, y, yaw)`` (metres, radians) of the robot; required for a map, and for a
            worlds file it replaces every world's own start.
        goal: ``(x, y)`` (metres); required for a map, replaces a worlds file's goals.
        goal_tolerance: metres; a map's worlds default to 1 m, a worlds file's keep their own.

    Raises:
        LogError: a file is missing, unreadable or not in its form (the message names it).
        ConfigError: a bad selection, a missing start or goal for a map, a start in a wall.
    """
    if goal_tolerance is not None and not (math.isfinite(goal_tolerance) and goal_tolerance > 0):
        raise ConfigError(f"the goal tolerance must be a positive number of metres, got {goal_tolerance}")
    if spec == BARN or spec.startswith(BARN + ":"):
        selection = spec[len(BARN) + 1 :] if spec != BARN else None
        data = resources.files("pcavoid.data").joinpath("barn_worlds.json").read_bytes()
        worlds = _worlds_from_json(data, BARN, selection)
    else:
        file, selection = _split_spec(spec)
        path = Path(file)
        if path.suffix.lower() in (".yaml", ".yml"):
            if selection is not None:
                raise ConfigError(f"{file}: a map is one world; it takes no selection (':{selection}')")
            return [load_map_world(path, start=start, goal=goal, goal_tolerance=goal_tolerance)]
        if path.suffix.lower() in (".pgm", ".png"):
            raise LogError(f"{file}: give the map's YAML file (ROS map_server form), not its image")
        data = read_bounded(path, MAX_WORLDS_BYTES, LogError, "a worlds file")
        worlds = _worlds_from_json(data, file, selection)
    if start is None and goal is None and goal_tolerance is None:
        return worlds
    return [_override(w, start, goal, goal_tolerance) for w in worlds]


def parse_pose(text: str, n: int, *, name: str = "pose") -> tuple[float, ...]:
    """``n`` comma-separated finite numbers: ``"x,y,yaw"`` (``n = 3``; metres, metres, radians,
    yaw counter-clockwise from +x) or ``"x,y"`` (``n = 2``; metres). :class:`ConfigError` otherwise;
    ``name`` (e.g. ``--start``) is what the message calls the value."""
    form = "x,y,yaw (metres, metres, radians)" if n == 3 else ",".join("xyz"[:n]) + " (metres)"
    parts = text.split(",")
    if len(parts) != n:
        raise ConfigError(f"{name} {text!r}: give {n} numbers as {form}")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise ConfigError(f"{name} {text!r}: give {n} numbers as {form}") from None
    if not all(math.isfinite(v) for v in values):
        raise ConfigError(f"{name} {text!r}: the numbers must be finite")
    return values


def parse_selection(text: str, where: str) -> list[tuple[int, int, bool]]:
    """The items of a world selection: ``(first, last, is_range)`` each, in the order given."""
    items: list[tuple[int, int, bool]] = []
    for part in text.split(","):
        m = _SELECTION_ITEM.fullmatch(part)
        if m is None:
            raise ConfigError(f"{where}: bad world selection {text!r}: {_BAD_SELECTION}")
        first = int(m.group(1))
        last = int(m.group(2)) if m.group(2) is not None else first
        if last < first:
            raise ConfigError(f"{where}: bad world selection {text!r}: the range {part.strip()} is empty")
        items.append((first, last, m.group(2) is not None))
    return items


def _split_spec(spec: str) -> tuple[str, str | None]:
    """``FILE:SELECTION`` into its parts; a spec naming an existing file has no selection."""
    if ":" in spec and not Path(spec).exists():
        head, tail = spec.rsplit(":", 1)
        if head:
            return head, tail
    return spec, None


def _override(
    world: World,
    start: tuple[float, float, float] | None,
    goal: tuple[float, float] | None,
    goal_tolerance: float | None,
) -> World:
    return World(
        name=world.name,
        index=world.index,
        obstacles=world.obstacles,
        start=world.start if start is None else (float(start[0]), float(start[1]), float(start[2])),
        goal=world.goal if goal is None else (float(goal[0]), float(goal[1])),
        goal_tolerance=world.goal_tolerance if goal_tolerance is None else goal_tolerance,
        reference_path=world.reference_path,
    )


# --- worlds files ---------------------------------------------------------------------------


def _refuse_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number JSON allows")


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"the key {brief(key)} is given twice in one object")
        out[key] = value
    return out


def _worlds_from_json(data: bytes, where: str, selection: str | None) -> list[World]:
    items = parse_selection(selection, where) if selection is not None else None
    try:
        doc = json.loads(data, parse_constant=_refuse_constant, object_pairs_hook=_no_duplicates)
    except json.JSONDecodeError as err:
        raise LogError(
            f"{where}: not a worlds file: bad JSON at line {err.lineno}, column {err.colno} ({err.msg})"
        ) from None
    except (ValueError, RecursionError) as err:  # the hooks' refusals, bad UTF-8, absurd nesting
        raise LogError(f"{where}: not a worlds file: {err}") from None
    if not isinstance(doc, dict):
        raise LogError(f"{where}: not a worlds file: expected a JSON object of worlds, got {_json_kind(doc)}")
    if not doc:
        raise LogError(f"{where}: the worlds file holds no worlds")
    worlds: dict[int, World] = {}
    for name, entry in doc.items():
        world = _world_from_entry(entry, name, where)
        if world.index in worlds:
            raise LogError(
                f"{where}: the worlds {worlds[world.index].name} and {name} have the same index {world.index}"
            )
        worlds[world.index] = world
    indices = sorted(worlds)
    if items is None:
        return [worlds[i] for i in indices]
    chosen: set[int] = set()
    for first, last, is_range in items:
        if not is_range:
            if first not in worlds:
                raise ConfigError(
                    f"{where}: there is no world with index {first} ({_index_summary(indices)})"
                )
            chosen.add(first)
            continue
        found = [i for i in indices if first <= i <= last]
        if not found:
            raise ConfigError(f"{where}: no world has an index in {first}-{last} ({_index_summary(indices)})")
        chosen.update(found)
    return [worlds[i] for i in sorted(chosen)]


def _index_summary(indices: list[int]) -> str:
    if len(indices) == 1:
        return f"the file's only index is {indices[0]}"
    return f"the file's {len(indices)} indices run from {indices[0]} to {indices[-1]}"


def _json_kind(value: Any) -> str:
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, list):
        return "a list"
    return kind(value)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _world_from_entry(entry: Any, name: str, where: str) -> World:
    at = f"{where}: world {brief(name)}"
    if not isinstance(entry, dict):
        raise LogError(f"{at}: expected an object of fields, got {_json_kind(entry)}")
    unknown = sorted(set(entry) - set(_WORLD_FIELDS))
    if unknown:
        raise LogError(f"{at}: unknown field {brief(unknown[0])} (the fields are {', '.join(_WORLD_FIELDS)})")
    missing = [f for f in _REQUIRED_FIELDS if f not in entry]
    if missing:
        raise LogError(f"{at}: the field '{missing[0]}' is missing")
    index = entry["index"]
    if not (isinstance(index, int) and not isinstance(index, bool) and index >= 0):
        raise LogError(f"{at}: 'index' must be a whole number >= 0, got {brief(index)}")
    centers = _points(entry["cylinders"], 2, f"{at}: 'cylinders'", "a list of [x, y] centres (metres)")
    radius = entry["radius"]
    if _is_number(radius):
        radii = np.full(centers.shape[0], float(radius))
        if not (math.isfinite(radius) and radius > 0):
            raise LogError(f"{at}: 'radius' must be a positive number of metres, got {brief(radius)}")
    else:
        radii = _numbers(radius, f"{at}: 'radius'", "a positive number of metres, or one per cylinder")
        if radii.size != centers.shape[0] or not (radii > 0).all():
            raise LogError(
                f"{at}: 'radius' must be a positive number of metres, or one per cylinder "
                f"({centers.shape[0]}), got {brief(radius)}"
            )
    start = _numbers(entry["start"], f"{at}: 'start'", "[x, y, yaw] (metres, radians)", size=3)
    goal = _numbers(entry["goal"], f"{at}: 'goal'", "[x, y] (metres)", size=2)
    tolerance = entry.get("goal_tolerance", DEFAULT_GOAL_TOLERANCE)
    if not (_is_number(tolerance) and math.isfinite(tolerance) and tolerance > 0):
        raise LogError(f"{at}: 'goal_tolerance' must be a positive number of metres, got {brief(tolerance)}")
    path = _points(entry.get("astar_path", []), 2, f"{at}: 'astar_path'", "a list of [x, y] points (metres)")
    return World(
        name=name,
        index=index,
        obstacles=Obstacles(centers, radii),
        start=(float(start[0]), float(start[1]), float(start[2])),
        goal=(float(goal[0]), float(goal[1])),
        goal_tolerance=float(tolerance),
        reference_path=path,
    )


def _numbers(value: Any, at: str, form: str, size: int | None = None) -> FloatArray:
    """A list of finite numbers (of ``size`` when given) as an array; LogError naming ``at``."""
    ok = isinstance(value, list) and all(_is_number(v) for v in value)
    ok = ok and (size is None or len(value) == size)
    arr = np.array(value, dtype=np.float64) if ok else np.zeros(0)
    if not ok or not np.isfinite(arr).all():
        raise LogError(f"{at} must be {form}, got {brief(value)}")
    return arr


def _points(value: Any, dim: int, at: str, form: str) -> FloatArray:
    """A list of ``dim``-number lists as an (N, dim) array; LogError naming ``at``."""
    ok = isinstance(value, list) and all(type(p) is list and len(p) == dim for p in value)
    # JSON gives exact types (a bool is not an int here): one set of them checks every number
    ok = ok and {type(v) for p in value for v in p} <= {int, float}
    arr = np.array(value, dtype=np.float64).reshape(-1, dim) if ok else np.zeros((0, dim))
    if not ok or not np.isfinite(arr).all():
        bad = value
        if isinstance(value, list):  # name the first bad point, not the whole list
            bad = next((p for p in value if not (isinstance(p, list) and len(p) == dim)), value)
        raise LogError(f"{at} must be {form}, got {brief(bad)}")
    return arr


# --- ROS map_server maps --------------------------------------------------------------------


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

    def segments(self) -> FloatArray:
        """The map's walls as segments (S, 2, 2), metres: see :func:`occupancy_segments`."""
        return self.to_world(occupancy_segments(self.occupied))


def occupancy_segments(occupied: NDArray[np.bool_]) -> FloatArray:
    """The boundary of the occupied cells as segments (S, 2, 2) in cell units.

    ``occupied`` (H, W): cell ``(j, i)`` covers ``[i, i + 1] x [j, j + 1]``. Every cell edge with
    an occupied cell on one side and a free cell or the outside of the map on the other is part
    of a segment; edges on one grid line that follow each other form one segment (a wall is one
    segment, whichever side of it the occupied cells are on).
    """
    occ = np.asarray(occupied, dtype=bool)
    h, w = occ.shape
    pad = np.zeros((h + 2, w + 2), dtype=bool)
    pad[1:-1, 1:-1] = occ
    across = pad[:-1, 1:-1] != pad[1:, 1:-1]  # (H + 1, W): the edge on line y = j below cell (j, i)
    along = pad[1:-1, :-1] != pad[1:-1, 1:]  # (H, W + 1): the edge on line x = i left of cell (j, i)
    line, lo, hi = _runs(across)
    horizontal = np.stack([np.column_stack([lo, line]), np.column_stack([hi, line])], axis=1)
    line, lo, hi = _runs(along.T)
    vertical = np.stack([np.column_stack([line, lo]), np.column_stack([line, hi])], axis=1)
    out: FloatArray = np.concatenate([horizontal, vertical]).astype(np.float64).reshape(-1, 2, 2)
    return out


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


def read_pgm(path: Path) -> tuple[NDArray[np.uint16], int]:
    """The pixels (H, W) of a PGM image, row 0 at the top, and its maxval.

    Reads binary (P5, 8 or 16 bits per pixel, big-endian) and plain (P2) PGM; raises
    :class:`LogError` naming the file when it is not PGM, is truncated or is out of bounds.
    """
    data = read_bounded(path, MAX_IMAGE_BYTES, LogError, "a map image")
    magic = data[:2]
    if magic not in (b"P5", b"P2"):
        other = {b"P1": "a PBM", b"P4": "a PBM", b"P3": "a PPM", b"P6": "a PPM"}.get(magic)
        what = f"{other} image, not a grey PGM" if other else "not a PGM image"
        raise LogError(f"{path}: {what} (pcavoid reads P5 and P2 PGM map images)")
    header, pos = _pgm_header(data, path)
    width, height, maxval = header
    if width * height > MAX_MAP_CELLS:
        raise LogError(f"{path}: {width} x {height} cells, more than the {MAX_MAP_CELLS:,} a map may have")
    count = width * height
    if magic == b"P5":
        depth = 1 if maxval < 256 else 2
        body = data[pos + 1 : pos + 1 + count * depth]
        if len(body) < count * depth:
            raise LogError(
                f"{path}: truncated PGM image: {width} x {height} pixels need {count * depth:,} bytes "
                f"of data, the file has {len(body):,}"
            )
        pixels = np.frombuffer(body, dtype=np.uint8 if depth == 1 else ">u2").astype(np.uint16)
    else:
        text = re.sub(rb"#[^\n\r]*", b" ", data[pos:])
        tokens = text.split()
        if len(tokens) < count:
            raise LogError(
                f"{path}: truncated PGM image: {width} x {height} pixels, the file has {len(tokens):,} values"
            )
        if not all(t.isdigit() for t in tokens[:count]):
            bad = next(t for t in tokens[:count] if not t.isdigit())
            raise LogError(
                f"{path}: not a PGM image: the pixel value {brief(bad.decode('latin-1'))} is not a number"
            )
        values = np.array([int(t) for t in tokens[:count]], dtype=np.int64)
        if values.size and values.max() > maxval:
            raise LogError(
                f"{path}: bad PGM image: a pixel value {values.max()} is above the maxval {maxval}"
            )
        pixels = values.astype(np.uint16)
    if pixels.size and int(pixels.max()) > maxval:
        raise LogError(
            f"{path}: bad PGM image: a pixel value {int(pixels.max())} is above the maxval {maxval}"
        )
    return pixels.reshape(height, width), maxval


def _pgm_header(data: bytes, path: Path) -> tuple[tuple[int, int, int], int]:
    """(width, height, maxval) and the offset of the whitespace byte that ends the header."""
    pos = 2
    fields: list[int] = []
    names = ("width", "height", "maxval")
    while len(fields) < 3:
        while pos < len(data) and (data[pos : pos + 1].isspace() or data[pos : pos + 1] == b"#"):
            if data[pos : pos + 1] == b"#":
                while pos < len(data) and data[pos : pos + 1] not in (b"\n", b"\r"):
                    pos += 1
            else:
                pos += 1
        start = pos
        while pos < len(data) and data[pos : pos + 1].isdigit() and pos - start < 12:
            pos += 1
        if pos == start:
            if pos >= len(data):
                raise LogError(
                    f"{path}: truncated PGM image: the header ends before its {names[len(fields)]}"
                )
            raise LogError(f"{path}: not a PGM image: the header's {names[len(fields)]} is not a number")
        fields.append(int(data[start:pos]))
    width, height, maxval = fields
    if width < 1 or height < 1:
        raise LogError(f"{path}: bad PGM image: {width} x {height} pixels")
    if not 1 <= maxval <= 65535:
        raise LogError(f"{path}: bad PGM image: maxval {maxval} is not in 1-65535")
    if pos >= len(data) or not data[pos : pos + 1].isspace():
        raise LogError(f"{path}: truncated PGM image: nothing follows the header")
    return (width, height, maxval), pos


def read_map(path: Path) -> OccupancyMap:
    """The map_server map of a YAML file (``image``, ``resolution``, ``origin``, ``negate``,
    ``occupied_thresh``, ``mode``) and the PGM image it names (relative to the YAML's folder)."""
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
    mode = doc.get("mode", "trinary")
    if mode not in ("trinary", "scale"):
        raise LogError(
            f"{path}: 'mode' {brief(mode)} is not supported (pcavoid reads trinary and scale maps)"
        )
    pixels, maxval = read_pgm(path.parent / image)
    value = pixels.astype(np.float64)
    p = value / maxval if negate else (maxval - value) / maxval
    occupied = np.ascontiguousarray((p > thresh)[::-1])
    occupied.setflags(write=False)
    yaw = float(origin[2]) if len(origin) == 3 else 0.0
    return OccupancyMap(occupied, float(resolution), (float(origin[0]), float(origin[1]), yaw))


def load_map_world(
    path: Path,
    *,
    start: tuple[float, float, float] | None,
    goal: tuple[float, float] | None,
    goal_tolerance: float | None = None,
) -> World:
    """The world of a map_server map: its walls as segments, the given start and goal.

    ``name`` is the YAML's stem and ``index`` the number it ends with (``world_12`` -> 12; 0
    when none). Raises :class:`ConfigError` without a start or goal, or with a start inside an
    occupied cell.
    """
    if start is None or goal is None:
        missing = " and ".join(n for n, v in (("--start x,y,yaw", start), ("--goal x,y", goal)) if v is None)
        raise ConfigError(f"{path}: a map has no start or goal of its own: give {missing}")
    grid = read_map(path)
    if grid.is_occupied(start[0], start[1]):
        raise ConfigError(
            f"{path}: the start ({start[0]:g}, {start[1]:g}) lies in an occupied cell of the map"
        )
    number = re.search(r"(\d+)$", path.stem)
    return World(
        name=path.stem,
        index=int(number.group(1)) if number else 0,
        obstacles=Obstacles(segments=grid.segments()),
        start=(float(start[0]), float(start[1]), float(start[2])),
        goal=(float(goal[0]), float(goal[1])),
        goal_tolerance=DEFAULT_GOAL_TOLERANCE if goal_tolerance is None else float(goal_tolerance),
    )
