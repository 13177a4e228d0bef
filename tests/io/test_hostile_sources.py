"""Hostile inputs, second round (issue 23): what ``--with-source`` copies from a damaged log, Range
readings whose cone or limits are impossible, ``--horizon`` beyond its bound, and a full disk
under an MCAP output.

Each log is generated here with the real writers (``mcap``'s writer, rosbags' bag writer,
:mod:`pcavoid.io.writers`) and then damaged; nothing large is committed. docs/bad-inputs.md
("Hostile input, second round") has the same cases.
"""

from __future__ import annotations

import errno
import math
import resource
import shutil
import subprocess
import sys
import warnings
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from pcavoid_cli.main import main

from pcavoid.io.writers import LaserScanSerializer, MessageSerializer
from tests.cli.test_bad_inputs import clean_scans
from tests.conftest import SAMPLES

T0 = 1_700_000_000_000_000_000
CORRIDOR = SAMPLES / "corridor.mcap"


def invoke(*args: str | Path) -> Any:
    result = CliRunner().invoke(main, [str(a) for a in args])
    if result.exception and not isinstance(result.exception, SystemExit):
        raise result.exception
    assert "Traceback" not in result.stderr
    return result


def files(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (hidden ones too), by relative path, with its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# --- --with-source: a damaged chunk's messages are dropped on every topic, and counted ----------


def chatter_mcap(path: Path, *, mixed: bool) -> Path:
    """``/scan`` (LaserScan) and ``/chatter`` (std_msgs/String) in uncompressed chunks with CRCs
    (``mcap``'s writer). ``mixed``: the two topics interleave in every chunk; else 40 scans,
    then 400 chatter messages later in time, so that the last chunks hold ``/chatter`` only."""
    from mcap.writer import CompressionType, Writer

    scan, text = LaserScanSerializer("cdr"), MessageSerializer("std_msgs/msg/String")
    string = text.types["std_msgs/msg/String"]
    with path.open("wb") as f:
        w = Writer(f, compression=CompressionType.NONE, chunk_size=4000)
        w.start(profile="ros2", library="test")
        scan_id = w.register_channel(
            "/scan", "cdr", w.register_schema("sensor_msgs/msg/LaserScan", "ros2msg", scan.msgdef.encode())
        )
        chat_id = w.register_channel(
            "/chatter", "cdr", w.register_schema("std_msgs/msg/String", "ros2msg", text.msgdef.encode())
        )
        ss = clean_scans(40)
        for k, s in enumerate(ss):
            w.add_message(scan_id, log_time=s.time_ns, data=scan(s), publish_time=s.time_ns, sequence=k)
            if mixed:
                t = s.time_ns + 1
                w.add_message(chat_id, log_time=t, data=text(string(data=f"hello {k}")), publish_time=t + 7)
        if not mixed:
            for k in range(400):
                t = ss[-1].time_ns + (k + 1) * 1_000_000
                w.add_message(
                    chat_id, log_time=t, data=text(string(data=f"later {k}")), publish_time=t, sequence=k
                )
        w.finish()  # type: ignore[no-untyped-call]
    return path


def chunk_contents(path: Path) -> list[tuple[int, Counter[str], set[bytes]]]:
    """Per chunk (``mcap``'s own reader): its offset, its messages per topic, their payloads."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    out = []
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        for index in summary.chunk_indexes:
            f.seek(index.chunk_start_offset + 9)
            chunk = Chunk.read(ReadDataStream(f))
            messages = [r for r in breakup_chunk(chunk) if isinstance(r, Message)]
            topics = Counter(summary.channels[m.channel_id].topic for m in messages)
            out.append((index.chunk_start_offset, topics, {bytes(m.data) for m in messages}))
    return out


def flip_in_chunk(path: Path, offset: int) -> None:
    """A byte of the chunk at ``offset`` flipped inside its records: its CRC no longer matches."""
    data = bytearray(path.read_bytes())
    data[offset + 300] ^= 0xFF
    path.write_bytes(bytes(data))


def copied(path: Path) -> tuple[Counter[str], set[bytes]]:
    with path.open("rb") as f:
        messages = [(c.topic, bytes(m.data)) for _, c, m in make_reader(f).iter_messages()]
    return Counter(t for t, _ in messages), {d for t, d in messages if t == "/chatter"}


def test_with_source_drops_a_damaged_chunk_on_every_topic_and_counts_them_all(tmp_path: Path) -> None:
    log = chatter_mcap(tmp_path / "mixed.mcap", mixed=True)
    offset, lost, payloads = chunk_contents(log)[0]
    assert lost["/scan"] > 0 and lost["/chatter"] > 0
    flip_in_chunk(log, offset)
    out = tmp_path / "d.mcap"
    result = invoke("replay", log, "-o", out, "--with-source", "--kernel", "greedy")
    assert result.exit_code == 3, result.stderr
    assert f"warning: {log}: damaged chunks skipped (it fails its CRC check)" in result.stderr
    assert f"warning: {log}: {lost['/scan']} messages on /scan lost in damaged chunks" in result.stderr
    assert f"warning: {log}: {lost['/chatter']} messages on /chatter lost in damaged chunks" in result.stderr
    counts, chatter = copied(out)
    assert counts["/chatter"] == 40 - lost["/chatter"] and counts["/scan"] == 40 - lost["/scan"]
    assert not chatter & payloads  # nothing of the damaged chunk was copied


def test_a_damaged_chunk_of_other_topics_only_is_counted_and_refused_by_strict(tmp_path: Path) -> None:
    log = chatter_mcap(tmp_path / "later.mcap", mixed=False)
    chunks = chunk_contents(log)
    offset, lost, payloads = next(c for c in reversed(chunks) if set(c[1]) == {"/chatter"})
    flip_in_chunk(log, offset)
    plain = invoke("replay", log, "-o", tmp_path / "d.csv", "--kernel", "greedy")
    assert plain.exit_code == 0, plain.stderr  # the replay never reads that chunk: nothing lost
    out = tmp_path / "d.mcap"
    result = invoke("replay", log, "-o", out, "--with-source", "--kernel", "greedy")
    assert result.exit_code == 3, result.stderr
    assert f"warning: {log}: {lost['/chatter']} messages on /chatter lost in damaged chunks" in result.stderr
    counts, chatter = copied(out)
    assert counts["/chatter"] == 400 - lost["/chatter"] and not chatter & payloads
    out.write_bytes(b"an earlier file")
    before = files(tmp_path)
    strict = invoke("replay", log, "-o", out, "--with-source", "--kernel", "greedy", "--strict")
    assert strict.exit_code == 1, strict.stderr
    assert strict.stderr.strip().splitlines() == [
        f"Error: {log}: damaged chunks skipped (it fails its CRC check) (refused: --strict)"
    ]
    assert files(tmp_path) == before  # the earlier file kept, no layout, nothing partial


def chatter_bag(path: Path) -> Path:
    """A ROS 1 bag (rosbags' writer, lz4 chunks of about 8 kB) of ``/scan`` and ``/chatter``."""
    from rosbags.rosbag1 import Writer

    scan = LaserScanSerializer("ros1")
    store = scan.store
    w = Writer(path)
    w.chunk_threshold = 8_000
    w.set_compression(Writer.CompressionFormat.LZ4)
    with w:
        scan_conn = w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=store)
        chat_conn = w.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        for k, s in enumerate(clean_scans(60)):
            w.write(scan_conn, s.time_ns, scan(s))
            msg = store.types["std_msgs/msg/String"](data=f"hello {k}")
            w.write(chat_conn, s.time_ns + 1, store.serialize_ros1(msg, "std_msgs/msg/String"))
    return path


def test_with_source_counts_a_damaged_ros1_chunk_per_topic(tmp_path: Path) -> None:
    from rosbags.rosbag1 import Reader

    log = chatter_bag(tmp_path / "chatter.bag")
    data = bytearray(log.read_bytes())
    at = data.find(b"compression=lz4", len(data) // 3)
    with Reader(log) as reader:
        info = max((c for c in reader.chunk_infos if c.pos < at), key=lambda c: c.pos)
        topics = {c.id: c.topic for c in reader.connections}
        lost = Counter({topics[cid]: n for cid, n in info.connection_counts.items()})
    frame = data.find(b"\x04\x22\x4d\x18", at)  # that chunk's lz4 frame: its magic damaged
    data[frame + 1] ^= 0xFF
    log.write_bytes(bytes(data))
    out = tmp_path / "d.mcap"
    result = invoke("replay", log, "-o", out, "--with-source", "--kernel", "greedy")
    assert result.exit_code == 3, result.stderr
    for topic in ("/scan", "/chatter"):
        assert f"{lost[topic]} messages on {topic} lost in damaged chunks" in result.stderr
    assert copied(out)[0]["/chatter"] == 60 - lost["/chatter"]


# --- Range readings: a cone and limits that can be used, or refused as a LaserScan is -----------


def sonar_bag(path: Path, cones: list[tuple[float, float, float]]) -> Path:
    """One sensor facing ahead (``/sonar``, frame ``sonar_front``), 1 m from an obstacle: one
    reading per ``(field_of_view, min_range, max_range)``."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    t = store.types
    with Writer(path) as w:
        conn = w.add_connection("/sonar", "sensor_msgs/msg/Range", typestore=store)
        for k, (fov, lo, hi) in enumerate(cones):
            header = t["std_msgs/msg/Header"](
                seq=k, stamp=t["builtin_interfaces/msg/Time"](sec=1, nanosec=k), frame_id="sonar_front"
            )
            msg = t["sensor_msgs/msg/Range"](
                header=header, radiation_type=0, field_of_view=fov, min_range=lo, max_range=hi, range=1.0
            )
            w.write(conn, T0 + k * 100_000_000, store.serialize_ros1(msg, "sensor_msgs/msg/Range"))
    return path


GOOD = (0.5, 0.02, 4.0)
BAD_READINGS = {
    "a cone of 7 rad": ((7.0, 0.02, 4.0), "field_of_view outside [0.0001, pi] rad: not a cone"),
    "a cone of 1e-9 rad": ((1e-9, 0.02, 4.0), "field_of_view outside [0.0001, pi] rad: not a cone"),
    "a NaN cone": ((math.nan, 0.02, 4.0), "field_of_view outside [0.0001, pi] rad: not a cone"),
    "min_range above max_range": ((0.5, 5.0, 4.0), "min_range above max_range"),
    "a NaN min_range": ((0.5, math.nan, 4.0), "min_range not a number (NaN)"),
    "a NaN max_range": ((0.5, 0.02, math.nan), "max_range not a positive number"),
}


@pytest.mark.parametrize("fuse", [False, True], ids=["ring", "fused"])
@pytest.mark.parametrize("name", list(BAD_READINGS))
def test_range_readings_with_an_impossible_cone_or_limits_are_skipped_and_counted(
    tmp_path: Path, name: str, fuse: bool
) -> None:
    bad, reason = BAD_READINGS[name]
    log = sonar_bag(tmp_path / "sonar.bag", [GOOD] * 5 + [bad] * 3)
    layout = tmp_path / "layout.yaml"
    layout.write_text("sensors:\n  sonar_front: {yaw_deg: 0}\n")
    out = tmp_path / "out.csv"
    args: list[str | Path] = ["replay", log, "--layout", layout, "--kernel", "greedy", "-o", out]
    args += ["--fuse"] if fuse else []
    result = invoke(*args)
    assert result.exit_code == 3, result.stderr
    assert (
        f"warning: {log}: 3 readings on /sonar with an unusable field of view or limits ({reason})"
        in result.stderr
    )
    rows = len(out.read_text().splitlines()) - 1
    assert rows == 5 or (fuse and 0 < rows <= 5)  # a frame per good reading (fused: as the clock says)


def test_info_counts_the_readings_a_replay_skips(tmp_path: Path) -> None:
    log = sonar_bag(tmp_path / "sonar.bag", [GOOD] * 5 + [(7.0, 0.02, 4.0)] * 3)
    layout = tmp_path / "layout.yaml"
    layout.write_text("sensors:\n  sonar_front: {yaw_deg: 0}\n")
    result = invoke("info", log, "--layout", layout)
    assert result.exit_code == 3, result.stderr
    assert (
        f"warning: {log}: 3 readings on /sonar with an unusable field of view or limits (field_of_view"
        in (result.stderr)
    )


def test_a_cone_at_the_bounds_is_read() -> None:
    import numpy as np

    from pcavoid.io.limits import MAX_CONE_RAD, MIN_CONE_RAD, cone_problem

    assert cone_problem(MIN_CONE_RAD, 0.02, 4.0) is None
    assert cone_problem(float(np.float32(math.pi)), 0.02, 4.0) is None  # pi as a float32 is above pi
    assert cone_problem(MAX_CONE_RAD + 1e-3, 0.02, 4.0) is not None
    assert cone_problem(0.5, -math.inf, 4.0) is None  # no lower limit: nothing dropped


# --- --horizon: bounded, so that every metric stays finite ------------------------------------------


def test_the_largest_horizon_gives_finite_metrics_without_numpy_warnings(tmp_path: Path) -> None:
    import csv

    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        result = invoke("sweep", CORRIDOR, "--kernel", "greedy", "--horizon", "10000", "-o", tmp_path / "sw")
    assert result.exit_code == 0, result.stderr
    rows = list(csv.DictReader((tmp_path / "sw" / "results.csv").open()))
    assert rows
    for row in rows:
        for key in ("clearance_mean", "clearance_p5", "regret_mean"):
            assert math.isfinite(float(row[key])), (key, row[key])
        assert float(row["clearance_p5"]) > 0


def test_the_command_line_bounds_the_horizon_as_the_library_does() -> None:
    from pcavoid_cli import options

    from pcavoid.core.sectors import MAX_HORIZON_M, BinningPolicy
    from pcavoid.errors import ConfigError

    assert options.MAX_HORIZON_M == MAX_HORIZON_M  # the CLI's copy (no numpy at start-up)
    BinningPolicy(horizon=MAX_HORIZON_M)
    with pytest.raises(ConfigError, match="at most 10000 metres"):
        BinningPolicy(horizon=1e300)


def test_a_horizon_in_a_grid_file_is_bounded(tmp_path: Path) -> None:
    grid = tmp_path / "g.yaml"
    grid.write_text("horizon: 1e300\n")
    result = invoke("sweep", CORRIDOR, "--grid", grid, "-o", tmp_path / "sw")
    assert result.exit_code == 2
    assert f"Error: {grid}: horizon: must be > 0 and at most 10000 metres, got 1e+300" in result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.yaml"]


# --- a full disk under -o d.mcap names the file ----------------------------------------------------


def _installed_pcavoid() -> list[str]:
    script = Path(sys.executable).with_name("pcavoid")
    found = str(script) if script.exists() else shutil.which("pcavoid")
    if found is None:
        pytest.skip("the pcavoid command is not installed")
    return [found]


def _file_size_limit(limit: int) -> Callable[[], None]:
    def pre() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))  # writes past it fail: EFBIG

    return pre


def test_a_file_size_limit_under_an_mcap_output_names_it(tmp_path: Path) -> None:
    (tmp_path / "d.mcap").write_bytes(b"an earlier file")
    before = files(tmp_path)
    proc = subprocess.run(
        [*_installed_pcavoid(), "replay", str(CORRIDOR), "-o", "d.mcap", "--with-source"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        preexec_fn=_file_size_limit(60_000),
        timeout=60,
    )
    assert proc.returncode == 1, proc.stderr
    assert proc.stderr.strip().splitlines() == ["Error: d.mcap: File too large"]
    assert files(tmp_path) == before  # the earlier file, no layout, no hidden partial


def test_a_full_disk_on_the_mcap_writers_thread_names_the_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from pcavoid.outputs.foxglove import chunks as foxglove_out

    real = foxglove_out.ChunkedMcap._write
    calls: list[int] = []

    def full(self: Any, data: bytes) -> None:
        calls.append(len(data))
        if len(calls) > 4:  # as write() raises it: no file name
            raise OSError(errno.ENOSPC, "No space left on device")
        real(self, data)

    monkeypatch.setattr(foxglove_out.ChunkedMcap, "_write", full)
    out = tmp_path / "d.mcap"
    result = invoke("replay", CORRIDOR, "-o", out)
    assert result.exit_code == 1
    assert result.stderr.strip().splitlines() == [f"Error: {out}: No space left on device"]
    assert files(tmp_path) == {}
