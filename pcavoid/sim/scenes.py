"""Deterministic scripted runs through fixed 2D scenes: the sample logs, test inputs, benchmarks.

Pure numpy. A scene is a set of wall segments and round obstacles; :func:`corridor_run` drives a
robot down a corridor and yields scans with range noise, dropouts and the isolated spurious
max-range readings of cheap sensors; :func:`sonar_ring_run` and :func:`amr_run` do the same for a
sonar ring and a two-scanner AMR; :func:`profile_scan` builds a scan from given sector ranges.

Why this sits beside the closed loop (:mod:`pcavoid.sim.loop`): the loop *steers* a robot by the
avoider's decisions through BARN worlds; these runs follow a *fixed script* (a weave down one
corridor, the same every time), so the sample logs and the tests that read them do not change
when the avoider does. Both cast rays the one way, :func:`pcavoid.sim.geometry.cast_rays`
(exact, sparse); the sample logs came out byte-identical when this module's own dense caster
was replaced by it. The faults here (spike bursts, specular cones, crosstalk) are the scripted
sensors' own, a different model from :mod:`pcavoid.sim.sensors`' noise, which the sample logs'
bytes depend on.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.records import Scan
from pcavoid.sim.geometry import cast_rays, cone_readings
from pcavoid.sim.obstacles import Obstacles

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Scene:
    """Walls as segments ``(S, 4)`` of ``x0, y0, x1, y1`` and circles ``(C, 3)`` of ``x, y, r``."""

    segments: FloatArray
    circles: FloatArray

    def obstacles(self) -> Obstacles:
        """The scene as :class:`~pcavoid.sim.obstacles.Obstacles`, for :mod:`pcavoid.sim.geometry`."""
        return Obstacles(self.circles[:, :2], self.circles[:, 2], self.segments.reshape(-1, 2, 2))


def corridor_scene(length: float = 40.0, half_width: float = 1.6) -> Scene:
    """A straight corridor along +x with crates against the walls and posts beside the path.

    The obstacles leave the band ``|y| < 0.8`` free, where :func:`corridor_run`'s robot weaves.
    """
    c = 0.9  # how far the crates reach from the centre line
    segments = np.array(
        [
            [-2.0, -half_width, length, -half_width],
            [-2.0, half_width, length, half_width],
            [length, -half_width, length, half_width],
            # a crate against the right wall, one against the left
            [4.0, -half_width, 4.0, -c],
            [4.0, -c, 5.5, -c],
            [5.5, -c, 5.5, -half_width],
            [8.0, half_width, 8.0, c],
            [8.0, c, 9.0, c],
            [9.0, c, 9.0, half_width],
        ]
    )
    circles = np.array([[6.5, 1.1, 0.2], [11.0, -1.1, 0.2], [14.0, 1.05, 0.15]])
    return Scene(segments, circles)


@dataclass(frozen=True)
class LidarModel:
    """A planar lidar: beams, limits and the faults of a cheap sensor.

    ``spike_rate`` is the chance per frame of one burst of ``spike_beams`` adjacent beams that
    read ``range_max`` although an obstacle is there (the paper's isolated erroneous maxima);
    ``dropout_rate`` the share of beams that read NaN; ``noise`` the range noise sd, metres.
    """

    beams: int = 360
    fov_deg: float = 270.0
    range_min: float = 0.05
    range_max: float = 12.0
    noise: float = 0.01
    spike_rate: float = 0.3
    spike_beams: int = 12
    dropout_rate: float = 0.002

    @property
    def angle_min(self) -> float:
        return -math.radians(self.fov_deg) / 2

    @property
    def angle_increment(self) -> float:
        return math.radians(self.fov_deg) / self.beams


def corridor_run(
    frames: int = 200,
    *,
    topic: str = "/scan",
    frame_id: str = "base_laser",
    lidar: LidarModel | None = None,
    rate_hz: float = 10.0,
    start_ns: int = 1_700_000_000_000_000_000,
    seed: int = 7,
    scene: Scene | None = None,
) -> Iterator[Scan]:
    """A robot weaving down the corridor at 0.5 m/s; scans in the robot frame (x ahead)."""
    lidar = lidar or LidarModel()
    obstacles = (scene or corridor_scene()).obstacles()
    rng = np.random.default_rng(seed)
    period = round(1e9 / rate_hz)
    for k in range(frames):
        t = k / rate_hz
        x = (0.5 * t) % 30.0
        y = 0.5 * math.sin(0.35 * t)
        yaw = 0.4 * math.cos(0.35 * t)
        r = cast_rays(
            obstacles,
            np.array([[x, y, yaw]]),
            lidar.angle_min,
            lidar.angle_increment,
            lidar.beams,
            lidar.range_max,
        )[0][0]
        r = r + rng.normal(0.0, lidar.noise, r.shape)
        r = np.where(np.isfinite(r), np.clip(r, lidar.range_min, lidar.range_max), r)
        if rng.random() < lidar.spike_rate:
            first = int(rng.integers(0, lidar.beams - lidar.spike_beams))
            r[first : first + lidar.spike_beams] = lidar.range_max
        r[rng.random(r.shape) < lidar.dropout_rate] = np.nan
        ranges = r.astype(np.float32)
        ranges.flags.writeable = False
        time_ns = start_ns + k * period
        yield Scan(
            topic=topic,
            time_ns=time_ns,
            stamp_ns=time_ns - 5_000_000,
            frame_id=frame_id,
            angle_min=float(np.float32(lidar.angle_min)),
            angle_increment=float(np.float32(lidar.angle_increment)),
            range_min=lidar.range_min,
            range_max=lidar.range_max,
            ranges=ranges,
        )


def profile_scan(
    sector_ranges: FloatArray,
    *,
    fov_deg: float = 180.0,
    beams_per_sector: int = 5,
    time_ns: int = 1_700_000_000_000_000_000,
    topic: str = "/scan",
    range_max: float = 12.0,
) -> Scan:
    """A scan whose sector ranges (min reduction, ``fov_deg`` view) are exactly ``sector_ranges``.

    Beams sit at the middles of equal sub-sectors, so no beam is near a sector boundary.
    """
    values = np.asarray(sector_ranges, dtype=np.float64)
    n = values.size * beams_per_sector
    inc = math.radians(fov_deg) / n
    ranges = np.repeat(values, beams_per_sector).astype(np.float32)
    ranges.flags.writeable = False
    return Scan(
        topic=topic,
        time_ns=time_ns,
        stamp_ns=time_ns,
        frame_id="laser",
        angle_min=-math.radians(fov_deg) / 2 + inc / 2,
        angle_increment=inc,
        range_min=0.05,
        range_max=range_max,
        ranges=ranges,
    )


def paper_profile(n: int = 36) -> FloatArray:
    """ALGORITHM.md section 5: 1 m everywhere, 10 m in sector 4, 8 m in sectors 22-26."""
    r = np.ones(n)
    r[4] = 10.0
    r[22:27] = 8.0
    return r


@dataclass(frozen=True)
class SonarRingModel:
    """A ring of cheap ultrasonic sensors and their faults.

    ``sensors`` sonars evenly around the robot at ``radius`` m, each with a cone of ``fov`` rad
    and ``0.02 .. max_range`` m. Each reading is the nearest return in its cone (sampled by
    ``rays`` rays) whose incidence is steeper than ``specular_deg``: a wall grazed at a
    shallower angle reflects the ping away (specular reflection), so a cone that sees only such
    walls reads ``max_range``. With chance ``crosstalk`` a reading is a neighbour's echo (a
    random shorter distance); readings are quantised to ``step`` m.
    """

    sensors: int = 16
    radius: float = 0.25
    fov: float = 0.5
    max_range: float = 3.0
    rays: int = 9
    specular_deg: float = 55.0
    crosstalk: float = 0.03
    step: float = 0.01

    def yaw(self, i: int) -> float:
        return 2 * math.pi * i / self.sensors


def sonar_ring_run(
    cycles: int = 60,
    *,
    ring: SonarRingModel | None = None,
    start_ns: int = 1_700_000_000_000_000_000,
    seed: int = 3,
    scene: Scene | None = None,
) -> Iterator[tuple[int, int, float]]:
    """``(time_ns, sensor, range)`` of a ring firing one sensor after another down the corridor."""
    ring = ring or SonarRingModel()
    obstacles = (scene or corridor_scene()).obstacles()
    rng = np.random.default_rng(seed)
    spread = ring.fov / (ring.rays - 1)  # the cone sampled by ``rays`` rays, edge to edge
    specular = math.radians(ring.specular_deg)
    period = 5_000_000  # 5 ms between sensors: 80 ms a cycle for 16
    for c in range(cycles):
        for i in range(ring.sensors):
            k = c * ring.sensors + i
            t = k * period * 1e-9
            x = 0.3 * t
            y = 0.5 * math.sin(0.35 * t)
            heading = 0.4 * math.cos(0.35 * t)
            a = heading + ring.yaw(i)
            sx, sy = x + ring.radius * math.cos(a), y + ring.radius * math.sin(a)
            dist, cos = cast_rays(
                obstacles,
                np.array([[sx, sy, a]]),
                -ring.fov / 2,
                spread,
                ring.rays,
                ring.max_range,
                incidence=True,
            )
            assert cos is not None
            incidence = np.arccos(np.clip(cos[0], 0.0, 1.0))
            seen = dist[0][np.isfinite(dist[0]) & (incidence <= specular)]
            value = float(seen.min()) if seen.size else ring.max_range
            if rng.random() < ring.crosstalk:
                value = float(rng.uniform(0.1, value))
            value = min(max(round(value / ring.step) * ring.step, 0.02), ring.max_range)
            yield start_ns + k * period, i, value


@dataclass(frozen=True)
class AmrSensor:
    """A sensor on the AMR: its name (frame id and topic stem), where it sits in ``base_link``
    and, for a scanner, its beams; a sonar has a cone instead."""

    name: str
    x: float
    y: float
    yaw_deg: float
    beams: int = 0  # 0: a sonar
    fov_deg: float = 270.0
    range_min: float = 0.05
    range_max: float = 12.0


def amr_sensors() -> tuple[AmrSensor, ...]:
    """Two scanners on opposite corners (front-left facing 45 deg, rear-right facing -135 deg),
    each seeing 270 deg, and eight sonars around the body every 45 deg (30 deg cones, 0.02-3 m)."""
    scanners = (
        AmrSensor("laser_front_left", 0.30, 0.20, 45.0, beams=541),
        AmrSensor("laser_rear_right", -0.30, -0.20, -135.0, beams=541),
    )
    sonars = tuple(
        AmrSensor(
            f"sonar_{i}",
            0.32 * math.cos(math.radians(45 * i)),
            0.24 * math.sin(math.radians(45 * i)),
            45.0 * i,
            fov_deg=30.0,
            range_min=0.02,
            range_max=3.0,
        )
        for i in range(8)
    )
    return scanners + sonars


@dataclass(frozen=True)
class AmrReading:
    """One sensor's reading at ``time_ns``: a scan's ranges, or a sonar's one range."""

    sensor: AmrSensor
    time_ns: int
    ranges: NDArray[np.float32]


