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

A map's occupied cells become line segments (:mod:`pcavoid.io.maps`, which reads maps; the PGM
images are :mod:`pcavoid.io.pgm`'s).

Bounds (docs/bad-inputs.md): a worlds file is at most ``MAX_WORLDS_BYTES`` (its parsed JSON
costs up to about 20 times its size), a world has at most ``max_obstacles`` cylinders (a map at
most that many wall segments) and an index from 0 to ``MAX_WORLD_INDEX``.

Bad files raise :class:`LogError` and bad selections or poses :class:`ConfigError`, each one line
that names the file and what is wrong.
"""

from __future__ import annotations

import json
import math
import re
from importlib import resources
from pathlib import Path
from typing import Any, Final

import numpy as np

from pcavoid.errors import ConfigError, LogError
from pcavoid.io.maps import (
    DEFAULT_GOAL_TOLERANCE,
    DEFAULT_OCCUPIED_THRESH,
    OccupancyMap,
    load_map_world,
    occupancy_segments,
    read_map,
)
from pcavoid.io.pgm import MAX_IMAGE_BYTES, MAX_MAP_CELLS, read_pgm
from pcavoid.io.yamlfile import kind, read_bounded
from pcavoid.io.yamlparse import brief
from pcavoid.sim.geometry import FloatArray
from pcavoid.sim.obstacles import Obstacles
from pcavoid.sim.world import MAX_OBSTACLES, MAX_WORLD_INDEX, MAX_WORLDS, World

__all__ = [
    "BARN",
    "DEFAULT_GOAL_TOLERANCE",
    "DEFAULT_OCCUPIED_THRESH",
    "MAX_IMAGE_BYTES",
    "MAX_MAP_CELLS",
    "MAX_WORLDS_BYTES",
    "STUDY_OBSTACLES",
    "OccupancyMap",
    "check_study",
    "load_map_world",
    "load_worlds",
    "occupancy_segments",
    "parse_pose",
    "parse_selection",
    "read_map",
    "read_pgm",
]

#: The spec naming the shipped BARN worlds.
BARN: Final = "barn"
#: The largest worlds file read: 16 MiB, 15 times BARN's 250 worlds (1.1 MB). Parsed, JSON
#: costs up to about 20 times its size (a list of empty lists): at most about 350 MB.
MAX_WORLDS_BYTES: Final = 16 << 20
#: A study's worlds hold at most this many times ``max_obstacles`` in all.
STUDY_OBSTACLES: Final = 10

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
    max_obstacles: int = MAX_OBSTACLES,
    max_worlds: int = MAX_WORLDS,
) -> list[World]:
    """The worlds of one spec (see the module's docstring), sorted by index.

    Args:
        spec: ``barn[:SELECTION]``, ``FILE[:SELECTION]`` (a worlds JSON file) or ``MAP.yaml``.
        start: ``(x, y, yaw)`` (metres, radians) of the robot; required for a map, and for a
            worlds file it replaces every world's own start.
        goal: ``(x, y)`` (metres); required for a map, replaces a worlds file's goals.
        goal_tolerance: metres; a map's worlds default to 1 m, a worlds file's keep their own.
        max_obstacles: the most cylinders a world, or wall segments a map, may have.
        max_worlds: the most worlds a worlds file may hold (checked before they are read).

    Raises:
        LogError: a file is missing, unreadable or not in its form (the message names it).
        ConfigError: a bad selection, a missing start or goal for a map, a start in a wall.
    """
    if goal_tolerance is not None and not (math.isfinite(goal_tolerance) and goal_tolerance > 0):
        raise ConfigError(f"the goal tolerance must be a positive number of metres, got {goal_tolerance}")
    if spec == BARN or spec.startswith(BARN + ":"):
        selection = spec[len(BARN) + 1 :] if spec != BARN else None
        data = resources.files("pcavoid.data").joinpath("barn_worlds.json").read_bytes()
        worlds = _worlds_from_json(data, BARN, selection, max_obstacles, max_worlds)
    else:
        file, selection = _split_spec(spec)
        path = Path(file)
        if path.suffix.lower() in (".yaml", ".yml"):
            if selection is not None:
                raise ConfigError(f"{file}: a map is one world; it takes no selection (':{selection}')")
            return [
                load_map_world(
                    path, start=start, goal=goal, goal_tolerance=goal_tolerance, max_obstacles=max_obstacles
                )
            ]
        if path.suffix.lower() in (".pgm", ".png"):
            raise LogError(f"{file}: give the map's YAML file (ROS map_server form), not its image")
        data = read_bounded(
            path, MAX_WORLDS_BYTES, LogError, "a worlds file (split it into several: each is one of WORLDS)"
        )
        worlds = _worlds_from_json(data, file, selection, max_obstacles, max_worlds)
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


def check_study(
    worlds: list[World], max_worlds: int = MAX_WORLDS, max_obstacles: int = MAX_OBSTACLES
) -> None:
    """Refuse (:class:`ConfigError`) a study of more than ``max_worlds`` worlds, or whose worlds
    hold more than ``STUDY_OBSTACLES`` times ``max_obstacles`` obstacles in all (worlds that
    share one :class:`Obstacles`, as a map's routes do, count it once: it is held once)."""
    if len(worlds) > max_worlds:
        raise ConfigError(
            f"the WORLDS make {len(worlds):,} worlds, more than the {max_worlds:,} a study may have"
            " (--max-worlds raises the limit)"
        )
    total = sum(len(ob) for ob in {id(w.obstacles): w.obstacles for w in worlds}.values())
    if total > STUDY_OBSTACLES * max_obstacles:
        raise ConfigError(
            f"the WORLDS hold {total:,} obstacles in all, more than the {STUDY_OBSTACLES * max_obstacles:,}"
            f" a study may have ({STUDY_OBSTACLES} x --max-obstacles): simulate them in several studies"
        )


def _worlds_from_json(
    data: bytes, where: str, selection: str | None, max_obstacles: int, max_worlds: int
) -> list[World]:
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
    if len(doc) > max_worlds:
        raise LogError(
            f"{where}: {len(doc):,} worlds, more than the {max_worlds:,} a study may have"
            " (--max-worlds raises the limit)"
        )
    worlds: dict[int, World] = {}
    for name, entry in doc.items():
        world = _world_from_entry(entry, name, where, max_obstacles)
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


def _world_from_entry(entry: Any, name: str, where: str, max_obstacles: int) -> World:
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
    if not (isinstance(index, int) and not isinstance(index, bool) and 0 <= index <= MAX_WORLD_INDEX):
        raise LogError(
            f"{at}: 'index' must be a whole number from 0 to {MAX_WORLD_INDEX:,}, got {brief(index)}"
        )
    if isinstance(entry["cylinders"], list) and len(entry["cylinders"]) > max_obstacles:
        raise LogError(
            f"{at}: {len(entry['cylinders']):,} cylinders, more than the {max_obstacles:,} obstacles"
            " a world may have (--max-obstacles raises the limit)"
        )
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
