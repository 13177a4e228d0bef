"""Loading worlds: the shipped BARN set, worlds files with selections, ROS map_server maps."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from pcavoid.core.robot import Footprint
from pcavoid.errors import ConfigError, LogError
from pcavoid.io.worlds import (
    OccupancyMap,
    load_worlds,
    occupancy_segments,
    parse_pose,
    read_map,
    read_pgm,
)
from pcavoid.sim.geometry import cast_rays, touches
from pcavoid.sim.world import World

SHARED = Path(__file__).resolve().parents[3] / "shared" / "barn"
if not SHARED.is_dir():
    SHARED = Path("/work/shared/barn")
DATA = Path(__file__).resolve().parents[2] / "pcavoid" / "data" / "barn_worlds.json"
START = (-2.25, 3.0, math.pi / 2)
GOAL = (-2.25, 13.0)


def _shipped() -> dict[str, dict[str, object]]:
    doc: dict[str, dict[str, object]] = json.loads(DATA.read_text())
    return doc


# --- the shipped BARN worlds ------------------------------------------------------------------


def test_barn_loads_all_250_worlds_as_the_json_has_them() -> None:
    worlds = load_worlds("barn")
    doc = _shipped()
    assert len(worlds) == len(doc) == 250
    assert [w.index for w in worlds] == sorted(int(e["index"]) for e in doc.values())  # type: ignore[call-overload]
    for w in worlds:
        entry = doc[w.name]
        assert w.index == entry["index"]
        cylinders = np.array(entry["cylinders"])
        assert w.obstacles.centers.shape == cylinders.shape
        np.testing.assert_array_equal(w.obstacles.centers, cylinders)
        assert (w.obstacles.radii == entry["radius"]).all()
        assert w.obstacles.segments.shape == (0, 2, 2)
        assert w.start == tuple(entry["start"])  # type: ignore[arg-type]
        assert w.goal == tuple(entry["goal"])  # type: ignore[arg-type]
        assert w.goal_tolerance == entry["goal_tolerance"]
        np.testing.assert_array_equal(w.reference_path, np.array(entry["astar_path"]).reshape(-1, 2))
    assert {w.index % 6 for w in worlds} == {1, 2, 3, 4, 5}  # the test set is left out
    first = worlds[0]
    assert (first.name, first.index, len(first.obstacles)) == ("world_1", 1, 237)
    assert 10.0 < first.reference_length < 13.0  # start -> A* path -> goal, 10 m as the crow flies
    assert first.optimal_time == pytest.approx(first.reference_length / 2)


def test_the_shipped_copy_is_the_shared_file() -> None:
    if not (SHARED / "worlds.json").is_file():
        pytest.skip("../shared/barn is absent")
    assert DATA.read_bytes() == (SHARED / "worlds.json").read_bytes()


def test_the_shipped_copy_has_its_licence() -> None:
    text = (DATA.parent / "BARN-LICENSE.md").read_text()
    for needed in (
        "MIT License",
        "Copyright (c) 2022 Zifan Xu",
        "Benchmarking Metric Ground Navigation",
        "Perille",
        "Truong",
        "Xiao",
        "Stone",
        "SSRR",
        "Daffan/the-barn-challenge",
    ):
        assert needed in text


@pytest.mark.parametrize(
    ("selection", "indices"),
    [
        ("1-20", [1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 13, 14, 15, 16, 17, 19, 20]),
        ("3,7,9", [3, 7, 9]),
        ("1-5,9", [1, 2, 3, 4, 5, 9]),
        ("9,1-5,3", [1, 2, 3, 4, 5, 9]),  # sorted, each once
        (" 7 , 8 ", [7, 8]),
        ("290-400", [290, 291, 292, 293, 295, 296, 297, 298, 299]),
    ],
)
def test_selections_pick_by_index(selection: str, indices: list[int]) -> None:
    worlds = load_worlds(f"barn:{selection}")
    assert [w.index for w in worlds] == indices
    assert [w.name for w in worlds] == [f"world_{i}" for i in indices]


@pytest.mark.parametrize(
    ("selection", "message"),
    [
        ("5-3", "barn: bad world selection '5-3': the range 5-3 is empty"),
        ("x", "barn: bad world selection 'x': give world indices and ranges such as 1-20"),
        ("", "barn: bad world selection ''"),
        ("1,,2", "barn: bad world selection '1,,2'"),
        ("-3", "barn: bad world selection '-3'"),
        ("1-2-3", "barn: bad world selection '1-2-3'"),
        ("6", "barn: there is no world with index 6 (the file's 250 indices run from 1 to 299)"),
        ("1-5,12", "barn: there is no world with index 12"),
        ("300-310", "barn: no world has an index in 300-310"),
        ("6-6", "barn: no world has an index in 6-6"),
    ],
)
def test_bad_selections_are_config_errors(selection: str, message: str) -> None:
    with pytest.raises(ConfigError) as err:
        load_worlds(f"barn:{selection}")
    assert str(err.value).startswith(message)
    assert "\n" not in str(err.value)


# --- worlds files ------------------------------------------------------------------------------


def _entry(index: object, **changes: object) -> dict[str, object]:
    entry: dict[str, object] = {
        "index": index,
        "radius": 0.1,
        "cylinders": [[0.0, 2.0], [1.0, 3.0]],
        "start": [0.0, 0.0, 1.5],
        "goal": [0.0, 5.0],
        "goal_tolerance": 0.5,
        "astar_path": [[0.0, 1.0], [0.5, 4.0]],
    }
    entry.update(changes)
    return {k: v for k, v in entry.items() if v is not None}


def _write(tmp_path: Path, doc: object, name: str = "mine.json") -> Path:
    path = tmp_path / name
    path.write_text(json.dumps(doc))
    return path


def test_a_worlds_file_loads_every_world(tmp_path: Path) -> None:
    path = _write(
        tmp_path, {"b": _entry(4), "a": _entry(2, cylinders=[], astar_path=None, goal_tolerance=None)}
    )
    worlds = load_worlds(str(path))
    assert [(w.name, w.index) for w in worlds] == [("a", 2), ("b", 4)]
    a, b = worlds
    assert len(a.obstacles) == 0 and a.goal_tolerance == 1.0 and a.reference_path.shape == (0, 2)
    assert a.reference_length == pytest.approx(5.0)
    np.testing.assert_array_equal(b.obstacles.centers, [[0.0, 2.0], [1.0, 3.0]])
    np.testing.assert_array_equal(b.obstacles.radii, [0.1, 0.1])
    assert (b.start, b.goal, b.goal_tolerance) == ((0.0, 0.0, 1.5), (0.0, 5.0), 0.5)
    assert [w.index for w in load_worlds(f"{path}:4")] == [4]
    assert [w.index for w in load_worlds(f"{path}:0-3")] == [2]


def test_a_worlds_file_takes_one_radius_per_cylinder(tmp_path: Path) -> None:
    path = _write(tmp_path, {"w": _entry(1, radius=[0.1, 0.3])})
    (w,) = load_worlds(str(path))
    np.testing.assert_array_equal(w.obstacles.radii, [0.1, 0.3])


def test_start_goal_and_tolerance_given_replace_the_files(tmp_path: Path) -> None:
    path = _write(tmp_path, {"w": _entry(1)})
    (w,) = load_worlds(str(path), start=(1.0, 2.0, 0.5), goal=(3.0, 4.0), goal_tolerance=0.25)
    assert (w.start, w.goal, w.goal_tolerance) == ((1.0, 2.0, 0.5), (3.0, 4.0), 0.25)
    assert len(w.obstacles) == 2


def test_a_file_whose_name_has_a_colon_needs_no_selection(tmp_path: Path) -> None:
    path = _write(tmp_path, {"w": _entry(3)}, name="run:3.json")
    assert [w.index for w in load_worlds(str(path))] == [3]
    assert [w.index for w in load_worlds(f"{path}:3")] == [3]


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        ([1, 2], "not a worlds file: expected a JSON object of worlds, got a list"),
        ({}, "the worlds file holds no worlds"),
        ({"w": 3}, "world 'w': expected an object of fields, got a number"),
        (
            {"w": {k: v for k, v in _entry(1).items() if k != "index"}},
            "world 'w': the field 'index' is missing",
        ),
        ({"w": _entry(1, cylinders=None)}, "world 'w': the field 'cylinders' is missing"),
        ({"w": {**_entry(1), "goal_tolerence": 1}}, "world 'w': unknown field 'goal_tolerence'"),
        ({"w": _entry(-1)}, "world 'w': 'index' must be a whole number from 0 to 2,147,483,647, got -1"),
        ({"w": _entry(1.5)}, "'index' must be a whole number from 0 to 2,147,483,647, got 1.5"),
        ({"w": _entry(True)}, "'index' must be a whole number from 0 to 2,147,483,647, got True"),
        ({"w": _entry(1, radius=0)}, "'radius' must be a positive number of metres, got 0"),
        ({"w": _entry(1, radius="0.1")}, "'radius' must be a positive number of metres, or one per cylinder"),
        (
            {"w": _entry(1, radius=[0.1])},
            "'radius' must be a positive number of metres, or one per cylinder (2)",
        ),
        (
            {"w": _entry(1, cylinders=[[0, 1], [2]])},
            "'cylinders' must be a list of [x, y] centres (metres), got [2]",
        ),
        ({"w": _entry(1, cylinders=[[0, "1"]])}, "'cylinders' must be a list of [x, y] centres"),
        ({"w": _entry(1, cylinders=[[True, 1.0]])}, "'cylinders' must be a list of [x, y] centres"),
        ({"w": _entry(1, astar_path=[[0, None]])}, "'astar_path' must be a list of [x, y] points"),
        ({"w": _entry(1, start=[0, 0])}, "'start' must be [x, y, yaw] (metres, radians), got [0, 0]"),
        ({"w": _entry(1, goal=[0, 0, 0])}, "'goal' must be [x, y] (metres), got [0, 0, 0]"),
        ({"w": _entry(1, goal_tolerance=-1)}, "'goal_tolerance' must be a positive number of metres, got -1"),
        ({"w": _entry(1, astar_path=[1, 2])}, "'astar_path' must be a list of [x, y] points (metres), got 1"),
        ({"a": _entry(1), "b": _entry(1)}, "the worlds a and b have the same index 1"),
    ],
)
def test_bad_worlds_files_name_the_file_and_the_problem(tmp_path: Path, doc: object, message: str) -> None:
    path = _write(tmp_path, doc)
    with pytest.raises(LogError) as err:
        load_worlds(str(path))
    text = str(err.value)
    assert text.startswith(f"{path}: ")
    assert message in text
    assert "\n" not in text


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"", "not a worlds file: bad JSON at line 1, column 1"),
        (b'{"w": {"index": 1,}}', "not a worlds file: bad JSON at line 1, column 19"),
        (b'{"w": {"index": NaN}}', "not a worlds file: NaN is not a number JSON allows"),
        (b'{"w": 1, "w": 2}', "not a worlds file: the key 'w' is given twice in one object"),
        (b"\xff\xfe\x00garbage", "not a worlds file"),
        (
            b'{"w": {"index": 1, "radius": 1e400, "cylinders": [], "start": [0, 0, 0], "goal": [1, 1]}}',
            "world 'w': 'radius' must be a positive number of metres, got inf",
        ),
        (
            b'{"w": {"index": 1, "radius": 1, "cylinders": [[0, -1e400]], '
            b'"start": [0, 0, 0], "goal": [1, 1]}}',
            "world 'w': 'cylinders' must be a list of [x, y] centres (metres), got [[0, -inf]]",
        ),
    ],
)
def test_bad_json_is_a_log_error(tmp_path: Path, content: bytes, message: str) -> None:
    path = tmp_path / "bad.json"
    path.write_bytes(content)
    with pytest.raises(LogError) as err:
        load_worlds(str(path))
    assert str(err.value).startswith(f"{path}: {message}")
    assert "\n" not in str(err.value)


def test_a_missing_file_is_a_log_error(tmp_path: Path) -> None:
    path = tmp_path / "nope.json"
    with pytest.raises(LogError, match=r"nope\.json: No such file or directory"):
        load_worlds(str(path))
    with pytest.raises(LogError, match=r"nope\.json: No such file or directory"):
        load_worlds(f"{path}:1-3")
    with pytest.raises(LogError, match=r"nope\.yaml: No such file or directory"):
        load_worlds(str(tmp_path / "nope.yaml"), start=(0, 0, 0), goal=(1, 1))


def test_a_map_image_given_for_a_world_is_refused(tmp_path: Path) -> None:
    with pytest.raises(LogError, match=r"x\.pgm: give the map's YAML file"):
        load_worlds(str(tmp_path / "x.pgm"))


# --- poses ---------------------------------------------------------------------------------------


def test_parse_pose() -> None:
    assert parse_pose("1,2,0.5", 3) == (1.0, 2.0, 0.5)
    assert parse_pose(" -1.5 , 2e1", 2) == (-1.5, 20.0)
    for text, n in (("1,2", 3), ("1,2,3", 2), ("a,b", 2), ("1,,2", 3), ("1,nan", 2), ("1,inf,0", 3), ("", 2)):
        with pytest.raises(ConfigError) as err:
            parse_pose(text, n, name="--start")
        assert str(err.value).startswith(f"--start {text!r}: ")
    with pytest.raises(ConfigError, match=r"give 3 numbers as x,y,yaw \(metres, metres, radians\)"):
        parse_pose("1", 3)


# --- maps: PGM reading ---------------------------------------------------------------------------


def _pgm(pixels: NDArray[np.int64], maxval: int = 255, plain: bool = False, comment: bool = True) -> bytes:
    h, w = pixels.shape
    head = f"{'P2' if plain else 'P5'}\n{'# made by a test' + chr(10) if comment else ''}{w} {h}\n{maxval}\n"
    if plain:
        rows = "\n".join(" ".join(str(v) for v in row) for row in pixels)
        return (head + rows + "\n").encode()
    dtype = np.uint8 if maxval < 256 else np.dtype(">u2")
    return head.encode() + pixels.astype(dtype).tobytes()


def _write_map(
    tmp_path: Path,
    occupied: NDArray[np.bool_],
    *,
    name: str = "room",
    resolution: float = 0.1,
    origin: tuple[float, float, float] = (-1.0, -2.0, 0.0),
    negate: bool = False,
    maxval: int = 255,
    plain: bool = False,
) -> Path:
    """A map_server map whose image row 0 is the top: ``occupied`` is given bottom row first."""
    image = occupied[::-1]
    free, occ = (0, maxval) if negate else (maxval - 1, 0)
    pixels = np.where(image, occ, free).astype(np.int64)
    (tmp_path / f"{name}.pgm").write_bytes(_pgm(pixels, maxval, plain))
    (tmp_path / f"{name}.yaml").write_text(
        f"image: {name}.pgm\nresolution: {resolution}\norigin: [{origin[0]}, {origin[1]}, {origin[2]}]\n"
        f"negate: {int(negate)}\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    return tmp_path / f"{name}.yaml"


def _room(h: int = 40, w: int = 50, seed: int = 0) -> NDArray[np.bool_]:
    """A walled room with random blocks and single cells inside; row 0 at the bottom."""
    rng = np.random.default_rng(seed)
    occ = np.zeros((h, w), dtype=bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    for _ in range(12):
        j, i = rng.integers(3, h - 6), rng.integers(3, w - 6)
        occ[j : j + rng.integers(1, 5), i : i + rng.integers(1, 5)] = True
    occ[rng.random((h, w)) < 0.02] = True
    occ[h // 2 - 2 : h // 2 + 2, 3:8] = False  # room for a start
    return occ


@pytest.mark.parametrize(
    ("maxval", "plain"), [(255, False), (255, True), (65535, False), (1000, True), (100, False)]
)
def test_read_pgm_forms(tmp_path: Path, maxval: int, plain: bool) -> None:
    pixels = np.random.default_rng(1).integers(0, maxval + 1, size=(7, 11))
    path = tmp_path / "a.pgm"
    path.write_bytes(_pgm(pixels, maxval, plain))
    got, got_max = read_pgm(path)
    assert got_max == maxval
    np.testing.assert_array_equal(got, pixels)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (
            b"P5\n4 2\n255\n" + bytes(7),
            "truncated PGM image: 4 x 2 pixels need 8 bytes of data, the file has 7",
        ),
        (
            b"P5\n4 2\n65535\n" + bytes(15),
            "truncated PGM image: 4 x 2 pixels need 16 bytes of data, the file has 15",
        ),
        (b"P2\n2 2\n255\n1 2 3\n", "truncated PGM image: 2 x 2 pixels, the file has 3 values"),
        (b"P2\n2 1\n255\n1 x\n", "not a PGM image: the pixel value 'x' is not a number"),
        (b"P2\n2 1\n10\n1 11\n", "bad PGM image: a pixel value 11 is above the maxval 10"),
        (b"P5\n2 1\n10\n\x01\x0b", "bad PGM image: a pixel value 11 is above the maxval 10"),
        (b"P5\n4 2", "truncated PGM image: the header ends before its maxval"),
        (b"P5\n4", "truncated PGM image: the header ends before its height"),
        (b"P5\n4 2\n255", "truncated PGM image: nothing follows the header"),
        (b"P5\nx 2\n255\n", "not a PGM image: the header's width is not a number"),
        (b"P5\n0 2\n255\n", "bad PGM image: 0 x 2 pixels"),
        (b"P5\n1 1\n70000\n\x00", "bad PGM image: maxval 70000 is not in 1-65535"),
        (b"P6\n1 1\n255\n\x00\x00\x00", "a PPM image, not a grey PGM"),
        (b"\x89PNG\r\n\x1a\n", "not a PGM image (pcavoid reads P5 and P2 PGM map images)"),
        (b"", "not a PGM image"),
    ],
)
def test_bad_pgm_images_name_the_file(tmp_path: Path, content: bytes, message: str) -> None:
    path = tmp_path / "bad.pgm"
    path.write_bytes(content)
    with pytest.raises(LogError) as err:
        read_pgm(path)
    assert str(err.value).startswith(f"{path}: {message}")
    assert "\n" not in str(err.value)


def test_a_pgm_header_may_hold_comments_anywhere(tmp_path: Path) -> None:
    path = tmp_path / "c.pgm"
    path.write_bytes(b"P5 # one\n# two\n3 # three\n1\n# four\n255\n\x01\x02\x03")
    pixels, maxval = read_pgm(path)
    assert maxval == 255
    np.testing.assert_array_equal(pixels, [[1, 2, 3]])


# --- maps: occupancy -------------------------------------------------------------------------------


def test_occupancy_follows_map_server(tmp_path: Path) -> None:
    # values 0..255 in a row; p = (255 - v) / 255 > 0.65 <=> v < 89.25, so v <= 89 is occupied
    values = np.arange(256).reshape(1, 256)
    (tmp_path / "g.pgm").write_bytes(_pgm(values))
    (tmp_path / "g.yaml").write_text(
        "image: g.pgm\nresolution: 0.05\norigin: [0, 0, 0]\noccupied_thresh: 0.65\n"
    )
    grid = read_map(tmp_path / "g.yaml")
    assert grid.occupied.shape == (1, 256)
    assert list(np.flatnonzero(grid.occupied[0])) == list(range(90))
    (tmp_path / "n.yaml").write_text("image: g.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 1\n")
    # negated: p = v / 255 > 0.65 (the default threshold) <=> v >= 166
    assert list(np.flatnonzero(read_map(tmp_path / "n.yaml").occupied[0])) == list(range(166, 256))


def test_occupancy_of_a_16_bit_map_scales_by_maxval(tmp_path: Path) -> None:
    values = np.array([[0, 20000, 22937, 22938, 65535]])  # p > 0.65 <=> v < 22937.25
    (tmp_path / "d.pgm").write_bytes(_pgm(values, 65535))
    (tmp_path / "d.yaml").write_text(
        "image: d.pgm\nresolution: 1\norigin: [0, 0, 0]\noccupied_thresh: 0.65\n"
    )
    assert read_map(tmp_path / "d.yaml").occupied.tolist() == [[True, True, True, False, False]]


def test_image_rows_run_top_down(tmp_path: Path) -> None:
    occ = np.zeros((3, 4), dtype=bool)
    occ[0, 1] = True  # the bottom row
    grid = read_map(_write_map(tmp_path, occ, resolution=0.5, origin=(10.0, 20.0, 0.0)))
    np.testing.assert_array_equal(grid.occupied, occ)
    assert grid.is_occupied(10.7, 20.2) and not grid.is_occupied(10.7, 21.2)
    assert not grid.is_occupied(9.0, 20.2)  # outside the map is free


# --- maps: segments -------------------------------------------------------------------------------


def _boundary_edges(occ: NDArray[np.bool_]) -> int:
    pad = np.pad(occ, 1)
    return int((pad[:-1, 1:-1] != pad[1:, 1:-1]).sum() + (pad[1:-1, :-1] != pad[1:-1, 1:]).sum())


def _edge_set(segments: NDArray[np.float64]) -> set[tuple[int, int, int, int]]:
    """Unit edges (x0, y0, x1, y1) covered by axis-aligned segments in cell units."""
    out = set()
    for (x0, y0), (x1, y1) in np.rint(segments).astype(int):
        assert x0 == x1 or y0 == y1
        if y0 == y1:
            out |= {(x, y0, x + 1, y0) for x in range(min(x0, x1), max(x0, x1))}
        else:
            out |= {(x0, y, x0, y + 1) for y in range(min(y0, y1), max(y0, y1))}
    return out


def test_segments_are_the_boundary_edges_merged() -> None:
    occ = _room()
    seg = occupancy_segments(occ)
    edges = _edge_set(seg)
    assert len(edges) == _boundary_edges(occ)
    total = np.abs(seg[:, 1] - seg[:, 0]).sum()
    assert total == len(edges)  # no edge is covered twice
    for x0, y0, _x1, y1 in edges:  # each is between an occupied cell and a free or outside one
        if y0 == y1:
            below = occ[y0 - 1, x0] if y0 > 0 else False
            above = occ[y0, x0] if y0 < occ.shape[0] else False
            assert below != above
        else:
            left = occ[y0, x0 - 1] if x0 > 0 else False
            right = occ[y0, x0] if x0 < occ.shape[1] else False
            assert left != right
    # maximal: no two segments on one line touch end to end
    ends: dict[tuple[tuple[int, int], bool], int] = {}
    for (x0, y0), (x1, y1) in np.rint(seg).astype(int):
        horizontal = y0 == y1
        for p in ((x0, y0), (x1, y1)):
            key = (p, horizontal)
            ends[key] = ends.get(key, 0) + 1
    assert max(ends.values()) == 1
    assert len(seg) < _boundary_edges(occ) / 2


def test_a_walled_box_is_eight_segments() -> None:
    occ = np.zeros((10, 20), dtype=bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    assert len(occupancy_segments(occ)) == 8  # the outer and inner sides of the four walls
    assert _boundary_edges(occ) == 2 * (20 + 10) + 2 * (18 + 8)
    assert len(occupancy_segments(np.zeros((3, 3), dtype=bool))) == 0


def _march(occ: NDArray[np.bool_], gx: float, gy: float, dx: float, dy: float) -> float:
    """Amanatides-Woo grid traversal from (gx, gy) along the unit (dx, dy), in cell units: the
    distance at which the ray enters the first occupied cell (inf when it leaves the map first)."""
    h, w = occ.shape
    i, j = math.floor(gx), math.floor(gy)
    if 0 <= i < w and 0 <= j < h and occ[j, i]:
        return 0.0
    si = 1 if dx > 0 else -1
    sj = 1 if dy > 0 else -1
    while True:
        tx = ((i + (si > 0)) - gx) / dx if dx != 0 else math.inf
        ty = ((j + (sj > 0)) - gy) / dy if dy != 0 else math.inf
        if tx < ty:
            i, t = i + si, tx
        else:
            j, t = j + sj, ty
        if (i < 0 and si < 0) or (i >= w and si > 0) or (j < 0 and sj < 0) or (j >= h and sj > 0):
            return math.inf
        if 0 <= i < w and 0 <= j < h and occ[j, i]:
            return t


def _check_against_march(grid: OccupancyMap, world: World, poses: NDArray[np.float64], n_beams: int) -> int:
    """Every beam of a full fan from every pose: cast_rays on the segments = the grid march."""
    angle_min, increment = -math.pi + 0.0123, 2 * math.pi / n_beams
    ranges, _ = cast_rays(world.obstacles, poses, angle_min, increment, n_beams, 1e9)
    hits = 0
    for r, (x, y, yaw) in enumerate(poses):
        g = grid.to_grid(np.array([x, y]))
        for k in range(n_beams):
            phi = yaw + angle_min + k * increment - grid.origin[2]  # the bearing in the map's frame
            expect = _march(grid.occupied, g[0], g[1], math.cos(phi), math.sin(phi)) * grid.resolution
            got = ranges[r, k]
            if math.isinf(expect):
                assert math.isinf(got), (r, k, got)
            else:
                hits += 1
                assert abs(got - expect) <= 1e-9, (r, k, got, expect)
    return hits


def _free_poses(
    grid: OccupancyMap, n: int, seed: int, box: tuple[float, float, float, float]
) -> NDArray[np.float64]:
    rng = np.random.default_rng(seed)
    poses: list[tuple[float, float, float]] = []
    while len(poses) < n:
        x, y = rng.uniform(box[0], box[1]), rng.uniform(box[2], box[3])
        if not grid.is_occupied(x, y):
            poses.append((x, y, rng.uniform(-math.pi, math.pi)))
    return np.array(poses)


@pytest.mark.parametrize(
    ("origin", "resolution", "negate", "maxval", "plain"),
    [
        ((-1.0, -2.0, 0.0), 0.1, False, 255, False),
        ((0.3, 0.7, 0.0), 0.05, True, 65535, True),
        ((2.0, -1.0, 0.4), 0.25, False, 255, False),  # a rotated map
    ],
)
def test_rays_on_a_map_equal_an_exact_grid_march(
    tmp_path: Path,
    origin: tuple[float, float, float],
    resolution: float,
    negate: bool,
    maxval: int,
    plain: bool,
) -> None:
    occ = _room(seed=3)
    path = _write_map(
        tmp_path, occ, origin=origin, resolution=resolution, negate=negate, maxval=maxval, plain=plain
    )
    grid = read_map(path)
    np.testing.assert_array_equal(grid.occupied, occ)
    start = grid.to_world(np.array([5.5, 20.5]))
    (world,) = load_worlds(str(path), start=(float(start[0]), float(start[1]), 0.0), goal=(0.0, 0.0))
    assert len(world.obstacles.segments) == len(occupancy_segments(occ))
    h, w = occ.shape
    inside = grid.to_world(np.array([[1.0, 1.0], [w - 1.0, h - 1.0]]))
    box = (inside[:, 0].min(), inside[:, 0].max(), inside[:, 1].min(), inside[:, 1].max())
    poses = _free_poses(grid, 6, seed=4, box=box)
    # and two from outside the map, looking in
    outside = grid.to_world(np.array([[-3.3, 17.1], [w + 2.2, -4.9]]))
    poses = np.vstack([poses, np.column_stack([outside, [0.1, 2.5]])])
    hits = _check_against_march(grid, world, poses, 120)
    assert hits > 6 * 120  # every beam from inside the walled room hits, and some from outside


def test_shared_barn_map_rays_equal_the_grid_march() -> None:
    path = SHARED / "maps" / "world_1.yaml"
    if not path.is_file():
        pytest.skip("../shared/barn is absent")
    grid = read_map(path)
    (world,) = load_worlds(str(path), start=START, goal=GOAL)
    poses = _free_poses(grid, 4, seed=7, box=(-4.4, -0.2, 0.2, 10.0))
    assert _check_against_march(grid, world, poses, 90) > 200


def test_barn_map_and_circles_agree_within_a_cell() -> None:
    path = SHARED / "maps" / "world_1.yaml"
    if not path.is_file():
        pytest.skip("../shared/barn is absent")
    (circles,) = load_worlds("barn:1")
    (cells,) = load_worlds(str(path), start=circles.start, goal=circles.goal)
    assert (cells.name, cells.index) == ("world_1", 1)
    grid = read_map(path)
    assert grid.resolution == 0.05 and grid.occupied.shape == (300, 94)
    assert len(cells.obstacles.segments) < _boundary_edges(grid.occupied) / 5
    rng = np.random.default_rng(0)
    poses: list[tuple[float, float, float]] = [circles.start]
    while len(poses) < 20:
        x, y = rng.uniform(-4.3, -0.2), rng.uniform(0.3, 9.5)
        clear = np.hypot(*(circles.obstacles.centers - [x, y]).T).min() > 0.3
        if clear and not grid.is_occupied(x, y):
            poses.append((x, y, rng.uniform(-math.pi, math.pi)))
    fan = (-3 * math.pi / 4, 1.5 * math.pi / 719, 720, 30.0)
    a, _ = cast_rays(circles.obstacles, np.array(poses), *fan)
    b, _ = cast_rays(cells.obstacles, np.array(poses), *fan)
    assert (np.isfinite(a) == np.isfinite(b)).mean() > 0.99
    both = np.isfinite(a) & np.isfinite(b)
    diff = np.abs(a[both] - b[both])
    assert both.sum() > 5000
    assert (diff <= 0.1).mean() > 0.95
    assert np.median(diff) < 0.03


def test_the_footprint_touches_map_walls(tmp_path: Path) -> None:
    occ = np.zeros((20, 20), dtype=bool)
    occ[:, 12] = True  # a wall at x in [1.2, 1.3] m
    path = _write_map(tmp_path, occ, origin=(0.0, 0.0, 0.0), resolution=0.1)
    (world,) = load_worlds(str(path), start=(0.5, 1.0, 0.0), goal=(1.0, 1.9))
    fp = Footprint()  # 0.42 m long: the front is 0.21 m ahead of the centre
    poses = np.array(
        [[0.98, 1.0, 0.0], [0.995, 1.0, 0.0], [1.25, 1.0, 0.0], [1.6, 1.0, 0.0], [1.5, 1.0, 0.0]]
    )
    assert touches(world.obstacles, poses, fp).tolist() == [False, True, True, False, True]


# --- maps: the YAML and the world -------------------------------------------------------------


def test_a_map_world(tmp_path: Path) -> None:
    occ = _room()
    path = _write_map(tmp_path, occ, name="world_12")
    (w,) = load_worlds(str(path), start=(-0.5, 0.0, 0.3), goal=(2.0, 1.0))
    assert (w.name, w.index, w.goal_tolerance) == ("world_12", 12, 1.0)
    assert w.start == (-0.5, 0.0, 0.3) and w.goal == (2.0, 1.0)
    assert w.obstacles.radii.size == 0 and w.reference_path.shape == (0, 2)
    xmin, xmax, ymin, ymax = w.bounds(margin=0.0)
    assert (xmin, xmax, ymin, ymax) == pytest.approx((-1.0, 4.0, -2.0, 2.0))
    (w,) = load_worlds(
        str(_write_map(tmp_path, occ, name="lab")), start=(-0.5, 0, 0), goal=(2, 1), goal_tolerance=0.3
    )
    assert (w.name, w.index, w.goal_tolerance) == ("lab", 0, 0.3)


def test_a_map_needs_a_start_and_goal_outside_walls(tmp_path: Path) -> None:
    path = _write_map(tmp_path, _room())
    with pytest.raises(
        ConfigError,
        match=r"room\.yaml: a map has no start or goal of its own: give --start x,y,yaw and --goal x,y",
    ):
        load_worlds(str(path))
    with pytest.raises(ConfigError, match=r"room\.yaml: .* give --goal x,y$"):
        load_worlds(str(path), start=(0, 0, 0))
    with pytest.raises(ConfigError, match=r"room\.yaml: the start \(-0.95, 0\) lies in an occupied cell"):
        load_worlds(str(path), start=(-0.95, 0.0, 0.0), goal=(1.0, 1.0))
    with pytest.raises(ConfigError, match=r"room\.yaml: a map is one world; it takes no selection"):
        load_worlds(f"{path}:1", start=(-0.5, 0.0, 0.0), goal=(1.0, 1.0))


@pytest.mark.parametrize(
    ("yaml", "message"),
    [
        ("resolution: 0.05\norigin: [0, 0, 0]\n", "not a map_server map file: the key 'image' is missing"),
        ("image: m.pgm\norigin: [0, 0, 0]\n", "not a map_server map file: the key 'resolution' is missing"),
        ("image: m.pgm\nresolution: 0.05\n", "not a map_server map file: the key 'origin' is missing"),
        ("- 1\n- 2\n", "not a map_server map file: expected a mapping, got a list"),
        ("image: [a]\nresolution: 0.05\norigin: [0, 0, 0]\n", "'image' must name the map's PGM file"),
        ("image: m.pgm\nresolution: -1\norigin: [0, 0, 0]\n", "'resolution' must be a positive number"),
        (
            "image: m.pgm\nresolution: 0.05\norigin: [0, x, 0]\n",
            "'origin' must be [x, y, yaw] (metres, radians)",
        ),
        ("image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 2\n", "'negate' must be 0 or 1, got 2"),
        (
            "image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\noccupied_thresh: 1.5\n",
            "'occupied_thresh' must be",
        ),
        ("image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nmode: raw\n", "'mode' 'raw' is not supported"),
        ("image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nimage: n.pgm\n", "given twice"),
        ("image: [\n", "room.yaml: "),
    ],
)
def test_bad_map_files_name_the_file(tmp_path: Path, yaml: str, message: str) -> None:
    path = tmp_path / "room.yaml"
    path.write_text(yaml)
    (tmp_path / "m.pgm").write_bytes(_pgm(np.zeros((2, 2), dtype=np.int64)))
    with pytest.raises(LogError) as err:
        load_worlds(str(path), start=(0.0, 0.0, 0.0), goal=(1.0, 1.0))
    assert str(err.value).startswith(f"{path}: ")
    assert message in str(err.value)
    assert "\n" not in str(err.value)


def test_a_map_whose_image_is_missing_or_bad(tmp_path: Path) -> None:
    path = tmp_path / "m.yaml"
    path.write_text("image: sub/m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    with pytest.raises(LogError, match=r"sub/m\.pgm: No such file or directory"):
        load_worlds(str(path), start=(0.0, 0.0, 0.0), goal=(1.0, 1.0))
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "m.pgm").write_bytes(b"P5\n10 10\n255\n" + bytes(50))
    with pytest.raises(LogError, match=r"sub/m\.pgm: truncated PGM image"):
        load_worlds(str(path), start=(0.0, 0.0, 0.0), goal=(1.0, 1.0))


def test_every_shared_barn_map_loads() -> None:
    maps = sorted((SHARED / "maps").glob("world_*.yaml"))
    if not maps:
        pytest.skip("../shared/barn is absent")
    circles = {w.index: w for w in load_worlds("barn")}
    for path in maps:
        (w,) = load_worlds(str(path), start=START, goal=GOAL)
        assert w.index in circles and w.name == path.stem
        assert 0 < len(w.obstacles.segments) < 2000
