"""Hostile inputs: small files that expand, declare absurd sizes, or make naive code slow.

Each corpus entry builds its log in ``tmp_path`` (real writers, real compressors; small on disk)
and runs the installed ``pcavoid`` in a fresh process, checking the exit code, the message,
the time and the process's peak memory (``wait4``'s ``ru_maxrss``). docs/bad-inputs.md
("Hostile inputs") has the same table; docs/decisions.md ("Resource limits") the reasons.
"""

from __future__ import annotations

import math
import struct
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from pcavoid_cli.main import main

from pcavoid.core import Settings, config_grid, parse_kernel
from pcavoid.frames.spec import RunSpec
from pcavoid.io.limits import MAX_CHUNK_BYTES
from pcavoid.io.writers import LaserScanSerializer, write_mcap, write_ros2_bag
from pcavoid.jobs.replay import replay
from pcavoid.sim.scenes import corridor_run, profile_scan
from tests.hostile import (
    MIB,
    PEAK_BUDGET_MB,
    T0,
    ChannelSpec,
    ChunkSpec,
    huge_scan_mcap,
    message_record,
    repeated,
    ros1_bomb_bag,
    ros1_only_chunk_bag,
    ros1_tf_bomb_bag,
    run_cli,
    scan_bomb_mcap,
    scan_chunk,
    scans,
    write_raw_mcap,
    zstd_stream,
)

LINUX = sys.platform.startswith("linux")

# --- builders ------------------------------------------------------------------------------


def zstd_bomb(tmp: Path) -> Path:
    """The probe's file: zstd chunks each expanding to just under 1 GiB (after 10 honest scans)."""
    return scan_bomb_mcap(tmp / "bomb.mcap", (1 << 30) - 4096, 4)


def zstd_bomb_unindexed(tmp: Path) -> Path:
    return scan_bomb_mcap(tmp / "bomb_unindexed.mcap", (1 << 30) - 4096, 4, indexed=False)


def zstd_bomb_overlapping(tmp: Path) -> Path:
    """Bomb chunks whose time ranges overlap the honest chunk's: read through the time merge."""
    return scan_bomb_mcap(tmp / "bomb_overlap.mcap", (1 << 30) - 4096, 2, overlap=True)


def zstd_bomb_no_chunk_index(tmp: Path) -> Path:
    """A summary with channels but no chunk indexes (the ``mcap`` writer's ``IndexType.NONE``)."""
    return scan_bomb_mcap(tmp / "bomb_noindex.mcap", (1 << 30) - 4096, 2, chunk_indexes=False)


def ros1_tf_in_a_big_chunk(tmp: Path) -> Path:
    """A healthy indexed bag whose /tf_static lies in a chunk grown to 1 GiB of lz4."""
    return ros1_tf_bomb_bag(tmp / "tfbomb.bag", 1 << 30)


def ros2_mcap_storage_bomb(tmp: Path) -> Path:
    """A ROS 2 bag folder (rosbags' writer, MCAP storage) whose storage file is replaced by one
    holding a zstd chunk of just under 1 GiB: rosbags would decompress it whole."""
    bag = tmp / "bag"
    write_ros2_bag(bag, scans(10), storage="mcap")
    (storage,) = bag.glob("*.mcap")
    scan_bomb_mcap(storage, (1 << 30) - 4096, 1)
    return bag


def chunks_under_the_limit(tmp: Path) -> Path:
    """Six chunks of 200 MiB (under the limit): one scan each among filler records of another
    topic. Each chunk must be let go once its scan is copied out (a view would keep all six)."""
    ser = LaserScanSerializer("cdr")
    filler = message_record(2, T0, b"\0" * (64 * 1024 - 31))
    specs = []
    for k in range(6):
        t = T0 + k * 100_000_000
        scan = message_record(1, t, ser(scans(1)[0]._replace(time_ns=t, stamp_ns=t)))
        pieces, size = repeated(filler, 200 * MIB)
        specs.append(ChunkSpec(zstd_stream([scan, *pieces], size + len(scan)), size + len(scan), t, t))
    other = ChannelSpec(2, "/blob", "std_msgs/msg/String", b"string data")
    return write_raw_mcap(tmp / "under.mcap", specs, channels=[ChannelSpec(1, "/scan"), other])


