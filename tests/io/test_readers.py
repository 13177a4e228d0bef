from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from pcavoid_cli.main import main

from pcavoid.core import config_grid, parse_kernel
from pcavoid.core.records import Scan
from pcavoid.errors import LogError, TopicError
from pcavoid.frames.spec import RunSpec
from pcavoid.io.laserscan import (
    ROS1_LASERSCAN_MSGDEF,
    ROS2_LASERSCAN_MSGDEF,
    decode_cdr_fast,
    is_standard,
    make_decoder,
    make_slow_decoder,
)
from pcavoid.io.scans import iter_scans, select_topics
from pcavoid.io.sources import open_log
from pcavoid.io.writers import LaserScanSerializer, write_mcap, write_ros1_bag, write_ros2_bag
from pcavoid.jobs.replay import replay
from pcavoid.sim.scenes import corridor_run, profile_scan
from tests.conftest import REAL_SCAN_LOGS, SAMPLE_CORRIDOR_LOGS, SAMPLES, real_log

WRITERS = {
    "mcap-cdr": lambda p, s: write_mcap(p / "log.mcap", s),
    "mcap-ros1": lambda p, s: write_mcap(p / "log.mcap", s, encoding="ros1", compression="lz4"),
    "mcap-uncompressed": lambda p, s: write_mcap(p / "log.mcap", s, compression="none"),
    "ros1": lambda p, s: write_ros1_bag(p / "log.bag", s),
    "ros1-bz2": lambda p, s: write_ros1_bag(p / "log.bag", s, compression="bz2"),
    "ros2-sqlite3": lambda p, s: write_ros2_bag(p / "bag", s),
    "ros2-mcap": lambda p, s: write_ros2_bag(p / "bag", s, storage="mcap"),
}


def _only(tmp: Path) -> Path:
    (path,) = [p for p in tmp.iterdir() if not p.name.startswith(".")]
    return path


def _read(
    path: Path, topics: tuple[str, ...] = (), start: int | None = None, stop: int | None = None
) -> list[Scan]:
    with open_log(path) as reader:
        return list(iter_scans(reader, select_topics(reader, topics), start, stop))


@pytest.mark.parametrize("kind", sorted(WRITERS))
def test_round_trip_through_each_format(tmp_path: Path, kind: str) -> None:
    written = list(corridor_run(25))
    WRITERS[kind](tmp_path, written)
    read = _read(_only(tmp_path))
    assert len(read) == 25
    for a, b in zip(written, read, strict=True):
        assert (a.topic, a.time_ns, a.stamp_ns, a.frame_id) == (b.topic, b.time_ns, b.stamp_ns, b.frame_id)
        assert np.float32(a.angle_min) == np.float32(b.angle_min)
        assert np.float32(a.angle_increment) == np.float32(b.angle_increment)
        assert np.array_equal(a.ranges, b.ranges, equal_nan=True)
        assert not b.ranges.flags.writeable


def test_time_window_is_half_open(tmp_path: Path) -> None:
    scans = list(corridor_run(10))
    write_mcap(tmp_path / "w.mcap", scans)
    t = [s.time_ns for s in scans]
    got = _read(tmp_path / "w.mcap", start=t[2], stop=t[5])
    assert [s.time_ns for s in got] == t[2:5]


def test_several_scan_topics_need_a_choice(tmp_path: Path) -> None:
    a = list(corridor_run(5, topic="/front/scan"))
    b = list(corridor_run(5, topic="/rear/scan", seed=3))
    write_mcap(tmp_path / "two.mcap", sorted(a + b, key=lambda s: s.time_ns))
    with pytest.raises(TopicError, match=r"2 scan topics; choose one with --topic: /front/scan, /rear/scan"):
        _read(tmp_path / "two.mcap")
    assert {s.topic for s in _read(tmp_path / "two.mcap", ("/rear/scan",))} == {"/rear/scan"}
    with pytest.raises(TopicError, match="no topic '/nope'"):
        _read(tmp_path / "two.mcap", ("/nope",))


def test_beam_counts_that_change_between_messages(tmp_path: Path) -> None:
    scans = list(corridor_run(6))
    varied = [s._replace(ranges=s.ranges[: 300 + 10 * i]) for i, s in enumerate(scans)]
    write_mcap(tmp_path / "v.mcap", varied)
    got = _read(tmp_path / "v.mcap")
    assert [s.ranges.shape[0] for s in got] == [300, 310, 320, 330, 340, 350]


