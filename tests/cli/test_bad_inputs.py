"""The corpus of bad inputs: every entry through the CLI, with its exit code and text.

Each entry builds its file in ``tmp_path`` with the real writers (then damages it), runs
``pcavoid replay LOG -o out.csv``, and checks the exit code, the one-line error or the warnings,
and that no output file is left behind on failure. docs/bad-inputs.md has the same table.
"""

from __future__ import annotations

import math
import shutil
import struct
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from mcap.writer import IndexType
from pcavoid_cli.main import main

from pcavoid.io.writers import (
    LaserScanSerializer,
    write_mcap,
    write_ros1_bag,
    write_ros2_bag,
    write_sonar_bag,
)
from pcavoid.sim.scenes import profile_scan
from tests.conftest import real_log

T0 = 1_700_000_000_000_000_000


def clean_scans(n: int = 60, topic: str = "/scan") -> list:  # type: ignore[type-arg]
    """Scans without NaN readings, so that only the damage makes a warning."""
    r = np.linspace(1.0, 6.0, 36)
    return [profile_scan(np.roll(r, k), time_ns=T0 + k * 100_000_000, topic=topic) for k in range(n)]


def mcap_chunks(path: Path, n: int = 60, **options: object) -> Path:
    write_mcap(path, clean_scans(n), compression="none", chunk_size=8_000, **options)  # type: ignore[arg-type]
    return path


def flip(path: Path, at: int) -> Path:
    data = bytearray(path.read_bytes())
    data[at] ^= 0xFF
    path.write_bytes(bytes(data))
    return path


def first_chunk_offset(data: bytes) -> int:
    pos = 8
    while pos < len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        if op == 0x06:
            return pos
        pos += 9 + length
    raise AssertionError("no chunk")


# --- builders: each returns the path to give to pcavoid ------------------------------------


def empty(tmp: Path) -> Path:
    p = tmp / "empty.mcap"
    p.write_bytes(b"")
    return p


def not_a_log(tmp: Path) -> Path:
    p = tmp / "notes.mcap"
    p.write_text("these are my notes, not a log\n")
    return p


def wrong_magic(tmp: Path) -> Path:
    p = mcap_chunks(tmp / "magic.mcap")
    data = bytearray(p.read_bytes())
    data[4] = ord("X")
    p.write_bytes(bytes(data))
    return p


def truncated_mid_chunk(tmp: Path) -> Path:
    p = mcap_chunks(tmp / "cut.mcap")
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    return p


def truncated_at_end(tmp: Path) -> Path:
    p = mcap_chunks(tmp / "cut_end.mcap")
    data = p.read_bytes()
    p.write_bytes(data[:-40])
    return p


def flipped_in_chunk(tmp: Path) -> Path:
    p = mcap_chunks(tmp / "flip.mcap")
    return flip(p, first_chunk_offset(p.read_bytes()) + 400)


def absurd_chunk_length(tmp: Path) -> Path:
    p = mcap_chunks(
        tmp / "absurd.mcap", index_types=IndexType.NONE, repeat_channels=False, repeat_schemas=False
    )
    data = bytearray(p.read_bytes())
    first = first_chunk_offset(bytes(data))
    _, length = struct.unpack_from("<BQ", data, first)
    second = first + 9 + length  # the second chunk record
    struct.pack_into("<Q", data, second + 1, 2**60)
    p.write_bytes(bytes(data))
    return p


def absurd_uncompressed_size(tmp: Path) -> Path:
    p = mcap_chunks(tmp / "huge.mcap")
    data = bytearray(p.read_bytes())
    first = first_chunk_offset(bytes(data))
    struct.pack_into("<Q", data, first + 9 + 16, 2**40)  # uncompressed_size of the first chunk
    p.write_bytes(bytes(data))
    return p


def unindexed(tmp: Path) -> Path:
    return mcap_chunks(
        tmp / "unindexed.mcap",
        index_types=IndexType.NONE,
        repeat_channels=False,
        repeat_schemas=False,
        use_statistics=False,
        use_summary_offsets=False,
    )


def broken_index_bag(tmp: Path) -> Path:
    return real_log("ros1/hokuyo_scan_matcher_demo.bag")


