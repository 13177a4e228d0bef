"""Tests of the index-free ROS 1 bag salvage reader."""

from __future__ import annotations

import itertools
import os
import random
import struct
from collections.abc import Collection
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.rosbag1 import Reader, Writer
from rosbags.typesys import Stores, get_typestore

from pcavoid.errors import LogError
from pcavoid.io.ros1_salvage import MAX_HEADER_LEN, Ros1SalvageReader
from tests.conftest import REAL_LOGS

HOKUYO = REAL_LOGS / "ros1" / "hokuyo_scan_matcher_demo.bag"
MAGIC = b"#ROSBAG V2.0\n"
STRING = "std_msgs/msg/String"
TYPESTORE = get_typestore(Stores.ROS1_NOETIC)

Message = tuple[str, int, bytes]

COMPRESSIONS: dict[str, Writer.CompressionFormat | None] = {
    "none": None,
    "bz2": Writer.CompressionFormat.BZ2,
    "lz4": Writer.CompressionFormat.LZ4,
}


# -- helpers ----------------------------------------------------------------------------


def string_msg(text: str) -> bytes:
    cls = TYPESTORE.types[STRING]
    return bytes(TYPESTORE.serialize_ros1(cls(data=text), STRING))


def write_bag(
    path: Path,
    compression: str = "none",
    *,
    count: int = 60,
    threshold: int = 1000,
    topics: tuple[str, ...] = ("/a", "/b"),
) -> list[Message]:
    """Write a bag with rosbags' writer; the (topic, time, bytes) written, in order."""
    writer = Writer(path)
    fmt = COMPRESSIONS[compression]
    if fmt is not None:
        writer.set_compression(fmt)
    writer.chunk_threshold = threshold
    written: list[Message] = []
    with writer:
        conns = [writer.add_connection(t, STRING, typestore=TYPESTORE) for t in topics]
        for i in range(count):
            conn = conns[i % len(conns)]
            time_ns = 1_600_000_000_000_000_000 + i * 10_000_000 + i % 7
            data = string_msg(f"message {i} " + "x" * (i % 13))
            writer.write(conn, time_ns, data)
            written.append((conn.topic, time_ns, data))
    return written


def rosbags_messages(path: Path) -> list[Message]:
    with Reader(path) as reader:
        return [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]


def salvage(
    path: Path,
    topics: Collection[str] | None = None,
    start: int | None = None,
    stop: int | None = None,
) -> tuple[list[Message], Ros1SalvageReader]:
    reader = Ros1SalvageReader(path)
    got = [(c.topic, t, bytes(d)) for c, t, d in reader.messages(topics, start, stop)]
    return got, reader


def fields(**values: bytes) -> bytes:
    out = b""
    for name, value in values.items():
        item = name.encode() + b"=" + value
        out += struct.pack("<I", len(item)) + item
    return out


def record(header: bytes, data: bytes = b"") -> bytes:
    return struct.pack("<I", len(header)) + header + struct.pack("<I", len(data)) + data


def top_records(raw: bytes) -> list[tuple[int, int, int, dict[bytes, bytes]]]:
    """(op, data_pos, data_len, header fields) of the top-level records of a sound bag."""
    out = []
    pos = len(MAGIC)
    while pos < len(raw):
        (hlen,) = struct.unpack_from("<I", raw, pos)
        hdr: dict[bytes, bytes] = {}
        i = pos + 4
        while i < pos + 4 + hlen:
            (flen,) = struct.unpack_from("<I", raw, i)
            name, _, value = raw[i + 4 : i + 4 + flen].partition(b"=")
            hdr[name] = value
            i += 4 + flen
        (dlen,) = struct.unpack_from("<I", raw, pos + 4 + hlen)
        data_pos = pos + 8 + hlen
        out.append((hdr[b"op"][0], data_pos, dlen, hdr))
        pos = data_pos + dlen
    return out