def amr_run(
    seconds: float = 10.0, *, start_ns: int = 1_700_000_000_000_000_000, seed: int = 5
) -> Iterator[tuple[int, tuple[float, float, float], list[AmrReading]]]:
    """An AMR driving down :func:`corridor_scene` at 0.5 m/s: per 10 ms tick, its pose and the
    readings due then (scanners at 15 Hz, the sonars at 10 Hz one after another), with exact
    ray casting from each sensor's pose, 1 cm noise and the robot's own body in view (each
    scanner sees a strip of the chassis 0.08-0.14 m away)."""
    obstacles = corridor_scene().obstacles()
    rng = np.random.default_rng(seed)
    sensors = amr_sensors()
    scan_period, sonar_period = 1e9 / 15, 1e8 / 8  # each sonar every 0.1 s, fired in turn
    ticks = int(seconds * 100)
    for k in range(ticks):
        t = k * 10_000_000
        x = 0.5 * t / 1e9
        y = 0.3 * math.sin(0.4 * x)
        yaw = math.atan2(0.12 * math.cos(0.4 * x), 1.0)
        readings = []
        for i, s in enumerate(sensors):
            if s.beams:
                offset = int(i * scan_period / 2)
                due = (t - offset) % int(scan_period) < 10_000_000 and t >= offset
            else:
                j = i - 2
                due = (t - j * sonar_period) % 100_000_000 < 10_000_000 and t >= j * sonar_period
            if not due:
                continue
            c, sn = math.cos(yaw), math.sin(yaw)
            pose = np.array([[x + c * s.x - sn * s.y, y + sn * s.x + c * s.y, yaw + math.radians(s.yaw_deg)]])
            if s.beams:
                fov = math.radians(s.fov_deg)
                true, _ = cast_rays(obstacles, pose, -fov / 2, fov / (s.beams - 1), s.beams, s.range_max)
                r = true[0] + rng.normal(0.0, 0.01, s.beams)
                # the chassis: beams pointing back across the body hit it
                a = -fov / 2 + fov / (s.beams - 1) * np.arange(s.beams)
                body = np.abs(np.abs(a) - math.radians(125)) < math.radians(8)
                r = np.where(body, 0.08 + 0.06 * rng.random(s.beams), r)
            else:
                true, _ = cone_readings(
                    obstacles, pose, np.array([0.0]), math.radians(s.fov_deg) / 2, s.range_max
                )
                r = np.round(true[0] + rng.normal(0.0, 0.01, 1), 2)
            r = np.where(np.isfinite(r), np.maximum(r, 0.0), np.inf)
            readings.append(AmrReading(s, start_ns + t, r.astype(np.float32)))
        if readings:
            yield start_ns + t, (x, y, yaw), readings