def test_big_endian_cdr_decodes_like_little_endian() -> None:
    scan = next(corridor_run(1))
    le = LaserScanSerializer("cdr")(scan)
    # Build the big-endian twin by hand: same layout, swapped words.
    sec, nsec, flen = struct.unpack_from("<iII", le, 4)
    frame = le[16 : 16 + flen]
    pos = 4 + ((16 + flen - 4 + 3) & ~3)
    floats = struct.unpack_from("<7fI", le, pos)
    n = floats[-1]
    ranges = np.frombuffer(le, "<f4", n, pos + 32)
    be = bytearray(b"\x00\x00\x00\x00" + struct.pack(">iII", sec, nsec, flen) + frame)
    be += b"\x00" * (pos - len(be))
    be += struct.pack(">7fI", *floats) + ranges.astype(">f4").tobytes() + struct.pack(">I", 0)
    a, b = decode_cdr_fast(le), decode_cdr_fast(bytes(be))
    assert a.stamp_ns == b.stamp_ns and a.frame_id == b.frame_id == scan.frame_id
    assert np.array_equal(a.ranges, b.ranges, equal_nan=True)


def test_fast_path_only_for_the_standard_definition() -> None:
    ser = LaserScanSerializer("cdr")
    assert is_standard(ser.msgdef, "cdr")
    assert is_standard("", "cdr")
    assert is_standard("", "ros1", LaserScanSerializer("ros1").digest)
    custom = ser.msgdef.replace("float32[] intensities", "float32[] intensities\nuint8 extra")
    assert not is_standard(custom, "cdr")
    assert not is_standard("", "ros1", "0" * 32)