def huge_scans(tmp: Path) -> Path:
    """The probe's 192 KB file: two scans of 2.6e8 beams (about 1 GiB each)."""
    return huge_scan_mcap(tmp / "huge.mcap", 260_000_000)


def million_beam_scans(tmp: Path) -> Path:
    """Three scans of 1,000,000 beams (4 MB each: under the chunk limit, over the beam cap)."""
    return huge_scan_mcap(tmp / "million.mcap", 1_000_000, 3)


def ros1_big_lz4_chunk(tmp: Path) -> Path:
    """A bag with a damaged index (read sequentially) and one lz4 chunk of 1 GiB (7 MB on disk)."""
    return ros1_bomb_bag(tmp / "lz4bomb.bag", 1 << 30)


def ros1_lying_lz4_chunk(tmp: Path) -> Path:
    """The same, but the chunk says 1 MiB: decompression must stop there, not at 600 MB."""
    return ros1_bomb_bag(tmp / "lz4liar.bag", 600 * MIB, declared=MIB)


def ros1_only_chunk(index: bool = True, cut: bool = False) -> Callable[[Path], Path]:
    """A bag whose only chunk (all 20 scans) declares 1 GiB: nothing is left to replay."""

    def build(tmp: Path) -> Path:
        return ros1_only_chunk_bag(tmp / "only.bag", 1 << 30, index=index, cut=cut)

    return build


def _definition(extra: int) -> bytes:
    fields = "".join(f"float32 f{i}\n" for i in range(extra))
    return (
        LaserScanSerializer("cdr")
        .msgdef.replace("float32[] intensities", fields + "float32[] intensities", 1)
        .encode()
    )


def many_fields(extra: int) -> Callable[[Path], Path]:
    def build(tmp: Path) -> Path:
        spec = scan_chunk(scans(3))
        return write_raw_mcap(
            tmp / f"fields{extra}.mcap", [spec], channels=[ChannelSpec(1, "/scan", schema=_definition(extra))]
        )

    return build


def _quat_z(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def tf_chain(frames: int) -> Callable[[Path], Path]:
    """``/tf_static`` holding a chain base_link -> f1 -> ... -> fN, each turned by 90/N deg; the
    scans are in fN, so the laser faces 90 deg left of the robot."""

    def build(tmp: Path) -> Path:
        from mcap.writer import Writer
        from rosbags.typesys import Stores, get_typestore

        store = get_typestore(Stores.ROS2_HUMBLE)
        t = store.types
        tf_def, _ = store.generate_msgdef("tf2_msgs/msg/TFMessage", ros_version=2)
        stamp = t["builtin_interfaces/msg/Time"](sec=0, nanosec=0)
        qx, qy, qz, qw = _quat_z(math.pi / 2 / frames)
        rotation = t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw)
        shift = t["geometry_msgs/msg/Vector3"](x=0.001, y=0.0, z=0.0)
        transforms = [
            t["geometry_msgs/msg/TransformStamped"](
                header=t["std_msgs/msg/Header"](stamp=stamp, frame_id="base_link" if k == 0 else f"f{k}"),
                child_frame_id=f"f{k + 1}",
                transform=t["geometry_msgs/msg/Transform"](translation=shift, rotation=rotation),
            )
            for k in range(frames)
        ]
        msg = bytes(
            store.serialize_cdr(t["tf2_msgs/msg/TFMessage"](transforms=transforms), "tf2_msgs/msg/TFMessage")
        )
        ser = LaserScanSerializer("cdr")
        r = np.full(36, 1.0)
        r[30] = 9.0  # open at 62.5 deg left, in the laser's frame
        p = tmp / f"tf{frames}.mcap"
        with p.open("wb") as f:
            w = Writer(f)
            w.start(profile="ros2", library="test")
            tf_chan = w.register_channel(
                "/tf_static", "cdr", w.register_schema("tf2_msgs/msg/TFMessage", "ros2msg", tf_def.encode())
            )
            w.add_message(tf_chan, log_time=T0, data=msg, publish_time=T0)
            scan_chan = w.register_channel(
                "/scan", "cdr", w.register_schema("sensor_msgs/msg/LaserScan", "ros2msg", ser.msgdef.encode())
            )
            for k in range(3):
                s = profile_scan(r, time_ns=T0 + 1 + k)._replace(frame_id=f"f{frames}")
                w.add_message(scan_chan, log_time=s.time_ns, data=ser(s), publish_time=s.time_ns)
            w.finish()  # type: ignore[no-untyped-call]
        return p

    return build


