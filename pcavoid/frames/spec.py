"""What a run evaluates and reads, as records: a grid of options, a run, a source.

- :class:`GridOptions` is a grid as the user writes it: on the command line, in a grid file
  (:func:`pcavoid.jobs.grid_file.load_grid`), or in code. Every field may be ``None`` ("not given");
  :meth:`GridOptions.over` lays one over another (the command line over a file), and
  :meth:`GridOptions.run` fills in the defaults and checks the whole.
- :class:`RunSpec` is what the evaluation needs: the configurations and the shared settings.
- :class:`RobotOptions` is the robot the user drives (sweep and simulate): its outline, limits
  and controller, each ``None`` where not given (BARN's Jackal by default).
- :class:`Source` is how a log is read: which topics, which window, how strictly, with which
  mounts and which PointCloud2 height band.

No click here: the command line makes these records, and the library takes them.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pcavoid.core.clearance import Alignment
from pcavoid.core.engine import DEFAULT_MAX_CONFIGS, Config, Settings
from pcavoid.core.fused import Body
from pcavoid.core.kernels import Kernel, parse_kernel
from pcavoid.core.param_grid import check_grid_size, config_grid
from pcavoid.core.records import Mount
from pcavoid.core.robot import Controller, Footprint, Robot
from pcavoid.core.sectors import BinningPolicy, NoReturn, Reduction, Unknown
from pcavoid.core.smoothing import Edge
from pcavoid.errors import ConfigError
from pcavoid.io.limits import DEFAULT_MAX_BEAMS
from pcavoid.io.names import normalize_frame_id

#: The kernels of a run that names none.
DEFAULT_KERNELS = ("greedy", "gaussian")


@dataclass(frozen=True)
class RunSpec:
    """The configurations of a run (kept as a tuple) and the settings they share."""

    configs: Sequence[Config]
    settings: Settings = field(default_factory=Settings)

    def __post_init__(self) -> None:
        object.__setattr__(self, "configs", tuple(self.configs))
        if not self.configs:
            raise ConfigError("a run needs at least one configuration")


@dataclass(frozen=True)
class RobotOptions:
    """The robot's outline (``footprint``), limits (``v_max`` m/s, ``w_max`` rad/s) and
    controller (``k_w`` 1/s, ``d_stop`` m, ``d_slow`` m), each ``None`` where not given:
    :meth:`robot` and :meth:`controller` fill in BARN's Jackal (0.42 m x 0.33 m, 2 m/s, pi
    rad/s; k_w 2, d_stop 0.3, d_slow 2). Checked when made: a bad value names its key."""

    footprint: Footprint | None = None
    v_max: float | None = None
    w_max: float | None = None
    k_w: float | None = None
    d_stop: float | None = None
    d_slow: float | None = None

    def __post_init__(self) -> None:
        for name, top in (("v_max", 50.0), ("w_max", 50.0), ("k_w", math.inf), ("d_slow", math.inf)):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and 0 < value <= top):
                limit = f" and at most {top:g}" if math.isfinite(top) else ""
                raise ConfigError(f"{name}: must be a positive number{limit}, got {value:g}")
        if self.d_stop is not None and not (math.isfinite(self.d_stop) and self.d_stop >= 0):
            raise ConfigError(f"d_stop: must be a number of metres >= 0, got {self.d_stop:g}")

    def over(self, base: RobotOptions | None) -> RobotOptions:
        """These options where given, ``base``'s elsewhere."""
        if base is None:
            return self
        mine = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        return dataclasses.replace(base, **{k: v for k, v in mine.items() if v is not None})

    def _given(self, names: Sequence[str]) -> dict[str, Any]:
        return {k: getattr(self, k) for k in names if getattr(self, k) is not None}

    def robot(self, base: Robot | None = None) -> Robot:
        """The robot: ``base`` (default the Jackal) with the outline and limits given here."""
        return dataclasses.replace(base or Robot(), **self._given(("footprint", "v_max", "w_max")))

    def controller(self, base: Controller | None = None) -> Controller:
        """The controller: ``base`` (default section 7's) with the gains given here."""
        return dataclasses.replace(base or Controller(), **self._given(("k_w", "d_stop", "d_slow")))


