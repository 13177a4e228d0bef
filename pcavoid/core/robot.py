"""The robot of the closed loop, in the pure core (ALGORITHM.md section 7): its outline, its
limits, the controller that follows the avoider's heading, its motion, and the exact contact
test of its footprint with circles (a point is a circle of radius 0) and segments.

The simulator (:mod:`pcavoid.sim`) drives it through worlds; the sweep's rollout metrics
(:mod:`pcavoid.core.rollout`) drive it in the frozen scan of a recorded frame: one copy serves
both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pcavoid.errors import ConfigError

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class Footprint:
    """The robot's outline about its centre: a rectangle (``length`` along x, ``width`` along
    y, centred) or, with ``radius``, a circle."""

    length: float = 0.42
    width: float = 0.33
    radius: float | None = None

    def __post_init__(self) -> None:
        sizes = [self.radius] if self.radius is not None else [self.length, self.width]
        if not all(math.isfinite(s) and s > 0 for s in sizes):
            raise ValueError(f"footprint sizes must be positive, got {sizes}")

    @property
    def bounding_radius(self) -> float:
        if self.radius is not None:
            return self.radius
        return math.hypot(self.length / 2, self.width / 2)

    @property
    def half_width(self) -> float:
        return self.radius if self.radius is not None else self.width / 2

    @classmethod
    def parse(cls, value: object, what: str = "--footprint") -> Footprint:
        """The outline as the user writes it (:func:`outline_sizes`)."""
        return cls(**outline_sizes(value, what))


def outline_sizes(value: object, what: str) -> dict[str, float]:
    """An outline as the user writes it, as ``length``/``width`` or ``radius`` keywords (of
    :class:`Footprint` and of :class:`pcavoid.core.fused.Body`): ``"LENGTHxWIDTH"`` or a radius
    (text or a number), or a mapping ``{length, width}`` or ``{radius}``, in metres. A bad one
    is a :class:`ConfigError` naming ``what`` (the option or the key)."""
    forms = "LENGTHxWIDTH or a radius, in metres"
    if isinstance(value, dict):
        keys = set(map(str, value))
        if keys not in ({"length", "width"}, {"radius"}):
            raise ConfigError(f"{what}: expected {{length: L, width: W}} or {{radius: R}} in metres")
        return {str(k): _size(v, f"{what}.{k}") for k, v in value.items()}
    if isinstance(value, str):
        parts = value.strip().lower().split("x")
        names = ("length", "width") if len(parts) == 2 else ("radius",)
        try:
            sizes = dict(zip(names, map(float, parts), strict=True))
        except ValueError:
            sizes = {}
        if not sizes or not all(math.isfinite(v) and v > 0 for v in sizes.values()):
            raise ConfigError(f"{what} {_brief(value)}: expected {forms} (positive numbers)")
        return sizes
    return {"radius": _size(value, what)}


def _size(value: object, what: str) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not (math.isfinite(value) and value > 0)
    ):
        raise ConfigError(f"{what}: expected a positive number of metres, got {_brief(value)}")
    return float(value)


def _brief(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


@dataclass(frozen=True)
class Robot:
    """Limits and outline: BARN's Jackal by default (0.42 m x 0.33 m, 2 m/s, pi rad/s)."""

    footprint: Footprint = field(default_factory=Footprint)
    v_max: float = 2.0
    w_max: float = math.pi
    a_max: float = 2.0  # m/s^2
    alpha_max: float = 4.0  # rad/s^2

    def __post_init__(self) -> None:
        for name, top in (("v_max", 50.0), ("w_max", 50.0), ("a_max", 1e4), ("alpha_max", 1e4)):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 < value <= top):
                raise ConfigError(f"robot {name} must be positive and at most {top:g}, got {value}")


@dataclass(frozen=True)
class Controller:
    """From the chosen heading ``h`` and its sector range ``R_h`` to velocities.

    ``w = clip(k_w h, +-w_max)``; ``v = v_max clip((R_h - d_stop) / d_slow, 0, 1) max(0, cos h)``;
    a blocked frame stops and turns in place at ``w_max`` towards the side with more clearance.
    """

    k_w: float = 2.0
    d_stop: float = 0.3
    d_slow: float = 2.0
    period: float = 0.1

    def __post_init__(self) -> None:
        values = (self.k_w, self.d_stop, self.d_slow, self.period)
        if not all(math.isfinite(v) for v in values) or not (
            self.k_w > 0 and self.d_stop >= 0 and self.d_slow > 0 and self.period > 0
        ):
            raise ConfigError(
                "controller: k_w, d_slow and the period must be positive and d_stop >= 0,"
                f" got {self.k_w}, {self.d_slow}, {self.period}, {self.d_stop}"
            )

    def command(
        self,
        robot: Robot,
        heading: FloatArray,
        r_chosen: FloatArray,
        blocked: BoolArray,
        turn_left: BoolArray,
    ) -> tuple[FloatArray, FloatArray]:
        """Commanded ``(v, w)`` per run (R,)."""
        h = np.where(blocked | np.isnan(heading), 0.0, heading)
        w = np.clip(self.k_w * h, -robot.w_max, robot.w_max)
        speed = np.clip((np.where(np.isnan(r_chosen), 0.0, r_chosen) - self.d_stop) / self.d_slow, 0.0, 1.0)
        v = robot.v_max * speed * np.maximum(0.0, np.cos(h))
        v = np.where(blocked, 0.0, v)
        w = np.where(blocked, np.where(turn_left, robot.w_max, -robot.w_max), w)
        return v, w