def many_topics(n: int) -> Callable[[Path], Path]:
    def build(tmp: Path) -> Path:
        from mcap.writer import Writer

        ser = LaserScanSerializer("cdr")
        data = ser(scans(1)[0])
        p = tmp / f"topics{n}.mcap"
        with p.open("wb") as f:
            w = Writer(f)
            w.start(profile="ros2", library="test")
            sid = w.register_schema("sensor_msgs/msg/LaserScan", "ros2msg", ser.msgdef.encode())
            for k in range(n):
                cid = w.register_channel(f"/scan{k}", "cdr", sid)
                w.add_message(cid, log_time=T0 + k, data=data, publish_time=T0 + k)
            w.finish()  # type: ignore[no-untyped-call]
        return p

    return build


# --- the corpus ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Hostile:
    build: Callable[[Path], Path]
    args: tuple[str, ...]  # LOG stands for the log's path
    code: int
    texts: tuple[str, ...]  # each must appear in stderr
    seconds: float = 10.0  # CPU time of the pcavoid process, at most (wall time: 4 times that)
    frames: int | None = None  # frames in out.csv (replay -o out.csv)
    peak_mb: float = PEAK_BUDGET_MB


LIMIT = f"more than the {MAX_CHUNK_BYTES >> 20} MiB limit"
REPLAY = ("replay", "LOG", "-o", "out.csv")

