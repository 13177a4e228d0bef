"""ROS 1 bags and ROS 2 bag folders through rosbags (:class:`RosbagsLog`); a healthy ROS 1 bag's
chunks are read in bulk by pcavoid (:mod:`pcavoid.io.ros1_chunks`)."""

from __future__ import annotations

import re
from collections.abc import Collection, Iterator
from pathlib import Path
from typing import IO, Any

from pcavoid.errors import LogError
from pcavoid.io.limits import MAX_CHUNK_BYTES
from pcavoid.io.reader import (
    DAMAGED_INSIDE,
    Channel,
    RawBlock,
    RawMessage,
    ReadProblems,
    TopicInfo,
    group_topics,
)
from pcavoid.text import one_line


class RosbagsLog:
    """ROS 1 ``.bag`` files and ROS 2 bag folders (sqlite3 or MCAP storage), via rosbags."""

    def __init__(self, path: Path) -> None:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        self.path = path
        self.problems = ReadProblems()
        self._bad_chunks: set[int] = set()  # positions of the damaged chunks met (each counted once)
        if path.is_dir():  # a ROS 2 bag: its metadata.yaml is checked before rosbags reads it
            from pcavoid.io.ros2meta import check_connections, check_metadata

            check_metadata(path)
        self._reader = AnyReader([path], default_typestore=get_typestore(Stores.LATEST))
        try:
            self._reader.open()
        except Exception as err:
            raise LogError(f"{path}: {rosbags_reason(err)}") from err
        if path.is_dir():
            try:
                check_connections(path, self._reader.connections)
            except LogError:
                self._reader.close()
                raise
        self.format = f"ros2 bag ({_storage(path)})" if self._reader.is2 else "ros1 bag"
        if self._reader.is2:
            try:
                _check_mcap_storage(path)
            except LogError:
                self._reader.close()
                raise
        self._conns: dict[int, Any] = {}
        channels = []
        counts: dict[int, int | None] = {}
        for conn in self._reader.connections:
            encoding = "ros1" if not self._reader.is2 else getattr(conn.ext, "serialization_format", "cdr")
            ch = Channel(
                key=conn.id,
                topic=conn.topic,
                msgtype=conn.msgtype,
                encoding=encoding,
                msgdef=conn.msgdef.data if conn.msgdef is not None else "",
                digest=conn.digest if not self._reader.is2 else "",
            )
            self._conns[conn.id] = (conn, ch)
            channels.append(ch)
            counts[conn.id] = conn.msgcount
        self._topics = group_topics(channels, counts)

    @property
    def topics(self) -> list[TopicInfo]:
        return self._topics

    @property
    def start_ns(self) -> int | None:
        if not any(t.count for t in self._topics):
            return None
        return int(self._reader.start_time)

    def messages(
        self, topics: Collection[str], start: int | None = None, stop: int | None = None
    ) -> Iterator[RawMessage]:
        """Messages in log-time order. A ROS 1 bag's chunks are read by pcavoid (every limit and
        check of :meth:`stream` applies) and merged by log time; ROS 2 bags go through rosbags."""
        names = set(topics)
        infos = self._chunk_infos()
        if infos is not None:
            yield from self._merged(names, infos, start, stop)
            return
        conns = [conn for conn, ch in self._conns.values() if ch.topic in names]
        if not conns:
            return
        try:
            for conn, time_ns, raw in self._reader.messages(connections=conns, start=start, stop=stop):
                yield RawMessage(self._conns[conn.id][1], time_ns, raw)
        except LogError:
            raise
        except Exception as err:
            raise LogError(f"{self.path}: {rosbags_reason(err)}") from err

    def _chunk_infos(self) -> list[Any] | None:
        """The chunk infos of a (single) ROS 1 bag, as rosbags read them; ``None`` otherwise."""
        if self._reader.is2 or len(self._reader.readers) != 1:
            return None
        infos = getattr(self._reader.readers[0], "chunk_infos", None)
        return list(infos) if infos else None

    def _wanted(self, names: set[str]) -> set[int]:
        return {cid for cid, (_conn, ch) in self._conns.items() if ch.topic in names}

    def _read_info(
        self, f: IO[bytes], info: Any, wanted: set[int], start: int | None, stop: int | None, size: int
    ) -> bytes | memoryview | None:
        """A chunk's records, or ``None`` (out of the window, nothing wanted, or damaged: counted)."""
        from pcavoid.io.ros1_chunks import read_chunk

        if (start is not None and info.end_time < start) or (stop is not None and info.start_time >= stop):
            return None
        if not any(cid in wanted for cid in info.connection_counts):
            return None
        try:
            return read_chunk(f, info.pos, size)
        except ValueError as err:
            if info.pos not in self._bad_chunks:  # a chunk read twice (TF, then scans) counts once
                self._bad_chunks.add(info.pos)
                self.problems.add(f"damaged chunks skipped ({err})")
            lost = sum(n for cid, n in info.connection_counts.items() if cid in wanted)
            if lost:
                self.problems.add("messages lost in damaged chunks", lost)
            return None

    def _merged(
        self, names: set[str], infos: list[Any], start: int | None, stop: int | None
    ) -> Iterator[RawMessage]:
        from pcavoid.io.mcap_chunks import copied, merge_chunks
        from pcavoid.io.ros1_chunks import chunk_messages

        wanted = self._wanted(names)
        if not wanted:
            return
        size = self.path.stat().st_size
        with self.path.open("rb") as f:

            def load(info: Any) -> list[tuple[int, int, bytes]]:
                data = self._read_info(f, info, wanted, start, stop, size)
                if data is None:
                    return []
                found, cut = copied(chunk_messages(data, wanted, start, stop))
                if cut:
                    self.problems.add(DAMAGED_INSIDE)
                return found

            try:
                for t, cid, payload in merge_chunks(infos, lambda c: c.start_time, load):
                    yield RawMessage(self._conns[cid][1], t, payload)
            except LogError as err:
                raise LogError(f"{self.path}: {err}") from err

    def stream(
        self, topics: Collection[str], start: int | None = None, stop: int | None = None
    ) -> Iterator[RawMessage | RawBlock]:
        infos = self._chunk_infos()
        if infos is None:
            yield from self.messages(topics, start, stop)
            return
        from pcavoid.io.mcap_chunks import Block
        from pcavoid.io.ros1_chunks import chunk_messages, chunks_in_order

        chunks = chunks_in_order(infos)
        if chunks is None:  # chunks overlap in time: messages() merges them
            yield from self.messages(topics, start, stop)
            return
        wanted = self._wanted(set(topics))
        size = self.path.stat().st_size
        try:
            with self.path.open("rb") as f:
                for info in chunks:
                    data = self._read_info(f, info, wanted, start, stop, size)
                    if data is None:
                        continue
                    try:
                        for item in chunk_messages(data, wanted, start, stop):
                            ch = self._conns[item.channel_id][1]
                            if isinstance(item, Block):
                                yield RawBlock(ch, item.time_ns, item.rows)
                            else:
                                yield RawMessage(ch, item.time_ns, item.data)
                    except LogError:
                        self.problems.add(DAMAGED_INSIDE)
        except LogError as err:
            raise LogError(f"{self.path}: {err}") from err

    def close(self) -> None:
        self._reader.close()


def _check_mcap_storage(path: Path) -> None:
    """Refuse a ROS 2 bag whose MCAP storage holds a chunk above the limit: rosbags would
    decompress it whole (it cannot be told to skip one)."""
    from pcavoid.io.mcap_scan import largest_chunk

    for storage in sorted(path.glob("*.mcap")) if path.is_dir() else []:
        with storage.open("rb") as f:
            declared = largest_chunk(f, storage.stat().st_size)
        if declared > MAX_CHUNK_BYTES:
            raise LogError(
                f"{path}: its storage file {storage.name} holds a chunk declaring {declared} bytes "
                f"uncompressed (more than the {MAX_CHUNK_BYTES >> 20} MiB limit); not read"
            )


def _storage(path: Path) -> str:
    meta = path / "metadata.yaml"
    try:
        text = meta.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return "unknown storage"
    match = re.search(r"storage_identifier:\s*(\S+)", text)
    return match.group(1) if match else "unknown storage"


def rosbags_reason(err: BaseException) -> str:
    if isinstance(err, AssertionError) or not str(err).strip():
        return f"rosbags cannot read it ({type(err).__name__} in its reader: the bag's index looks damaged)"
    return one_line(err, 2)
