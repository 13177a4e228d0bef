"""``--with-source``'s building block (pcavoid.io.passthrough): every message of a log copied into
a new MCAP, read back with the ``mcap`` reader and decoded with the ``mcap_ros1``/``mcap_ros2``
decoders (the schemas written must describe the bytes), compared with the original as rosbags
(or the ``mcap`` reader, for an MCAP source) reads it."""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from pcavoid.errors import LogError
from pcavoid.io.passthrough import ChannelTable, SourceLog, copy_into, source_messages
from tests.conftest import SAMPLES, real_log

mcap_ros1_decoder = pytest.importorskip("mcap_ros1.decoder")
mcap_ros2_decoder = pytest.importorskip("mcap_ros2.decoder")

MCAP_SAMPLES = ["corridor.mcap", "amr.mcap", "paper_profile.mcap"]
BAG_SAMPLES = ["corridor_ros1.bag", "sonar_ring.bag", "corridor_ros2", "corridor_ros2_mcap"]
REAL_BAGS = [
    "ros1/hokuyo_scan_matcher_demo.bag",
    "ros1/sick_lms1xx_radar.bag",
    "ros1/utm30_tilt_laser.bag",
    "ros1/tiago_sonar.bag",
    "ros1/tiago_laser.bag",
    "ros2/lidar360_nov1",
]
#: Per real bag: message count (as its README and ``rosbag info`` give).
REAL_COUNTS = {
    "ros1/hokuyo_scan_matcher_demo.bag": 360,
    "ros1/tiago_sonar.bag": 609,
    "ros2/lidar360_nov1": 436,
}


def _summary(path: Path) -> Any:
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return summary


def _copy(log: Path, out: Path, skip: tuple[str, ...] = ()) -> int:
    with out.open("wb") as f:
        writer = Writer(f)
        writer.start(profile="", library="test")
        n = copy_into(writer, source_messages(log, skip))
        writer.finish()  # type: ignore[no-untyped-call]
    return n


def _mcap_records(path: Path) -> list[tuple[Any, ...]]:
    """Every message of an MCAP with its schema and channel, as the ``mcap`` reader gives them."""
    with path.open("rb") as f:
        return [
            (
                s.name if s else None,
                s.encoding if s else None,
                bytes(s.data) if s else None,
                c.topic,
                c.message_encoding,
                dict(c.metadata),
                m.log_time,
                m.publish_time,
                m.sequence,
                bytes(m.data),
            )
            for s, c, m in make_reader(f).iter_messages(log_time_order=True)
        ]


@pytest.mark.parametrize("name", MCAP_SAMPLES)
def test_an_mcap_is_copied_record_for_record(name: str, tmp_path: Path) -> None:
    out = tmp_path / "copy.mcap"
    n = _copy(SAMPLES / name, out)
    original, copy = _mcap_records(SAMPLES / name), _mcap_records(out)
    assert n == len(original) > 0
    assert copy == original  # schema, channel (metadata too), times, sequence, bytes


def _rosbags_messages(path: Path) -> Iterator[tuple[str, str, int, bytes, Any]]:
    """(topic, msgtype, log time, raw bytes, decoded) per message, as rosbags reads the log."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([path], default_typestore=get_typestore(Stores.LATEST)) as reader:
        for conn, t, raw in reader.messages():
            try:
                decoded = reader.deserialize(raw, conn.msgtype)
            except Exception:  # a type rosbags cannot build: compared by its bytes only
                decoded = None
            yield conn.topic, conn.msgtype, t, bytes(raw), decoded


def _decoded_copy(path: Path) -> Iterator[tuple[str, str, str, int, int, bytes, Any]]:
    """(topic, schema name, encoding, log time, publish time, bytes, decoded) per copied message,
    decoded with the ``mcap_ros1``/``mcap_ros2`` decoders from the schema the copy holds."""
    factories = [mcap_ros1_decoder.DecoderFactory(), mcap_ros2_decoder.DecoderFactory()]
    with path.open("rb") as f:
        for s, c, m, decoded in make_reader(f, decoder_factories=factories).iter_decoded_messages(
            log_time_order=True
        ):
            assert s is not None
            yield c.topic, s.name, s.encoding, m.log_time, m.publish_time, bytes(m.data), decoded


def _same(a: Any, b: Any, where: str = "") -> None:
    """The same values field by field (rosbags' dataclasses against mcap's dynamic classes)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray | list | tuple | bytes):
        x, y = (np.frombuffer(v, np.uint8) if isinstance(v, bytes) else np.asarray(v) for v in (a, b))
        if x.dtype.kind in "fiub" and y.dtype.kind in "fiub":
            assert x.shape == y.shape, where
            assert np.array_equal(x, y, equal_nan=True), where
            return
        assert len(a) == len(b), where
        for i, (u, v) in enumerate(zip(a, b, strict=True)):
            _same(u, v, f"{where}[{i}]")
        return
    if isinstance(a, float) or isinstance(b, float):
        assert (math.isnan(a) and math.isnan(b)) or a == b, where
        return
    if isinstance(a, int | str | bool):
        assert a == b, where
        return
    if hasattr(b, "secs") and hasattr(a, "nanosec"):  # ROS 1 time: genpy's secs/nsecs
        assert (a.sec, a.nanosec) == (b.secs, b.nsecs), where
        return
    fields = [f for f in getattr(a, "__dataclass_fields__", {}) if f != "__msgtype__"]
    assert fields, f"{where}: nothing to compare in {type(a).__name__}"
    for f in fields:
        _same(getattr(a, f), getattr(b, f), f"{where}.{f}")


