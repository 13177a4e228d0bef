"""Synthetic rooms for the map tests: walls as segments, scans cast exactly by
:func:`pcavoid.sim.geometry.cast_rays`, and a path through the room."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from pcavoid.sim.geometry import cast_rays
from pcavoid.sim.obstacles import Obstacles

FloatArray = NDArray[np.float64]


def box(x0: float, y0: float, x1: float, y1: float) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    """The four walls of an axis-aligned rectangle, as segments."""
    c = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    return [(c[i], c[(i + 1) % 4]) for i in range(4)]


#: A 10 m x 8 m room with a solid 2 m x 2 m block in the middle and an L-shaped pillar
#: (asymmetric, so that registration is well constrained).
ROOM = Obstacles(
    segments=np.array(
        [*box(0, 0, 10, 8), *box(4, 3, 6, 5), ((8.0, 1.0), (8.0, 2.0)), ((8.0, 2.0), (9.0, 2.0))], float
    )
)


def loop_path(n: int) -> FloatArray:
    """(n, 3) sensor poses on an ellipse around the block, heading along it."""
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([5 + 3 * np.cos(a), 4 + 2.4 * np.sin(a), a + np.pi / 2])


def scan(poses: FloatArray, n_beams: int = 720, max_range: float = 12.0) -> tuple[FloatArray, FloatArray]:
    """(ranges (n, B), angles (B,)) of a full-circle laser at ``poses``; inf for no return."""
    increment = 2 * np.pi / n_beams
    ranges, _ = cast_rays(ROOM, poses, -np.pi, increment, n_beams, max_range)
    return ranges, -np.pi + increment * np.arange(n_beams)


def to_world(points: FloatArray, poses: FloatArray) -> FloatArray:
    """Sensor-frame points (n, B, 2) at ``poses`` (n, 3) in the world frame, (n, B, 2)."""
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    x, y = points[..., 0], points[..., 1]
    return np.stack([poses[:, :1] + c * x - s * y, poses[:, 1:2] + s * x + c * y], axis=-1)