CORPUS: dict[str, Hostile] = {
    "zstd bomb MCAP, chunks of just under 1 GiB": Hostile(
        zstd_bomb,
        REPLAY,
        3,
        (
            "4 damaged chunks skipped (declares an uncompressed size of 1073737",
            LIMIT,
            "messages on /scan lost",
        ),
        frames=10,
    ),
    "zstd bomb MCAP, sweep": Hostile(zstd_bomb, ("sweep", "LOG", "-o", "sweep"), 3, (LIMIT,)),
    "zstd bomb MCAP, info": Hostile(zstd_bomb, ("info", "LOG"), 3, (LIMIT,)),
    "zstd bomb MCAP without an index": Hostile(
        zstd_bomb_unindexed,
        REPLAY,
        3,
        ("4 chunks that do not decompress (declares an uncompressed size", LIMIT),
        frames=10,
    ),
    "zstd bomb MCAP, chunks overlapping in time": Hostile(
        zstd_bomb_overlapping,
        REPLAY,
        3,
        (
            "2 damaged chunks skipped (declares an uncompressed size of 1073737",
            LIMIT,
            "messages on /scan lost",
        ),
        frames=10,
    ),
    "zstd bomb MCAP, a summary without chunk indexes": Hostile(
        zstd_bomb_no_chunk_index,
        REPLAY,
        3,
        ("2 chunks that do not decompress (declares an uncompressed size", LIMIT),
        frames=10,
    ),
    "ROS 1 bag, /tf_static in a 1 GiB lz4 chunk": Hostile(
        ros1_tf_in_a_big_chunk,
        REPLAY,
        3,
        (
            "damaged chunks skipped (declares an uncompressed size of 10726",
            LIMIT,
            "messages on /tf_static lost in damaged chunks",
        ),
        frames=20,
    ),
    "ROS 2 bag, a 1 GiB zstd chunk in its MCAP storage": Hostile(
        ros2_mcap_storage_bomb,
        REPLAY,
        1,
        ("holds a chunk declaring 1073737", f"uncompressed ({LIMIT}); not read"),
    ),
    "chunks just under the limit, one scan each": Hostile(chunks_under_the_limit, REPLAY, 0, (), frames=6),
    "two scans of 2.6e8 beams": Hostile(
        huge_scans,
        REPLAY,
        3,
        ("2 damaged chunks skipped (declares an uncompressed size of 1040000", LIMIT),
        frames=10,
    ),
    "scans of 1,000,000 beams": Hostile(
        million_beam_scans,
        REPLAY,
        3,
        ("3 scans on /scan with more than 100000 beams skipped (--max-beams raises the limit)",),
        frames=10,
    ),
    "scans of 1,000,000 beams, --max-beams 1000000": Hostile(
        million_beam_scans, (*REPLAY, "--max-beams", "1000000"), 0, (), frames=13
    ),
    "ROS 1 bag, damaged index, a 1 GiB lz4 chunk": Hostile(
        ros1_big_lz4_chunk,
        REPLAY,
        3,
        ("bag index unusable", f"chunk(s) declaring {LIMIT} uncompressed skipped (their messages are lost)"),
        frames=20,
    ),
    "ROS 1 bag, its only chunk over the limit": Hostile(
        ros1_only_chunk(),
        REPLAY,
        1,
        (
            "no scans to replay (damaged chunks skipped (declares an uncompressed size of 10",
            LIMIT,
            "20 messages on /scan lost in damaged chunks",
        ),
    ),
    "ROS 1 bag, damaged index, its only chunk over the limit": Hostile(
        ros1_only_chunk(index=False),
        REPLAY,
        1,
        ("no scans to replay (bag index unusable", f"chunk(s) declaring {LIMIT} uncompressed skipped"),
    ),
    "ROS 1 bag, its only chunk over the limit and nothing after it": Hostile(
        ros1_only_chunk(index=False, cut=True),
        REPLAY,
        1,
        (
            "no sensor_msgs/LaserScan topic in the log (it has no topics at all); it lost data that may have "
            "held one: bag index unusable",
            f"chunk(s) declaring {LIMIT} uncompressed skipped",
        ),
    ),
    "ROS 1 bag, damaged index, an lz4 chunk that lies about its size": Hostile(
        ros1_lying_lz4_chunk, REPLAY, 3, ("damaged chunk(s) skipped (their messages are lost)",), frames=20
    ),
    "a LaserScan definition with 40,000 fields": Hostile(
        many_fields(40_000),
        REPLAY,
        1,
        (
            "topic /scan: the message definition of sensor_msgs/msg/LaserScan is refused: it is 5",
            "bytes long",
        ),
    ),
    "a LaserScan definition with 200,000 fields": Hostile(
        many_fields(200_000), REPLAY, 1, ("is refused: it is ", "bytes long (more than 262144")
    ),
    "a LaserScan definition with 5,000 short fields": Hostile(
        many_fields(5_000), REPLAY, 1, ("is refused: it declares 50", "fields (more than 1000")
    ),
    "a /tf_static chain of 20,000 frames": Hostile(tf_chain(20_000), REPLAY, 0, (), frames=3),
    "info on 30,000 scan topics": Hostile(many_topics(30_000), ("info", "LOG"), 0, (), seconds=20.0),
}


@pytest.mark.parametrize("name", list(CORPUS))
def test_hostile_input(tmp_path: Path, name: str) -> None:
    case = CORPUS[name]
    (tmp_path / "in").mkdir()
    log = case.build(tmp_path / "in")
    assert log.stat().st_size < 16 * MIB  # small on disk, whatever it expands to
    args = [str(log) if a == "LOG" else a for a in case.args]
    run = run_cli(args, tmp_path, timeout=max(60.0, 4 * case.seconds))
    assert run.code == case.code, run.stderr
    assert "Traceback" not in run.stderr, run.stderr
    for text in case.texts:
        assert text in run.stderr, run.stderr
    if case.code == 1:
        lines = run.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("Error: ") and str(log) in lines[0], lines
    assert run.cpu_seconds < case.seconds, f"{run.cpu_seconds:.1f} s of CPU ({run.seconds:.1f} s)"
    if LINUX:
        assert run.peak_mb < case.peak_mb, f"peak {run.peak_mb:.0f} MB"
    if case.frames is not None:
        rows = (tmp_path / "out.csv").read_text().splitlines()[1:]
        assert len({(r.split(",")[3], r.split(",")[2]) for r in rows}) == case.frames