def _check_bag_copy(log: Path, tmp_path: Path) -> list[tuple[str, str, str, int, int, bytes, Any]]:
    out = tmp_path / "copy.mcap"
    n = _copy(log, out)
    copy = list(_decoded_copy(out))
    assert n == len(copy) > 0
    times = [c[3] for c in copy]
    assert times == sorted(times)  # log-time order across topics
    assert all(c[3] == c[4] for c in copy)  # a bag's publish time is its log time
    ros2 = log.is_dir()
    for _topic, schema, encoding, *_ in copy:
        assert encoding == ("ros2msg" if ros2 else "ros1msg")
        assert ("/msg/" in schema) == ros2  # pkg/msg/Type in ROS 2, pkg/Type in ROS 1
    channels = _summary(out).channels.values()
    assert {c.message_encoding for c in channels} == {"cdr" if ros2 else "ros1"}
    return copy


@pytest.mark.parametrize("name", BAG_SAMPLES)
def test_a_bag_is_copied_and_decodes_to_the_same_values(name: str, tmp_path: Path) -> None:
    copy = _check_bag_copy(SAMPLES / name, tmp_path)
    original = list(_rosbags_messages(SAMPLES / name))
    assert [(c[0], c[3], c[5]) for c in copy] == [(o[0], o[2], o[3]) for o in original]
    for c, o in zip(copy, original, strict=True):
        assert o[4] is not None
        _same(o[4], c[6], c[0])


@pytest.mark.real_logs
@pytest.mark.parametrize("rel", REAL_BAGS)
def test_a_real_bag_is_copied_and_decodes_to_the_same_values(rel: str, tmp_path: Path) -> None:
    log = real_log(rel)
    copy = _check_bag_copy(log, tmp_path)
    if rel in REAL_COUNTS:
        assert len(copy) == REAL_COUNTS[rel]
    try:
        original = list(_rosbags_messages(log))
    except AssertionError:  # the hokuyo bag: rosbags cannot read its index (its README)
        original = []
    if original:
        assert [(c[0], c[3], c[5]) for c in copy] == [(o[0], o[2], o[3]) for o in original]
        compared = 0
        for c, o in zip(copy, original, strict=True):
            if o[4] is not None:
                _same(o[4], c[6], c[0])
                compared += 1
        assert compared > 0
    from rosbags.typesys import Stores, get_typestore

    # every LaserScan as rosbags deserializes the copied bytes equals what mcap's decoder made
    store = get_typestore(Stores.LATEST if log.is_dir() else Stores.ROS1_NOETIC)
    scans = [c for c in copy if c[1].endswith("LaserScan")]
    assert scans or rel == "ros1/tiago_sonar.bag"
    for c in scans:
        raw = c[5]
        ref: Any = (
            store.deserialize_cdr(raw, "sensor_msgs/msg/LaserScan")
            if log.is_dir()
            else store.deserialize_ros1(raw, "sensor_msgs/msg/LaserScan")
        )
        assert np.array_equal(ref.ranges, np.asarray(c[6].ranges, dtype=np.float32), equal_nan=True)
        assert ref.header.frame_id == c[6].header.frame_id
        assert ref.angle_increment == pytest.approx(c[6].angle_increment)


