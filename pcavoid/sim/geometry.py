"""Exact 2D geometry of a simulated world: ray casting, cone readings and footprint contact.

A world's obstacles are circles (BARN's cylinders) and line segments (the cell boundaries of an
occupancy map). Every function here is vectorised over many robots of one world (R poses) at
once; nothing is approximated by polygons or by sampling along a ray.

Ray casting is sparse: a circle of radius r seen at distance d covers the bearings within
``asin(r / d)`` of its centre, and a segment covers the arc between its end points, so each
obstacle is intersected only with the beams whose bearings it covers (a few for a 0.15 m
cylinder across a field) instead of every beam. The nearest hit per beam is then one
``minimum.at``: the result is the same as testing every beam against every obstacle.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Final, NamedTuple

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.robot import Footprint, circle_contact, segment_contact
from pcavoid.sim.cones import cone_all
from pcavoid.sim.index import QUERY_SLACK
from pcavoid.sim.obstacles import Obstacles

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
BoolArray = NDArray[np.bool_]

TWO_PI = 2.0 * math.pi
#: Where the index is used, a laser's obstacles are cast in stages of distance (metres), nearest
#: first: a robot whose every beam has hit something nearer than a stage's bound is done.
STAGES: Final = (1.0, 2.0, 4.0, 8.0, 16.0)


class _Fan(NamedTuple):
    """A regular fan in the sensor frame: ``n_beams`` bearings ``beam`` (radians) from
    ``angle_min`` every ``increment``; ``full`` when it closes the circle."""

    angle_min: float
    increment: float
    n_beams: int
    beam: FloatArray
    full: bool

    @classmethod
    def of(cls, angle_min: float, increment: float, n_beams: int) -> _Fan:
        beam: FloatArray = angle_min + increment * np.arange(n_beams, dtype=np.float64)
        return cls(angle_min, increment, n_beams, beam, increment * n_beams >= TWO_PI - 1e-9)


def _near(
    obstacles: Obstacles, poses: FloatArray, reach: FloatArray, factor: int
) -> Iterator[tuple[IntArray, Obstacles, FloatArray]]:
    """:meth:`GridIndex.groups` of the robots, each with its obstacles as :class:`Obstacles`."""
    grid = obstacles.index()
    assert grid is not None
    for rows, circles, segments, lower in grid.groups(poses, reach, factor):
        yield rows, obstacles.subset(circles, segments), lower


def _wrap(a: FloatArray) -> FloatArray:
    """Angles into [0, 2 pi)."""
    out: FloatArray = np.mod(a, TWO_PI)
    return out


def _expand(first: IntArray, count: IntArray) -> tuple[IntArray, IntArray]:
    """(item, k) pairs for ``k`` in ``first[i] .. first[i] + count[i] - 1`` of every item ``i``."""
    total = int(count.sum())
    item = np.repeat(np.arange(count.size), count)
    offset = np.arange(total) - np.repeat(np.cumsum(count) - count, count)
    return item, first[item] + offset


def _beam_spans(lo: FloatArray, hi: FloatArray, fan: _Fan) -> tuple[IntArray, IntArray, IntArray]:
    """The beams whose bearings lie in ``[lo, hi]`` (radians, robot frame, hi - lo < 2 pi):
    (interval index, first beam, beam count), for up to three 2 pi shifts of each interval."""
    rows, firsts, counts = [], [], []
    angle_min, increment, n_beams, _, full = fan
    base = _wrap(lo - angle_min)  # lo as an offset from beam 0, in [0, 2 pi)
    width = hi - lo
    for shift in (0.0, -TWO_PI) if not full else (0.0, -TWO_PI, TWO_PI):
        a = base + shift
        k0 = np.ceil(a / increment - 1e-9).astype(np.intp)
        k1 = np.floor((a + width) / increment + 1e-9).astype(np.intp)
        k0 = np.maximum(k0, 0)
        k1 = np.minimum(k1, n_beams - 1)
        ok = k1 >= k0
        idx = np.flatnonzero(ok)
        rows.append(idx)
        firsts.append(k0[idx])
        counts.append((k1 - k0 + 1)[idx])
    return np.concatenate(rows), np.concatenate(firsts), np.concatenate(counts)


def cast_rays(
    obstacles: Obstacles,
    poses: FloatArray,
    angle_min: float,
    increment: float,
    n_beams: int,
    max_range: float,
    *,
    incidence: bool = False,
) -> tuple[FloatArray, FloatArray | None]:
    """Exact range of every beam of a regular fan from every pose.

    Args:
        poses: (R, 3) sensor poses ``x, y, yaw`` in the world frame.
        angle_min, increment, n_beams: the fan, in the sensor frame (radians; increment > 0).
        max_range: rays that hit nothing closer get ``inf`` ("no return").

    Returns:
        ``(ranges, cos_incidence)``, both (R, B): the distance to the first obstacle along each
        beam (``inf`` for none within ``max_range``; 0 when the sensor is inside an obstacle)
        and, with ``incidence`` (else None), the cosine of the angle between the beam and the
        surface normal there (1 for none).

    Only the obstacles within ``max_range`` of a pose are intersected when the world has many
    (:mod:`pcavoid.sim.index`): the others can only be hit beyond it, which reads ``inf``.
    Without ``incidence`` they are intersected nearest first, in the distance ``STAGES``, until
    every beam has hit something nearer than all that is left: the same minimum per beam.
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    fan = _Fan.of(angle_min, increment, n_beams)
    if obstacles.index() is None:
        return _cast_all(obstacles, poses, fan, max_range, incidence)
    ranges = np.empty((poses.shape[0], n_beams))
    cosine = np.empty_like(ranges) if incidence else None
    reach = np.full(poses.shape[0], max_range)
    for rows, near, lower in _near(obstacles, poses, reach, 1):
        if incidence:  # the surface seen decides ties between equal ranges: all at once
            ranges[rows], cosine[rows] = _cast_all(near, poses[rows], fan, max_range, True)  # type: ignore[index]
            continue
        out = np.full((rows.size, n_beams), np.inf)
        live = np.arange(rows.size)
        done = -math.inf
        for bound in (*(b for b in STAGES if b < max_range), math.inf):
            pick = (lower >= done) & (lower < bound)
            m = near.radii.size
            stage = near.subset(np.flatnonzero(pick[:m]), np.flatnonzero(pick[m:]))
            if len(stage):
                # the obstacles of this stage are at least ``done`` away: a beam that hit nearer
                # is final, and only the others are intersected with them
                want = None if done == -math.inf else ~(out[live] < done - QUERY_SLACK)
                r, _ = _cast_all(stage, poses[rows[live]], fan, max_range, False, want)
                out[live] = np.minimum(out[live], r)
            # the obstacles left are at least ``bound`` away: a robot whose every beam hit nearer is done
            live = live[~(out[live] < bound - QUERY_SLACK).all(axis=1)]
            if live.size == 0:
                break
            done = bound
        ranges[rows] = out
    return ranges, cosine


