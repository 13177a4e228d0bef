"""Regressions from code review: each test reproduces a problem that was found and fixed."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from pcavoid_cli.main import main

from pcavoid.core import Settings, config_grid, parse_kernel
from pcavoid.io.decompress import decompress
from pcavoid.io.sources import open_log
from pcavoid.io.writers import LaserScanSerializer, write_mcap
from pcavoid.replay import replay
from pcavoid.spec import RunSpec
from pcavoid.sweep import SweepPlan, sweep_log
from pcavoid.synth import corridor_run, profile_scan

from .test_readers import _flatten

T0 = 1_700_000_000_000_000_000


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


def test_a_damaged_record_inside_one_chunk_loses_that_chunk_only(tmp_path: Path) -> None:
    p = tmp_path / "inner.mcap"
    write_mcap(p, list(corridor_run(60)), compression="none", chunk_size=20_000, enable_crcs=False)
    data = bytearray(p.read_bytes())
    chunks = []
    pos = 8
    while pos < len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        if op == 0x06:
            chunks.append(pos)
        if op == 0x0F:
            break
        pos += 9 + length
    second = chunks[1]
    clen = struct.unpack_from("<I", data, second + 9 + 28)[0]
    records = second + 9 + 32 + clen + 8  # the first record inside the chunk
    struct.pack_into("<Q", data, records + 1, 10**9)  # its length now runs past the chunk
    p.write_bytes(bytes(data))
    outcome = replay(p, RunSpec(config_grid([parse_kernel("greedy")]), Settings()))
    assert 0 < outcome.frames < 60
    assert any("damaged record inside" in k for k in outcome.problems)


def test_decompression_never_exceeds_the_declared_size() -> None:
    import bz2

    import lz4.frame
    import zstandard

    payload = bytes(10_000_000)
    for kind, packed in (
        ("zstd", zstandard.ZstdCompressor().compress(payload)),
        ("lz4", lz4.frame.compress(payload)),
        ("bz2", bz2.compress(payload)),
    ):
        with pytest.raises(ValueError, match="bytes"):
            decompress(kind, packed, 4096)
        assert len(decompress(kind, packed, len(payload))) == len(payload)


def test_relative_times_work_without_mcap_statistics(tmp_path: Path) -> None:
    p = tmp_path / "nostats.mcap"
    write_mcap(p, list(corridor_run(40)), use_statistics=False)
    result = CliRunner().invoke(main, ["replay", str(p), "--start", "+0.5", "--no-return", "nan"])
    assert result.exit_code == 0, result.stderr
    assert " 35 " in result.stdout  # frames 5..39


def test_jitter_percentile_of_whole_sector_steps_is_exact(tmp_path: Path) -> None:
    r = np.full(36, 2.0)
    profiles = []
    for k in range(40):
        x = r.copy()
        x[10 + 3 * (k % 2)] = 9.0  # the open sector alternates 3 sectors (15 deg) apart
        profiles.append(profile_scan(x, time_ns=T0 + k * 100_000_000))
    p = tmp_path / "alt.mcap"
    write_mcap(p, profiles)
    res = sweep_log(p, SweepPlan(RunSpec(config_grid([parse_kernel("greedy")], betas=[0.0]))))
    assert res.sums is not None
    v = res.sums.values(0)
    assert v["jitter_p95_deg"] == 15.0 and v["jitter_mean_deg"] == pytest.approx(15.0)


def test_a_reported_nan_range_is_counted_or_free_and_a_missing_one_is_silent() -> None:
    from pcavoid.core.cones import clean_readings
    from pcavoid.core.sectors import BinningPolicy, NoReturn

    values = np.array([[np.nan, np.nan, 1.0]])
    reported = np.array([[True, False, True]])
    lo, hi = np.full(3, 0.02), np.full(3, 3.0)
    v, nan, _ = clean_readings(values, lo, hi, BinningPolicy(), reported)
    assert nan == 1 and np.isnan(v[0, :2]).all()
    v, nan, _ = clean_readings(values, lo, hi, BinningPolicy(no_return=frozenset({NoReturn.NAN})), reported)
    assert nan == 0 and v[0].tolist()[0] == 3.0 and np.isnan(v[0, 1])


def test_a_too_close_sonar_reading_is_an_obstacle_for_the_sweep_too() -> None:
    from pcavoid.core.cones import clean_readings
    from pcavoid.core.records import ConeBatch
    from pcavoid.core.sectors import BinningPolicy

    b = ConeBatch(
        topic="/s",
        sensors=("a", "b"),
        center=np.array([0.0, 1.5]),
        half_width=np.array([0.2, 0.2]),
        range_min=np.full(2, 0.02),
        range_max=np.full(2, 3.0),
        values=np.array([[-np.inf, 3.0]]),
        time_ns=np.zeros(1, np.int64),
        stamp_ns=np.zeros(1, np.int64),
        frame=np.zeros(1, np.int64),
        reported=np.ones((1, 2), bool),
    )
    cleaned, _, _ = clean_readings(b.values, b.range_min, b.range_max, BinningPolicy(), b.reported)
    _, ranges, obstacle = b.points(cleaned, per_cone=3)
    assert obstacle[0, :3].all() and (ranges[0, :3] == 0).all()  # -inf: an obstacle at the sensor
    assert not obstacle[0, 3:].any()  # max_range: no echo


def test_invalid_tf_rotations_and_sensors_facing_down_get_no_mount() -> None:
    from pcavoid.io.tf import _transforms

    class Q:
        def __init__(self, x: float, y: float, z: float, w: float) -> None:
            self.x, self.y, self.z, self.w = x, y, z, w

    class T:
        def __init__(self, q: Q) -> None:
            self.header = type("H", (), {"frame_id": "base_link"})()
            self.child_frame_id = "laser"
            self.transform = type("X", (), {"translation": Q(0, 0, 0, 0), "rotation": q})()

    msg = type("M", (), {"transforms": [T(Q(float("nan"), 0, 0, 1)), T(Q(0, 0, 0, 0)), T(Q(0, 0, 0, 1))]})()
    out = list(_transforms(msg))
    assert out[0] is None and out[1] is None and out[2] is not None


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
