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
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.robot import Footprint, circle_contact, segment_contact

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
BoolArray = NDArray[np.bool_]

TWO_PI = 2.0 * math.pi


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


def _beam_spans(
    lo: FloatArray, hi: FloatArray, angle_min: float, increment: float, n_beams: int, full: bool
) -> tuple[IntArray, IntArray, IntArray]:
    """The beams whose bearings lie in ``[lo, hi]`` (radians, robot frame, hi - lo < 2 pi):
    (interval index, first beam, beam count), for up to three 2 pi shifts of each interval."""
    rows, firsts, counts = [], [], []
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
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    n_robots = poses.shape[0]
    ranges = np.full(n_robots * n_beams, np.inf)
    cosine = np.ones(n_robots * n_beams) if incidence else None
    full = increment * n_beams >= TWO_PI - 1e-9
    beam: FloatArray = angle_min + increment * np.arange(n_beams, dtype=np.float64)
    if obstacles.radii.size:
        _cast_circles(obstacles, poses, angle_min, increment, n_beams, beam, full, ranges, cosine)
    if obstacles.segments.shape[0]:
        _cast_segments(obstacles, poses, angle_min, increment, n_beams, beam, full, ranges, cosine)
    ranges[ranges > max_range] = np.inf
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
    angle_min: float,
    increment: float,
    n_beams: int,
    beam: FloatArray,
    full: bool,
    ranges: FloatArray,
    cosine: FloatArray | None,
) -> None:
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
    rows, first, count = _beam_spans(lo, hi, angle_min, increment, n_beams, full)
    item, k = _expand(first, count)
    pair = flat_pairs[rows[item]]  # index into (R * M)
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
    angle_min: float,
    increment: float,
    n_beams: int,
    beam: FloatArray,
    full: bool,
    ranges: FloatArray,
    cosine: FloatArray | None,
) -> None:
    seg = obstacles.segments
    p1 = seg[None, :, 0, :] - poses[:, None, :2]  # (R, S, 2)
    p2 = seg[None, :, 1, :] - poses[:, None, :2]
    a1 = np.arctan2(p1[..., 1], p1[..., 0]) - poses[:, 2:3]
    a2 = np.arctan2(p2[..., 1], p2[..., 0]) - poses[:, 2:3]
    d = np.mod(a2 - a1 + math.pi, TWO_PI) - math.pi  # the signed arc from a1 to a2 (< pi)
    lo = np.where(d >= 0, a1, a1 + d).ravel()
    hi = lo + np.abs(d).ravel()
    rows, first, count = _beam_spans(lo, hi, angle_min, increment, n_beams, full)
    item, k = _expand(first, count)
    pair = rows[item]
    robot, s = np.divmod(pair, seg.shape[0])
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
        sight to that point and the surface normal there (1 where the echo comes straight back).
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    axes = np.asarray(axes, dtype=np.float64)
    n_robots, n_sensors = poses.shape[0], axes.size
    best = np.full((n_robots, n_sensors), np.inf)
    best_cos = np.ones((n_robots, n_sensors))
    if obstacles.radii.size:
        _cone_circles(obstacles, poses, axes, half_width, best, best_cos)
        rel = obstacles.centers[None, :, :] - poses[:, None, :2]
        inside = (np.hypot(rel[..., 0], rel[..., 1]) <= obstacles.radii[None, :]).any(axis=1)
        best[inside] = 0.0  # a sensor inside an obstacle reads 0 in every cone, as cast_rays does
    if obstacles.segments.shape[0]:
        _cone_segments(obstacles, poses, axes, half_width, best, best_cos)
    best[best > max_range] = np.inf
    return best, best_cos


def _in_cone(bearing: FloatArray, axes: FloatArray, half_width: float) -> BoolArray:
    off = np.mod(bearing - axes + math.pi, TWO_PI) - math.pi
    inside: BoolArray = np.abs(off) <= half_width
    return inside