def chunk_spans(raw: bytes) -> list[tuple[int, int]]:
    """(start, end) time of each chunk, in file order, from the chunk-info records."""

    def ns(value: bytes) -> int:
        secs, nsecs = struct.unpack("<II", value)
        return int(secs) * 1_000_000_000 + int(nsecs)

    infos = {
        struct.unpack("<Q", h[b"chunk_pos"])[0]: (ns(h[b"start_time"]), ns(h[b"end_time"]))
        for op, _p, _l, h in top_records(raw)
        if op == 0x06
    }
    return [infos[pos] for pos in sorted(infos)]


# -- the recorded bag with a broken index -----------------------------------------------


@pytest.mark.real_logs
def test_hokuyo_bag_with_broken_index() -> None:
    if not HOKUYO.is_file():
        pytest.skip(f"{HOKUYO} is absent")
    reader = Ros1SalvageReader(HOKUYO)
    conns = reader.connections
    assert [(c.topic, c.msgtype) for c in conns] == [("/scan", "sensor_msgs/LaserScan")]
    assert conns[0].md5sum == "90c7ef2dc6895d81024acba2ac42f369"
    assert "float32 angle_min" in conns[0].msgdef
    assert reader.counts() == {conns[0].conn_id: 360}
    times = [t for _c, t, _d in reader.messages()]
    assert len(times) == 360
    assert all(a < b for a, b in itertools.pairwise(times))
    assert reader.report.messages == 360
    assert reader.report.chunks == 2
    assert "truncated record" not in reader.report.damaged
    assert reader.report.damaged.get("damaged index record", 0) >= 1


@pytest.mark.real_logs
@pytest.mark.parametrize(
    "name", ["sick_lms1xx_radar.bag", "tiago_laser.bag", "tiago_sonar.bag", "utm30_tilt_laser.bag"]
)
def test_recorded_bags_match_rosbags(name: str) -> None:
    path = REAL_LOGS / "ros1" / name
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    got, reader = salvage(path)
    # rosbags yields in time order, the salvage reader in file order.
    assert sorted(got) == sorted(rosbags_messages(path))
    assert reader.report.damaged == {}


# -- bags written by rosbags ------------------------------------------------------------


@pytest.mark.parametrize("compression", ["none", "bz2", "lz4"])
def test_same_messages_as_rosbags(tmp_path: Path, compression: str) -> None:
    path = tmp_path / "x.bag"
    written = write_bag(path, compression)
    assert len(chunk_spans(path.read_bytes())) >= 3
    got, reader = salvage(path)
    assert got == written
    assert got == rosbags_messages(path)
    assert reader.report.messages == len(written)
    assert reader.report.chunks == len(chunk_spans(path.read_bytes()))
    assert reader.report.damaged == {}
    conns = reader.connections
    assert [(c.conn_id, c.topic, c.msgtype) for c in conns] == [
        (0, "/a", "std_msgs/String"),
        (1, "/b", "std_msgs/String"),
    ]
    assert conns[0].md5sum == "992ce8a1687cec8c8bd883ec73ca41d1"
    assert conns[0].msgdef.strip() == "string data"
    assert reader.counts() == {0: 30, 1: 30}


def test_topic_filter_and_window(tmp_path: Path) -> None:
    path = tmp_path / "x.bag"
    written = write_bag(path, "lz4")
    start, stop = written[10][1], written[20][1]
    got, _ = salvage(path, start=start, stop=stop)
    assert got == written[10:20]  # half-open: start kept, stop dropped
    got, _ = salvage(path, topics=["/b"], start=start)
    assert got == [m for m in written[10:] if m[0] == "/b"]
    got, _ = salvage(path, topics="/a", stop=stop)
    assert got == [m for m in written[:20] if m[0] == "/a"]
    got, _ = salvage(path, topics=[])
    assert got == []


def test_report_after_filtered_pass_counts_whole_file(tmp_path: Path) -> None:
    path = tmp_path / "x.bag"
    written = write_bag(path, "bz2")
    got, reader = salvage(path, topics=["/a"], start=written[-1][1] + 1)
    assert got == []
    assert reader.report.messages == len(written)


