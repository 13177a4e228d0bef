"""The obstacles of a simulated world: circles and segments, with their grid index (built
once, for worlds of many obstacles). The geometry (:mod:`pcavoid.sim.geometry`,
:mod:`pcavoid.sim.cones`) works on them."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pcavoid.sim.index import INDEX_MIN, GridIndex

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


@dataclass(frozen=True)
class Obstacles:
    """The obstacles of one world, in the world frame (metres).

    ``centers`` (M, 2) and ``radii`` (M,) are circles; ``segments`` (S, 2, 2) are line segments
    from ``segments[:, 0]`` to ``segments[:, 1]``.
    """

    centers: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    radii: FloatArray = field(default_factory=lambda: np.zeros(0))
    segments: FloatArray = field(default_factory=lambda: np.zeros((0, 2, 2)))

    def __post_init__(self) -> None:
        c = np.ascontiguousarray(self.centers, dtype=np.float64).reshape(-1, 2)
        r = np.ascontiguousarray(self.radii, dtype=np.float64).reshape(-1)
        s = np.ascontiguousarray(self.segments, dtype=np.float64).reshape(-1, 2, 2)
        if c.shape[0] != r.shape[0]:
            raise ValueError(f"{c.shape[0]} circle centres but {r.shape[0]} radii")
        if r.size and not (np.isfinite(r).all() and (r > 0).all()):
            raise ValueError("circle radii must be finite and positive")
        if not (np.isfinite(c).all() and np.isfinite(s).all()):
            raise ValueError("obstacle coordinates must be finite")
        for name, value in (("centers", c), ("radii", r), ("segments", s)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    def __len__(self) -> int:
        return int(self.radii.size + self.segments.shape[0])

    def index(self) -> GridIndex | None:
        """The grid over the obstacles (built once), or None for fewer than ``INDEX_MIN``."""
        if len(self) < INDEX_MIN:
            return None
        grid: GridIndex | None = self.__dict__.get("_index")
        if grid is None:
            grid = GridIndex(self.centers, self.radii, self.segments)
            object.__setattr__(self, "_index", grid)
        return grid

    def __getstate__(self) -> dict[str, object]:  # the index is rebuilt where it is used
        return {k: v for k, v in self.__dict__.items() if k != "_index"}

    def subset(self, circles: IntArray, segments: IntArray) -> Obstacles:
        """The circles and segments of these (sorted) indices, in their order."""
        out = object.__new__(Obstacles)
        for name, value in (
            ("centers", self.centers[circles]),
            ("radii", self.radii[circles]),
            ("segments", self.segments[segments]),
        ):
            object.__setattr__(out, name, value)
        return out