def limit(
    robot: Robot, v: FloatArray, w: FloatArray, v_cmd: FloatArray, w_cmd: FloatArray, dt: float
) -> tuple[FloatArray, FloatArray]:
    """The velocities after one period towards the command, within the acceleration limits."""
    dv = np.clip(v_cmd - v, -robot.a_max * dt, robot.a_max * dt)
    dw = np.clip(w_cmd - w, -robot.alpha_max * dt, robot.alpha_max * dt)
    return (
        np.clip(v + dv, -robot.v_max, robot.v_max),
        np.clip(w + dw, -robot.w_max, robot.w_max),
    )


def arc(poses: FloatArray, v: FloatArray, w: FloatArray, t: FloatArray | float) -> FloatArray:
    """Poses (..., 3) after driving at constant ``v``, ``w`` for ``t`` seconds (exact arcs)."""
    x, y, th = poses[..., 0], poses[..., 1], poses[..., 2]
    dth = w * t
    small = np.abs(dth) < 1e-9
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.where(small, t, np.sin(dth) / np.where(small, 1.0, w))
        m = np.where(small, 0.5 * w * t * t, (1.0 - np.cos(dth)) / np.where(small, 1.0, w))
    dx = v * (k * np.cos(th) - m * np.sin(th))
    dy = v * (k * np.sin(th) + m * np.cos(th))
    out: FloatArray = np.stack([x + dx, y + dy, th + dth], axis=-1)
    return out


def substeps(robot: Robot, dt: float, resolution: float) -> int:
    """Collision checks per period, so that no point of the footprint moves more than
    ``resolution`` metres between two of them at the robot's top speeds (at least 1). The same
    for every run, whatever it is doing: a run's checks do not depend on the others."""
    reach = (robot.v_max + robot.w_max * robot.footprint.bounding_radius) * dt
    return max(1, math.ceil(reach / resolution - 1e-9))


def circle_contact(
    centers: FloatArray, radii: FloatArray, poses: FloatArray, footprint: Footprint
) -> tuple[BoolArray, FloatArray]:
    """Contact of the footprint at ``poses`` (N, 3) with circles (N, 2), (N,), pair by pair,
    and the footprint's point nearest each circle (world frame)."""
    rel = centers - poses[:, :2]
    if footprint.radius is not None:
        dist = np.hypot(rel[:, 0], rel[:, 1])
        scale = np.where(dist > 0, footprint.radius / np.maximum(dist, 1e-300), 0.0)
        return dist - radii <= footprint.radius, poses[:, :2] + rel * scale[:, None]
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    lx = c * rel[:, 0] + s * rel[:, 1]  # the centre in the robot frame
    ly = -s * rel[:, 0] + c * rel[:, 1]
    qx = np.clip(lx, -footprint.length / 2, footprint.length / 2)
    qy = np.clip(ly, -footprint.width / 2, footprint.width / 2)
    point = poses[:, :2] + np.column_stack([c * qx - s * qy, s * qx + c * qy])
    return np.hypot(lx - qx, ly - qy) <= radii, point


def segment_contact(
    a: FloatArray, b: FloatArray, poses: FloatArray, footprint: Footprint
) -> tuple[BoolArray, FloatArray]:
    """Contact of the footprint at ``poses`` (N, 3) with segments ``a`` -> ``b`` (N, 2), pair
    by pair, and a point of the segment inside the footprint (world frame)."""
    e = b - a
    if footprint.radius is not None:
        u = np.clip(((poses[:, :2] - a) * e).sum(-1) / np.maximum((e**2).sum(-1), 1e-300), 0.0, 1.0)
        q = a + u[:, None] * e
        return np.hypot(*(q - poses[:, :2]).T) <= footprint.radius, q
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    ra, rb = a - poses[:, :2], b - poses[:, :2]
    ax, ay = c * ra[:, 0] + s * ra[:, 1], -s * ra[:, 0] + c * ra[:, 1]
    bx, by = c * rb[:, 0] + s * rb[:, 1], -s * rb[:, 0] + c * rb[:, 1]
    hx, hy = footprint.length / 2, footprint.width / 2
    # Liang-Barsky clipping of the segment against the rectangle: it touches when a part is left
    t0, t1 = np.zeros_like(ax), np.ones_like(ax)
    dx, dy = bx - ax, by - ay
    for p, q in ((-dx, ax + hx), (dx, hx - ax), (-dy, ay + hy), (dy, hy - ay)):
        with np.errstate(divide="ignore", invalid="ignore"):
            r = q / p
        parallel = p == 0
        t0 = np.where(~parallel & (p < 0), np.maximum(t0, r), t0)
        t1 = np.where(~parallel & (p > 0), np.minimum(t1, r), t1)
        t1 = np.where(parallel & (q < 0), -1.0, t1)  # parallel and outside
    mid = np.clip((t0 + t1) / 2, 0.0, 1.0)
    return t0 <= t1, a + mid[:, None] * e