def test_the_written_out_standard_definitions_are_rosbags_own() -> None:
    """laserscan.py spells out the standard definitions (loading rosbags' stores takes 0.1 s):
    they are the text rosbags generates, and they parse to the fields rosbags' types have."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    for store, text, version in (
        (Stores.ROS2_HUMBLE, ROS2_LASERSCAN_MSGDEF, 2),
        (Stores.ROS1_NOETIC, ROS1_LASERSCAN_MSGDEF, 1),
    ):
        generated, _ = get_typestore(store).generate_msgdef("sensor_msgs/msg/LaserScan", ros_version=version)
        assert generated == text, store
        assert "sensor_msgs/msg/LaserScan" in get_types_from_msg(text, "sensor_msgs/msg/LaserScan")
    assert LaserScanSerializer("cdr").msgdef == ROS2_LASERSCAN_MSGDEF
    assert LaserScanSerializer("ros1").msgdef == ROS1_LASERSCAN_MSGDEF
    # a definition that differs only in comments and spacing is still the standard one (parsed)
    spaced = ROS2_LASERSCAN_MSGDEF.replace("float32 angle_min", "float32  angle_min # rad")
    commented = "# a LaserScan\n" + spaced
    assert is_standard(commented, "cdr")
    assert is_standard(ROS1_LASERSCAN_MSGDEF, "ros1")


def _fast_and_slow_agree(path: Path, topic: str) -> int:
    with open_log(path) as reader:
        (info,) = select_topics(reader, (topic,))
        slow = {ch.key: make_slow_decoder(ch.msgtype, ch.msgdef, ch.encoding) for ch in info.channels}
        fast = {ch.key: make_decoder(ch.msgtype, ch.msgdef, ch.encoding, ch.digest) for ch in info.channels}
        n = 0
        for raw in reader.messages([topic]):
            a, b = fast[raw.channel.key](raw.data), slow[raw.channel.key](raw.data)
            assert a[:6] == b[:6]
            assert np.array_equal(a.ranges, b.ranges, equal_nan=True)
            n += 1
    return n


@pytest.mark.parametrize("name", SAMPLE_CORRIDOR_LOGS)
def test_fast_decoding_matches_rosbags_on_the_sample_logs(name: str) -> None:
    assert _fast_and_slow_agree(SAMPLES / name, "/scan") == 200


@pytest.mark.real_logs
@pytest.mark.parametrize(("rel", "topic", "count"), [r for r in REAL_SCAN_LOGS if "hokuyo" not in r[0]])
def test_fast_decoding_matches_rosbags_on_real_logs(rel: str, topic: str, count: int) -> None:
    assert _fast_and_slow_agree(real_log(rel), topic) == count


@pytest.mark.real_logs
@pytest.mark.parametrize(("rel", "topic", "count"), REAL_SCAN_LOGS)
def test_every_real_laserscan_log_reads(rel: str, topic: str, count: int) -> None:
    scans = _read(real_log(rel), (topic,))
    assert len(scans) == count
    assert all(math.isfinite(s.angle_increment) and s.angle_increment != 0 for s in scans)


@pytest.mark.real_logs
def test_ros2_bag_without_type_definitions_and_changing_beam_counts() -> None:
    scans = _read(real_log("ros2/lidar360_nov1"))
    counts = {s.ranges.shape[0] for s in scans}
    assert len(counts) > 1 and min(counts) >= 452 and max(counts) <= 456


@pytest.mark.real_logs
def test_broken_index_bag_is_salvaged_with_a_warning() -> None:
    path = real_log("ros1/hokuyo_scan_matcher_demo.bag")
    with open_log(path) as reader:
        scans = list(iter_scans(reader, select_topics(reader)))
        kinds = list(reader.problems.counts)
    assert len(scans) == 360
    assert any("bag index unusable" in k for k in kinds)
    times = [s.time_ns for s in scans]
    assert times == sorted(times)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"", "the file is empty"),
        (b"hello world, not a log", "not a log pcavoid can read"),
        (b"#ROSRECORD V1.2\n" + b"\0" * 64, "version 1.2 is not supported"),
    ],
)
def test_files_that_are_not_logs_get_one_clear_sentence(tmp_path: Path, content: bytes, message: str) -> None:
    path = tmp_path / "bad.bag"
    path.write_bytes(content)
    with pytest.raises(LogError, match=message) as info:
        open_log(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_missing_and_folder_without_metadata(tmp_path: Path) -> None:
    with pytest.raises(LogError, match="no such file"):
        open_log(tmp_path / "nope.mcap")
    with pytest.raises(LogError, match=r"without metadata\.yaml"):
        open_log(tmp_path)


def test_a_log_without_scans_says_what_it_has(tmp_path: Path) -> None:
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    path = tmp_path / "s.bag"
    with Writer(path) as w:
        conn = w.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        msg = store.types["std_msgs/msg/String"](data="hi")
        w.write(conn, 5, store.serialize_ros1(msg, "std_msgs/msg/String"))
    with pytest.raises(LogError, match=r"no sensor_msgs/LaserScan topic .*/chatter \(std_msgs/msg/String\)"):
        _read(path)


def _flatten(items: list) -> dict[str, list[tuple[int, bytes]]]:  # type: ignore[type-arg]
    from pcavoid.io.reader import RawBlock

    out: dict[str, list[tuple[int, bytes]]] = {}
    for item in items:
        if isinstance(item, RawBlock):
            for t, row in zip(item.time_ns.tolist(), item.rows, strict=True):
                out.setdefault(item.channel.topic, []).append((t, row.tobytes()))
        else:
            out.setdefault(item.channel.topic, []).append((item.time_ns, bytes(item.data)))
    return out


@pytest.mark.parametrize(
    ("compression", "chunk_size", "two_topics", "varied"),
    [
        ("zstd", 1 << 20, False, False),  # uniform chunks: bulk 2D views
        ("lz4", 20_000, True, False),  # two topics in each chunk, same lengths: split by channel
        ("none", 30_000, True, True),  # varied lengths: the record walk
    ],
)
def test_bulk_chunk_reading_equals_the_mcap_library(
    tmp_path: Path, compression: str, chunk_size: int, two_topics: bool, varied: bool
) -> None:
    scans = list(corridor_run(60))
    if varied:
        scans = [s._replace(ranges=s.ranges[: 200 + (i % 7)]) for i, s in enumerate(scans)]
    if two_topics:
        scans += [s._replace(topic="/rear") for s in corridor_run(60, seed=9)]
        scans.sort(key=lambda s: s.time_ns)
    path = tmp_path / "b.mcap"
    write_mcap(path, scans, compression=compression, chunk_size=chunk_size)  # type: ignore[arg-type]
    t = sorted({s.time_ns for s in scans})
    with open_log(path) as reader:
        topics = [i.name for i in reader.topics]
        for lo, hi in [(None, None), (t[5], t[40])]:
            bulk = _flatten(list(reader.stream(topics, lo, hi)))
            lib = _flatten(list(reader.messages(topics, lo, hi)))
            assert bulk == lib
            assert sum(len(v) for v in bulk.values()) > 0


def test_replay_through_blocks_equals_replay_message_by_message(tmp_path: Path) -> None:
    from pcavoid.core import Evaluator, config_grid, parse_kernel
    from pcavoid.io.batching import Batcher

    scans = list(corridor_run(90))
    scans = [s._replace(ranges=s.ranges[: 300 if i < 45 else 280]) for i, s in enumerate(scans)]
    path = tmp_path / "b.mcap"
    write_mcap(path, scans, chunk_size=50_000)
    ev = Evaluator(config_grid([parse_kernel("greedy"), parse_kernel("gaussian")], [1.0, 2.0]))
    with open_log(path) as reader:
        topics = select_topics(reader)
        a = [ev.evaluate(b) for b in Batcher(topics, reader.problems, 64).run(reader.stream(["/scan"]))]
        b = [ev.evaluate(b) for b in Batcher(topics, reader.problems, 64).run(reader.messages(["/scan"]))]
    sa = np.concatenate([r.sector for r in a], axis=1)
    sb = np.concatenate([r.sector for r in b], axis=1)
    assert sa.shape == (4, 90)
    assert np.array_equal(sa, sb)
    assert np.concatenate([r.batch.frame for r in a]).tolist() == list(range(90))


def test_a_laserscan_with_a_non_standard_definition_is_decoded_by_rosbags(tmp_path: Path) -> None:
    """A driver's own LaserScan with an extra field: no fast path, rosbags decodes it from the log."""
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    base = LaserScanSerializer("cdr")
    custom = base.msgdef.replace("float32[] intensities", "float32[] intensities\nuint8 quality", 1)
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(custom, "sensor_msgs/msg/LaserScan"))
    scans = list(corridor_run(12))
    path = tmp_path / "custom.mcap"
    types = store.types
    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("sensor_msgs/msg/LaserScan", "ros2msg", custom.encode())
        cid = w.register_channel("/scan", "cdr", sid)
        for s in scans:
            sec, nsec = divmod(s.stamp_ns, 1_000_000_000)
            header = types["std_msgs/msg/Header"](
                stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=s.frame_id
            )
            msg = types["sensor_msgs/msg/LaserScan"](
                header=header,
                angle_min=s.angle_min,
                angle_max=0.0,
                angle_increment=s.angle_increment,
                time_increment=0.0,
                scan_time=0.0,
                range_min=s.range_min,
                range_max=s.range_max,
                ranges=np.asarray(s.ranges),
                intensities=np.zeros(0, np.float32),
                quality=7,
            )
            w.add_message(
                cid,
                log_time=s.time_ns,
                data=bytes(store.serialize_cdr(msg, "sensor_msgs/msg/LaserScan")),
                publish_time=s.time_ns,
            )
        w.finish()  # type: ignore[no-untyped-call]
    with open_log(path) as reader:
        (info,) = select_topics(reader)
        assert not is_standard(info.channels[0].msgdef, "cdr")
    got = _read(path)
    assert [s.time_ns for s in got] == [s.time_ns for s in scans]
    assert all(np.array_equal(a.ranges, b.ranges, equal_nan=True) for a, b in zip(scans, got, strict=True))
    from pcavoid.core import config_grid, parse_kernel
    from pcavoid.frames.spec import RunSpec
    from pcavoid.jobs.replay import replay

    outcome = replay(path, RunSpec(config_grid([parse_kernel("gaussian")])))
    assert outcome.frames == 12 and not any("decode" in k for k in outcome.problems)


