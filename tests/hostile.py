"""Builders of hostile logs (small on disk, huge or slow when read naively) and a CLI runner
that measures the time and peak memory of one ``pcavoid`` process.

The logs are made with the real record writers (``mcap.records``, rosbags' serialisers and
bag writer) and the real compressors, streamed: the bombs are never held uncompressed here.
"""

from __future__ import annotations

import math
import os
import resource
import shutil
import signal
import struct
import subprocess
import sys
import time
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pcavoid.core.records import Scan
from pcavoid.io.writers import LaserScanSerializer
from pcavoid.sim.scenes import profile_scan

T0 = 1_700_000_000_000_000_000
MIB = 1 << 20

#: Peak memory a hostile input may cost a pcavoid process (the issue asks for "well under 1.5 GB").
PEAK_BUDGET_MB = 700.0


def scans(n: int = 20, topic: str = "/scan") -> list[Scan]:
    r = np.linspace(1.0, 6.0, 36)
    return [profile_scan(np.roll(r, k), time_ns=T0 + k * 100_000_000, topic=topic) for k in range(n)]


# --- MCAP, record by record ------------------------------------------------------------------


def message_record(channel_id: int, log_time: int, data: bytes, sequence: int = 0) -> bytes:
    from mcap.data_stream import RecordBuilder
    from mcap.records import Message

    b = RecordBuilder()
    Message(
        channel_id=channel_id, log_time=log_time, data=data, publish_time=log_time, sequence=sequence
    ).write(b)
    return bytes(b.end())  # type: ignore[no-untyped-call]


def zstd_stream(pieces: Iterable[bytes], size: int) -> bytes:
    """``pieces`` (``size`` bytes in all) zstd-compressed as one frame, without joining them."""
    import zstandard

    obj = zstandard.ZstdCompressor(level=1).compressobj(size=size)
    out = [obj.compress(p) for p in pieces]
    out.append(obj.flush())
    return b"".join(out)