def test_message_views_point_into_chunk(tmp_path: Path) -> None:
    path = tmp_path / "x.bag"
    write_bag(path, "none")
    reader = Ros1SalvageReader(path)
    kinds = {type(d) for _c, _t, d in reader.messages()}
    assert kinds == {memoryview}


# -- damage -----------------------------------------------------------------------------


@pytest.mark.parametrize("compression", ["none", "bz2", "lz4"])
def test_truncated_copy_yields_a_prefix(tmp_path: Path, compression: str) -> None:
    path = tmp_path / "x.bag"
    written = write_bag(path, compression)
    raw = path.read_bytes()
    chunks = [(p, n) for op, p, n, _h in top_records(raw) if op == 0x05]
    pos, length = chunks[len(chunks) // 2]  # cut in the middle of the middle chunk
    cut = tmp_path / "cut.bag"
    cut.write_bytes(raw[: pos + length // 2])
    got, reader = salvage(cut)
    assert 0 < len(got) < len(written)
    assert got == written[: len(got)]
    damaged = reader.report.damaged
    assert "truncated record" in damaged or "damaged chunk" in damaged
    # connections found by the first pass, though the index section is gone
    assert {c.topic for c in reader.connections} == {"/a", "/b"}


def test_truncated_after_chunks_loses_nothing(tmp_path: Path) -> None:
    path = tmp_path / "x.bag"
    written = write_bag(path, "bz2")
    raw = path.read_bytes()
    last_chunk = max((p + n) for op, p, n, _h in top_records(raw) if op == 0x05)
    cut = tmp_path / "cut.bag"
    cut.write_bytes(raw[: last_chunk + 7])
    got, reader = salvage(cut)
    assert got == written
    assert reader.report.damaged == {"truncated record": 1}


def test_flipped_byte_in_bz2_chunk(tmp_path: Path) -> None:
    path = tmp_path / "x.bag"
    written = write_bag(path, "bz2")
    raw = bytearray(path.read_bytes())
    chunks = [(p, n) for op, p, n, _h in top_records(bytes(raw)) if op == 0x05]
    spans = chunk_spans(bytes(raw))
    assert len(chunks) >= 3
    pos, length = chunks[1]
    raw[pos + length // 2] ^= 0x40
    bad = tmp_path / "bad.bag"
    bad.write_bytes(bytes(raw))
    got, reader = salvage(bad)
    lost_start, lost_end = spans[1]
    assert got == [m for m in written if not lost_start <= m[1] <= lost_end]
    assert reader.report.damaged == {"damaged chunk": 1}
    assert reader.report.chunks == len(chunks)


def test_chunk_size_disagreeing_is_damaged(tmp_path: Path) -> None:
    path = tmp_path / "x.bag"
    written = write_bag(path, "lz4")
    raw = path.read_bytes()
    _op, _pos, _len, hdr = next(r for r in top_records(raw) if r[0] == 0x05)
    old = b"size=" + hdr[b"size"]
    new = b"size=" + struct.pack("<I", struct.unpack("<I", hdr[b"size"])[0] + 1)
    bad = tmp_path / "bad.bag"
    bad.write_bytes(raw.replace(old, new, 1))
    got, reader = salvage(bad)
    first_end = chunk_spans(raw)[0][1]
    assert got == [m for m in written if m[1] > first_end]
    assert reader.report.damaged == {"damaged chunk": 1}
    # the connections of the damaged first chunk come from the index section
    assert {c.topic for c in reader.connections} == {"/a", "/b"}


def test_index_lengths_like_the_hokuyo_bag(tmp_path: Path) -> None:
    """IndexData records declaring count * 20 bytes while count * 12 follow."""
    path = tmp_path / "x.bag"
    written = write_bag(path, "none")
    raw = bytearray(path.read_bytes())
    patched = 0
    for op, data_pos, data_len, hdr in top_records(bytes(raw)):
        if op == 0x04:
            count = struct.unpack("<I", hdr[b"count"])[0]
            assert data_len == count * 12
            raw[data_pos - 4 : data_pos] = struct.pack("<I", count * 20)
            patched += 1
    bad = tmp_path / "bad.bag"
    bad.write_bytes(bytes(raw))
    with pytest.raises(AssertionError), Reader(bad) as reader:
        list(reader.messages())  # rosbags refuses it
    got, salvaged = salvage(bad)
    assert got == written
    assert salvaged.report.damaged == {"damaged index record": patched}


def test_hand_made_records(tmp_path: Path) -> None:
    conn = record(
        fields(conn=struct.pack("<I", 3), op=b"\x07", topic=b"/t"),
        fields(type=b"std_msgs/String", md5sum=b"abc", message_definition=b"string data"),
    )

    def msg(cid: int, secs: int, data: bytes) -> bytes:
        hdr = fields(conn=struct.pack("<I", cid), op=b"\x02", time=struct.pack("<II", secs, 5))
        return record(hdr, data)

    chunk_body = conn + msg(3, 1, b"one")
    good_chunk = record(
        fields(compression=b"none", op=b"\x05", size=struct.pack("<I", len(chunk_body))),
        chunk_body,
    )
    strange_chunk = record(fields(compression=b"zstd", op=b"\x05", size=struct.pack("<I", 3)), b"abc")
    no_equals = struct.pack("<I", 5) + b"opXXX"
    bag = (
        MAGIC
        + record(fields(op=b"\x03"), b" " * 10)
        + good_chunk
        + strange_chunk
        + record(no_equals, b"data")  # a field without '='
        + record(fields(op=b"\x42"), b"?")  # an unknown op
        + record(b"", b"")  # an empty record
        + msg(3, 2, b"two")  # a top-level message (unchunked writer)
        + msg(9, 3, b"orphan")  # no connection 9 anywhere
    )
    path = tmp_path / "hand.bag"
    path.write_bytes(bag)
    reader = Ros1SalvageReader(path)
    assert reader.connections[0].topic == "/t"
    assert reader.counts() == {3: 2}
    got = [(c.conn_id, t, bytes(d)) for c, t, d in reader.messages()]
    assert got == [(3, 1_000_000_005, b"one"), (3, 2_000_000_005, b"two")]
    assert reader.report.damaged == {
        "unknown compression": 1,
        "damaged record": 2,
        "unknown record": 1,
        "unknown connection": 1,
    }
    assert reader.report.messages == 2
    assert reader.report.chunks == 2


def test_record_running_past_chunk_end(tmp_path: Path) -> None:
    inner = record(fields(conn=struct.pack("<I", 0), op=b"\x07", topic=b"/t"), fields(type=b"a/B"))
    inner += struct.pack("<I", 1000) + b"short"
    chunk = record(fields(compression=b"none", op=b"\x05", size=struct.pack("<I", len(inner))), inner)
    path = tmp_path / "x.bag"
    path.write_bytes(MAGIC + chunk)
    reader = Ros1SalvageReader(path)
    assert [c.topic for c in reader.connections] == ["/t"]
    assert list(reader.messages()) == []
    assert reader.report.damaged == {"damaged chunk": 1}


def test_zero_records_terminate(tmp_path: Path) -> None:
    path = tmp_path / "zeros.bag"
    path.write_bytes(MAGIC + bytes(8 * 1000))
    reader = Ros1SalvageReader(path)
    assert list(reader.messages()) == []
    assert reader.report.damaged == {"damaged record": 1000}


def test_absurd_lengths_stop_reading(tmp_path: Path) -> None:
    path = tmp_path / "x.bag"
    written = write_bag(path, "none", count=4, threshold=10**6)
    raw = path.read_bytes()
    cut = raw[: max(p + n for op, p, n, _h in top_records(raw) if op == 0x05)]
    for tail, kind in (
        (struct.pack("<I", 0xFFFFFFFF), "truncated record"),  # header_len past the end
        (b"\x01\x00", "truncated record"),  # not even a header_len
        (struct.pack("<I", MAX_HEADER_LEN + 1) + bytes(MAX_HEADER_LEN + 100), "damaged record"),
        (record(fields(op=b"\x04"))[:-4] + struct.pack("<I", 0xFFFFFFF0), "truncated record"),
    ):
        bad = tmp_path / "bad.bag"
        bad.write_bytes(cut + tail)
        got, reader = salvage(bad)
        assert got == written
        assert reader.report.damaged == {kind: 1}


def test_magic_only_is_an_empty_bag(tmp_path: Path) -> None:
    path = tmp_path / "x.bag"
    path.write_bytes(MAGIC)
    reader = Ros1SalvageReader(path)
    assert reader.connections == []
    assert list(reader.messages()) == []
    assert reader.report.damaged == {}


# -- not a bag --------------------------------------------------------------------------


def test_version_12_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "old.bag"
    path.write_bytes(b"#ROSRECORD V1.2\n" + bytes(100))
    with pytest.raises(LogError) as info:
        Ros1SalvageReader(path)
    message = str(info.value)
    assert str(path) in message
    assert "V1.2" in message
    assert "\n" not in message


@pytest.mark.parametrize(
    "content",
    [b"", b"#ROSBAG V2", b"\x89MCAP0\r\n" + bytes(50), b"SQLite format 3\x00" + bytes(50)],
)
def test_not_a_bag(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "x.bag"
    path.write_bytes(content)
    with pytest.raises(LogError, match=r"x\.bag"):
        Ros1SalvageReader(path)


def test_random_bytes_and_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "noise.bag"
    path.write_bytes(random.Random(1).randbytes(5000))
    with pytest.raises(LogError, match="noise"):
        Ros1SalvageReader(path)
    with pytest.raises(LogError, match="missing"):
        Ros1SalvageReader(tmp_path / "missing.bag")
    with pytest.raises(LogError):
        Ros1SalvageReader(tmp_path)


def test_file_replaced_between_passes(tmp_path: Path) -> None:
    path = tmp_path / "x.bag"
    write_bag(path)
    reader = Ros1SalvageReader(path)
    path.write_bytes(b"garbage")
    with pytest.raises(LogError):
        reader.counts()


# -- fuzzing ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def fuzz_bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[bytes, list[Message]]]:
    base = tmp_path_factory.mktemp("fuzz")
    out = {}
    for compression in COMPRESSIONS:
        path = base / f"{compression}.bag"
        written = write_bag(path, compression, count=24, threshold=300)
        out[compression] = (path.read_bytes(), written)
    return out


@settings(max_examples=200, deadline=None)
@given(
    compression=st.sampled_from(sorted(COMPRESSIONS)),
    cut=st.floats(0.0, 1.0),
    flips=st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(1, 255)), max_size=4),
)
def test_fuzzed_bags_never_crash(
    fuzz_bags: dict[str, tuple[bytes, list[Message]]],
    tmp_path_factory: pytest.TempPathFactory,
    compression: str,
    cut: float,
    flips: list[tuple[float, int]],
) -> None:
    raw, written = fuzz_bags[compression]
    data = bytearray(raw[: int(len(raw) * cut)])
    skip = 4096 if len(data) > 4096 else 0  # mostly flip past the bag header's padding
    for where, mask in flips:
        if data:
            data[min(skip + int((len(data) - skip) * where), len(data) - 1)] ^= mask
    path = tmp_path_factory.getbasetemp() / f"fuzzed-{os.getpid()}.bag"
    path.write_bytes(bytes(data))
    try:
        reader = Ros1SalvageReader(path)
        conns = reader.connections
        got = [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]
    except LogError:
        assert bytes(data[: len(MAGIC)]) != MAGIC
        return
    assert reader.report.messages >= len(got)
    assert sum(reader.counts().values()) == reader.report.messages
    assert all(c.conn_id in reader.counts() for c in conns)
    if not flips:
        assert got == written[: len(got)]