def test_a_ros2_bag_without_type_definitions_gets_a_generated_ros2msg_schema(tmp_path: Path) -> None:
    log = real_log("ros2/lidar360_nov1")
    out = tmp_path / "copy.mcap"
    _copy(log, out)
    (schema,) = _summary(out).schemas.values()
    text = schema.data.decode()
    assert schema.name == "sensor_msgs/msg/LaserScan"
    assert text.startswith("std_msgs/Header header\n")
    sections = text.split("=" * 80 + "\n")
    assert [s.splitlines()[0] for s in sections[1:]] == [
        "MSG: std_msgs/Header",
        "MSG: builtin_interfaces/Time",
    ]


def test_skipped_topics_are_left_out(tmp_path: Path) -> None:
    log = SAMPLES / "amr.mcap"
    out = tmp_path / "copy.mcap"
    n = _copy(log, out, skip=("/scan_front_left", "/tf_static"))
    original = _mcap_records(log)
    kept = [r for r in original if r[3] not in {"/scan_front_left", "/tf_static"}]
    assert len(kept) < len(original)
    assert n == len(kept)
    assert _mcap_records(out) == kept


def test_copies_in_windows_share_one_channel_table(tmp_path: Path) -> None:
    """Two sources into one writer, in several calls: each schema and channel registered once."""
    out = tmp_path / "both.mcap"
    with out.open("wb") as f:
        writer = Writer(f)
        writer.start()
        table = ChannelTable(writer)
        messages = source_messages(SAMPLES / "corridor.mcap")
        first = list(itertools.islice(messages, 50))
        n = copy_into(writer, first, table=table) + copy_into(writer, messages, table=table)
        n += copy_into(writer, source_messages(SAMPLES / "corridor_ros1.bag"), table=table)
        with pytest.raises(ValueError, match="another writer"):
            copy_into(Writer(str(tmp_path / "other.mcap")), [], table=table)
        writer.finish()  # type: ignore[no-untyped-call]
    assert n == 400
    summary = _summary(out)
    assert sorted((s.name, s.encoding) for s in summary.schemas.values()) == [
        ("sensor_msgs/LaserScan", "ros1msg"),
        ("sensor_msgs/msg/LaserScan", "ros2msg"),
    ]
    assert len(summary.channels) == 2  # both /scan, told apart by their schema and encoding
    assert summary.statistics.message_count == 400


def test_a_truncated_mcap_gives_what_is_intact_and_counts_the_problem(tmp_path: Path) -> None:
    data = (SAMPLES / "corridor.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:-30])  # the footer and the end of the summary lost
    with SourceLog(cut) as log:
        messages = list(log.messages())
        assert log.problems
        assert any("summary unreadable" in k for k in log.problems.counts)
    assert len(messages) == 200
    assert [m.data for m in messages] == [r[9] for r in _mcap_records(SAMPLES / "corridor.mcap")]


def test_a_truncated_bag_counts_what_is_lost(tmp_path: Path) -> None:
    data = (SAMPLES / "corridor_ros1.bag").read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: len(data) // 2])
    with SourceLog(cut) as log:
        list(log.messages())
        assert any("truncated" in k for k in log.problems.counts)


def test_what_is_not_a_log_is_one_line_naming_it(tmp_path: Path) -> None:
    junk = tmp_path / "junk.bin"
    junk.write_bytes(b"not a log at all")
    with pytest.raises(LogError) as err:
        SourceLog(junk)
    assert str(err.value).startswith(f"{junk}: ") and "\n" not in str(err.value)
    with pytest.raises(LogError, match="no such file"):
        list(source_messages(tmp_path / "missing.mcap"))


def _long_mcap(path: Path, repeats: int) -> None:
    """corridor.mcap's scans ``repeats`` times over, one after another in time."""
    original = _mcap_records(SAMPLES / "corridor.mcap")
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start()
        name, encoding, data, topic, msg_encoding = original[0][:5]
        channel = writer.register_channel(topic, msg_encoding, writer.register_schema(name, encoding, data))
        span = original[-1][6] - original[0][6] + 100_000_000
        for r in range(repeats):
            for rec in original:
                t = rec[6] + r * span
                writer.add_message(channel, log_time=t, publish_time=t, data=rec[9])
        writer.finish()  # type: ignore[no-untyped-call]


def test_memory_stays_flat_as_the_log_grows(tmp_path: Path) -> None:
    import tracemalloc

    peaks = []
    for repeats in (5, 25):
        log = tmp_path / f"long{repeats}.mcap"
        _long_mcap(log, repeats)
        tracemalloc.start()
        try:
            n = _copy(log, tmp_path / "copy.mcap")
            peaks.append(tracemalloc.get_traced_memory()[1])
        finally:
            tracemalloc.stop()
        assert n == 200 * repeats
    assert peaks[1] < 1.5 * peaks[0]  # five times the messages, not five times the memory