def _cast_all(
    obstacles: Obstacles,
    poses: FloatArray,
    fan: _Fan,
    max_range: float,
    incidence: bool,
    want: BoolArray | None = None,
) -> tuple[FloatArray, FloatArray | None]:
    """:func:`cast_rays` against every obstacle given; with ``want`` (R, B), only the beams
    marked are intersected (the others read ``inf``, or 0 inside a circle)."""
    n_robots, n_beams = poses.shape[0], fan.n_beams
    ranges = np.full(n_robots * n_beams, np.inf)
    cosine = np.ones(n_robots * n_beams) if incidence else None
    flat_want = None if want is None else want.ravel()
    if obstacles.radii.size:
        _cast_circles(obstacles, poses, fan, ranges, cosine, flat_want)
    if obstacles.segments.shape[0]:
        _cast_segments(obstacles, poses, fan, ranges, cosine, flat_want)
    beyond = ranges > max_range
    ranges[beyond] = np.inf
    if cosine is not None:
        cosine[beyond] = 1.0  # no return: no surface
    return ranges.reshape(n_robots, n_beams), None if cosine is None else cosine.reshape(n_robots, n_beams)


def _keep_nearest(ranges: FloatArray, flat: IntArray, t: FloatArray) -> BoolArray:
    """Lower ``ranges[flat]`` to ``t`` where nearer; True for the hits that are now the nearest."""
    if flat.size == 0:
        return np.zeros(0, dtype=bool)
    np.minimum.at(ranges, flat, t)
    won: BoolArray = ranges[flat] == t
    return won