def test_the_tf_chain_is_composed_right(tmp_path: Path) -> None:
    log = tf_chain(5_000)(tmp_path)
    out = tmp_path / "out.csv"
    args = ["replay", str(log), "--kernel", "greedy", "--beta", "0", "--fov", "360", "-o", str(out)]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.stderr
    headings = {row.split(",")[10] for row in out.read_text().splitlines()[1:]}
    assert headings == {"152.500"}  # 62.5 deg in the laser's frame, turned 90 deg by the chain


def test_the_hostile_table_in_the_docs_lists_every_entry() -> None:
    doc = (Path(__file__).resolve().parents[2] / "docs" / "bad-inputs.md").read_text()
    for name in [*CORPUS, *GEOMETRY]:
        assert f"| {name} |" in doc, name


# --- scan geometry and empty scans (in-process: nothing here is large) ----------------------

TWO_PI = 2 * math.pi


def _geometry_log(tmp: Path, changes: dict[int, dict[str, float]], n: int = 20) -> Path:
    ss = scans(n)
    for k, change in changes.items():
        ss[k] = ss[k]._replace(**change)  # type: ignore[arg-type]
    p = tmp / "geometry.mcap"
    write_mcap(p, ss)
    return p


GEOMETRY: dict[str, tuple[dict[str, float], str]] = {
    "angle_increment 1e-12": ({"angle_increment": 1e-12}, "angle_increment below 1.2e-07 rad"),
    "angle_increment 2 pi": ({"angle_increment": TWO_PI}, "the beams span more than a full turn"),
    "angle_increment 1e30": ({"angle_increment": 1e30}, "the beams span more than a full turn"),
    "angle_min 1e30": ({"angle_min": 1e30}, "angle_min not finite or beyond a full turn"),
    "a negative range_max": ({"range_max": -1.0}, "range_max not a positive number"),
    "range_min above range_max": ({"range_min": 20.0}, "range_min above range_max"),
    "a NaN range_min": ({"range_min": math.nan}, "range_min not a number (NaN)"),
}


@pytest.mark.parametrize("name", list(GEOMETRY))
def test_impossible_geometry_is_skipped_and_counted(tmp_path: Path, name: str) -> None:
    change, reason = GEOMETRY[name]
    log = _geometry_log(tmp_path, {4: change, 11: change})
    out = tmp_path / "out.csv"
    result = CliRunner().invoke(main, ["replay", str(log), "-o", str(out)])
    assert result.exit_code == 3, result.stderr
    assert f"warning: {log}: 2 scans on /scan with unusable geometry ({reason}" in result.stderr
    frames = {row.split(",")[2] for row in out.read_text().splitlines()[1:]}
    assert len(frames) == 18


def test_odd_but_real_geometry_is_replayed(tmp_path: Path) -> None:
    one = np.array([3.0], np.float32)
    ss = scans(6)
    ss[0] = ss[0]._replace(ranges=one, angle_increment=0.0)  # a one-beam scan: its increment is unused
    ss[1] = ss[1]._replace(ranges=np.full(3, 2.0, np.float32), angle_increment=1e-6)  # few beams, tiny steps
    full = np.full(361, 4.0, np.float32)  # 360 deg listing both ends: the first and last beams coincide
    ss[2] = ss[2]._replace(ranges=full, angle_min=-math.pi, angle_increment=np.float32(TWO_PI / 360))
    ss[3] = ss[3]._replace(angle_min=5.0)  # a driver counting angles in [0, 2 pi)
    log = tmp_path / "odd.mcap"
    write_mcap(log, ss)
    out = tmp_path / "out.csv"
    result = CliRunner().invoke(main, ["replay", str(log), "--fov", "360", "--edge", "wrap", "-o", str(out)])
    assert result.exit_code == 0, result.stderr
    assert "warning" not in result.stderr, result.stderr
    assert len({row.split(",")[2] for row in out.read_text().splitlines()[1:]}) == 6