@pytest.mark.parametrize(
    ("compression", "two_topics", "varied"),
    [(None, False, False), ("bz2", True, False), ("lz4", True, True)],
)
def test_bulk_ros1_chunk_reading_equals_rosbags(
    tmp_path: Path, compression: str | None, two_topics: bool, varied: bool
) -> None:
    from rosbags.rosbag1 import Writer

    scans = list(corridor_run(80))
    if varied:
        scans = [s._replace(ranges=s.ranges[: 200 + (i % 5)]) for i, s in enumerate(scans)]
    if two_topics:
        scans += [s._replace(topic="/rear") for s in corridor_run(80, seed=4)]
        scans.sort(key=lambda s: s.time_ns)
    path = tmp_path / "b.bag"
    ser = LaserScanSerializer("ros1")
    writer = Writer(path)
    writer.chunk_threshold = 40_000  # several chunks
    if compression:
        writer.set_compression(getattr(Writer.CompressionFormat, compression.upper()))
    with writer:
        conns = {}
        for s in scans:
            if s.topic not in conns:
                conns[s.topic] = writer.add_connection(
                    s.topic, "sensor_msgs/msg/LaserScan", typestore=ser.store
                )
            writer.write(conns[s.topic], s.time_ns, ser(s))
    t = sorted({s.time_ns for s in scans})
    with open_log(path) as reader:
        topics = [i.name for i in reader.topics]
        for lo, hi in [(None, None), (t[7], t[50])]:
            bulk = _flatten(list(reader.stream(topics, lo, hi)))
            lib = _flatten(list(reader.messages(topics, lo, hi)))
            assert bulk == lib
            assert sum(len(v) for v in bulk.values()) > 0


