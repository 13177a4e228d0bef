"""The obstacle index: with it, rays, sonar cones and contact are those of every obstacle, bit for
bit; and the map readers that bound a map's cost (stripes, plain PGM in blocks) give what the
whole-array ones gave."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from pcavoid.core.robot import Footprint, arc
from pcavoid.io import maps, pgm
from pcavoid.io.maps import TooManySegmentsError, occupancy_segments
from pcavoid.sim import geometry
from pcavoid.sim.cones import cone_all
from pcavoid.sim.geometry import cast_rays, cone_readings, first_contact
from pcavoid.sim.index import INDEX_MIN, GridIndex
from pcavoid.sim.obstacles import Obstacles
from pcavoid.sim.sensors import Laser, SonarRing

LASER = Laser()
SONAR = SonarRing()
FANS = [
    (LASER.angle_min, LASER.increment, LASER.beams, LASER.range_max),
    (-math.pi, 2 * math.pi / 360, 360, 3.0),
    (-0.3, 0.001, 600, 8.0),
]


def _map_world(seed: int, fill: float) -> Obstacles:
    rng = np.random.default_rng(seed)
    occ = rng.random((300, 400) if fill < 0.1 else (160, 200)) < fill
    occ[100:104, 50:150] = True
    return Obstacles(segments=occupancy_segments(occ) * 0.05 + [1.0, -2.0])


def _circle_world(seed: int) -> Obstacles:
    rng = np.random.default_rng(seed)
    return Obstacles(rng.uniform(-20, 20, (5000, 2)), rng.uniform(0.05, 0.5, 5000))


def _mixed_world(seed: int) -> Obstacles:
    c, m = _circle_world(seed), _map_world(seed, 0.01)
    return Obstacles(c.centers[:1500] * 0.4 + 10.0, c.radii[:1500] * 0.4, m.segments)


def _poses(ob: Obstacles, seed: int, n: int = 24) -> NDArray[np.float64]:
    rng = np.random.default_rng(seed + 100)
    pts = np.vstack([ob.centers, ob.segments.reshape(-1, 2)])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    poses = np.column_stack(
        [rng.uniform(lo[0], hi[0], n), rng.uniform(lo[1], hi[1], n), rng.uniform(-4, 4, n)]
    )
    poses[:10] = poses[0]  # runs in lockstep share a pose
    poses[10:15] = poses[10] + rng.normal(0.0, 0.01, (5, 3))
    poses[15] = [-500.0, 300.0, 0.0]  # far from everything
    return poses


WORLDS = {
    "map 1%": lambda s: _map_world(s, 0.01),
    "map 30%": lambda s: _map_world(s, 0.3),
    "circles": _circle_world,
    "mixed": _mixed_world,
}


@pytest.mark.parametrize("name", list(WORLDS))
@pytest.mark.parametrize("seed", [0, 1])
def test_rays_with_the_index_are_those_of_every_obstacle(name: str, seed: int) -> None:
    ob = WORLDS[name](seed)
    assert len(ob) >= INDEX_MIN and ob.index() is not None
    poses = _poses(ob, seed)
    for fan in FANS:
        for incidence in (False, True):
            got, got_cos = cast_rays(ob, poses, *fan, incidence=incidence)
            want, want_cos = geometry._cast_all(ob, poses, geometry._Fan.of(*fan[:3]), fan[3], incidence)
            np.testing.assert_array_equal(got, want)
            if incidence:
                np.testing.assert_array_equal(got_cos, want_cos)
            assert np.isfinite(got).any() and not np.isfinite(got[15]).any()


@pytest.mark.parametrize("name", list(WORLDS))
@pytest.mark.parametrize("seed", [0, 1])
def test_cones_and_contact_with_the_index_are_those_of_every_obstacle(name: str, seed: int) -> None:
    ob = WORLDS[name](seed)
    poses = _poses(ob, seed)
    got = cone_readings(ob, poses, SONAR.axes, SONAR.half_width, SONAR.range_max)
    want = cone_all(ob, poses, SONAR.axes, SONAR.half_width, SONAR.range_max)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    rng = np.random.default_rng(seed)
    v, w = rng.uniform(0, 2, len(poses)), rng.uniform(-3, 3, len(poses))
    along = arc(poses[:, None, :], v[:, None], w[:, None], 0.3 * np.arange(1, 11)[None, :] / 10)
    fp = Footprint()
    first, where = first_contact(ob, poses, along, fp)
    first_all, where_all = geometry._first_contact_all(ob, poses, along, fp)
    np.testing.assert_array_equal(first, first_all)
    np.testing.assert_array_equal(where, where_all)
    assert (first >= 0).any()


def test_a_small_world_is_not_indexed_and_an_index_is_not_pickled() -> None:
    import pickle

    assert _circle_world(0).subset(np.arange(10), np.zeros(0, dtype=np.intp)).index() is None
    ob = _map_world(0, 0.01)
    assert ob.index() is ob.index()  # built once
    again = pickle.loads(pickle.dumps(ob))
    assert "_index" not in again.__dict__
    np.testing.assert_array_equal(again.segments, ob.segments)


def test_a_query_finds_every_obstacle_whose_box_meets_it() -> None:
    ob = _mixed_world(3)
    grid = GridIndex(ob.centers, ob.radii, ob.segments)
    lo_c, hi_c = ob.centers - ob.radii[:, None], ob.centers + ob.radii[:, None]
    lo_s, hi_s = ob.segments.min(axis=1), ob.segments.max(axis=1)
    rng = np.random.default_rng(0)
    for _ in range(50):
        a = rng.uniform(-5, 25, 2)
        b = a + rng.uniform(0, 6, 2)
        circles, segments = grid.query(a, b)
        meets_c = np.flatnonzero(((lo_c <= b) & (hi_c >= a)).all(axis=1))
        meets_s = np.flatnonzero(((lo_s <= b) & (hi_s >= a)).all(axis=1))
        assert set(meets_c) <= set(circles) and set(meets_s) <= set(segments)
        assert (np.diff(circles) > 0).all() and (np.diff(segments) > 0).all()
    none = grid.query(np.array([1e5, 1e5]), np.array([1e5 + 1, 1e5 + 1]))
    assert none[0].size == 0 and none[1].size == 0


# --- maps: stripes and blocks ----------------------------------------------------------------------


def _segments_at_once(occupied: NDArray[np.bool_]) -> NDArray[np.float64]:
    """The one-shot form :func:`occupancy_segments` had: the whole map's edges at once."""
    h, w = occupied.shape
    pad = np.zeros((h + 2, w + 2), dtype=bool)
    pad[1:-1, 1:-1] = occupied
    line, lo, hi = maps._runs(pad[:-1, 1:-1] != pad[1:, 1:-1])
    horizontal = np.stack([np.column_stack([lo, line]), np.column_stack([hi, line])], axis=1)
    line, lo, hi = maps._runs((pad[1:-1, :-1] != pad[1:-1, 1:]).T)
    vertical = np.stack([np.column_stack([line, lo]), np.column_stack([line, hi])], axis=1)
    out: NDArray[np.float64] = np.concatenate([horizontal, vertical]).astype(np.float64).reshape(-1, 2, 2)
    return out