def _cast_circles(
    obstacles: Obstacles,
    poses: FloatArray,
    fan: _Fan,
    ranges: FloatArray,
    cosine: FloatArray | None,
    want: BoolArray | None = None,
) -> None:
    """Lower the flat ``ranges`` (R * B) to the circles' hits (and set their ``cosine``)."""
    n_beams, beam = fan.n_beams, fan.beam
    centers, radii = obstacles.centers, obstacles.radii
    m = centers.shape[0]
    rel = centers[None, :, :] - poses[:, None, :2]  # (R, M, 2)
    c, s = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
    lx = c * rel[..., 0] + s * rel[..., 1]  # the centres in each sensor's frame: beams need no trig
    ly = -s * rel[..., 0] + c * rel[..., 1]
    d2 = lx * lx + ly * ly
    dist = np.sqrt(d2)
    inside = dist <= radii[None, :]
    if inside.any():  # a sensor inside an obstacle reads 0 everywhere
        robots = np.flatnonzero(inside.any(axis=1))
        for r in robots:
            ranges[r * n_beams : (r + 1) * n_beams] = 0.0
    bearing = np.arctan2(ly, lx)
    half = np.arcsin(np.clip(radii[None, :] / np.maximum(dist, 1e-300), 0.0, 1.0))
    flat_pairs = np.flatnonzero(~inside.ravel())
    lo = (bearing - half).ravel()[flat_pairs]
    hi = (bearing + half).ravel()[flat_pairs]
    rows, first, count = _beam_spans(lo, hi, fan)
    item, k = _expand(first, count)
    pair = flat_pairs[rows[item]]  # index into (R * M)
    if want is not None:  # pairs on beams already final are not intersected
        keep = want[(pair // m) * n_beams + k]
        pair, k = pair[keep], k[keep]
    dx, dy = np.cos(beam)[k], np.sin(beam)[k]
    cx, cy = lx.ravel()[pair], ly.ravel()[pair]
    b = dx * cx + dy * cy
    disc = b * b - (d2 - radii[None, :] ** 2).ravel()[pair]
    hit = (disc >= 0) & (b > 0)
    t = b[hit] - np.sqrt(disc[hit])
    flat = (pair[hit] // m) * n_beams + k[hit]
    won = _keep_nearest(ranges, flat, t)
    if cosine is not None:  # the surface normal at the hit is (hit point - centre) / r
        w = np.flatnonzero(hit)[won]
        r_w = radii[pair[w] % m]
        nx = (t[won] * dx[w] - cx[w]) / r_w
        ny = (t[won] * dy[w] - cy[w]) / r_w
        cosine[flat[won]] = np.abs(nx * dx[w] + ny * dy[w])


def _cast_segments(
    obstacles: Obstacles,
    poses: FloatArray,
    fan: _Fan,
    ranges: FloatArray,
    cosine: FloatArray | None,
    want: BoolArray | None = None,
) -> None:
    """Lower the flat ``ranges`` (R * B) to the segments' hits (and set their ``cosine``); with
    the flat ``want``, only those of the beams marked."""
    n_beams, beam = fan.n_beams, fan.beam
    seg = obstacles.segments
    p1 = seg[None, :, 0, :] - poses[:, None, :2]  # (R, S, 2)
    p2 = seg[None, :, 1, :] - poses[:, None, :2]
    a1 = np.arctan2(p1[..., 1], p1[..., 0]) - poses[:, 2:3]
    a2 = np.arctan2(p2[..., 1], p2[..., 0]) - poses[:, 2:3]
    d = np.mod(a2 - a1 + math.pi, TWO_PI) - math.pi  # the signed arc from a1 to a2 (< pi)
    lo = np.where(d >= 0, a1, a1 + d).ravel()
    hi = lo + np.abs(d).ravel()
    rows, first, count = _beam_spans(lo, hi, fan)
    item, k = _expand(first, count)
    pair = rows[item]
    robot, s = np.divmod(pair, seg.shape[0])
    if want is not None:  # pairs on beams already final are not intersected
        keep = want[robot * n_beams + k]
        robot, s, k = robot[keep], s[keep], k[keep]
    phi = beam[k] + poses[robot, 2]
    dx, dy = np.cos(phi), np.sin(phi)
    q1 = p1[robot, s]
    e = p2[robot, s] - q1
    denom = dx * e[:, 1] - dy * e[:, 0]  # cross(d, e)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (q1[:, 0] * e[:, 1] - q1[:, 1] * e[:, 0]) / denom  # cross(q1, e) / cross(d, e)
        u = (q1[:, 0] * dy - q1[:, 1] * dx) / denom  # cross(q1, d) / cross(d, e)
    hit = np.isfinite(t) & (t >= 0) & (u >= -1e-12) & (u <= 1 + 1e-12)
    flat = robot[hit] * n_beams + k[hit]
    won = _keep_nearest(ranges, flat, t[hit])
    if cosine is not None:
        w = np.flatnonzero(hit)[won]
        length = np.hypot(e[w, 0], e[w, 1])
        cosine[flat[won]] = np.abs(denom[w]) / np.maximum(length, 1e-300)  # |cos(d, normal)|


def cone_readings(
    obstacles: Obstacles,
    poses: FloatArray,
    axes: FloatArray,
    half_width: float,
    max_range: float,
) -> tuple[FloatArray, FloatArray]:
    """The nearest return inside each cone of a sonar ring, from every pose (exact).

    Args:
        poses: (R, 3) robot poses; the sensors sit at the robot's centre.
        axes: (S,) each sensor's axis in the robot frame, radians.
        half_width: half the cone's opening, radians.

    Returns:
        ``(ranges, cos_incidence)`` (R, S): the distance to the nearest obstacle point inside
        the cone (``inf`` beyond ``max_range``) and the cosine of the angle between the line of
        sight to that point and the surface normal there (1 where the echo comes straight back,
        and where there is none).
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    axes = np.asarray(axes, dtype=np.float64)
    if obstacles.index() is None:
        return cone_all(obstacles, poses, axes, half_width, max_range)
    best = np.empty((poses.shape[0], axes.size))
    best_cos = np.empty_like(best)
    reach = np.full(poses.shape[0], max_range)
    for rows, near, lower in _near(obstacles, poses, reach, 8 * max(axes.size, 1)):
        live = np.arange(rows.size)
        for bound in (*(b for b in STAGES if b < max_range), math.inf):
            # all that is nearer than the bound, at once: ties are broken as among all obstacles
            pick = lower < bound
            m = near.radii.size
            stage = near.subset(np.flatnonzero(pick[:m]), np.flatnonzero(pick[m:]))
            value, cos = cone_all(stage, poses[rows[live]], axes, half_width, max_range)
            best[rows[live]], best_cos[rows[live]] = value, cos
            live = live[~(value < bound - QUERY_SLACK).all(axis=1)]
            if live.size == 0:
                break
    return best, best_cos


def touches(obstacles: Obstacles, poses: FloatArray, footprint: Footprint) -> BoolArray:
    """Whether the footprint at each pose (P, 3) touches (or overlaps) an obstacle: exact."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    hit, _ = first_contact(obstacles, poses, poses[:, None, :], footprint)
    out: BoolArray = hit >= 0
    return out


def first_contact(
    obstacles: Obstacles, start: FloatArray, along: FloatArray, footprint: Footprint
) -> tuple[NDArray[np.intp], FloatArray]:
    """The first of the poses ``along`` (A, K, 3) of each robot at which its footprint touches
    an obstacle (-1: none), and where (A, 2; NaN for none).

    Only obstacles within reach of ``start`` (A, 3) over the motion are tested (exactly).
    """
    if obstacles.index() is None:
        return _first_contact_all(obstacles, start, along, footprint)
    first = np.empty(along.shape[0], dtype=np.intp)
    where = np.empty((along.shape[0], 2))
    moved = np.hypot(*(along[..., :2] - start[:, None, :2]).transpose(2, 0, 1)).max(axis=1)
    reach = footprint.bounding_radius + moved + 1e-9
    for rows, near, _lower in _near(obstacles, start, reach, along.shape[1]):
        first[rows], where[rows] = _first_contact_all(near, start[rows], along[rows], footprint)
    return first, where


def _first_contact_all(
    obstacles: Obstacles, start: FloatArray, along: FloatArray, footprint: Footprint
) -> tuple[NDArray[np.intp], FloatArray]:
    """:func:`first_contact` against every obstacle given."""
    n, k = along.shape[0], along.shape[1]
    contact = np.zeros((n, k), dtype=bool)
    points = np.full((n, k, 2), np.nan)
    moved = np.hypot(*(along[..., :2] - start[:, None, :2]).transpose(2, 0, 1)).max(axis=1)
    reach = footprint.bounding_radius + moved + 1e-9  # (A,)
    groups: list[tuple[NDArray[np.intp], NDArray[np.intp], str]] = []
    if obstacles.radii.size:
        rel = obstacles.centers[None, :, :] - start[:, None, :2]
        near = np.hypot(rel[..., 0], rel[..., 1]) <= reach[:, None] + obstacles.radii[None, :]
        robot, item = np.nonzero(near)
        groups.append((robot, item, "circle"))
    if obstacles.segments.shape[0]:
        a, e = (
            obstacles.segments[None, :, 0, :],
            obstacles.segments[None, :, 1, :] - obstacles.segments[None, :, 0, :],
        )
        u = np.clip(((start[:, None, :2] - a) * e).sum(-1) / np.maximum((e**2).sum(-1), 1e-300), 0.0, 1.0)
        q = a + u[..., None] * e - start[:, None, :2]
        near = np.hypot(q[..., 0], q[..., 1]) <= reach[:, None]
        robot, item = np.nonzero(near)
        groups.append((robot, item, "segment"))
    for robot, item, kind in groups:
        if robot.size == 0:
            continue
        pose = along[robot].reshape(-1, 3)  # (pairs * K, 3)
        rep = np.repeat(item, k)
        if kind == "circle":
            hit, point = circle_contact(obstacles.centers[rep], obstacles.radii[rep], pose, footprint)
        else:
            seg = obstacles.segments[rep]
            hit, point = segment_contact(seg[:, 0], seg[:, 1], pose, footprint)
        hit = hit.reshape(-1, k)
        point = point.reshape(-1, k, 2)
        np.logical_or.at(contact, robot, hit)
        pr, pk = np.nonzero(hit)
        points[robot[pr], pk] = point[pr, pk]
    any_hit = contact.any(axis=1)
    first = np.where(any_hit, contact.argmax(axis=1), -1).astype(np.intp)
    where = np.full((n, 2), np.nan)
    rows = np.flatnonzero(any_hit)
    where[rows] = points[rows, first[rows]]
    return first, where