def truncated_bag(tmp: Path) -> Path:
    from rosbags.rosbag1 import Writer

    p = tmp / "cut.bag"
    ser = LaserScanSerializer("ros1")
    w = Writer(p)
    w.chunk_threshold = 8_000
    with w:
        conn = w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ser.store)
        for s in clean_scans():
            w.write(conn, s.time_ns, ser(s))
    data = p.read_bytes()
    p.write_bytes(data[: len(data) * 2 // 3])
    return p


def rosrecord_v12(tmp: Path) -> Path:
    p = tmp / "old.bag"
    p.write_bytes(b"#ROSRECORD V1.2\n" + b"\0" * 200)
    return p


def ros2_without_metadata(tmp: Path) -> Path:
    p = tmp / "bag"
    write_ros2_bag(p, clean_scans(5))
    (p / "metadata.yaml").unlink()
    return p


def ros2_missing_db3(tmp: Path) -> Path:
    p = tmp / "bag"
    write_ros2_bag(p, clean_scans(5))
    for db in p.glob("*.db3"):
        db.unlink()
    return p


def zero_messages(tmp: Path) -> Path:
    from mcap.writer import Writer

    p = tmp / "zero.mcap"
    ser = LaserScanSerializer("cdr")
    with p.open("wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("sensor_msgs/msg/LaserScan", "ros2msg", ser.msgdef.encode())
        w.register_channel("/scan", "cdr", sid)
        w.finish()  # type: ignore[no-untyped-call]
    return p


def intensities_mismatch(tmp: Path) -> Path:
    scans = clean_scans(20)
    p = tmp / "intensities.mcap"
    ser = LaserScanSerializer("cdr")
    from mcap.writer import Writer

    with p.open("wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("sensor_msgs/msg/LaserScan", "ros2msg", ser.msgdef.encode())
        cid = w.register_channel("/scan", "cdr", sid)
        for s in scans:
            w.add_message(
                cid, log_time=s.time_ns, data=ser(s, np.ones(7, np.float32)), publish_time=s.time_ns
            )
        w.finish()  # type: ignore[no-untyped-call]
    return p


def bad_angle_increment(tmp: Path) -> Path:
    scans = clean_scans(30)
    scans[5] = scans[5]._replace(angle_increment=0.0)
    scans[9] = scans[9]._replace(angle_increment=math.nan)
    p = tmp / "increment.mcap"
    write_mcap(p, scans)
    return p


def all_nan(tmp: Path) -> Path:
    scans = [s._replace(ranges=np.full_like(s.ranges, np.nan)) for s in clean_scans(10)]
    p = tmp / "nan.mcap"
    write_mcap(p, scans)
    return p


def time_backwards(tmp: Path) -> Path:
    scans = clean_scans(20)
    scans = [s._replace(stamp_ns=s.stamp_ns - (2_000_000_000 if i == 10 else 0)) for i, s in enumerate(scans)]
    p = tmp / "backwards.bag"
    write_ros1_bag(p, scans)
    return p


def schema_does_not_decode(tmp: Path) -> Path:
    from mcap.writer import Writer

    p = tmp / "schema.mcap"
    with p.open("wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        sid = w.register_schema(
            "sensor_msgs/msg/LaserScan", "ros2msg", b"this is ::: not a message definition"
        )
        cid = w.register_channel("/scan", "cdr", sid)
        w.add_message(cid, log_time=T0, data=b"\x00\x01\x00\x00" + b"\x00" * 40, publish_time=T0)
        w.finish()  # type: ignore[no-untyped-call]
    return p


def schema_does_not_parse(tmp: Path) -> Path:
    """Found by the fuzzer: rosbags' multi-line parse error must become one line."""
    from mcap.writer import Writer

    p = tmp / "parse.mcap"
    with p.open("wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        sid = w.register_schema(
            "sensor_msgs/msg/LaserScan", "ros2msg", b"float32[ ranges\nstd_msgs/Header header"
        )
        cid = w.register_channel("/scan", "cdr", sid)
        w.add_message(cid, log_time=T0, data=b"\x00\x01\x00\x00" + b"\x00" * 40, publish_time=T0)
        w.finish()  # type: ignore[no-untyped-call]
    return p


def ros1_damaged_lz4_chunk(tmp: Path) -> Path:
    """Found by the fuzzer: a damaged lz4 chunk in a healthy bag skips that chunk only."""
    from rosbags.rosbag1 import Writer

    p = tmp / "lz4.bag"
    ser = LaserScanSerializer("ros1")
    w = Writer(p)
    w.chunk_threshold = 8_000
    w.set_compression(Writer.CompressionFormat.LZ4)
    with w:
        conn = w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ser.store)
        for s in clean_scans():
            w.write(conn, s.time_ns, ser(s))
    data = bytearray(p.read_bytes())
    at = data.find(b"compression=lz4", len(data) // 3)  # a chunk header a third of the way in
    frame = data.find(b"\x04\x22\x4d\x18", at)  # that chunk's lz4 frame (lz4 has no checksum by
    data[frame + 1] ^= 0xFF  # default: damage its magic, which lz4 does detect)
    p.write_bytes(bytes(data))
    return p


def topic_not_utf8(tmp: Path) -> Path:
    scans = clean_scans(20, topic="/sc@n")
    p = tmp / "utf8.mcap"
    write_mcap(p, scans, compression="none", enable_crcs=False)
    p.write_bytes(p.read_bytes().replace(b"/sc@n", b"/sc\xffn"))
    return p


def range_min_nan(tmp: Path) -> Path:
    p = tmp / "range_min.mcap"
    write_mcap(p, [s._replace(range_min=math.nan) for s in clean_scans(10)])
    return p


def sonar_ring(
    name: str, *, fov: float = 0.5, min_range: float = 0.02, max_range: float = 4.0
) -> Callable[[Path], Path]:
    """A ring of 4 sonars (``/sonar/NN`` Range topics, mounts on /tf_static), 10 cycles, every
    reading with this cone and these limits."""

    def build(tmp: Path) -> Path:
        p = tmp / f"{name}.bag"
        readings = [(T0 + (4 * c + i) * 25_000_000, i, 1.5) for c in range(10) for i in range(4)]
        write_sonar_bag(p, readings, sensors=4, fov=fov, max_range=max_range, min_range=min_range)
        return p

    return build


def topic_with_html(tmp: Path) -> Path:
    p = tmp / "html.mcap"
    write_mcap(p, clean_scans(10, topic="/scan<b>x</b>"))
    return p


@dataclass(frozen=True)
class Case:
    build: Callable[[Path], Path]
    code: int
    text: str  # must appear in stderr (the error or a warning)
    frames: tuple[int, int] | None = None  # (at least, at most) frames replayed, when it succeeds
    args: tuple[str, ...] = ()


CORPUS: dict[str, Case] = {
    "empty file": Case(empty, 1, "the file is empty"),
    "not a log": Case(not_a_log, 1, "not a log pcavoid can read"),
    "wrong magic": Case(wrong_magic, 1, "starts like an MCAP file but its magic is wrong"),
    "MCAP truncated in a chunk": Case(truncated_mid_chunk, 3, "the file ends inside a chunk", (5, 59)),
    "MCAP truncated at the end": Case(truncated_at_end, 3, "summary unreadable", (60, 60)),
    "flipped byte in a chunk": Case(flipped_in_chunk, 3, "fails its CRC check", (5, 59)),
    "absurd chunk length": Case(absurd_chunk_length, 3, "a damaged length", (1, 59)),
    "absurd uncompressed size": Case(absurd_uncompressed_size, 3, "declares an uncompressed size", (5, 59)),
    "unindexed MCAP": Case(unindexed, 0, "", (60, 60)),
    "ROS 1 bag, broken index": Case(broken_index_bag, 3, "bag index unusable", (360, 360)),
    "ROS 1 bag, truncated": Case(truncated_bag, 3, "cut off by the end of the file", (5, 59)),
    "#ROSRECORD V1.2": Case(rosrecord_v12, 1, "ROS 1 bag format version 1.2 is not supported"),
    "ROS 2 bag without metadata.yaml": Case(ros2_without_metadata, 1, "a folder without metadata.yaml"),
    "ROS 2 bag with its .db3 missing": Case(ros2_missing_db3, 1, "db3"),
    "a topic with zero messages": Case(zero_messages, 1, "topic /scan has no messages"),
    "ranges and intensities differ": Case(intensities_mismatch, 0, "intensities length differs", (20, 20)),
    "angle_increment 0 or NaN": Case(
        bad_angle_increment, 3, "2 scans on /scan with unusable geometry", (28, 28)
    ),
    "a scan of all NaN": Case(all_nan, 0, "1800 of 1800 readings (100.0%) were invalid", (10, 10)),
    "time going backwards": Case(time_backwards, 0, "header stamp goes backwards", (20, 20)),
    "a schema that does not decode": Case(schema_does_not_decode, 1, "do not decode as LaserScan"),
    "a schema that does not parse": Case(schema_does_not_parse, 1, "does not parse"),
    "ROS 1 bag, damaged lz4 chunk": Case(ros1_damaged_lz4_chunk, 3, "damaged chunks skipped", (5, 59)),
    "a topic name that is not UTF-8": Case(
        topic_not_utf8, 3, "summary unreadable", (20, 20), ("--topic", "/sc\ufffdn")
    ),
    "a topic name with HTML": Case(topic_with_html, 0, "", (10, 10)),
    "range_min NaN": Case(
        range_min_nan, 1, "scans on /scan with unusable geometry (range_min not a number (NaN))"
    ),
    "a Range with min_range NaN": Case(
        sonar_ring("min_nan", min_range=math.nan),
        1,
        "/sonar/00 with an unusable field of view or limits (min_range not",
    ),
    "a Range with min_range above max_range": Case(
        sonar_ring("min_max", min_range=5.0), 1, "(min_range above max_range)"
    ),
    "a Range cone of 7 rad": Case(
        sonar_ring("cone7", fov=7.0), 1, "(field_of_view outside [0.0001, pi] rad: not a cone)"
    ),
    "a Range cone of 1e-9 rad": Case(
        sonar_ring("cone_tiny", fov=1e-9), 1, "(field_of_view outside [0.0001, pi] rad: not a cone)"
    ),
}


@pytest.mark.parametrize("name", list(CORPUS))
def test_bad_input(tmp_path: Path, name: str) -> None:
    case = CORPUS[name]
    (tmp_path / "in").mkdir()
    log = case.build(tmp_path / "in")
    out = tmp_path / "out.csv"
    result = CliRunner().invoke(main, ["replay", str(log), "-o", str(out), *case.args])
    if result.exception and not isinstance(result.exception, SystemExit):
        raise result.exception
    assert result.exit_code == case.code, result.stderr
    assert "Traceback" not in result.stderr
    assert case.text in result.stderr, result.stderr
    if case.code == 1:
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("Error: ") and str(log) in lines[0]
    leftovers = [p.name for p in tmp_path.iterdir() if p.name != "in"]
    if case.code in (0, 3):
        assert leftovers == ["out.csv"]
        assert case.frames is not None
        frames = {line.split(",")[2] for line in out.read_text().splitlines()[1:]}
        assert case.frames[0] <= len(frames) <= case.frames[1], len(frames)
    else:
        assert leftovers == []


@pytest.mark.parametrize(
    "name", ["MCAP truncated in a chunk", "flipped byte in a chunk", "ROS 1 bag, truncated"]
)
def test_strict_turns_a_salvage_into_an_error(tmp_path: Path, name: str) -> None:
    (tmp_path / "in").mkdir()
    log = CORPUS[name].build(tmp_path / "in")
    out = tmp_path / "out.csv"
    out.write_text("an earlier result\n")
    result = CliRunner().invoke(main, ["replay", str(log), "-o", str(out), "--strict"])
    assert result.exit_code == 1
    assert "refused: --strict" in result.stderr
    assert out.read_text() == "an earlier result\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in", "out.csv"]


def test_the_html_topic_is_quoted_in_csv_and_escaped_in_reports(tmp_path: Path) -> None:
    log = topic_with_html(tmp_path)
    result = CliRunner().invoke(main, ["report", str(log), "-o", str(tmp_path / "r")])
    assert result.exit_code == 0, result.stderr
    page = (tmp_path / "r" / "index.html").read_text()
    assert "<b>x</b>" not in page and "&lt;b&gt;x&lt;/b&gt;" in page


def test_corpus_table_in_the_docs_lists_every_entry() -> None:
    doc = (Path(__file__).resolve().parents[2] / "docs" / "bad-inputs.md").read_text()
    for name in CORPUS:
        assert f"| {name} |" in doc, name


def test_a_copy_that_stops_half_way_through_a_ros2_bag_folder(tmp_path: Path) -> None:
    src = tmp_path / "bag"
    write_ros2_bag(src, clean_scans(5), storage="mcap")
    (mcap_file,) = src.glob("*.mcap")
    data = mcap_file.read_bytes()
    mcap_file.write_bytes(data[: len(data) // 2])
    result = CliRunner().invoke(main, ["replay", str(src), "-o", str(tmp_path / "o.csv")])
    assert result.exit_code in (1, 3) and "Traceback" not in result.stderr
    assert str(src) in result.stderr
    shutil.rmtree(src)


def test_an_interrupted_replay_leaves_no_output(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from pcavoid.outputs import decision_table

    log = mcap_chunks(tmp_path / "ok.mcap")
    calls = []

    def interrupt(self: object, result: object) -> None:
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(decision_table.DecisionWriter, "write", interrupt)
    out = tmp_path / "out.csv"
    result = CliRunner().invoke(main, ["replay", str(log), "-o", str(out)])
    assert result.exit_code == 130
    assert "interrupted" in result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ok.mcap"]


@pytest.mark.parametrize(("name", "code"), [("MCAP truncated in a chunk", 3), ("time going backwards", 0)])
def test_info_on_a_damaged_log_says_so(tmp_path: Path, name: str, code: int) -> None:
    case = CORPUS[name]
    (tmp_path / "in").mkdir()
    log = case.build(tmp_path / "in")
    result = CliRunner().invoke(main, ["info", str(log)])
    assert result.exit_code == code
    assert case.text in result.stderr
    assert "/scan" in result.stdout
