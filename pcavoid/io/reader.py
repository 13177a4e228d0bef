"""What every log reader offers (:class:`LogReader`) and hands over: channels, topics, raw
messages and blocks, and the problems met while reading.

Readers yield raw payloads with their channel and log time (integer ns); decoding is a separate
step (:mod:`pcavoid.io.laserscan`). Every reader streams: memory does not grow with the log.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class Channel:
    """One connection of a log: a topic with one type, encoding and definition.

    ``msgtype`` is spelled the ROS 2 way (``sensor_msgs/msg/LaserScan``); ``encoding`` is the
    payload encoding (``cdr`` or ``ros1``); ``digest`` the ROS 1 md5sum where known.
    """

    key: int
    topic: str
    msgtype: str
    encoding: str
    msgdef: str = ""
    digest: str = ""
    schema_encoding: str = ""
    schema_data: bytes = b""


@dataclass(frozen=True)
class TopicInfo:
    """A topic with its channels and message count (``None`` when the log does not say)."""

    name: str
    msgtype: str
    count: int | None
    channels: tuple[Channel, ...]


class RawMessage(NamedTuple):
    """One undecoded message: its channel, log time (ns) and payload."""

    channel: Channel
    time_ns: int
    data: bytes | memoryview


class RawBlock(NamedTuple):
    """Consecutive messages of one channel with equal-length payloads, as rows of one array.

    ``time_ns`` has shape (N,) and ``rows`` shape (N, L): row ``i`` is message ``i``'s payload.
    """

    channel: Channel
    time_ns: NDArray[np.int64]
    rows: NDArray[np.uint8]


@dataclass
class ReadProblems:
    """Problems met while reading, by kind, with counts (one warning line per kind).

    ``counts`` are losses or salvages (something could not be read as recorded: the commands
    exit 3, ``--strict`` refuses); ``notes`` are oddities that lose nothing (a warning only).
    """

    counts: Counter[str] = field(default_factory=Counter)
    notes: Counter[str] = field(default_factory=Counter)

    def add(self, kind: str, n: int = 1) -> None:
        self.counts[kind] += n

    def note(self, kind: str, n: int = 1) -> None:
        self.notes[kind] += n

    def __bool__(self) -> bool:
        return bool(self.counts)

    def losses(self, limit: int = 2) -> str:
        """The losses as one clause, ``N kind / kind`` as the warnings count them, at most
        ``limit`` kinds (then ``and N more kinds``): why a log gave nothing, in its error line."""
        parts = [f"{n} {kind}" if n > 1 else kind for kind, n in self.counts.items()]
        more = len(parts) - limit
        rest = f" / and {more} more kind{'s' if more > 1 else ''}" if more > 0 else ""
        return " / ".join(parts[:limit]) + rest


class LogReader(Protocol):
    """What every format reader offers."""

    path: Path
    format: str
    problems: ReadProblems

    @property
    def topics(self) -> list[TopicInfo]: ...

    @property
    def start_ns(self) -> int | None:
        """Log time of the log's first message (ns), ``None`` when the log has none."""
        ...

    def messages(
        self, topics: Collection[str], start: int | None = None, stop: int | None = None
    ) -> Iterator[RawMessage]:
        """Messages of ``topics`` with log time in ``[start, stop)`` (ns), in log-time order."""
        ...

    def stream(
        self, topics: Collection[str], start: int | None = None, stop: int | None = None
    ) -> Iterator[RawMessage | RawBlock]:
        """Like :meth:`messages`, but a reader may hand over runs of messages as blocks.

        Order holds per topic, not across topics.
        """
        ...

    def close(self) -> None: ...


def group_topics(channels: list[Channel], counts: dict[int, int | None]) -> list[TopicInfo]:
    by_topic: dict[str, list[Channel]] = {}
    for ch in channels:
        by_topic.setdefault(ch.topic, []).append(ch)
    out = []
    for name, chans in by_topic.items():
        known = [counts.get(c.key) for c in chans]
        count = None if any(k is None for k in known) else sum(k for k in known if k is not None)
        out.append(TopicInfo(name, chans[0].msgtype, count, tuple(chans)))
    return out


#: A chunk that decompressed and passed its checks, but holds a record that runs past its end.
DAMAGED_INSIDE = "chunks with a damaged record inside (the rest of each such chunk is lost)"
