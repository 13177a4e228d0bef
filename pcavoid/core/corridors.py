"""Corridor clearance: the free distance along a heading in a corridor of the robot's width,
for many headings and frames at once (docs/metrics.md, "clearance" and "regret"). Pure numpy.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: Cells (points x headings) :class:`Corridors` works on at once (16 MiB per float32 array).
CLEARANCE_CELLS = 1 << 22
#: Slack of the search for far points (radians, and relative to the corridor's half width):
#: far more than float32 round-off of the points, bearings and headings (about 1e-7), so that
#: the search never leaves out a point that the exact test would count.
SEARCH_SLACK_RAD: Final = 1e-3
SEARCH_SLACK_REL: Final = 1e-2


class Corridors:
    """The obstacle points of a batch, ready for their corridor clearance along any headings.

    The free distance along heading ``h`` in a corridor of ``2 * half_width``, per frame: the
    nearest ``along`` of the obstacle points with ``along >= 0`` and ``|lateral| <= half_width``,
    where ``along = (x, y) . (cos h, sin h)`` and ``lateral = (x, y) . (-sin h, cos h)`` in
    float32, capped at the horizon (also the value when nothing is in the corridor).

    A point ``r`` metres out can only be in a corridor whose heading is within
    ``asin(half_width / r)`` of its bearing. With ``bearings`` (each column's direction, for
    points that lie on one ray per column: beams, the arcs of cones), the points at least
    :attr:`far_m` out are tested only against the headings near their column's bearing (a run
    of columns sorted by bearing per block of headings); the nearer points, and any point off
    its column's ray, against every heading. :attr:`far_m` is chosen per batch for the least
    work. Points that cannot come nearer than the horizon are left out. Every (point, heading)
    pair that can be inside is tested with the brute force's float32 arithmetic (2-D matrix
    products), so the result is the brute force's, bit for bit; only the work shrinks.

    Args:
        x, y: point coordinates in the robot frame, metres, shape (F, P).
        obstacle: which points are obstacles (not NaN, not "no return"), shape (F, P).
        half_width: half the robot's width, metres.
        horizon: the cap, metres.
        bearings: the direction of each column's points, radians, shape (P,) (optional).
    """

    def __init__(
        self,
        x: NDArray[np.floating],
        y: NDArray[np.floating],
        obstacle: NDArray[np.bool_],
        half_width: float,
        horizon: float,
        *,
        rays: tuple[FloatArray, NDArray[np.float32]] | None = None,
        far_m: float | None = None,
    ) -> None:
        x32, y32 = np.asarray(x, dtype=np.float32), np.asarray(y, dtype=np.float32)
        self.frames = int(x32.shape[0])
        self.hw, self.cap = np.float32(half_width), np.float32(horizon)
        self.slack_hw = float(self.hw) * (1 + SEARCH_SLACK_REL)
        reach = float(self.cap) * (1 + SEARCH_SLACK_REL) + SEARCH_SLACK_REL
        # along < horizon and |lateral| <= half_width need r < sqrt(horizon^2 + half_width^2)
        limit = np.float32(math.hypot(reach, self.slack_hw))
        obstacle = np.asarray(obstacle, dtype=bool)
        self.far_m = math.inf
        if rays is None:
            with np.errstate(over="ignore", invalid="ignore"):
                useful = obstacle & (x32 * x32 + y32 * y32 < limit * limit)
            far = np.zeros(useful.shape, dtype=bool)
        else:
            bearings, distances = rays
            useful = obstacle & (np.abs(distances) < limit)
            far = self._split(useful, distances, bearings, far_m)
        self.near_frame, cols = np.nonzero(useful & ~far)  # in frame order
        self.near_xy = np.stack([x32[self.near_frame, cols], y32[self.near_frame, cols]], axis=-1)
        if math.isfinite(self.far_m):
            # the far points by column in ring order, then by frame: (R, F, 2); NaN but for the
            # far points (NaN is never inside a corridor)
            nan = np.float32(np.nan)
            self.far_ring = np.empty((self.ring_c.size, self.frames, 2), dtype=np.float32)
            self.far_ring[..., 0] = np.where(far, x32, nan).T[self.ring_c]
            self.far_ring[..., 1] = np.where(far, y32, nan).T[self.ring_c]

    @classmethod
    def of_rays(
        cls,
        bearings: FloatArray,
        distances: NDArray[np.floating],
        obstacle: NDArray[np.bool_],
        half_width: float,
        horizon: float,
        far_m: float | None = None,
    ) -> Corridors:
        """Points ``distances[f, p]`` out along ``bearings[p]`` (beams, the arcs of cones):
        ``x = d * cos(bearing)``, ``y = d * sin(bearing)`` in float32. ``far_m`` fixes
        :attr:`far_m` (metres, > 0) instead of choosing it for the least work."""
        b = np.asarray(bearings, dtype=np.float64)
        d = np.asarray(distances, dtype=np.float32)
        x, y = d * np.cos(b).astype(np.float32), d * np.sin(b).astype(np.float32)
        return cls(x, y, obstacle, half_width, horizon, rays=(b, d), far_m=far_m)

    def _split(
        self,
        useful: NDArray[np.bool_],
        distances: NDArray[np.float32],
        bearings: FloatArray,
        far_m: float | None,
    ) -> NDArray[np.bool_]:
        """Choose :attr:`far_m`, sort the columns by bearing, and return the far points.

        A point ``d >= far_m`` out along its ray lies within float32 round-off (1e-7 rad) of
        the ray's bearing; a point at a negative distance lies behind it and stays near.
        """
        finite = np.isfinite(bearings)
        on_ray = useful & finite
        if far_m is None:
            sorted_b = np.sort(np.mod(bearings[finite], 2 * math.pi))
            far_m = self._choose_far(useful, on_ray, distances, sorted_b)
        elif not far_m > 0:
            raise ValueError(f"far_m must be a positive distance, got {far_m}")
        self.far_m = far_m
        if not math.isfinite(self.far_m):
            return np.zeros(useful.shape, dtype=bool)
        wrapped = np.mod(bearings, 2 * math.pi)
        columns = np.flatnonzero(finite)
        columns = columns[np.argsort(wrapped[columns], kind="stable")]
        b = wrapped[columns]
        # The columns by bearing in [0, 2 pi), with those within a window of 0 again on either
        # side: the window about any block of headings in [0, 2 pi) (see _far_into) is one run.
        ext = self._window(self.far_m) + SEARCH_SLACK_RAD
        head, tail = b >= 2 * math.pi - ext, b <= ext
        self.ring_b = np.concatenate([b[head] - 2 * math.pi, b, b[tail] + 2 * math.pi])
        self.ring_c = np.concatenate([columns[head], columns, columns[tail]])
        far: NDArray[np.bool_] = on_ray & (distances >= np.float32(self.far_m))
        return far

    def _choose_far(
        self,
        useful: NDArray[np.bool_],
        on_ray: NDArray[np.bool_],
        out: NDArray[np.float32],
        sorted_b: FloatArray,
    ) -> float:
        """The far distance of the least work per frame and heading (inf: no far points):
        the near points, plus the columns in a heading's window (twice: blocks widen it)."""
        if sorted_b.size == 0 or not on_ray.any():
            return math.inf
        frames = max(1, self.frames)
        candidates = self.slack_hw * 2.0 ** (np.arange(2, 19) / 2)  # 2 to 512 half widths
        sample = out[on_ray][::7]  # an estimate is enough
        below = np.cumsum(np.bincount(np.searchsorted(candidates, sample), minlength=candidates.size + 1))
        scale = np.count_nonzero(on_ray) / max(1, sample.size)
        always_near = np.count_nonzero(useful) - np.count_nonzero(on_ray)
        best, best_cost = math.inf, np.count_nonzero(useful) / frames  # every point near
        for i, far_m in enumerate(candidates):
            near = always_near + below[i] * scale
            w = self._window(float(far_m))
            in_window = float(np.mean(np.searchsorted(sorted_b, sorted_b + 2 * w) - np.arange(sorted_b.size)))
            cost = near / frames + 2 * in_window
            if cost < best_cost:
                best, best_cost = float(far_m), cost
        return best

    def _window(self, far_m: float) -> float:
        """Half-angle about a heading that holds the bearing of every far point its corridor can hold."""
        return math.asin(min(1.0, self.slack_hw / far_m)) + SEARCH_SLACK_RAD

    def clearance(self, headings: FloatArray, rows: NDArray[np.bool_] | None = None) -> FloatArray:
        """Free distance along each heading (radians, shape (H,)), per frame: shape (F, H),
        metres; with ``rows`` (F,), of those frames only (the same values)."""
        headings = np.asarray(headings, dtype=np.float64)
        to_along = np.stack([np.cos(headings), np.sin(headings)]).astype(np.float32)  # (2, H)
        to_lateral = np.stack([-np.sin(headings), np.cos(headings)]).astype(np.float32)
        frames: NDArray[np.intp] | None = None
        near_frame, near_xy = self.near_frame, self.near_xy
        if rows is not None:
            frames = np.flatnonzero(rows)
            keep = rows[near_frame]
            near_frame, near_xy = (np.cumsum(rows) - 1)[near_frame[keep]], near_xy[keep]
        shape = (self.frames if frames is None else frames.size, headings.size)
        out = np.full(shape, self.cap, dtype=np.float32)
        self._near_into(out, near_frame, near_xy, to_along, to_lateral)
        if math.isfinite(self.far_m):
            self._far_into(out, frames, headings, to_along, to_lateral)
        result: FloatArray = np.minimum(out, self.cap).astype(np.float64)
        return result

    def _nearest(
        self,
        xy: NDArray[np.float32],
        to_along: NDArray[np.float32],
        to_lateral: NDArray[np.float32],
        ahead: bool = True,
    ) -> NDArray[np.float32]:
        """``along`` of each point (..., 2) and heading (..., H) where it is inside the corridor,
        else the cap. ``ahead=False`` skips the test ``along >= 0``, for points that cannot be
        beside or behind a heading whose corridor they are in.

        A 2-D matrix product of all the points with at least two headings: BLAS (OpenBLAS's
        sgemm) computes each element the same way whatever the shape, but a product with one
        heading (a stacked one, or a matrix times a vector) takes other paths, whose float32
        results can differ by an ulp; a lone heading is computed twice.
        """
        n = to_along.shape[1]
        if n == 1:
            to_along, to_lateral = np.repeat(to_along, 2, axis=1), np.repeat(to_lateral, 2, axis=1)
        flat = xy.reshape(-1, 2)
        shape = (*xy.shape[:-1], n)
        along = (flat @ to_along)[:, :n].reshape(shape)
        lateral = flat @ to_lateral
        inside = np.abs(lateral, out=lateral)[:, :n].reshape(shape) <= self.hw
        if ahead:
            inside &= along >= 0
        return np.where(inside, along, self.cap)

    def _near_into(
        self,
        out: NDArray[np.float32],
        near_frame: NDArray[np.intp],
        near_xy: NDArray[np.float32],
        to_along: NDArray[np.float32],
        to_lateral: NDArray[np.float32],
    ) -> None:
        """The near points against every heading: row ``near_frame[i]`` of ``out`` (in order)."""
        step = max(1, CLEARANCE_CELLS // max(1, out.shape[1]))
        for lo in range(0, near_frame.size, step):
            frames = near_frame[lo : lo + step]
            values = self._nearest(near_xy[lo : lo + step], to_along, to_lateral)
            starts = np.flatnonzero(np.r_[True, frames[1:] != frames[:-1]])
            rows = frames[starts]
            out[rows] = np.minimum(out[rows], np.minimum.reduceat(values, starts, axis=0))

    def _far_into(
        self,
        out: NDArray[np.float32],
        frames: NDArray[np.intp] | None,
        headings: FloatArray,
        to_along: NDArray[np.float32],
        to_lateral: NDArray[np.float32],
    ) -> None:
        """The far points (of ``frames``, or all) against the headings near their bearing:
        headings in blocks at most one window wide (in [0, 2 pi)), each against the run of
        columns within a window of it.

        A column of the run lies within two windows of each heading of the block. A far point
        in a heading's corridor lies within a window of it, or more than pi minus a window off:
        while three windows are less than pi, a far point of the run in a corridor is ahead.
        """
        window = self._window(self.far_m)
        ahead = 3 * window >= math.pi
        h_wrapped = np.mod(headings, 2 * math.pi)
        h_order = np.argsort(h_wrapped, kind="stable")
        h_sorted = h_wrapped[h_order]
        first = 0
        while first < headings.size:
            last = max(first + 1, int(np.searchsorted(h_sorted, h_sorted[first] + window, "right")))
            block = h_order[first:last]
            lo = int(np.searchsorted(self.ring_b, h_sorted[first] - window, "left"))
            hi = int(np.searchsorted(self.ring_b, h_sorted[last - 1] + window, "right"))
            first = last
            a, lat = to_along[:, block], to_lateral[:, block]
            step = max(1, CLEARANCE_CELLS // max(1, out.shape[0] * block.size))
            for k0 in range(lo, hi, step):
                ring = self.far_ring[k0 : min(hi, k0 + step)]  # (k, F, 2)
                values = self._nearest(ring if frames is None else ring[:, frames], a, lat, ahead)
                out[:, block] = np.minimum(out[:, block], values.min(axis=0))


def chosen_and_best(
    corridors: Corridors, headings: FloatArray, sectors: NDArray[np.intp]
) -> tuple[FloatArray, FloatArray]:
    """The clearance of each chosen sector (c, F) and the best of all sectors (F,) per frame.

    The chosen sectors' headings come first; a frame where one of them is free up to the
    horizon has its best (nothing is longer), and the other headings are measured only for the
    frames left: the very values of measuring every heading for every frame.
    """
    if sectors.size == 0:  # no frames
        return np.zeros(sectors.shape), np.zeros(sectors.shape[1])
    used, index = np.unique(sectors, return_inverse=True)
    clear = corridors.clearance(headings[used])  # (F, U)
    best = clear.max(axis=1)
    rows = best < float(corridors.cap)
    others = np.setdiff1d(np.arange(headings.size), used)
    if rows.any() and others.size:
        best[rows] = np.maximum(best[rows], corridors.clearance(headings[others], rows).max(axis=1))
    chosen: FloatArray = clear[np.arange(sectors.shape[1]), index.reshape(sectors.shape)]
    return chosen, best


def corridor_clearance(
    x: NDArray[np.floating],
    y: NDArray[np.floating],
    obstacle: NDArray[np.bool_],
    headings: FloatArray,
    half_width: float,
    horizon: float,
) -> FloatArray:
    """Free distance along each heading in a corridor of ``2 * half_width``, per frame.

    Args:
        x, y: beam end points in the robot frame, metres, shape (F, B).
        obstacle: which beams hit something (not NaN, not "no return"), shape (F, B).
        headings: candidate headings, radians, shape (H,).
        half_width: half the robot's width, metres.
        horizon: the cap, metres (also the value when nothing is in the corridor).

    Returns:
        shape (F, H), metres (the horizon everywhere for a scan without beams). Every point
        meets every heading here; :meth:`Corridors.of_rays` prepares beams once for several
        sets of headings, and does far less work.
    """
    return Corridors(x, y, obstacle, half_width, horizon).clearance(headings)