def _cone_circles(
    obstacles: Obstacles,
    poses: FloatArray,
    axes: FloatArray,
    half_width: float,
    best: FloatArray,
    best_cos: FloatArray,
) -> None:
    rel = obstacles.centers[None, :, :] - poses[:, None, :2]  # (R, M, 2)
    dist = np.hypot(rel[..., 0], rel[..., 1])  # (R, M)
    r = obstacles.radii[None, :]
    bearing = (np.arctan2(rel[..., 1], rel[..., 0]) - poses[:, 2:3])[:, :, None]  # (R, M, 1)
    # the circle's nearest point lies towards its centre: it counts when that bearing is inside
    centre_in = _in_cone(bearing, axes[None, None, :], half_width)  # (R, M, S)
    near = np.maximum(dist - r, 0.0)[:, :, None]
    cand = np.where(centre_in, near, np.inf)
    cand_cos = np.ones_like(cand)
    # otherwise the nearest point of the disc inside the cone is on one of its two edges
    for side in (-1.0, 1.0):
        phi = axes[None, None, :] + side * half_width + poses[:, 2:3, None]  # world bearing
        dx, dy = np.cos(phi), np.sin(phi)
        cx, cy = rel[..., 0][:, :, None], rel[..., 1][:, :, None]
        b = dx * cx + dy * cy
        disc = b * b - (dist**2 - r**2)[:, :, None]
        with np.errstate(invalid="ignore"):
            t = b - np.sqrt(disc)
        ok = (disc >= 0) & (b > 0) & ~centre_in
        t = np.where(ok, np.maximum(t, 0.0), np.inf)
        with np.errstate(invalid="ignore", divide="ignore"):
            nx = (t * dx - cx) / r[:, :, None]
            ny = (t * dy - cy) / r[:, :, None]
            c = np.abs(nx * dx + ny * dy)
        better = t < cand
        cand = np.where(better, t, cand)
        cand_cos = np.where(better, c, cand_cos)
    arg = cand.argmin(axis=1)  # (R, S)
    value = np.take_along_axis(cand, arg[:, None, :], axis=1)[:, 0, :]
    cos_v = np.take_along_axis(cand_cos, arg[:, None, :], axis=1)[:, 0, :]
    better = value < best
    best[better] = value[better]
    best_cos[better] = cos_v[better]


def _cone_segments(
    obstacles: Obstacles,
    poses: FloatArray,
    axes: FloatArray,
    half_width: float,
    best: FloatArray,
    best_cos: FloatArray,
) -> None:
    seg = obstacles.segments
    p1 = (seg[None, :, 0, :] - poses[:, None, :2])[:, :, None, :]  # (R, S, 1, 2)
    p2 = (seg[None, :, 1, :] - poses[:, None, :2])[:, :, None, :]
    e = p2 - p1
    length2 = np.maximum((e**2).sum(-1), 1e-300)
    normal_len = np.sqrt(length2)
    heading = poses[:, 2][:, None, None]
    ax = axes[None, None, :]
    cands: list[tuple[FloatArray, FloatArray]] = []

    def point(q: FloatArray) -> None:
        dist = np.hypot(q[..., 0], q[..., 1])
        bearing = np.arctan2(q[..., 1], q[..., 0]) - heading
        inside = _in_cone(bearing, ax, half_width)
        with np.errstate(invalid="ignore", divide="ignore"):
            c = np.abs(q[..., 0] * e[..., 1] - q[..., 1] * e[..., 0]) / (dist * normal_len)
        cands.append((np.where(inside, dist, np.inf), np.where(np.isfinite(c), c, 1.0)))

    # the segment's point nearest the sensor, and its two ends
    u = np.clip(-(p1 * e).sum(-1) / length2, 0.0, 1.0)[..., None]
    point(p1 + u * e)
    point(p1)
    point(p2)
    # and where the cone's edges cross it
    for side in (-1.0, 1.0):
        phi = ax + side * half_width + heading
        dx, dy = np.cos(phi), np.sin(phi)
        denom = dx * e[..., 1] - dy * e[..., 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (p1[..., 0] * e[..., 1] - p1[..., 1] * e[..., 0]) / denom
            v = (p1[..., 0] * dy - p1[..., 1] * dx) / denom
        ok = np.isfinite(t) & (t >= 0) & (v >= 0) & (v <= 1)
        c = np.abs(denom) / normal_len
        cands.append((np.where(ok, t, np.inf), c))
    shape = (poses.shape[0], seg.shape[0], axes.size)
    values = np.stack([np.broadcast_to(c[0], shape) for c in cands])  # (C, R, N, S)
    coses = np.stack([np.broadcast_to(c[1], shape) for c in cands])
    flat_v = values.transpose(1, 3, 0, 2).reshape(poses.shape[0], axes.size, -1)
    flat_c = coses.transpose(1, 3, 0, 2).reshape(poses.shape[0], axes.size, -1)
    arg = flat_v.argmin(axis=-1)
    value = np.take_along_axis(flat_v, arg[..., None], axis=-1)[..., 0]
    cos_v = np.take_along_axis(flat_c, arg[..., None], axis=-1)[..., 0]
    better = value < best
    best[better] = value[better]
    best_cos[better] = cos_v[better]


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
