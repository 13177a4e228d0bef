"""Beam-by-beam culling in the index's distance stages: a beam that has hit something nearer than
a stage's obstacles is not intersected with them, and the ranges stay those of casting every
obstacle, bit for bit, on random cell-edge maps with ties (beams through shared end points) and
grazing beams (along walls), and with walls exactly at the stages' bounds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pcavoid.sim import geometry
from pcavoid.sim.geometry import STAGES, cast_rays
from pcavoid.sim.index import INDEX_MIN
from pcavoid.sim.obstacles import Obstacles

FANS = [
    (-3 * math.pi / 4, 3 * math.pi / 2 / 720, 720, 30.0),  # BARN's laser
    (-math.pi, math.pi / 180, 360, 12.0),  # whole circle: beams every 1 deg, along the axes
    (-math.pi / 4, math.pi / 8, 5, 6.0),  # 45 deg beams: through the grid's vertices
]


def _edges(rng: np.random.Generator, n: int, cell: float) -> np.ndarray:
    """Unit cell edges (S, 2, 2) of a random ``n`` x ``n`` occupancy grid, some merged into runs."""
    occ = rng.random((n, n)) < 0.1
    occ[n // 2 - 2 : n // 2 + 3, n // 2 - 2 : n // 2 + 3] = False  # room about the centre
    out = []
    for i, j in zip(*np.nonzero(occ), strict=True):
        x, y = i * cell, j * cell
        out += [((x, y), (x + cell, y)), ((x, y), (x, y + cell)), ((x + cell, y), (x + cell, y + cell))]
        out.append(((x, y + cell), (x + cell, y + cell)))
    rows = rng.integers(0, n, 6)
    out += [((0.0, r * cell), (n * cell, r * cell)) for r in rows]  # long walls along beams
    return np.asarray(out, dtype=np.float64)


def _rings(centre: tuple[float, float]) -> np.ndarray:
    """Short walls exactly at the stages' bounds from ``centre``, square to the axes."""
    cx, cy = centre
    out = []
    for b in STAGES:
        for sx, sy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            px, py = cx + sx * b, cy + sy * b
            out.append(((px - 0.5 * abs(sy), py - 0.5 * abs(sx)), (px + 0.5 * abs(sy), py + 0.5 * abs(sx))))
    return np.asarray(out, dtype=np.float64)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("cell", [0.05, 0.25])
def test_culled_cast_is_the_cast_of_every_obstacle(seed: int, cell: float) -> None:
    rng = np.random.default_rng(seed)
    n = 120 if cell < 0.1 else 90
    half = n * cell / 2
    segments = np.concatenate([_edges(rng, n, cell), _rings((half, half))])
    circles = rng.uniform(0, n * cell, (40, 2))
    ob = Obstacles(circles, rng.uniform(0.05, 0.3, 40), segments)
    assert len(ob) >= INDEX_MIN and ob.index() is not None
    # poses on the grid's vertices and edges, facing along the axes: ties and grazing beams
    grid = rng.integers(n // 2 - 2, n // 2 + 3, (24, 2)) * cell
    grid[:8, 0] += rng.uniform(0, cell, 8)  # on a horizontal edge line
    yaw = rng.integers(-4, 4, 24) * (math.pi / 4)
    poses = np.column_stack([grid, yaw])
    poses = np.concatenate([poses, [[half, half, 0.0], [half, half, math.pi / 2]]])
    for fan in FANS:
        got, _ = cast_rays(ob, poses, *fan)
        want, _ = geometry._cast_all(ob, poses, geometry._Fan.of(*fan[:3]), fan[3], False)
        np.testing.assert_array_equal(got, want)
        assert np.isfinite(got).any()


def test_culling_skips_beams_that_are_final() -> None:
    """Beams that hit a near wall are not intersected with the far walls' stage."""
    rng = np.random.default_rng(7)
    segments = np.concatenate([_edges(rng, 120, 0.25), _rings((15.0, 15.0))])
    ob = Obstacles(np.zeros((0, 2)), np.zeros(0), segments)
    calls: list[float] = []
    original = geometry._cast_all

    def spy(*args, **kwargs):  # type: ignore[no-untyped-def]
        want = args[5] if len(args) > 5 else kwargs.get("want")
        if want is not None:
            calls.append(float(np.mean(want)))
        return original(*args, **kwargs)

    geometry._cast_all = spy
    try:
        got, _ = cast_rays(ob, np.array([[15.0, 15.0, 0.3]]), *FANS[0])
    finally:
        geometry._cast_all = original
    want, _ = original(ob, np.array([[15.0, 15.0, 0.3]]), geometry._Fan.of(*FANS[0][:3]), 30.0, False)
    np.testing.assert_array_equal(got, want)
    assert calls and min(calls) < 1.0
