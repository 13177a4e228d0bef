"""``pcavoid map``: a 2D occupancy map and the robot's trajectory from a log, streamed.

The log's scans come through :func:`pcavoid.frames.pipeline.open_frames` (the window, mounts
from TF or ``--layout``, ``--fuse`` for every scanner), a batch at a time. Each scan's pose is
the base frame's, in the map frame, from the first source the log has (``--pose-source auto``;
:func:`pcavoid.io.poses.read_pose_track`): a recorded map with localisation (``map+tf``,
``amcl``), then TF or ``nav_msgs/Odometry`` (``tf``, ``odometry``), else lidar odometry by
scan registration (kiss-icp, :class:`pcavoid.mapping.registration.Odometry`), scan by scan.
Poses from odometry (the odom frame drifts) are refined against the map being built: the
motion the odometry measured since the last scan is kiss-icp's initial guess, and its
registered pose is kept (docs/decisions.md, "Mapping: where the poses come from").

The grid (:mod:`pcavoid.mapping.grid`) takes each batch's scans at once; a scan that
registration could not register (too few points) is kept out of it, and a scan outside the
pose track's time is skipped (counted). Memory stays flat as the log grows, but for the
trajectory (four numbers a scan) and the grid (5 bytes a cell, at most ``max_cells``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Final

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.fused import FusedBatch
from pcavoid.core.records import Batch, Mount, ScanBatch
from pcavoid.core.sectors import beam_angles
from pcavoid.errors import ConfigError, LogError, TopicError
from pcavoid.frames.pipeline import Frames, open_frames, refuse_damaged, resolve_window
from pcavoid.frames.spec import DEFAULT_SOURCE, Source
from pcavoid.io.names import normalize_frame_id
from pcavoid.mapping.beams import Beams, beams_from_ranges
from pcavoid.mapping.grid import (
    DEFAULT_MAX_CELLS,
    FREE,
    OCCUPIED,
    OccupancyGrid,
    empty_grid,
    integrate,
    occupancy_image,
)
from pcavoid.mapping.registration import (
    MAX_WEAK_SHARE,
    MIN_POINTS,
    MIN_REGISTERED_SHARE,
    WARN_WEAK_SHARE,
    Odometry,
    RegistrationQuality,
    corridor_error,
    unregistrable,
)

if TYPE_CHECKING:
    from pcavoid.io.poses import PoseTrack

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: ``--pose-source``: the first source the log has, or one of them by name.
POSE_SOURCES: Final = ("auto", "map", "tf", "odometry", "registration")
#: The farthest ``--max-range`` accepted (metres): beyond it a map cell count is the limit anyway.
MAX_RANGE_LIMIT: Final = 1000.0
#: Pose sources whose frame drifts (odometry): their poses are refined by scan-to-map registration.
DRIFTING: Final = frozenset({"tf", "odometry"})


@dataclass(frozen=True)
class MapSettings:
    """What ``pcavoid map`` is asked to do, checked before any work.

    ``resolution``: metres per cell (:data:`pcavoid.mapping.grid.MIN_RESOLUTION` to
    ``MAX_RESOLUTION``); ``pose_source``: one of :data:`POSE_SOURCES`; ``max_range``: readings
    beyond it are no return (free up to it), and registration uses points within it (default:
    each sensor's ``range_max``); ``refine``: refine odometry poses against the map (default:
    for the sources in :data:`DRIFTING`); ``max_cells``: the grid's bound.
    """

    resolution: float = 0.05
    pose_source: str = "auto"
    max_range: float | None = None
    refine: bool | None = None
    max_cells: int = DEFAULT_MAX_CELLS

    def __post_init__(self) -> None:
        empty_grid(self.resolution, max_cells=self.max_cells)  # raises ConfigError beyond the limits
        if self.pose_source not in POSE_SOURCES:
            raise ConfigError(
                f"--pose-source must be one of {', '.join(POSE_SOURCES)}; got {self.pose_source!r}"
            )
        r = self.max_range
        if r is not None and not (math.isfinite(r) and 0.0 < r <= MAX_RANGE_LIMIT):
            raise ConfigError(f"--max-range must be more than 0 and at most {MAX_RANGE_LIMIT:g} m; got {r}")


@dataclass(frozen=True)
class MapResult:
    """A built map and its trajectory (one row per scan mapped, the base's pose in the map frame).

    ``pose_source``: ``map+tf``, ``amcl``, ``tf``, ``odometry`` or ``registration``;
    ``frame``: the frame the poses are in (the log's, or the first scan's for registration);
    ``refined``: odometry poses were refined by registration; ``quality``: registration's
    figures (with ``registration`` or ``refined``); ``skipped``: scans with no pose (outside
    the pose track); ``unmapped``: scans kept out of the grid (not registered).
    """

    path: Path
    grid: OccupancyGrid
    time_ns: NDArray[np.int64]
    poses: FloatArray
    pose_source: str
    frame: str
    streams: list[str]
    refined: bool = False
    quality: RegistrationQuality | None = None
    skipped: int = 0
    unmapped: int = 0
    problems: dict[str, int] = field(default_factory=dict)
    notes: dict[str, int] = field(default_factory=dict)

    @property
    def path_length(self) -> float:
        """Metres driven: the sum of the steps between consecutive poses."""
        if len(self.poses) < 2:
            return 0.0
        return float(np.hypot(*np.diff(self.poses[:, :2], axis=0).T).sum())

    @property
    def duration_s(self) -> float:
        return float(self.time_ns[-1] - self.time_ns[0]) / 1e9 if len(self.time_ns) else 0.0

    @property
    def lost(self) -> bool:
        """The log lost data on the way (unreadable messages or chunks): exit 3."""
        return bool(self.problems)

    @property
    def untrusted(self) -> str:
        """Why the map's geometry is not to be trusted, or ``""``: registration alone, with at
        least :data:`WARN_WEAK_SHARE` of its scans weakly constrained (a corridor)."""
        q = self.quality
        if q is None or self.pose_source != "registration" or q.weak_share < WARN_WEAK_SHARE:
            return ""
        return (
            f"registration: {100 * q.weak_share:.0f} % of the scans weakly constrained (a featureless"
            " corridor); the map's length along it is not trustworthy"
        )

    def warnings(self) -> list[str]:
        """One line per kind of loss or oddity the readers met, and :attr:`untrusted`."""
        lines = [
            f"{self.path}: {n} {kind}" if n > 1 else f"{self.path}: {kind}"
            for kind, n in [*self.problems.items(), *self.notes.items()]
        ]
        return [*lines, f"{self.path}: {self.untrusted}"] if self.untrusted else lines


@dataclass
class _Scans:
    """A batch's beams as sensor groups: ``ends`` (F, B, 2) from the sensor's origin ``offset``
    (x, y in the base frame), in the base frame's orientation, with ``hit`` (F, B)."""

    offset: tuple[float, float]
    ends: FloatArray
    hit: BoolArray


def scan_times(batch: Batch) -> NDArray[np.int64]:
    """The time each scan's pose is for: its header stamp (as TF is looked up), or its log time
    where the stamp is 0."""
    stamp, logged = np.asarray(batch.stamp_ns), np.asarray(batch.time_ns)
    out: NDArray[np.int64] = np.where(stamp > 0, stamp, logged)
    return out


def _scan_groups(batch: Batch, mounts: dict[str, Mount], max_range: float | None) -> list[_Scans]:
    """The beams of a scan or fused batch, REP 117 as :mod:`pcavoid.mapping.beams` reads them."""
    if isinstance(batch, ScanBatch):
        reach = batch.range_max if max_range is None else min(batch.range_max, max_range)
        angles = beam_angles(batch.angle_min, batch.angle_increment, batch.ranges.shape[1], batch.yaw)
        beams = beams_from_ranges(
            batch.ranges, angles, max(reach, batch.range_min), range_min=batch.range_min
        )
        mount = mounts.get(normalize_frame_id(batch.frame_id), Mount())
        return [_Scans((mount.x, mount.y), np.asarray(beams.ends), np.asarray(beams.hit))]
    if isinstance(batch, FusedBatch):
        raw = batch.raw.astype(np.float64)
        rmin, rmax = batch.rmin.astype(np.float64), batch.rmax.astype(np.float64)
        if max_range is not None:
            rmax = np.minimum(rmax, max_range)
        with np.errstate(invalid="ignore"):
            hit = batch.present & (raw >= rmin) & (raw < rmax)
            free = batch.present & (raw >= rmax) & ~np.isnan(raw)
        length = np.where(hit, raw, np.where(free, rmax, np.nan))
        ends = np.stack([length * np.cos(batch.phi), length * np.sin(batch.phi)], axis=-1)
        known = hit | free
        origins = np.unique(np.column_stack([batch.ox[known], batch.oy[known]]), axis=0)
        groups = []
        for ox, oy in origins.tolist():
            mine = known & (batch.ox == ox) & (batch.oy == oy)
            groups.append(_Scans((ox, oy), np.where(mine[..., None], ends, np.nan), hit & mine))
        return groups
    raise TopicError(
        f"{batch.topic} is a ring of Range sensors: pcavoid map maps LaserScan and PointCloud2 topics"
        " (--fuse maps a ring with them)"
    )


def _base_points(groups: list[_Scans], frame: int) -> FloatArray:
    """One frame's returns as points in the base frame (N, 2): what registration aligns."""
    parts = [g.ends[frame][g.hit[frame]] + g.offset for g in groups]
    return np.concatenate(parts) if parts else np.zeros((0, 2))


def _compose(poses: FloatArray, offset: tuple[float, float]) -> FloatArray:
    """Poses of a point fixed at ``offset`` in the base frame, for base ``poses`` (n, 3)."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    x, y = offset
    return np.column_stack([poses[:, 0] + c * x - s * y, poses[:, 1] + s * x + c * y, poses[:, 2]])


def _delta(a: FloatArray, b: FloatArray) -> FloatArray:
    """The motion from pose ``a`` to pose ``b`` (x, y, yaw), in ``a``'s frame."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    dyaw = math.atan2(math.sin(b[2] - a[2]), math.cos(b[2] - a[2]))
    return np.array([c * dx + s * dy, -s * dx + c * dy, dyaw])


class _Poser:
    """The pose of each scan: from a recorded track (refined or not), or by registration."""

    def __init__(self, track: PoseTrack | None, settings: MapSettings, source_name: str) -> None:
        self.track = track
        self.settings = settings
        self.source = source_name
        self.refine = track is not None and (
            settings.refine if settings.refine is not None else source_name in DRIFTING
        )
        self.odometry: Odometry | None = None
        self.last_track: FloatArray | None = None
        self.min_range = 0.0
        self.max_range = 0.0

    def _odometry(self, batch: Batch, start: FloatArray | None) -> Odometry:
        if self.odometry is None:
            reach = self.settings.max_range or float(batch.max_range)
            if not (math.isfinite(reach) and reach > 0):
                raise LogError(
                    f"{batch.topic}: the scans have no usable range_max to register with (give --max-range)"
                )
            self.max_range = reach
            self.odometry = Odometry(
                max_range=reach,
                min_range=0.0,
                start=None if start is None else (float(start[0]), float(start[1]), float(start[2])),
            )
        return self.odometry

    def poses(self, batch: Batch, groups: list[_Scans]) -> tuple[FloatArray, BoolArray, BoolArray]:
        """Base poses (F, 3), whether each has one, whether it goes into the map."""
        n = len(batch)
        if self.track is None:  # registration alone
            odo = self._odometry(batch, None)
            out, ok = np.empty((n, 3)), np.zeros(n, np.bool_)
            for i in range(n):
                out[i], ok[i] = odo.add(_base_points(groups, i))
            return out, np.ones(n, np.bool_), ok
        recorded = self.track.at(scan_times(batch))
        has: BoolArray = np.asarray(np.isfinite(recorded).all(axis=1), dtype=np.bool_)
        if not self.refine:
            return recorded, has, has
        out = recorded.copy()
        for i in np.flatnonzero(has).tolist():
            if self.last_track is None:
                odo = self._odometry(batch, recorded[i])
                delta = None
            else:
                odo = self._odometry(batch, None)
                delta = _delta(self.last_track, recorded[i])
            self.last_track = recorded[i]
            out[i] = odo.add(_base_points(groups, i), np.zeros(3) if delta is None else delta)[0]
        return out, has, has


def build_map(
    path: str | Path,
    source: Source = DEFAULT_SOURCE,
    settings: MapSettings | None = None,
    *,
    on_batch: Callable[[int], None] | None = None,
) -> MapResult:
    """The occupancy map and trajectory of the log at ``path``, streamed batch by batch.

    ``on_batch(scans)`` is called after each batch (progress).

    Raises:
        LogError: the log cannot be read, has no scans in the window, has no poses of the
            ``--pose-source`` asked for, or cannot be registered (registration's message).
        TopicError, ConfigError: the topics or options do not make a map.
    """
    settings = settings or MapSettings()
    path = Path(path)
    grid = empty_grid(settings.resolution, max_cells=settings.max_cells)
    times: list[NDArray[np.int64]] = []
    poses: list[FloatArray] = []
    skipped = unmapped = 0
    with open_frames(path, source) as frames:
        track, name, frame = _pose_track(frames, source, settings)
        if track is None and len(frames.streams) > 1:
            raise TopicError(
                f"{path}: registration maps one scan topic at a time, or all of them fused:"
                " give --topic or --fuse"
            )
        poser = _Poser(track, settings, name)
        for batch in frames:
            try:
                groups = _scan_groups(batch, frames.mounts, settings.max_range)
            except TopicError as err:  # say which log
                raise TopicError(f"{path}: {err}") from None
            base, has, mapped = poser.poses(batch, groups)
            skipped += int(np.count_nonzero(~has))
            unmapped += int(np.count_nonzero(has & ~mapped))
            if mapped.any():
                for g in groups:
                    beams = Beams(g.ends[mapped], g.hit[mapped])
                    try:
                        grid = integrate(grid, beams, _compose(base[mapped], g.offset))
                    except ConfigError as err:  # the cell limit: say which log
                        raise ConfigError(f"{path}: {err}") from None
            times.append(scan_times(batch)[has])
            poses.append(base[has])
            if on_batch is not None:
                on_batch(len(batch))
        if source.strict:
            refuse_damaged(path, frames.problems.counts)
        problems, notes = dict(frames.problems.counts), dict(frames.problems.notes)
        streams = list(frames.streams)
        if not times or sum(len(t) for t in times) == 0:
            raise LogError(f"{path}: no scans to map{frames.empty_reason(source)}" + _no_pose_note(skipped))
    quality = None
    if poser.odometry is not None:
        odo = poser.odometry
        quality = odo.quality()
        if track is None and quality.registered_share < MIN_REGISTERED_SHARE:
            raise LogError(
                f"{path}: "
                + str(unregistrable(quality.registered, quality.scans, MIN_POINTS, 0.0, poser.max_range))
            )
        if track is None and quality.weak_share >= MAX_WEAK_SHARE:
            raise LogError(f"{path}: {corridor_error(quality.weak, quality.registered)}")
    return MapResult(
        path=path,
        grid=grid,
        time_ns=np.concatenate(times),
        poses=np.concatenate(poses),
        pose_source=name,
        frame=frame,
        streams=streams,
        refined=poser.refine,
        quality=quality,
        skipped=skipped,
        unmapped=unmapped,
        problems=problems,
        notes=notes,
    )


def _no_pose_note(skipped: int) -> str:
    return f" ({skipped} scans outside the pose track's time)" if skipped else ""


def _pose_track(frames: Frames, source: Source, settings: MapSettings) -> tuple[PoseTrack | None, str, str]:
    """The recorded pose track the settings ask for (``None``: register), its source's name and
    its frame."""
    if settings.pose_source == "registration":
        return None, "registration", "first scan"
    from pcavoid.io.poses import read_pose_track

    lo, hi = resolve_window(frames.reader, source.start, source.end)
    prefer = settings.pose_source
    track = read_pose_track(
        frames.reader, start_ns=lo, end_ns=hi, base_frame=source.base_frame, prefer=prefer
    )
    if track is None:
        if prefer != "auto":
            raise LogError(
                f"{frames.path}: the log has no {prefer} poses for {source.base_frame}"
                f" (--pose-source {prefer})"
            )
        return None, "registration", "first scan"
    return track, str(track.source), str(track.frame)


def render_map(result: MapResult) -> str:
    """The command's summary: pose source, scans, path, map size, registration's quality."""
    grid = result.grid
    rows, cols = grid.shape
    res = grid.resolution
    poses = result.pose_source
    if result.pose_source == "registration":
        poses += " (kiss-icp lidar odometry; the map frame is the first scan's)"
    else:
        poses += f" ({result.frame} -> base)" + (
            ", refined by scan-to-map registration" if result.refined else ""
        )
    n = len(result.poses)
    scans = f"{n} mapped on {', '.join(result.streams)}"
    if result.skipped:
        scans += f"; {result.skipped} without a pose (outside the pose track's time), skipped"
    if result.unmapped:
        scans += f"; {result.unmapped} not registered, kept out of the map"
    image = occupancy_image(grid)
    occupied = float(np.mean(image == OCCUPIED)) if image.size else 0.0
    free = float(np.mean(image == FREE)) if image.size else 0.0
    x0, y0 = grid.origin
    lines = [
        f"poses:   {poses}",
        f"scans:   {scans}",
        f"path:    {result.path_length:.2f} m in {result.duration_s:.1f} s",
        f"map:     {cols} x {rows} cells at {res:g} m ({cols * res:.2f} x {rows * res:.2f} m), origin"
        f" ({x0:.2f}, {y0:.2f}); {100 * occupied:.1f} % occupied, {100 * free:.1f} % free, the rest unknown",
    ]
    if result.quality is not None:
        lines.append(f"quality: {result.quality.summary()}")
    if result.untrusted:
        lines.append(f"trust:   {result.untrusted}")
    return "\n".join(lines)
