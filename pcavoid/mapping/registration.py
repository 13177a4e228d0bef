"""Lidar odometry for logs without poses: each 2D scan registered to a local map of the scans
before it, with kiss-icp (point-to-point ICP against a voxel-hash map, a constant-velocity
initial guess and an adaptive correspondence threshold).

Why kiss-icp and these settings (docs/decisions.md, "Scan registration: kiss-icp over
small_gicp"): point-to-point needs no normals or covariances, so the z = 0 points of a planar
scan are not degenerate, as they are for small_gicp's plane and GICP factors; it was the most
accurate and the fastest on simulated BARN logs, and degraded least on sparse scans. Its
default voxel (max_range / 100) is too coarse for a 30 m lidar in a room, so the voxel is kept
within 5-10 cm; one thread (more were slower on a shared two-core machine); no deskew (a
LaserScan's points carry no times here, and the motion during one sweep is small). After
every scan the pose is made exactly planar again (z, roll and pitch dropped), since nothing
in z = 0 points holds them.

kiss-icp is imported inside :func:`register_scans`, so ``import pcavoid`` does not load it
(about 0.5 s, with pydantic).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pcavoid.errors import ConfigError, LogError

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: A scan with fewer points than this (within the range limits) is not registered.
MIN_POINTS: Final = 10
#: Registration refuses a log where fewer than this share of scans can be registered.
MIN_REGISTERED_SHARE: Final = 0.5
#: A scan whose normals constrain one direction less than this share of the other (see
#: :func:`constraint`) is counted as weakly constrained (a featureless corridor).
WEAK_CONSTRAINT: Final = 0.05
#: With registration alone (no recorded poses), a log where at least this share of the
#: registered scans is weakly constrained is refused (docs/decisions.md, "Mapping a featureless
#: corridor"), and from :data:`WARN_WEAK_SHARE` on its map is written with that warning.
MAX_WEAK_SHARE: Final = 0.5
WARN_WEAK_SHARE: Final = 0.1


def default_voxel(max_range: float) -> float:
    """The local map's voxel (m): kiss-icp's ``max_range / 100``, kept within 5-10 cm for 2D."""
    return float(np.clip(max_range / 100.0, 0.05, 0.10))


@dataclass(frozen=True)
class RegistrationQuality:
    """How far a registered trajectory can be trusted.

    ``registered``: scans registered, of ``scans`` (the others were predicted at constant
    velocity and should be kept out of the map). ``sigma_median``, ``sigma_max``: kiss-icp's
    adaptive correspondence threshold over the registered scans, metres (its running estimate
    of how far the motion model errs; the correspondences are cut at 3 sigma). kiss-icp does not
    return a correspondence residual; ``correction_median`` and ``correction_max`` stand for it:
    how far registration moved each scan from its constant-velocity guess (metres).
    ``weak``: registered scans whose geometry barely constrains one direction (fewer than
    :data:`WEAK_CONSTRAINT`): a corridor where the pose along the walls is a guess.
    ``step_max``: the largest translation between consecutive poses (metres).
    """

    scans: int
    registered: int
    sigma_median: float
    sigma_max: float
    correction_median: float
    correction_max: float
    weak: int
    step_max: float

    @property
    def registered_share(self) -> float:
        """Share of the scans registered."""
        return self.registered / self.scans if self.scans else 0.0

    @property
    def weak_share(self) -> float:
        """Share of the registered scans that were weakly constrained."""
        return self.weak / self.registered if self.registered else 0.0

    def summary(self) -> str:
        """One line for the caller's report."""
        return (
            f"{self.registered} of {self.scans} scans registered ({100 * self.registered_share:.1f} %),"
            f" {self.weak} weakly constrained; correction median {self.correction_median:.3f} m,"
            f" max {self.correction_max:.3f} m; kiss-icp sigma median {self.sigma_median:.3f} m;"
            f" largest step {self.step_max:.3f} m"
        )


@dataclass(frozen=True)
class Registration:
    """Poses by registration: ``poses`` (n, 3) x, y, yaw (m, rad, yaw in (-pi, pi]) of the base
    (of the sensor without a mount) in the frame of the first scan's sensor; ``ok`` (n,) False
    where a scan was too sparse and its pose is the constant-velocity prediction."""

    poses: FloatArray
    ok: BoolArray
    quality: RegistrationQuality

    def __post_init__(self) -> None:
        for name in ("poses", "ok"):
            getattr(self, name).setflags(write=False)