def _two_channel_mcap(path: Path) -> list[int]:
    from mcap.writer import CompressionType, Writer

    ser = LaserScanSerializer("cdr")
    scans = list(corridor_run(12))
    with path.open("wb") as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("sensor_msgs/msg/LaserScan", "ros2msg", ser.msgdef.encode())
        a = w.register_channel("/scan", "cdr", sid, metadata={"publisher": "a"})
        b = w.register_channel("/scan", "cdr", sid, metadata={"publisher": "b"})
        for i, s in enumerate(scans):
            w.add_message(a if i % 2 else b, log_time=s.time_ns, data=ser(s), publish_time=s.time_ns)
        w.finish()  # type: ignore[no-untyped-call]
    return [s.time_ns for s in scans]


T0 = 1_700_000_000_000_000_000


def test_two_channels_of_one_topic_keep_time_order(tmp_path: Path) -> None:
    p = tmp_path / "two.mcap"
    times = _two_channel_mcap(p)
    with open_log(p) as r:
        bulk = _flatten(list(r.stream(["/scan"])))
        lib = _flatten(list(r.messages(["/scan"])))
    assert [t for t, _ in bulk["/scan"]] == times == [t for t, _ in lib["/scan"]]
    outcome = replay(p, RunSpec(config_grid([parse_kernel("greedy")])))
    assert outcome.frames == 12 and not outcome.notes  # no "stamp goes backwards"


def test_two_connections_of_one_topic_in_a_ros1_bag_keep_time_order(tmp_path: Path) -> None:
    from rosbags.rosbag1 import Writer

    ser = LaserScanSerializer("ros1")
    p = tmp_path / "two.bag"
    scans = list(corridor_run(12))
    with Writer(p) as w:
        conns = [
            w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ser.store, callerid=f"/n{i}")
            for i in range(2)
        ]
        for i, s in enumerate(scans):
            w.write(conns[i % 2], s.time_ns, ser(s))
    with open_log(p) as r:
        bulk = _flatten(list(r.stream(["/scan"])))
    assert [t for t, _ in bulk["/scan"]] == [s.time_ns for s in scans]


def test_an_impossible_log_time_is_counted_not_a_crash(tmp_path: Path) -> None:
    scans = list(corridor_run(5))
    scans[2] = scans[2]._replace(time_ns=2**64 - 1)
    p = tmp_path / "big.mcap"
    write_mcap(p, scans)
    result = CliRunner().invoke(main, ["replay", str(p), "--no-return", "nan"])
    assert result.exit_code == 3, result.output
    assert "impossible log time" in result.stderr and "Traceback" not in result.stderr


def test_an_empty_payload_is_a_message_that_does_not_decode(tmp_path: Path) -> None:
    from mcap.writer import Writer

    ser = LaserScanSerializer("cdr")
    p = tmp_path / "empty.mcap"
    good = profile_scan(np.full(36, 3.0), time_ns=T0 + 1)
    with p.open("wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("sensor_msgs/msg/LaserScan", "ros2msg", ser.msgdef.encode())
        cid = w.register_channel("/scan", "cdr", sid)
        w.add_message(cid, log_time=T0, data=b"", publish_time=T0)
        w.add_message(cid, log_time=T0 + 1, data=ser(good), publish_time=T0 + 1)
        w.finish()  # type: ignore[no-untyped-call]
    outcome = replay(p, RunSpec(config_grid([parse_kernel("greedy")])))
    assert outcome.frames == 1
    assert any("do not decode" in k for k in outcome.problems)


def test_a_rosbags_hash_mismatch_with_a_long_hash_is_one_short_line(tmp_path: Path) -> None:
    """rosbags quotes the bag's type_description_hash in its "hash mismatch" error: a hash of
    5,000 digits in metadata.yaml made a 5,224-character message (the YAML fuzz test allows 600)."""
    from pcavoid.errors import LogError
    from pcavoid.io.rosbags_log import REASON_LIMIT
    from pcavoid.io.writers import write_ros2_bag

    bag = tmp_path / "bag"
    write_ros2_bag(bag, list(corridor_run(4, seed=1)))
    meta = bag / "metadata.yaml"
    text = meta.read_text(encoding="utf-8")
    assert "type_description_hash: \n" in text
    meta.write_text(text.replace("type_description_hash: \n", f"type_description_hash: {'9' * 5000}\n"))
    with pytest.raises(LogError) as caught:
        open_log(bag)
    message = str(caught.value)
    assert message.startswith(f"{bag}: Message type 'sensor_msgs/msg/LaserScan' hash mismatch RIHS01_")
    assert message.endswith("99...") and "\n" not in message
    assert len(message) == len(f"{bag}: ") + REASON_LIMIT
