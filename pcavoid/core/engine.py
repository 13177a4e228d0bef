"""Evaluate many configurations on batches of scans at once.

A :class:`Config` is one point of a parameter grid (kernel, alpha, beta, sector width); the
:class:`Settings` are shared by every configuration of a run. :class:`Evaluator` computes, per
batch, the sector ranges once per sector width, P once per (alpha, beta), and Q and the decision
per kernel, all as array operations over frames and configurations.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Final

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.clearance import Alignment, clearance, default_alignment, parse_alignment, peak_isolation
from pcavoid.core.decision import NO_SECTOR, DecisionBatch, decide
from pcavoid.core.goal import goal_clearance, goal_tie_key
from pcavoid.core.kernels import Kernel
from pcavoid.core.records import Batch, Scan, batch_scans
from pcavoid.core.sectors import BinningPolicy, SectorGrid
from pcavoid.core.smoothing import Edge, KernelBank, kernel_bank
from pcavoid.errors import ConfigError

FloatArray = NDArray[np.float64]

#: Configurations a run may have unless the caller raises the limit (``--max-configs``,
#: :func:`pcavoid.core.param_grid.check_grid_size`).
DEFAULT_MAX_CONFIGS: Final = 1000
#: Working memory a batch aims at: batches get fewer frames when the grid is large.
BATCH_BYTES: Final = 256 << 20
#: Working bytes per configuration, frame and sector (P, Q and the decision's temporaries; measured).
BYTES_PER_CELL: Final = 40
#: Fewest frames per batch (the sweep times its configurations on the first batch's first 4).
MIN_BATCH_FRAMES: Final = 4
#: The kernel matrices of a run (about 4 n^2 bytes per kernel and sector width) are refused beyond this.
MAX_KERNEL_BYTES: Final = 2 << 30


@dataclass(frozen=True)
class Config:
    """One configuration: a kernel with its parameters, eq. 1's alpha and beta, a sector width."""

    kernel: Kernel
    alpha: float = 1.0
    beta: float = 1.0
    sector_width_deg: float = 5.0

    def __post_init__(self) -> None:
        for name in ("alpha", "beta"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"{name} must be a finite number >= 0, got {value}")

    @property
    def label(self) -> str:
        return f"{self.kernel.label} a={self.alpha:g} b={self.beta:g} w={self.sector_width_deg:g}"


@dataclass(frozen=True)
class Settings:
    """Choices shared by all configurations of one run.

    Args:
        fov_deg: field of view about the reference direction, degrees (default 180).
        edge: kernel edge handling (default ``truncate``, the paper's).
        binning: beams-to-sectors policy (horizon, reduction, unknown sectors, no-return values).
        safety_distance: a chosen sector closer than this is ``blocked``, metres (default 0).
        reference_deg: reference direction in the robot frame, degrees (default 0: ahead).
        alignment: eq. 1's alignment term, ``abs`` or ``forward`` (default: :meth:`eq1_alignment`).
    """

    fov_deg: float = 180.0
    edge: Edge = Edge.TRUNCATE
    binning: BinningPolicy = field(default_factory=BinningPolicy)
    safety_distance: float = 0.0
    reference_deg: float = 0.0
    alignment: Alignment | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "alignment", parse_alignment(self.alignment))
        if not (math.isfinite(self.safety_distance) and self.safety_distance >= 0):
            raise ConfigError(
                f"safety distance must be a finite number of metres >= 0, got {self.safety_distance}"
            )
        if not math.isfinite(self.reference_deg):
            raise ConfigError(f"reference direction must be finite, got {self.reference_deg}")

    def grid(self, sector_width_deg: float) -> SectorGrid:
        return SectorGrid.from_degrees(self.fov_deg, sector_width_deg, self.reference_deg)

    def eq1_alignment(self, goal: bool = False) -> Alignment:
        """As given, else forward about a goal (section 7), else by the fov: :func:`default_alignment`."""
        return self.alignment or (Alignment.FORWARD if goal else default_alignment(self.fov_deg))