def repeated(record: bytes, total: int, block: int = MIB) -> tuple[list[bytes], int]:
    """Pieces repeating ``record`` ``total // len(record)`` times (the same block object reused)."""
    count = total // len(record)
    per = max(1, block // len(record))
    pieces = [record * per] * (count // per)
    if count % per:
        pieces.append(record * (count % per))
    return pieces, count * len(record)


@dataclass
class ChunkSpec:
    """A chunk to write: its compressed records, sizes, CRC (0: none) and times."""

    data: bytes
    size: int
    start: int
    end: int
    compression: str = "zstd"
    crc: int = 0
    messages: int = 1
    index: list[tuple[int, int]] | None = None  # (log time, offset) of channel 1's messages


@dataclass(frozen=True)
class ChannelSpec:
    id: int
    topic: str
    schema_name: str = "sensor_msgs/msg/LaserScan"
    schema: bytes = b""  # default: the standard LaserScan definition


def scan_schema() -> bytes:
    return LaserScanSerializer("cdr").msgdef.encode()


def plain_chunk(records: Sequence[bytes], start: int, end: int) -> ChunkSpec:
    """An honest zstd chunk of ``records`` (with its CRC), as the ``mcap`` writer makes one."""
    data = b"".join(records)
    offsets = np.cumsum([0, *(len(r) for r in records[:-1])]).tolist()
    index = [(struct.unpack_from("<Q", r, 15)[0], at) for r, at in zip(records, offsets, strict=True)]
    packed = zstd_stream([data], len(data))
    return ChunkSpec(packed, len(data), start, end, crc=zlib.crc32(data), messages=len(records), index=index)


def scan_chunk(scans_: Sequence[Scan], channel_id: int = 1) -> ChunkSpec:
    ser = LaserScanSerializer("cdr")
    records = [message_record(channel_id, s.time_ns, ser(s), k) for k, s in enumerate(scans_)]
    return plain_chunk(records, scans_[0].time_ns, scans_[-1].time_ns)


def write_raw_mcap(
    path: Path,
    chunks: Sequence[ChunkSpec],
    *,
    channels: Sequence[ChannelSpec] = (ChannelSpec(1, "/scan"),),
    indexed: bool = True,
    chunk_indexes: bool = True,
) -> Path:
    """An MCAP file whose chunks are exactly ``chunks`` (any sizes, any content).

    With ``indexed`` it has a summary (schemas, channels, chunk indexes, statistics), as the
    ``mcap`` writer makes it (a chunk's message index lists its ``index``, when it has one);
    without, it ends after the data section (readers then go through the records from the
    start). Without ``chunk_indexes`` the summary lists schemas and channels only (as the
    ``mcap`` writer's ``IndexType.NONE``).
    """
    from mcap.data_stream import RecordBuilder
    from mcap.records import (
        Channel,
        Chunk,
        ChunkIndex,
        DataEnd,
        Footer,
        Header,
        MessageIndex,
        Schema,
        Statistics,
    )

    schemas = [
        Schema(id=c.id, name=c.schema_name, encoding="ros2msg", data=c.schema or scan_schema())
        for c in channels
    ]
    chans = [
        Channel(id=c.id, topic=c.topic, message_encoding="cdr", schema_id=c.id, metadata={}) for c in channels
    ]
    b = RecordBuilder()
    b.write(b"\x89MCAP0\r\n")
    Header(profile="ros2", library="pcavoid-tests").write(b)
    for rec in [*schemas, *chans]:
        rec.write(b)
    indexes = []
    for spec in chunks:
        start = b.count
        Chunk(
            compression=spec.compression,
            data=spec.data,
            message_start_time=spec.start,
            message_end_time=spec.end,
            uncompressed_crc=spec.crc,
            uncompressed_size=spec.size,
        ).write(b)
        length = b.count - start
        offsets = {}
        if spec.index is not None:
            offsets[1] = b.count
            MessageIndex(channel_id=1, records=spec.index).write(b)
        indexes.append(
            ChunkIndex(
                message_start_time=spec.start,
                message_end_time=spec.end,
                chunk_start_offset=start,
                chunk_length=length,
                message_index_offsets=offsets,
                message_index_length=b.count - start - length,
                compression=spec.compression,
                compressed_size=len(spec.data),
                uncompressed_size=spec.size,
            )
        )
    DataEnd(data_section_crc=0).write(b)
    summary_start = b.count
    if indexed:
        for rec in [*schemas, *chans, *(indexes if chunk_indexes else [])]:
            rec.write(b)
        total = sum(c.messages for c in chunks)
        Statistics(
            message_count=total,
            schema_count=len(schemas),
            channel_count=len(chans),
            attachment_count=0,
            metadata_count=0,
            chunk_count=len(chunks),
            message_start_time=min(c.start for c in chunks),
            message_end_time=max(c.end for c in chunks),
            channel_message_counts={channels[0].id: total},
        ).write(b)
    Footer(summary_start=summary_start if indexed else 0, summary_offset_start=0, summary_crc=0).write(b)
    b.write(b"\x89MCAP0\r\n")
    path.write_bytes(bytes(b.end()))  # type: ignore[no-untyped-call]
    return path


def scan_bomb_chunk(chunk_bytes: int, t: int) -> ChunkSpec:
    """A zstd chunk of ``chunk_bytes``: one LaserScan message record repeated."""
    rec = message_record(1, t, LaserScanSerializer("cdr")(scans(1)[0]))
    pieces, size = repeated(rec, chunk_bytes)
    # the message index lists the first message only: enough for a reader to open the chunk
    return ChunkSpec(zstd_stream(pieces, size), size, t, t, messages=size // len(rec), index=[(t, 0)])


def scan_bomb_mcap(
    path: Path,
    chunk_bytes: int,
    chunks: int,
    *,
    indexed: bool = True,
    chunk_indexes: bool = True,
    overlap: bool = False,
) -> Path:
    """Ten honest scans, then ``chunks`` zstd chunks of ``chunk_bytes`` each (one scan repeated);
    with ``overlap`` the bombs' time ranges overlap the honest chunk's (a merge is needed)."""
    first = scan_chunk(scans(10))
    specs = [scan_bomb_chunk(chunk_bytes, T0 + (k + 1) * 10**10) for k in range(chunks)]
    if overlap:
        for spec in specs:
            spec.start = T0
    return write_raw_mcap(path, [first, *specs], indexed=indexed, chunk_indexes=chunk_indexes)


def cdr_scan_head(
    beams: int, stamp_ns: int, *, angle_increment: float = 1e-4, frame_id: str = "laser"
) -> bytes:
    """The CDR bytes of a standard LaserScan up to (and with) its ranges count."""
    frame = frame_id.encode() + b"\0"
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    head = b"\x00\x01\x00\x00" + struct.pack("<iII", sec, nanosec, len(frame)) + frame
    head += b"\0" * ((4 - (len(head) - 4) % 4) % 4)
    amin = -angle_increment * beams / 2
    body = struct.pack("<7fI", amin, -amin, angle_increment, 0.0, 0.1, 0.05, 30.0, beams)
    return head + body


def huge_scan_mcap(path: Path, beams: int, scans_: int = 2) -> Path:
    """Ten honest scans, then ``scans_`` LaserScans of ``beams`` beams each (all 1 m), one per
    zstd chunk (streamed: a scan of 2.6e8 beams is never held here)."""
    specs = [scan_chunk(scans(10))]
    for k in range(scans_):
        t = T0 + 10**10 + k * 100_000_000
        payload_head = cdr_scan_head(beams, t, angle_increment=2 * math.pi / beams)
        payload_size = len(payload_head) + 4 * beams + 4  # ranges, then an empty intensities array
        rec_head = struct.pack("<BQHIQQ", 0x05, 22 + payload_size, 1, k, t, t)
        ones = np.ones(MIB // 4, np.float32).tobytes()
        pieces = [rec_head + payload_head]
        left = 4 * beams
        while left:
            pieces.append(ones[: min(left, len(ones))])
            left -= len(pieces[-1])
        pieces.append(b"\0\0\0\0")
        size = sum(len(p) for p in pieces)
        specs.append(ChunkSpec(zstd_stream(pieces, size), size, t, t))
    return write_raw_mcap(path, specs)


# --- ROS 1 bags --------------------------------------------------------------------------------


def ros1_fields(fields: dict[str, bytes]) -> bytes:
    return b"".join(struct.pack("<I", len(k) + 1 + len(v)) + k.encode() + b"=" + v for k, v in fields.items())


def ros1_record(fields: dict[str, bytes], data: bytes) -> bytes:
    header = ros1_fields(fields)
    return struct.pack("<I", len(header)) + header + struct.pack("<I", len(data)) + data


def ros1_bomb_bag(path: Path, chunk_bytes: int, *, declared: int | None = None) -> Path:
    """A real rosbags bag of 20 scans (lz4 chunks) whose index is damaged, with one more lz4
    chunk inserted before them that expands to ``chunk_bytes`` (one LaserScan record repeated);
    that chunk's ``size`` field says ``declared`` (default: the truth)."""
    import lz4.frame

    from pcavoid.io.writers import write_ros1_bag

    write_ros1_bag(path, scans(20), compression="lz4")
    data = bytearray(path.read_bytes())
    at = data.find(b"index_pos=")  # the bag header's: pointing nowhere, rosbags refuses the bag
    struct.pack_into("<Q", data, at + len(b"index_pos="), 2**40)
    ser = LaserScanSerializer("ros1")
    secs, nsecs = divmod(T0 + 10**10, 1_000_000_000)
    msg = ros1_record(
        {"op": b"\x02", "conn": struct.pack("<I", 0), "time": struct.pack("<II", secs, nsecs)},
        ser(scans(1)[0]),
    )
    pieces, size = repeated(msg, chunk_bytes)
    comp = lz4.frame.LZ4FrameCompressor()
    parts = [comp.begin(size), *(comp.compress(p) for p in pieces), comp.flush()]
    chunk = ros1_record(
        {
            "op": b"\x05",
            "compression": b"lz4",
            "size": struct.pack("<I", size if declared is None else declared),
        },
        b"".join(parts),
    )
    (hlen,) = struct.unpack_from("<I", data, len(b"#ROSBAG V2.0\n"))
    (dlen,) = struct.unpack_from("<I", data, len(b"#ROSBAG V2.0\n") + 4 + hlen)
    header_end = len(b"#ROSBAG V2.0\n") + 8 + hlen + dlen
    path.write_bytes(bytes(data[:header_end]) + chunk + bytes(data[header_end:]))
    return path


def ros1_records(data: bytes, pos: int = len(b"#ROSBAG V2.0\n")) -> list[tuple[int, int, bytes, bytes]]:
    """``(start, end, header, data)`` of the top-level records of a ROS 1 bag from ``pos`` on."""
    out = []
    while pos < len(data):
        (hlen,) = struct.unpack_from("<I", data, pos)
        header = data[pos + 4 : pos + 4 + hlen]
        (dlen,) = struct.unpack_from("<I", data, pos + 4 + hlen)
        body = data[pos + 8 + hlen : pos + 8 + hlen + dlen]
        out.append((pos, pos + 8 + hlen + dlen, header, body))
        pos += 8 + hlen + dlen
    return out


def ros1_tf_bomb_bag(path: Path, chunk_bytes: int) -> Path:
    """A healthy, indexed bag (rosbags' writer, one message per lz4 chunk): 20 scans, then a
    /tf_static message in the last chunk, which is then grown to ``chunk_bytes`` of lz4 (the
    message first, zeros after); the bag header's index position is moved to match."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(
        get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage")
    )
    t = store.types
    ser = LaserScanSerializer("ros1")
    writer = Writer(path)
    writer.set_compression(Writer.CompressionFormat.LZ4)
    writer.chunk_threshold = 1  # every message closes its chunk
    with writer:
        scan_conn = writer.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ser.store)
        tf_conn = writer.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=store, latching=1)
        for s in scans(20):
            writer.write(scan_conn, s.time_ns, ser(s))
        stamp = t["builtin_interfaces/msg/Time"](sec=1, nanosec=0)
        ts = t["geometry_msgs/msg/TransformStamped"](
            header=t["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="base_link"),
            child_frame_id="laser",
            transform=t["geometry_msgs/msg/Transform"](
                translation=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                rotation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            ),
        )
        msg = t["tf2_msgs/msg/TFMessage"](transforms=[ts])
        writer.write(tf_conn, T0 + 10**10, store.serialize_ros1(msg, "tf2_msgs/msg/TFMessage"))
    path.write_bytes(grow_last_ros1_chunk(path.read_bytes(), chunk_bytes))
    return path


def grow_last_ros1_chunk(data: bytes, chunk_bytes: int) -> bytes:
    """A ROS 1 bag whose last lz4 chunk is grown to ``chunk_bytes`` uncompressed (its records
    first, zeros after: lz4 keeps it small on disk), the bag header's index position moved."""
    import lz4.frame

    records = ros1_records(data)
    start, end, header, body = next(r for r in reversed(records) if b"op=\x05" in r[2])
    inner = lz4.frame.decompress(body)
    pieces = [inner, *([b"\0" * MIB] * ((chunk_bytes - len(inner)) // MIB))]
    size = sum(len(p) for p in pieces)
    comp = lz4.frame.LZ4FrameCompressor()
    bomb = b"".join([comp.begin(size), *(comp.compress(p) for p in pieces), comp.flush()])
    at = header.find(b"size=") + len(b"size=")
    header = header[:at] + struct.pack("<I", size) + header[at + 4 :]
    chunk = struct.pack("<I", len(header)) + header + struct.pack("<I", len(bomb)) + bomb
    out = bytearray(data[:start] + chunk + data[end:])
    at = out.find(b"index_pos=") + len(b"index_pos=")  # in the bag header, before the chunks
    (index_pos,) = struct.unpack_from("<Q", out, at)
    struct.pack_into("<Q", out, at, index_pos + len(chunk) - (end - start))
    return bytes(out)


def ros1_only_chunk_bag(path: Path, chunk_bytes: int, *, index: bool = True, cut: bool = False) -> Path:
    """A bag of 20 scans in one lz4 chunk (rosbags' writer), grown to ``chunk_bytes``
    uncompressed. Without ``index`` the bag header's index position points nowhere (the bag is
    read sequentially); with ``cut`` the file ends after the chunk, so its connection records,
    inside the chunk, are all the bag has: it has no topics but those the chunk would give."""
    from pcavoid.io.writers import write_ros1_bag

    write_ros1_bag(path, scans(20), compression="lz4")
    out = bytearray(grow_last_ros1_chunk(path.read_bytes(), chunk_bytes))
    if not index:
        at = out.find(b"index_pos=") + len(b"index_pos=")
        struct.pack_into("<Q", out, at, 2**40)
    if cut:
        chunk_end = next(
            end for _start, end, header, _body in ros1_records(bytes(out)) if b"op=\x05" in header
        )
        out = out[:chunk_end]
    path.write_bytes(bytes(out))
    return path


# --- running the installed command -----------------------------------------------------------


@dataclass
class Run:
    code: int
    stdout: str
    stderr: str
    seconds: float  # wall time
    cpu_seconds: float  # user + system time of the process (steady on a busy machine)
    peak_mb: float  # the process's peak resident memory (NaN where the OS does not say)


def pcavoid_command() -> list[str]:
    """The installed ``pcavoid`` script beside this interpreter, or the module through it."""
    script = Path(sys.executable).parent / "pcavoid"
    if script.exists():
        return [str(script)]
    found = shutil.which("pcavoid")
    if found:
        return [found]
    return [sys.executable, "-c", "from pcavoid_cli.main import main; main()"]


def _limit_memory() -> None:  # in the child: a runaway allocation fails instead of taking the machine
    limit = 6 << 30
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))


def run_cli(args: Sequence[str], tmp: Path, timeout: float = 60.0) -> Run:
    """Run ``pcavoid ARGS`` in a fresh process; its exit code, output, wall time and peak RSS."""
    out, err = tmp / "stdout.txt", tmp / "stderr.txt"
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    t = time.perf_counter()
    with out.open("wb") as fo, err.open("wb") as fe:
        proc = subprocess.Popen(
            [*pcavoid_command(), *args],
            stdout=fo,
            stderr=fe,
            cwd=tmp,
            env=env,
            preexec_fn=_limit_memory if sys.platform.startswith("linux") else None,
        )
        status, usage = 0, None
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() - t > timeout:
                proc.send_signal(signal.SIGKILL)
                _pid, status, usage = os.wait4(proc.pid, 0)
                break
            time.sleep(0.01)
    seconds = time.perf_counter() - t
    proc.returncode = os.waitstatus_to_exitcode(status)
    peak = usage.ru_maxrss / 1024 if sys.platform.startswith("linux") else math.nan
    stdout, stderr = out.read_text(errors="replace"), err.read_text(errors="replace")
    return Run(proc.returncode, stdout, stderr, seconds, usage.ru_utime + usage.ru_stime, peak)