@dataclass(frozen=True)
class GridOptions:
    """A parameter grid and the run's settings, each ``None`` where not given.

    The lists (kernels, alpha, beta, sector_width) span the grid: every combination is a
    configuration. ``seed``, ``rank_by`` and ``topic`` are a sweep's; ``robot`` is the robot
    a sweep measures with (its rollout, and by default the corridor); ``robot_width`` is the
    corridor of the corridor reduction and of the sweep's clearance metrics (default: as wide
    as the robot's outline, 0.33 m for the Jackal).
    """

    kernels: tuple[Kernel, ...] | None = None
    alpha: tuple[float, ...] | None = None
    beta: tuple[float, ...] | None = None
    sector_width: tuple[float, ...] | None = None
    fov: float | None = None
    alignment: Alignment | None = None  # eq. 1's, for every configuration: Settings.eq1_alignment
    horizon: float | None = None
    edge: Edge | None = None
    reduction: Reduction | None = None
    unknown: Unknown | None = None
    no_return: frozenset[NoReturn] | None = None
    safety_distance: float | None = None
    robot_width: float | None = None
    robot: RobotOptions | None = None
    seed: int | None = None
    rank_by: str | None = None
    topic: str | None = None

    def over(self, base: GridOptions) -> GridOptions:
        """These options where given, ``base``'s elsewhere (the command line over a grid file)."""
        mine = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        merged = dataclasses.replace(base, **{k: v for k, v in mine.items() if v is not None})
        if self.robot is not None:  # key by key, as the other options
            merged = dataclasses.replace(merged, robot=self.robot.over(base.robot))
        return merged

    @property
    def corridor_width(self) -> float:
        """``robot_width``, else as wide as the robot's outline (the Jackal's 0.33 m)."""
        if self.robot_width is not None:
            return self.robot_width
        return 2 * (self.robot or RobotOptions()).robot().footprint.half_width

    def run(self, max_configs: int = DEFAULT_MAX_CONFIGS, where: Path | None = None) -> RunSpec:
        """The configurations and settings, with the defaults where nothing was given.

        A grid of more than ``max_configs`` configurations is refused before any is made
        (``where``, the grid file, is named in the message).
        """
        for name in ("kernels", "alpha", "beta", "sector_width"):
            if getattr(self, name) == ():
                raise ConfigError(f"{name}: the list is empty (None for the default)")
        kernels = self.kernels if self.kernels is not None else tuple(map(parse_kernel, DEFAULT_KERNELS))
        kernels = tuple(dict.fromkeys(kernels))
        alpha, beta = self.alpha or (1.0,), self.beta or (1.0,)
        widths = self.sector_width or (5.0,)
        try:
            check_grid_size(len(kernels), len(alpha), len(beta), len(widths), max_configs)
        except ConfigError as err:
            raise ConfigError(f"{where}: {err}" if where is not None else str(err)) from None
        policy = BinningPolicy(
            horizon=self.horizon,
            reduction=self.reduction or Reduction.MIN,
            unknown=self.unknown or Unknown.BLOCKED,
            no_return=self.no_return or frozenset(),
            corridor_width=self.corridor_width,
        )
        settings = Settings(
            fov_deg=180.0 if self.fov is None else self.fov,
            edge=self.edge or Edge.TRUNCATE,
            binning=policy,
            safety_distance=self.safety_distance or 0.0,
            alignment=self.alignment,
        )
        for w in widths:
            if settings.edge is Edge.WRAP and not settings.grid(w).is_full_circle:
                raise ConfigError("--edge wrap needs a full circle: pass --fov 360")
        return RunSpec(tuple(config_grid(kernels, alpha, beta, widths)), settings)