@dataclass(frozen=True)
class BatchResult:
    """Decisions of C configurations on F frames: each array has shape (C, F).

    ``greedy_sector`` is the greedy decision (argmax P) at each configuration's alpha, beta and
    width, for comparisons; ``r_chosen`` the chosen sector's range (NaN where none).
    """

    batch: Batch
    sector: NDArray[np.intp]
    heading: FloatArray
    q_max: FloatArray
    margin: FloatArray
    blocked: NDArray[np.bool_]
    r_chosen: FloatArray
    greedy_sector: NDArray[np.intp]
    isolation: FloatArray  # (C, F): the largest rise of one sector's P above both neighbours
    ranges: list[FloatArray]  # per width group, (F, n): the sector ranges R
    known: list[NDArray[np.bool_]]  # per width group, (F, n): a valid reading touched the sector
    unknown_sectors: NDArray[np.int64]  # (W, F): sectors without a valid beam, per width
    readings: int  # beams inside the field of view, over the batch
    dropped_nan: int  # NaN readings dropped (not read as "no return")
    dropped_out_of_range: int  # finite readings outside [range_min, range_max]
    goal: FloatArray | None = None  # (F,): the goal bearings the batch was decided with, if any


@dataclass(frozen=True)
class GroupWork:
    """One width group's arrays inside :meth:`Evaluator.evaluate`, shown to its ``observe``
    callback before they are dropped (read them; do not write them or keep them).

    ``q`` is ``P @ M`` for each kernel's matrix ``M`` (:class:`KernelBank`), not normalised,
    with ``decisions_only``; normalised to sum 1 otherwise (``normalized``).
    """

    index: int  # into Evaluator.grids()
    grid: SectorGrid
    kernels: KernelBank
    alphas: FloatArray  # (A,)
    betas: FloatArray  # (A,)
    ranges: FloatArray  # R, (F, n)
    p: FloatArray  # P, (A, F, n)
    q: FloatArray  # Q, (K, A, F, n)
    decisions: DecisionBatch  # (K, A, F)
    normalized: bool


@dataclass(frozen=True)
class FrameDetail:
    """Every intermediate array of one frame under one configuration (for reports and tests)."""

    config: Config
    grid: SectorGrid
    ranges: FloatArray  # R, shape (n,), metres
    known: NDArray[np.bool_]
    p: FloatArray
    q: FloatArray
    decision: DecisionBatch


@dataclass
class _WidthGroup:
    width_deg: float
    grid: SectorGrid
    ab: list[tuple[float, float]]
    kernels: list[Kernel]
    bank: KernelBank | None = None  # the kernels' weights, built once the group is complete