@pytest.mark.parametrize("stripe", [1, 7, 64, 1 << 22])
@pytest.mark.parametrize("shape", [(1, 1), (1, 9), (9, 1), (37, 53), (64, 3)])
def test_segments_found_in_stripes_are_those_found_at_once(
    monkeypatch: pytest.MonkeyPatch, stripe: int, shape: tuple[int, int]
) -> None:
    monkeypatch.setattr(maps, "STRIPE_CELLS", stripe)
    rng = np.random.default_rng(stripe + shape[0])
    for fill in (0.0, 0.1, 0.5, 1.0):
        occ = rng.random(shape) < fill
        want = _segments_at_once(occ)
        np.testing.assert_array_equal(occupancy_segments(occ), want)
        np.testing.assert_array_equal(occupancy_segments(occ, len(want)), want)
        if len(want):
            with pytest.raises(TooManySegmentsError) as err:
                occupancy_segments(occ, len(want) - 1)
            assert (err.value.count, err.value.limit) == (len(want), len(want) - 1)


def _reference_p2(data: bytes, count: int) -> list[int]:
    """The values of a plain PGM's pixel text as the whole-file reader read them."""
    import re

    return [int(t) for t in re.sub(rb"#[^\n\r]*", b" ", data).split()[:count]]


@pytest.mark.parametrize("block", [1, 2, 3, 5, 8, 64, 1 << 20])
def test_plain_pgm_read_in_blocks_is_read_as_a_whole(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, block: int
) -> None:
    monkeypatch.setattr(pgm, "BLOCK_BYTES", block)
    rng = np.random.default_rng(block)
    for k in range(40):
        w, h = int(rng.integers(1, 7)), int(rng.integers(1, 6))
        maxval = int(rng.choice([1, 10, 255, 1000, 65535]))
        parts = []
        for _ in range(w * h):
            parts.append(bytes(rng.choice([b" ", b"\n", b"\t", b"\r", b"  ", b"\x0b"])))
            if rng.random() < 0.15:  # a comment, anywhere, ended by LF, CR or the end of the file
                parts.append(b"#" + b"ab 1#\t"[: int(rng.integers(0, 6))] + bytes(rng.choice([b"\n", b"\r"])))
            zeros = b"0" * int(rng.integers(0, 25)) if rng.random() < 0.1 else b""
            parts.append(zeros + str(int(rng.integers(0, maxval + 1))).encode())
        body = b"".join(parts) + bytes(rng.choice([b"", b"\n", b" 77 x", b"\n# end"]))
        path = tmp_path / f"p{k}.pgm"
        path.write_bytes(f"P2\n{w} {h}\n{maxval}".encode() + body)
        pixels, got_max = pgm.read_pgm(path)
        assert got_max == maxval
        assert pixels.ravel().tolist() == _reference_p2(body, w * h)


