"""A uniform grid over a world's obstacles, so that a step looks only at the obstacles near the robots.

Each obstacle is listed in every bucket its bounding box overlaps (a circle's ``centre +- r``,
a segment's end points' box). A query for a box gives every obstacle whose bounding box meets
it, and possibly a few more: a superset of the obstacles within the box. The geometry is then
the same exact computation on fewer obstacles (see :mod:`pcavoid.sim.geometry`), so the
results are those of testing every obstacle; only the work changes, with the obstacles near the
robot instead of all the world's.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Final

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

#: Worlds with fewer obstacles than this test every one of them (the index would cost more).
INDEX_MIN: Final = 2048
#: Obstacles per bucket the grid aims at, and the most buckets along a side.
PER_BUCKET: Final = 4
MAX_SIDE: Final = 1024
#: Robot x obstacle pairs (times a per-pair factor) worked on at once.
PAIR_BUDGET: Final = 1 << 20
#: Added to every reach of a query (metres): what rounding cannot cross.
QUERY_SLACK: Final = 1e-3


class GridIndex:
    """Buckets of obstacle ids (circles ``0 .. M - 1``, then segments ``M .. M + S - 1``)."""

    def __init__(self, centers: FloatArray, radii: FloatArray, segments: FloatArray) -> None:
        self.centers, self.radii, self.segments = centers, radii, segments
        self.n_circles = int(radii.size)
        lo = np.concatenate([centers - radii[:, None], segments.min(axis=1)]).reshape(-1, 2)
        hi = np.concatenate([centers + radii[:, None], segments.max(axis=1)]).reshape(-1, 2)
        self.n = lo.shape[0]
        self.origin = lo.min(axis=0) if self.n else np.zeros(2)
        top = hi.max(axis=0) if self.n else np.ones(2)
        extent = np.maximum(top - self.origin, 1e-9)
        cell = max(
            math.sqrt(float(extent[0] * extent[1]) * PER_BUCKET / max(self.n, 1)),
            float(extent.max()) / MAX_SIDE,
            1e-6,
        )
        while True:  # long diagonal segments fill many buckets: coarser until the lists are small
            side = np.minimum(np.floor(extent / cell).astype(np.intp) + 1, MAX_SIDE)
            i0, i1 = self._cells(lo, side, cell), self._cells(hi, side, cell)
            span = i1 - i0 + 1
            count = span[:, 0] * span[:, 1]
            if int(count.sum()) <= 8 * self.n + int(side.prod()) or cell > float(extent.max()):
                break
            cell *= 2.0
        self.cell = cell
        self.side = side
        total = int(count.sum())
        ids = np.repeat(np.arange(self.n, dtype=np.intp), count)
        local = np.arange(total, dtype=np.intp) - np.repeat(np.cumsum(count) - count, count)
        dy, dx = np.divmod(local, span[ids, 0])
        bucket = (i0[ids, 1] + dy) * side[0] + i0[ids, 0] + dx
        order = np.argsort(bucket, kind="stable")
        self.items: IntArray = ids[order]
        self.start: IntArray = np.concatenate(
            [[0], np.cumsum(np.bincount(bucket, minlength=int(side.prod())))]
        ).astype(np.intp)

    def _cells(self, points: FloatArray, side: IntArray, cell: float) -> IntArray:
        """The bucket (column, row) of each point, clipped to the grid."""
        out: IntArray = np.clip(np.floor((points - self.origin) / cell), 0, side - 1).astype(np.intp)
        return out

    def query(self, lo: FloatArray, hi: FloatArray) -> tuple[IntArray, IntArray]:
        """The circles and segments (sorted indices) whose bounding boxes may meet the box
        ``[lo, hi]``: every one that does, and some that do not."""
        empty = np.zeros(0, dtype=np.intp)
        if self.n == 0 or (hi < self.origin).any() or (lo > self.origin + self.side * self.cell).any():
            return empty, empty
        c0 = self._cells(np.asarray(lo)[None], self.side, self.cell)[0]
        c1 = self._cells(np.asarray(hi)[None], self.side, self.cell)[0]
        rows = np.arange(c0[1], c1[1] + 1, dtype=np.intp) * self.side[0]
        first, last = self.start[rows + c0[0]], self.start[rows + c1[0] + 1]
        count = last - first
        total = int(count.sum())
        at = np.repeat(first - (np.cumsum(count) - count), count) + np.arange(total, dtype=np.intp)
        found = self.items[at]
        if total > self.n // 16:  # many: a mask is cheaper than sorting them
            mask = np.zeros(self.n, dtype=bool)
            mask[found] = True
            ids = np.flatnonzero(mask)
        else:
            ids = np.unique(found)
        split = int(np.searchsorted(ids, self.n_circles))
        return ids[:split], ids[split:] - self.n_circles

    def groups(
        self, poses: FloatArray, reach: FloatArray, factor: int
    ) -> Iterator[tuple[IntArray, IntArray, IntArray, FloatArray]]:
        """Groups of robots (indices into ``poses``), the circles and segments that may lie
        within ``reach`` (per robot, metres) of any of them (every one that does, and some
        farther), and a lower bound of each one's distance from every robot of the group
        (circles first). Robots are grouped by the bucket they are in (or by a quarter of the
        reach), and a group is cut so that robots x obstacles x ``factor`` stays within
        ``PAIR_BUDGET``. What is left out is farther than the reach (plus ``QUERY_SLACK``) from
        every robot of the group."""
        size = max(self.cell, float(reach.max(initial=0.0)) / 4)
        keys, group = np.unique(np.floor(poses[:, :2] / size), axis=0, return_inverse=True)
        for g in range(keys.shape[0]):
            rows = np.flatnonzero(group.reshape(-1) == g)
            margin = float(reach[rows].max()) + QUERY_SLACK
            circles, segments = self.query(keys[g] * size - margin, (keys[g] + 1) * size + margin)
            # then those within the margin of the disc about the robots (triangle inequality)
            centre = poses[rows, :2].mean(axis=0)
            spread = float(np.hypot(*(poses[rows, :2] - centre).T).max())
            circle_gap = np.hypot(*(self.centers[circles] - centre).T) - self.radii[circles]
            a = self.segments[segments, 0]
            e = self.segments[segments, 1] - a
            u = np.clip(((centre - a) * e).sum(-1) / np.maximum((e * e).sum(-1), 1e-300), 0.0, 1.0)
            segment_gap = np.hypot(*(a + u[:, None] * e - centre).T)
            keep_c, keep_s = circle_gap <= margin + spread, segment_gap <= margin + spread
            lower = np.concatenate([circle_gap[keep_c], segment_gap[keep_s]]) - spread
            per = max(1, PAIR_BUDGET // max(1, int(keep_c.sum() + keep_s.sum()) * factor))
            for k in range(0, rows.size, per):
                yield rows[k : k + per], circles[keep_c], segments[keep_s], lower