class Evaluator:
    """Evaluates a fixed list of configurations on scan batches."""

    def __init__(self, configs: Sequence[Config], settings: Settings | None = None) -> None:
        if not configs:
            raise ConfigError("no configuration to evaluate")
        self.configs = list(configs)
        self.settings = settings or Settings()
        self._groups: list[_WidthGroup] = []
        self._where: list[tuple[int, int, int]] = []  # config -> (group, ab index, kernel index)
        by_width: dict[float, _WidthGroup] = {}
        for cfg in self.configs:
            group = by_width.get(cfg.sector_width_deg)
            if group is None:
                grid = self.settings.grid(cfg.sector_width_deg)
                group = _WidthGroup(cfg.sector_width_deg, grid, [], [])
                by_width[cfg.sector_width_deg] = group
                self._groups.append(group)
            ab = (cfg.alpha, cfg.beta)
            if ab not in group.ab:
                group.ab.append(ab)
            if cfg.kernel not in group.kernels:
                group.kernels.append(cfg.kernel)
            self._where.append(
                (self._groups.index(group), group.ab.index(ab), group.kernels.index(cfg.kernel))
            )
        matrices = self.kernel_bytes()
        if matrices > MAX_KERNEL_BYTES:
            widest = max(self._groups, key=lambda g: g.grid.n)
            raise ConfigError(
                f"the kernel matrices would take {matrices / 2**30:.1f} GiB (about 4 n^2 bytes per"
                f" kernel and sector width; {len(widest.kernels)} kernels at {widest.grid.n} sectors"
                f" of {widest.width_deg:g} deg), more than {MAX_KERNEL_BYTES >> 30} GiB:"
                " use fewer kernels or wider sectors"
            )
        for group in self._groups:
            group.bank = kernel_bank(
                group.kernels, group.grid.n, self.settings.edge, full_circle=group.grid.is_full_circle
            )

    def kernel_bytes(self) -> int:
        """Memory of the kernel matrices (half of each n x n matrix, float64), before building them."""
        return sum(len(g.kernels) * g.grid.n * ((g.grid.n + 1) // 2) * 8 for g in self._groups)

    def batch_frames(self, limit: int = 512) -> int:
        """Frames per batch that keep a batch's working arrays near :data:`BATCH_BYTES`.

        Each frame costs about :data:`BYTES_PER_CELL` bytes per configuration (and per greedy
        reference) and sector of the largest sector-width group (groups are evaluated one after
        another); a large grid gets smaller batches, never fewer than :data:`MIN_BATCH_FRAMES`
        frames. Decisions do not depend on the batching.
        """
        cells = max((len(g.kernels) + 1) * len(g.ab) * g.grid.n for g in self._groups)
        fit = BATCH_BYTES // (BYTES_PER_CELL * max(cells, 1))
        return max(min(limit, MIN_BATCH_FRAMES), min(limit, fit))

    def grids(self) -> list[SectorGrid]:
        return [g.grid for g in self._groups]

    def run(self, scans: Iterable[Scan], batch_size: int = 512) -> Iterator[BatchResult]:
        """Evaluate a stream of scans batch by batch (memory is bounded by ``batch_size``)."""
        for batch in batch_scans(scans, batch_size):
            yield self.evaluate(batch)

    def evaluate(
        self,
        batch: Batch,
        *,
        decisions_only: bool = False,
        greedy: bool = True,
        observe: Callable[[GroupWork], None] | None = None,
        goal: FloatArray | None = None,
    ) -> BatchResult:
        """Decisions of every configuration on every frame of ``batch``.

        With ``decisions_only`` the sectors, headings, blocked flags and ranges are computed but
        ``q_max``, ``margin`` and ``isolation`` are left NaN (about a third less work: sweeps).
        Without ``greedy`` the greedy reference is not computed (``greedy_sector`` is -1).
        ``observe`` is called with each width group's :class:`GroupWork` (P, Q, decisions).
        ``goal`` (F,): the goal's bearing in each frame, radians in the robot frame; eq. 1's
        alignment and the tie rule are then taken from it (ALGORITHM.md section 7, as the
        closed loop decides: :mod:`pcavoid.core.goal`).
        """
        frames = len(batch)
        if goal is not None:
            goal = np.asarray(goal, dtype=np.float64)
            if goal.shape != (frames,):
                raise ValueError(f"goal bearings must have shape ({frames},), got {goal.shape}")
            if self.settings.reference_deg != 0:
                raise ConfigError("a goal gives the reference direction: --reference must be 0")
        per_group: list[tuple[NDArray[np.intp], DecisionBatch, FloatArray, FloatArray]] = []
        unknown = np.zeros((len(self._groups), frames), dtype=np.int64)
        binned = batch.sector_ranges(self.grids(), self.settings.binning)
        for gi, group in enumerate(self._groups):
            r = binned.ranges[gi]
            unknown[gi] = (~binned.known[gi]).sum(axis=1)
            p = self._clearance(gi, r, goal=goal)
            tie = None if goal is None else goal_tie_key(group.grid.centers, goal)
            if greedy:  # argmax P, at the configurations' alpha and beta: (A, F)
                grid = group.grid
                greedy_sector = decide(
                    p, grid.centers, grid.reference, with_margin=not decisions_only, tie_key=tie
                ).sector
            else:
                greedy_sector = np.full(p.shape[:-1], NO_SECTOR)
            q, dec = self._kernel_decisions(gi, r, p, with_margin=not decisions_only, tie_key=tie)
            if observe is not None:
                alphas, betas = self._exponents(gi)
                normalized = not decisions_only
                observe(GroupWork(gi, group.grid, self._bank(gi), alphas, betas, r, p, q, dec, normalized))
            padded_r = np.concatenate([r, np.full((frames, 1), np.nan)], axis=1)
            r_chosen = padded_r[np.arange(frames), dec.sector]  # sector -1 -> NaN column
            if decisions_only:
                iso = np.full(p.shape[:-1], np.nan)
            else:
                iso = peak_isolation(p, circular=group.grid.is_full_circle)  # (A, F)
            per_group.append((greedy_sector, dec, r_chosen, iso))
        sector, heading, q_max, margin, blocked, r_ch, greedy_s, isolation = [], [], [], [], [], [], [], []
        for gi, ai, ki in self._where:
            greedy_sector, dec, r_chosen, iso = per_group[gi]
            isolation.append(iso[ai])
            sector.append(dec.sector[ki, ai])
            heading.append(dec.heading[ki, ai])
            q_max.append(dec.q_max[ki, ai])
            margin.append(dec.margin[ki, ai])
            blocked.append(dec.blocked[ki, ai])
            r_ch.append(r_chosen[ki, ai])
            greedy_s.append(greedy_sector[ai])
        return BatchResult(
            batch=batch,
            sector=np.stack(sector),
            heading=np.stack(heading),
            q_max=np.full((len(q_max), frames), np.nan) if decisions_only else np.stack(q_max),
            margin=np.stack(margin),
            blocked=np.stack(blocked),
            r_chosen=np.stack(r_ch),
            greedy_sector=np.stack(greedy_s),
            isolation=np.stack(isolation),
            ranges=binned.ranges,
            known=binned.known,
            unknown_sectors=unknown,
            readings=binned.readings,
            dropped_nan=binned.dropped_nan,
            dropped_out_of_range=binned.dropped_out_of_range,
            goal=goal,
        )

    def group_arrays(
        self, gi: int, ranges: FloatArray, goal: FloatArray | None = None
    ) -> tuple[FloatArray, FloatArray]:
        """P (A, F, n) and normalised Q (K, A, F, n) of width group ``gi`` for sector ranges
        (F, n), e.g. a :class:`BatchResult`'s ``ranges[gi]`` and ``goal``: the same arrays, by
        the same operations on the same shapes, as :meth:`evaluate` decided on."""
        r = np.asarray(ranges, dtype=np.float64)
        p = self._clearance(gi, r, goal=goal)
        return p, self._bank(gi).smooth(p, normalize=True)

    def _exponents(self, gi: int) -> tuple[FloatArray, FloatArray]:
        """The alphas and betas (A,) of one width group's (alpha, beta) pairs."""
        ab = self._groups[gi].ab
        return np.array([a for a, _ in ab]), np.array([b for _, b in ab])

    def _clearance(
        self, gi: int, r: FloatArray, pairs: Sequence[int] | None = None, goal: FloatArray | None = None
    ) -> FloatArray:
        """P (A, F, n) of one width group at each of its (alpha, beta) pairs (or at ``pairs``),
        with eq. 1's alignment about the ``goal`` bearings (F,) when given."""
        alphas, betas = self._exponents(gi)
        if pairs is not None:
            alphas, betas = alphas[list(pairs)], betas[list(pairs)]
        centers = self._groups[gi].grid.centers
        if goal is not None:  # as the closed loop computes it: one (alpha, beta) at a time
            return np.stack(
                [
                    goal_clearance(
                        r, centers, goal, float(a), float(b), self.settings.eq1_alignment(goal=True)
                    )
                    for a, b in zip(alphas, betas, strict=True)
                ]
            )
        return clearance(r, centers, alphas, betas, alignment=self.settings.eq1_alignment())

    def _kernel_decisions(
        self,
        gi: int,
        r: FloatArray,
        p: FloatArray,
        with_margin: bool,
        kernels: Sequence[int] | None = None,
        tie_key: FloatArray | None = None,
    ) -> tuple[FloatArray, DecisionBatch]:
        """Q (K, A, F, n) of each kernel of one width group (or of ``kernels``) and the
        decisions (K, A, F) on it."""
        grid = self._groups[gi].grid
        bank = self._bank(gi)
        if kernels is not None:
            bank = bank.select(kernels)
        q = bank.smooth(p, normalize=with_margin)
        safety = self.settings.safety_distance
        dec = decide(q, grid.centers, grid.reference, r, safety, with_margin=with_margin, tie_key=tie_key)
        return q, dec

    def _bank(self, gi: int) -> KernelBank:
        bank = self._groups[gi].bank
        assert bank is not None  # built in __init__
        return bank

    @property
    def group_of(self) -> list[int]:
        """The width group of each configuration (an index into :meth:`grids`)."""
        return [gi for gi, _, _ in self._where]

    @property
    def slots(self) -> list[tuple[int, int, int]]:
        """Where each configuration's decisions are: (width group, (alpha, beta) index, kernel
        index), i.e. ``[k, a]`` of the group's (K, A, F) arrays (:class:`GroupWork`)."""
        return list(self._where)

    def group_sectors(
        self,
        gi: int,
        ranges: FloatArray,
        kernels: Sequence[int] | None = None,
        pairs: Sequence[int] | None = None,
        goal: FloatArray | None = None,
    ) -> NDArray[np.intp]:
        """Chosen sectors (K, A, F) of width group ``gi`` for given sector ranges (F, n): of all
        its kernels and (alpha, beta) pairs, or of those indices (the same decisions), about the
        ``goal`` bearings (F,) when given, as :meth:`evaluate` decides with them."""
        r = np.asarray(ranges, dtype=np.float64)
        p = self._clearance(gi, r, pairs, goal=goal)
        tie = None if goal is None else goal_tie_key(self._groups[gi].grid.centers, goal)
        return self._kernel_decisions(gi, r, p, False, kernels, tie_key=tie)[1].sector

    def sectors_from_ranges(self, ranges: Sequence[FloatArray]) -> NDArray[np.intp]:
        """Chosen sectors (C, F) of every configuration for given sector ranges, one (F, n) array
        per width group, e.g. :attr:`BatchResult.ranges` with some values changed."""
        per_group = [self.group_sectors(gi, r) for gi, r in enumerate(ranges)]
        return np.stack([per_group[gi][ki, ai] for gi, ai, ki in self._where])

    def detail(self, batch: Batch, row: int, config_index: int) -> FrameDetail:
        """R, P, Q and the decision of frame ``row`` of ``batch`` under one configuration."""
        cfg = self.configs[config_index]
        gi, ai, ki = self._where[config_index]
        group = self._groups[gi]
        binned = batch.take([row]).sector_ranges([group.grid], self.settings.binning)
        r, known = binned.ranges[0], binned.known[0]
        # P as evaluate() computes it: numpy computes x**2 of a scalar exponent differently
        # (x*x), and the report must show the very P and Q that replay decided on.
        p = self._clearance(gi, r, [ai])[0, 0]
        q = self._bank(gi).smooth(p)[ki]
        dec = decide(q, group.grid.centers, group.grid.reference, r[0], self.settings.safety_distance)
        return FrameDetail(cfg, group.grid, r[0], known[0], p, q, dec)
