"""A replay kept in memory (:class:`Decisions`): a table of one row per frame per configuration,
and each frame's R, P and Q (:class:`FrameArrays`, :class:`LogArrays`), as :func:`pcavoid.replay`
returns it.

A kept replay holds its decisions (about 100 bytes per frame and configuration) and each
frame's sector ranges R (8 bytes per sector and frame, per sector width), never the scans; P
and Q are computed again when asked for, batch by batch, by the very operations the replay
decided with, so they are the arrays it decided on, bit for bit. :class:`Keeper` is the batch
callback that keeps them while the replay runs.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.engine import BatchResult, Config, Evaluator
from pcavoid.core.sectors import SectorGrid
from pcavoid.errors import ConfigError
from pcavoid.frames.spec import RunSpec

if TYPE_CHECKING:
    from pcavoid.jobs.replay import ReplayOutcome

__all__ = ["Decisions", "FrameArrays", "Keeper", "LogArrays"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class FrameArrays:
    """One frame under one configuration: the arrays its decision was made on.

    ``r`` is R in metres after the unknown-sector rule, ``known`` where a valid reading touched
    the sector, ``p`` eq. 1's P, ``q`` the smoothed and normalised Q (each shape (n,), sectors
    in ``centers_deg`` order: right to left). ``sector`` is ``None`` where no sector has any
    clearance (``heading_deg``, ``q_max``, ``margin`` are then NaN).
    """

    index: int  # the frame's place in the replay (0 = first frame of any topic)
    topic: str
    frame: int  # the topic's frame count from 0 (the table's ``frame``)
    time_ns: int
    stamp_ns: int
    config: Config
    centers_deg: FloatArray
    r: FloatArray
    known: NDArray[np.bool_]
    p: FloatArray
    q: FloatArray
    sector: int | None
    heading_deg: float
    q_max: float
    margin: float
    blocked: bool


@dataclass(frozen=True)
class LogArrays:
    """R, P and Q of every frame under one configuration, shape (frames, n) each, in replay order,
    with each frame's ``time_ns``, ``topic`` and chosen ``sector`` (-1: none)."""

    config: Config
    centers_deg: FloatArray
    time_ns: NDArray[np.int64]
    topic: list[str]
    r: FloatArray
    known: NDArray[np.bool_]
    p: FloatArray
    q: FloatArray
    sector: NDArray[np.intp]


@dataclass(frozen=True)
class _Kept:
    """What a kept replay holds of one batch: no scans, only what P and Q are made from."""

    start: int  # index of the batch's first frame in the replay
    topic: str
    frame: NDArray[np.int64]
    time_ns: NDArray[np.int64]
    stamp_ns: NDArray[np.int64]
    ranges: list[FloatArray]  # per width group, (F, n)
    known: list[NDArray[np.bool_]]
    goal: FloatArray | None
    sector: NDArray[np.intp]  # (C, F)
    heading: FloatArray
    q_max: FloatArray
    margin: FloatArray
    blocked: NDArray[np.bool_]

    def __len__(self) -> int:
        return len(self.time_ns)


