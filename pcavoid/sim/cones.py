"""The sonar cones of :func:`pcavoid.sim.geometry.cone_readings`: the exact nearest obstacle point
inside each cone, against every obstacle given (the caller picks the obstacles within range)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from pcavoid.sim.obstacles import Obstacles

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

TWO_PI = 2.0 * math.pi


def cone_all(
    obstacles: Obstacles,
    poses: FloatArray,
    axes: FloatArray,
    half_width: float,
    max_range: float,
) -> tuple[FloatArray, FloatArray]:
    """:func:`pcavoid.sim.geometry.cone_readings` against every obstacle given."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    axes = np.asarray(axes, dtype=np.float64)
    n_robots, n_sensors = poses.shape[0], axes.size
    best = np.full((n_robots, n_sensors), np.inf)
    best_cos = np.ones((n_robots, n_sensors))
    if obstacles.radii.size:
        _keep_nearer(best, best_cos, *_cone_circles(obstacles, poses, axes, half_width))
        rel = obstacles.centers[None, :, :] - poses[:, None, :2]
        inside = (np.hypot(rel[..., 0], rel[..., 1]) <= obstacles.radii[None, :]).any(axis=1)
        best[inside] = 0.0  # a sensor inside an obstacle reads 0 in every cone, as cast_rays does
        best_cos[inside] = 1.0  # and, as there, sees no surface at an angle
    if obstacles.segments.shape[0]:
        _keep_nearer(best, best_cos, *_cone_segments(obstacles, poses, axes, half_width))
    beyond = best > max_range
    best[beyond] = np.inf
    best_cos[beyond] = 1.0  # no echo: nothing to be seen at an angle
    return best, best_cos


def _keep_nearer(best: FloatArray, best_cos: FloatArray, value: FloatArray, cos: FloatArray) -> None:
    """Lower ``best`` (R, S) to ``value`` where nearer, and take the cosine of the nearer echo."""
    better = value < best
    best[better] = value[better]
    best_cos[better] = cos[better]


def _in_cone(bearing: FloatArray, axes: FloatArray, half_width: float) -> BoolArray:
    off = np.mod(bearing - axes + math.pi, TWO_PI) - math.pi
    inside: BoolArray = np.abs(off) <= half_width
    return inside


def _cone_circles(
    obstacles: Obstacles, poses: FloatArray, axes: FloatArray, half_width: float
) -> tuple[FloatArray, FloatArray]:
    """The nearest point of any circle inside each cone (R, S), and the cosine of its incidence."""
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
    return value, cos_v


def _cone_segments(
    obstacles: Obstacles, poses: FloatArray, axes: FloatArray, half_width: float
) -> tuple[FloatArray, FloatArray]:
    """The nearest point of any segment inside each cone (R, S), and the cosine of its incidence."""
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
    return value, cos_v