@dataclass(frozen=True)
class Source:
    """How to read a log: what the ``--topic``, ``--start``/``--end``, ``--strict``,
    ``--layout``, ``--base-frame``, ``--z-min``/``--z-max`` and ``--max-beams`` options say.

    Args:
        topics: scan topics to read; by default the log's only LaserScan topic (or its ring of
            Range sensors).
        start, end: the window ``[start, end)``, in any form :func:`pcavoid.frames.timespec.parse_time`
            reads.
        strict: refuse a damaged log (anything a reader had to skip or salvage).
        mounts: how sensor frames sit on the robot (e.g. from
            :func:`pcavoid.io.layout.load_layout`); they override the log's TF.
        base_frame: the robot frame that TF chains are composed up to (``None``: ignore TF).
        z_band: heights (m, in the cloud's frame) of the PointCloud2 points read as obstacles
            (closed: equal bounds keep the points at exactly that height).
        max_beams: scans with more beams are skipped and counted (a loss: see
            :mod:`pcavoid.io.limits`).
        goal_topic: a goal topic (PoseStamped): eq. 1's alignment and the tie rule are then
            taken from the goal's bearing at each frame (the robot's pose from ``/tf``), as the
            closed loop decides (:mod:`pcavoid.io.goal`).
        fuse: one frame from every source (or every source in ``topics``) about the base
            frame's origin, ticking with ``clock`` (default: the fastest sensor); a source older
            than ``stale`` of its periods is left out of a frame (:mod:`pcavoid.io.fusion`).
        body, min_range: readings inside the robot's body (``--body``), or nearer their
            sensor than ``min_range`` metres, are its own returns: dropped and counted (fuses).
        reference_point: the point of the base frame (x, y, metres) that fused sectors, R and
            P are taken about (default its origin; the body stays about the origin).
        tf_topics: TF topics to read instead of ``/tf`` and ``/tf_static`` (a namespaced tree,
            e.g. ``/robot/tf``: its ``_static`` sibling comes with it).
    """

    topics: tuple[str, ...] = ()
    start: str | None = None
    end: str | None = None
    strict: bool = False
    mounts: Mapping[str, Mount] = field(default_factory=dict)
    base_frame: str | None = "base_link"
    z_band: tuple[float, float] = (-math.inf, math.inf)
    max_beams: int = DEFAULT_MAX_BEAMS
    goal_topic: str | None = None
    fuse: bool = False
    clock: str | None = None
    stale: float = 1.5
    body: Body | None = None
    min_range: float = 0.0
    tf_topics: tuple[str, ...] = ()
    reference_point: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "topics", tuple(self.topics))
        object.__setattr__(self, "tf_topics", tuple(self.tf_topics))
        object.__setattr__(self, "mounts", {normalize_frame_id(k): v for k, v in self.mounts.items()})
        lo, hi = self.z_band
        if math.isnan(lo) or math.isnan(hi):
            raise ConfigError("a height must be a number of metres (or -inf/inf for no limit)")
        if lo > hi:
            raise ConfigError(f"--z-min {lo:g} is above --z-max {hi:g}: the height band would keep no point")
        if self.max_beams < 1:
            raise ConfigError(f"max_beams must be at least 1, got {self.max_beams}")
        if not (math.isfinite(self.stale) and self.stale > 0):
            raise ConfigError(f"--stale must be a positive number of periods, got {self.stale}")
        if not all(math.isfinite(v) for v in self.reference_point):
            raise ConfigError(f"--reference-point must be finite metres, got {self.reference_point}")
        if not (math.isfinite(self.min_range) and self.min_range >= 0):
            raise ConfigError(f"--min-range must be a distance >= 0 in metres, got {self.min_range}")

    @property
    def fused(self) -> bool:
        """Whether frames are fused (``fuse``, a self-filter that needs the base frame, or a
        reference point other than the origin)."""
        moved = self.reference_point != (0.0, 0.0)
        return self.fuse or self.body is not None or self.min_range > 0 or moved

    @property
    def windowed(self) -> bool:
        return self.start is not None or self.end is not None

    def with_topics(self, topics: Sequence[str]) -> Source:
        return dataclasses.replace(self, topics=tuple(topics))


#: The default source: the log's only scan topic (or ring), all of it, with its TF.
DEFAULT_SOURCE = Source()