def _with_empty_scans(tmp: Path) -> Path:
    ss = scans(20)
    ss[:3] = [s._replace(ranges=np.zeros(0, np.float32)) for s in ss[:3]]  # a driver starting up
    ss[12] = ss[12]._replace(ranges=np.zeros(0, np.float32))
    p = tmp / "empty.mcap"
    write_mcap(p, ss)
    return p


def test_empty_scans_are_frames_with_every_sector_unknown_and_said(tmp_path: Path) -> None:
    log = _with_empty_scans(tmp_path)
    out = tmp_path / "out.csv"
    result = CliRunner().invoke(main, ["replay", str(log), "--kernel", "greedy", "-o", str(out)])
    assert result.exit_code == 0, result.stderr
    assert f"warning: {log}: 4 empty scans on /scan (no beams: every sector unknown" in result.stderr
    rows = [r.split(",") for r in out.read_text().splitlines()[1:]]
    assert len(rows) == 20
    assert [r[2] for r in rows if r[-1] == "blocked"] == ["0", "1", "2", "12"]
    free = CliRunner().invoke(main, ["replay", str(log), "--unknown", "free", "--kernel", "greedy"])
    assert free.exit_code == 0 and "blocked unless --unknown free" in free.stderr


def test_a_sweep_over_empty_scans_does_not_crash(tmp_path: Path) -> None:
    log = _with_empty_scans(tmp_path)
    result = CliRunner().invoke(main, ["sweep", str(log), "-o", str(tmp_path / "sweep")])
    assert result.exit_code == 0, result.stderr
    assert "Traceback" not in result.stderr and result.exception is None
    assert "4 empty scans on /scan" in result.stderr
    assert (tmp_path / "sweep" / "results.csv").exists()


# --- sonar: each reading's own field of view ----------------------------------------------


def _sonar_bag(path: Path, fovs: list[float]) -> None:
    """One sensor facing ahead, 1 m away from an obstacle, whose field of view changes."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    t = store.types
    with Writer(path) as w:
        conn = w.add_connection("/sonar", "sensor_msgs/msg/Range", typestore=store)
        for k, fov in enumerate(fovs):
            stamp = t["builtin_interfaces/msg/Time"](sec=1, nanosec=k)
            header = t["std_msgs/msg/Header"](seq=k, stamp=stamp, frame_id="sonar_front")
            msg = t["sensor_msgs/msg/Range"](
                header=header, radiation_type=0, field_of_view=fov, min_range=0.02, max_range=4.0, range=1.0
            )
            w.write(conn, T0 + k * 100_000_000, store.serialize_ros1(msg, "sensor_msgs/msg/Range"))


def test_a_range_sensor_whose_field_of_view_changes(tmp_path: Path) -> None:
    log = tmp_path / "sonar.bag"
    _sonar_bag(log, [math.radians(10)] * 4 + [math.radians(90)] * 4)
    layout = tmp_path / "layout.yaml"
    layout.write_text("sensors:\n  sonar_front: {yaw_deg: 0}\n")
    out = tmp_path / "out.csv"
    args = ["replay", str(log), "--layout", str(layout), "--unknown", "free", "--kernel", "greedy"]
    result = CliRunner().invoke(main, [*args, "-o", str(out)])
    assert result.exit_code == 0, result.stderr
    assert (
        "readings on /sonar whose field of view or limits differ from the sensor's earlier ones"
        in result.stderr
    )
    headings = [abs(float(r.split(",")[10])) for r in out.read_text().splitlines()[1:]]
    # the 10 deg cone blocks the sectors within 5 deg of ahead, the 90 deg cone those within 45
    assert len(headings) == 8
    assert max(headings[:4]) < 45 and min(headings[4:]) > 45, headings


def test_chunk_limit_constant_is_what_the_docs_say() -> None:
    doc = (Path(__file__).resolve().parents[2] / "docs" / "decisions.md").read_text()
    assert f"{MAX_CHUNK_BYTES >> 20} MiB" in doc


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