@pytest.mark.parametrize(
    ("body", "message"),
    [
        (b" 1 2 3", "truncated PGM image: 2 x 2 pixels, the file has 3 values"),
        (b" 1 2 3 4x", "not a PGM image: the pixel value '4x' is not a number"),
        (
            b" 1 2 3 99999999999999999999999",
            "bad PGM image: a pixel value of 23 digits is above the maxval 255",
        ),
        (b" 1 2 3 " + b"7" * 5000, "bad PGM image: a pixel value of more than 4,096 digits"),
        (b" 1 2 3 256", "bad PGM image: a pixel value 256 is above the maxval 255"),
    ],
)
def test_plain_pgm_errors_in_blocks(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, body: bytes, message: str
) -> None:
    monkeypatch.setattr(pgm, "BLOCK_BYTES", 3)
    from pcavoid.errors import LogError

    path = tmp_path / "e.pgm"
    path.write_bytes(b"P2\n2 2\n255\n" + body)
    with pytest.raises(LogError) as err:
        pgm.read_pgm(path)
    assert str(err.value) == f"{path}: {message}"


def test_a_binary_pgm_is_read_for_its_declared_bytes_only(tmp_path: Path) -> None:
    path = tmp_path / "b.pgm"
    path.write_bytes(b"P5\n3 1\n255\n\x01\x02\x03" + b"\xff" * 1000)  # trailing bytes are not read
    pixels, _ = pgm.read_pgm(path)
    assert pixels.tolist() == [[1, 2, 3]]
    narrow, _ = pgm.read_pixels(path)
    assert narrow.dtype == np.uint8
    path.write_bytes(b"P5\n" + b"#" * (pgm.HEADER_BYTES + 10))
    from pcavoid.errors import LogError

    with pytest.raises(LogError, match="no complete header in its first 1 MiB"):
        pgm.read_pgm(path)