@dataclass
class Decisions:
    """A replay's decisions: a table of one row per frame per configuration, and each frame's
    R, P and Q (:meth:`frame`, :meth:`arrays`).

    Attributes:
        path: the log replayed.
        run: the configurations and the settings they share.
        outcome: the replay's summary: per-topic figures, readings, losses (``outcome.problems``).
        rows_written: rows written to ``output``, when one was given.
        copied: messages of the log copied into an ``.mcap`` output (``with_source``).
    """

    path: Path
    run: RunSpec
    outcome: ReplayOutcome
    rows_written: int = 0
    copied: int = 0
    _kept: list[_Kept] = field(default_factory=list, repr=False)
    _batches: list[Any] = field(default_factory=list, repr=False)  # pyarrow RecordBatches
    _kept_rows: bool = field(default=True, repr=False)
    _evaluator: Evaluator | None = field(default=None, repr=False)
    _cache: tuple[int, int, FloatArray, FloatArray] | None = field(default=None, repr=False)

    @property
    def configs(self) -> tuple[Config, ...]:
        return tuple(self.run.configs)

    @property
    def labels(self) -> list[str]:
        """Each configuration's label (kernel, alpha, beta, sector width), by index."""
        return [c.label for c in self.run.configs]

    @property
    def frames(self) -> int:
        return self.outcome.frames

    @property
    def topics(self) -> list[str]:
        return list(self.outcome.topics)

    def __len__(self) -> int:
        """Rows of the table: frames x configurations."""
        return self.frames * len(self.run.configs) if self._kept_rows else 0

    def __repr__(self) -> str:
        return (
            f"Decisions({self.path.name}: {self.frames} frames x {len(self.run.configs)} configurations,"
            f" topics {', '.join(self.topics)})"
        )

    def to_arrow(self) -> Any:
        """The table as a ``pyarrow.Table``: the columns, types and rows of ``-o decisions.parquet``
        (null where the CSV leaves a cell empty; values at full precision)."""
        from pcavoid.outputs.parquet import DecisionColumns

        self._need_rows("to_arrow")
        return DecisionColumns(self.run.configs).table(self._batches)

    def to_pandas(self) -> Any:
        """The table as a ``pandas.DataFrame`` (pandas is optional: ``pip install pandas``);
        ``topic``, ``kernel`` and ``status`` are categoricals, nulls are NaN or ``<NA>``."""
        try:
            import pandas  # type: ignore[import-untyped, unused-ignore]  # noqa: F401
        except ImportError:
            raise ImportError("Decisions.to_pandas needs pandas: pip install pandas") from None
        return self.to_arrow().to_pandas()

    def frame(self, index: int, config: int = 0) -> FrameArrays:
        """Frame ``index`` of the replay (0 .. frames-1, every topic's frames in replay order;
        table row ``r`` is frame ``r // C`` under configuration ``r % C``) under configuration
        ``config``: R, P, Q and the decision."""
        self._need_rows("frame")
        cfg = self._config(config)
        if not -self.frames <= index < self.frames:
            raise IndexError(f"frame {index} is out of range: the replay has {self.frames} frames")
        index %= self.frames
        b = self._batch_of(index)
        kept = self._kept[b]
        row = index - kept.start
        gi, ai, ki = self._slots[config]
        p, q = self._group(b, gi)
        grid = self._grids[gi]
        sector = int(kept.sector[config, row])
        return FrameArrays(
            index=index,
            topic=kept.topic,
            frame=int(kept.frame[row]),
            time_ns=int(kept.time_ns[row]),
            stamp_ns=int(kept.stamp_ns[row]),
            config=cfg,
            centers_deg=np.degrees(grid.centers),
            r=kept.ranges[gi][row].copy(),
            known=kept.known[gi][row].copy(),
            p=p[ai, row].copy(),
            q=q[ki, ai, row].copy(),
            sector=None if sector < 0 else sector,
            heading_deg=float(np.degrees(kept.heading[config, row])),
            q_max=float(kept.q_max[config, row]),
            margin=float(kept.margin[config, row]),
            blocked=bool(kept.blocked[config, row]),
        )

    def arrays(self, config: int = 0) -> LogArrays:
        """R, P and Q of every frame under configuration ``config`` (frames x sectors each)."""
        self._need_rows("arrays")
        cfg = self._config(config)
        gi, ai, ki = self._slots[config]
        ps, qs = [], []
        for b in range(len(self._kept)):
            p, q = self._group(b, gi)
            ps.append(p[ai])
            qs.append(q[ki, ai])
        n = self._grids[gi].n
        kept = self._kept

        def joined(parts: Iterable[NDArray[Any]], shape: tuple[int, ...], dtype: Any) -> NDArray[Any]:
            parts = list(parts)
            return np.concatenate(parts) if parts else np.empty(shape, dtype=dtype)

        return LogArrays(
            config=cfg,
            centers_deg=np.degrees(self._grids[gi].centers),
            time_ns=joined((k.time_ns for k in kept), (0,), np.int64),
            topic=[k.topic for k in kept for _ in range(len(k))],
            r=joined((k.ranges[gi] for k in kept), (0, n), np.float64),
            known=joined((k.known[gi] for k in kept), (0, n), np.bool_),
            p=joined(ps, (0, n), np.float64),
            q=joined(qs, (0, n), np.float64),
            sector=joined((k.sector[config] for k in kept), (0,), np.intp),
        )

    # -- internals ---------------------------------------------------------------------------

    @property
    def _slots(self) -> list[tuple[int, int, int]]:
        return self._engine.slots

    @property
    def _grids(self) -> list[SectorGrid]:
        return self._engine.grids()

    @property
    def _engine(self) -> Evaluator:
        if self._evaluator is None:
            self._evaluator = Evaluator(self.run.configs, self.run.settings)
        return self._evaluator

    def _config(self, config: int) -> Config:
        if not 0 <= config < len(self.run.configs):
            raise IndexError(f"configuration {config} is out of range: the run has {len(self.run.configs)}")
        return self.run.configs[config]

    def _need_rows(self, what: str) -> None:
        if not self._kept_rows:
            raise ConfigError(f"{what}: this replay kept no rows (keep=False); replay with keep=True")

    def _batch_of(self, index: int) -> int:
        starts = [k.start for k in self._kept]
        return int(np.searchsorted(starts, index, side="right")) - 1

    def _group(self, b: int, gi: int) -> tuple[FloatArray, FloatArray]:
        """P and Q of width group ``gi`` on kept batch ``b`` (the last one asked for is cached)."""
        if self._cache is not None and self._cache[:2] == (b, gi):
            return self._cache[2], self._cache[3]
        kept = self._kept[b]
        p, q = self._engine.group_arrays(gi, kept.ranges[gi], kept.goal)
        self._cache = (b, gi, p, q)
        return p, q


class Keeper:
    """The batch callback of a kept replay: each batch's rows, and what its P and Q are made from."""

    def __init__(self, configs: Sequence[Config]) -> None:
        from pcavoid.outputs.parquet import DecisionColumns

        self.columns = DecisionColumns(configs)
        self.kept: list[_Kept] = []
        self.batches: list[Any] = []
        self.frames = 0

    def __call__(self, result: BatchResult) -> None:
        b = result.batch
        self.kept.append(
            _Kept(
                start=self.frames,
                topic=b.topic,
                frame=np.asarray(b.frame, dtype=np.int64),
                time_ns=np.asarray(b.time_ns, dtype=np.int64),
                stamp_ns=np.asarray(b.stamp_ns, dtype=np.int64),
                ranges=list(result.ranges),
                known=list(result.known),
                goal=result.goal,
                sector=result.sector,
                heading=result.heading,
                q_max=result.q_max,
                margin=result.margin,
                blocked=result.blocked,
            )
        )
        self.batches.append(self.columns.record_batch(result))
        self.frames += len(b)