def constraint(points: ArrayLike) -> float:
    """How well a scan's surfaces fix a 2D translation: the smaller eigenvalue of the scatter of
    its surface normals over the larger (0: every surface parallel, as in a bare corridor; 1:
    normals in every direction). Normals are taken between consecutive points (the beam order)
    closer than 0.5 m. ``points``: (N, 2)."""
    return _constraint(points)[0]


def _constraint(points: ArrayLike) -> tuple[float, FloatArray]:
    """:func:`constraint` and the direction (a unit 2-vector in the points' frame) it is
    weakest in: along the walls of a corridor."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    t = np.diff(p, axis=0)
    length = np.hypot(t[:, 0], t[:, 1])
    keep = (length > 1e-9) & (length < 0.5)
    if keep.sum() < 2:
        return 0.0, np.zeros(2)
    n = np.column_stack([-t[keep, 1], t[keep, 0]]) / length[keep, None]
    (low, high), vectors = np.linalg.eigh(n.T @ n)
    return (float(low / high) if high > 0 else 0.0), vectors[:, 0]


def _flatten(pose: FloatArray) -> FloatArray:
    """The SE(2) part of a 4x4 pose, as a 4x4 (z, roll and pitch dropped)."""
    yaw = math.atan2(pose[1, 0], pose[0, 0])
    c, s = math.cos(yaw), math.sin(yaw)
    out = np.eye(4)
    out[:2, :2] = ((c, -s), (s, c))
    out[:2, 3] = pose[:2, 3]
    return out


def _odometry(max_range: float, min_range: float, voxel: float, per_voxel: int) -> Any:
    """A kiss-icp pipeline with pcavoid's settings (every field set here, so kiss-icp's
    environment variables and defaults do not decide)."""
    from kiss_icp.config.parser import KISSConfig  # type: ignore[import-untyped]
    from kiss_icp.kiss_icp import KissICP  # type: ignore[import-untyped]

    cfg = KISSConfig()
    cfg.data.max_range = float(max_range)
    cfg.data.min_range = float(min_range)
    cfg.data.deskew = False
    cfg.mapping.voxel_size = float(voxel)
    cfg.mapping.max_points_per_voxel = int(per_voxel)
    cfg.registration.max_num_threads = 1
    cfg.adaptive_threshold.fixed_threshold = None
    return KissICP(cfg)


def _in_range(scan: ArrayLike, max_range: float, min_range: float) -> FloatArray:
    p = np.asarray(scan, dtype=np.float64).reshape(-1, 2)
    p = p[np.isfinite(p).all(axis=1)]
    r = np.hypot(p[:, 0], p[:, 1])
    return p[(r >= min_range) & (r <= max_range)]


class Odometry:
    """kiss-icp lidar odometry a scan at a time (what :func:`register_scans` does for a list),
    so a long log streams through it in flat memory (a few floats per scan are kept for the
    quality figures).

    :meth:`add` registers one scan against the local map of the scans before it. Its initial
    guess is kiss-icp's constant-velocity prediction, or ``delta``, the motion since the last
    scan that another source measured (recorded wheel odometry): the registered pose is then
    that odometry refined against the map being built (scan to map). A scan with fewer than
    ``min_points`` points is not registered: its pose is the guess. ``start`` (x, y, yaw)
    places the first scan, so that the poses stay in another source's frame.
    """

    def __init__(
        self,
        *,
        max_range: float,
        min_range: float = 0.0,
        voxel_size: float | None = None,
        min_points: int = MIN_POINTS,
        max_points_per_voxel: int = 20,
        start: tuple[float, float, float] | None = None,
    ) -> None:
        if not (math.isfinite(max_range) and max_range > 0 and 0 <= min_range < max_range):
            raise ConfigError(f"need 0 <= min_range < max_range, finite; got {min_range} and {max_range}.")
        voxel = default_voxel(max_range) if voxel_size is None else float(voxel_size)
        if not (math.isfinite(voxel) and 0.005 <= voxel <= 1.0):
            raise ConfigError(f"the registration voxel must be 0.005-1 m; got {voxel_size}.")
        if min_points < 3 or max_points_per_voxel < 1:
            raise ConfigError("min_points must be at least 3 and max_points_per_voxel at least 1.")
        self.max_range, self.min_range, self.min_points = float(max_range), float(min_range), int(min_points)
        self._odo = _odometry(max_range, min_range, voxel, max_points_per_voxel)
        if start is not None:
            self._odo.last_pose = _matrix(start)
        self._sigma: list[float] = []
        self._correction: list[float] = []
        self.scans = 0
        self.registered = 0
        self.weak = 0
        self.step_max = 0.0

    def add(self, scan: ArrayLike, delta: ArrayLike | None = None) -> tuple[FloatArray, bool]:
        """The pose (x, y, yaw) of the scan ``scan`` (N, 2: points in the sensor frame, as
        :func:`register_scans` takes them), and whether it was registered. ``delta``: the
        motion (x, y, yaw) since the previous scan, in its frame, as the initial guess."""
        odo = self._odo
        if delta is not None:
            odo.last_delta = _matrix(np.asarray(delta, dtype=np.float64).reshape(3))
        p = _in_range(scan, self.max_range, self.min_range)
        before = odo.last_pose[:2, 3].copy()
        guess = odo.last_pose @ odo.last_delta
        ok = len(p) >= self.min_points
        if not ok:  # too little to register: the guess
            odo.last_delta = np.linalg.inv(odo.last_pose) @ guess
            odo.last_pose = guess
        else:
            self._sigma.append(float(odo.adaptive_threshold.get_threshold()))
            ratio, axis = _constraint(p)
            weak = ratio < WEAK_CONSTRAINT
            # a measured motion is kept along a weak axis, where registration only pulls back
            _register(odo, p, guess, axis if weak and delta is not None else None)
            self._correction.append(float(np.hypot(*(odo.last_pose[:2, 3] - guess[:2, 3]))))
            self.weak += weak
            self.registered += 1
        m = odo.last_pose
        if self.scans:
            self.step_max = max(self.step_max, float(np.hypot(*(m[:2, 3] - before))))
        self.scans += 1
        return np.array([m[0, 3], m[1, 3], math.atan2(m[1, 0], m[0, 0])]), ok

    def quality(self, step_max: float | None = None) -> RegistrationQuality:
        """The figures so far (``step_max`` replaces the largest step between the poses
        :meth:`add` returned, when the caller's poses are others: the base's, not the sensor's)."""
        sigma = np.array(self._sigma) if self._sigma else np.full(1, np.nan)
        correction = np.array(self._correction) if self._correction else np.full(1, np.nan)
        return RegistrationQuality(
            scans=self.scans,
            registered=self.registered,
            sigma_median=float(np.median(sigma)),
            sigma_max=float(sigma.max()),
            correction_median=float(np.median(correction)),
            correction_max=float(correction.max()),
            weak=int(self.weak),
            step_max=self.step_max if step_max is None else float(step_max),
        )


def unregistrable(
    usable: int,
    scans: int,
    min_points: int,
    min_range: float,
    max_range: float,
    share: float = MIN_REGISTERED_SHARE,
) -> LogError:
    """The error for a log too sparse to register: ``usable`` of ``scans`` had ``min_points``
    points, fewer than ``share`` of them."""
    return LogError(
        f"cannot register the scans: only {usable} of {scans} have at least {min_points}"
        f" points within {min_range:g}-{max_range:g} m (registration needs"
        f" {100 * share:.0f} %); this log cannot be mapped without recorded poses."
    )


def _register(odo: Any, points: FloatArray, guess: FloatArray, keep_axis: FloatArray | None) -> None:
    """kiss-icp's ``register_frame`` (no deskew) for the planar ``points``, the pose made
    planar, and with ``keep_axis`` (a unit 2-vector in the scan's frame) the correction along
    that axis undone before the local map takes the scan: a corridor's walls hold the pose
    across them, never along them, where ICP drags a moving robot back onto the last scan."""
    frame = np.column_stack([points, np.zeros(len(points))])
    source, downsampled = odo.voxelize(frame)
    sigma = odo.adaptive_threshold.get_threshold()
    pose = odo.registration.align_points_to_map(
        points=source,
        voxel_map=odo.local_map,
        initial_guess=guess,
        max_correspondance_distance=3 * sigma,
        kernel=sigma,
    )
    pose = _flatten(pose)
    if keep_axis is not None:
        along = guess[:2, :2] @ keep_axis
        pose[:2, 3] -= float(along @ (pose[:2, 3] - guess[:2, 3])) * along
    odo.adaptive_threshold.update_model_deviation(np.linalg.inv(guess) @ pose)
    odo.local_map.update(downsampled, pose)
    odo.last_delta = np.linalg.inv(odo.last_pose) @ pose
    odo.last_pose = pose


def corridor_error(weak: int, registered: int) -> LogError:
    """The error for a log whose registered scans are mostly weakly constrained."""
    return LogError(
        f"cannot register the scans: {weak} of {registered} ({100 * weak / max(registered, 1):.0f} %)"
        " are weakly constrained (their surfaces nearly all parallel, as in a featureless corridor;"
        f" at most {100 * MAX_WEAK_SHARE:.0f} % may be): registration cannot see the motion along"
        " them, and the map would be shortened; this log cannot be mapped without recorded poses"
        " (TF or nav_msgs/Odometry)."
    )


def _matrix(pose: ArrayLike) -> FloatArray:
    """A planar pose (x, y, yaw) as a 4x4."""
    x, y, yaw = (float(v) for v in np.asarray(pose, dtype=np.float64).reshape(3))
    c, s = math.cos(yaw), math.sin(yaw)
    out = np.eye(4)
    out[:2, :2] = ((c, -s), (s, c))
    out[:2, 3] = (x, y)
    return out


def register_scans(
    scans: Sequence[ArrayLike],
    *,
    max_range: float,
    min_range: float = 0.0,
    voxel_size: float | None = None,
    min_points: int = MIN_POINTS,
    max_points_per_voxel: int = 20,
    min_registered_share: float = MIN_REGISTERED_SHARE,
    mount: tuple[float, float, float] | None = None,
) -> Registration:
    """SE(2) poses of ``scans`` by kiss-icp odometry (an :class:`Odometry` over the list).

    Args:
        scans: n arrays (N_i, 2), a scan's returns in the sensor frame (metres), in time order;
            non-finite rows are dropped, and points outside ``[min_range, max_range]``.
        max_range: the farthest point used (and the local map's radius), metres.
        voxel_size: the local map's voxel, metres (default :func:`default_voxel`).
        min_points: fewer points than this and the scan is predicted, not registered.
        mount: the sensor's (x, y, yaw) on the base; the poses returned are then the base's.

    Raises:
        LogError: fewer than ``min_registered_share`` of the scans have ``min_points`` points
            (registration cannot work on this log; the message says how many had).
        ConfigError: a limit is not usable.
    """
    odo = Odometry(
        max_range=max_range,
        min_range=min_range,
        voxel_size=voxel_size,
        min_points=min_points,
        max_points_per_voxel=max_points_per_voxel,
    )
    points = [_in_range(s, max_range, min_range) for s in scans]
    n = len(points)
    usable = np.array([len(p) >= min_points for p in points], dtype=np.bool_)
    if n == 0 or usable.mean() < min_registered_share:
        raise unregistrable(int(usable.sum()), n, min_points, min_range, max_range, min_registered_share)
    poses = np.empty((n, 3))
    for i, p in enumerate(points):
        poses[i] = odo.add(p)[0]
    if mount is not None:  # base = sensor o mount^-1
        mx, my, myaw = mount
        yaw = poses[:, 2] - myaw
        c, s = np.cos(yaw), np.sin(yaw)
        poses = np.column_stack([poses[:, 0] - (c * mx - s * my), poses[:, 1] - (s * mx + c * my), yaw])
    poses[:, 2] = np.arctan2(np.sin(poses[:, 2]), np.cos(poses[:, 2]))
    steps = np.hypot(*np.diff(poses[:, :2], axis=0).T) if n > 1 else np.zeros(1)
    return Registration(poses, usable, odo.quality(step_max=float(steps.max())))
