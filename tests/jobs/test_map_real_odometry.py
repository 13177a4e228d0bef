"""``pcavoid map`` on a real log with recorded odometry (issue 25), and the converter that makes it.

The log is MRPT's Malaga campus loop (2006, a SICK scanner and wheel odometry), converted by
bench/convert_mrpt_rawlog.py from the public repository mrpt-ros-pkg/mrpt_navigation (BSD) to
``$PCAVOID_REAL_ODOM_LOG`` or /tmp/pcavoid-real/malaga_campus_loop.mcap; those tests skip when
it is absent. The converter's parser is tested on tiny rawlogs made here, good and bad.

Bounds, from bench/bench_map_real_odometry.py's figures (docs/metrics.md, "Maps"): paths 75.8
(registration) to 77.0 m (refined) against the odometry's 76.4 m; registration against the
refined odometry, APE 1.35 m RMSE after SE(2) alignment; the held-out agreement of the returns
within 10 m 0.54 refined, 0.20 on the raw odometry, 0.00 held still.
"""

from __future__ import annotations

import gzip
import math
import os
import struct
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from pcavoid.core.records import ScanBatch
from pcavoid.errors import LogError
from pcavoid.frames.pipeline import open_frames
from pcavoid.io.tf_time import read_tf_buffer
from pcavoid.mapping import trajectory_error
from tests.conftest import REPO

sys.path.insert(0, str(REPO / "bench"))

import convert_mrpt_rawlog as conv
from bench_map_real_odometry import (
    NEAR_M,
    ODOMETRY_PATH_M,
    RESOLUTION,
    read_trajectory,
    real_odometry_log,
    sensor_beams,
    sensor_poses,
)
from map_stats import held_out_agreement, path_length

#: Registration against the refined odometry, APE RMSE after alignment (measured 1.35 m).
APE_BOUND_M = 2.0


def invoke(args: list[str]) -> tuple[int, str]:
    from pcavoid_cli.main import main

    result = CliRunner().invoke(main, args)
    return result.exit_code, result.output


@pytest.fixture(scope="module")
def real_log() -> Path:
    path = real_odometry_log()
    if path is None:
        pytest.skip(
            f"no real log with odometry: run bench/convert_mrpt_rawlog.py (writes {conv.DEFAULT_OUT},"
            " or set PCAVOID_REAL_ODOM_LOG)"
        )
    return path


@pytest.fixture(scope="module")
def maps(real_log: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """``pcavoid map`` with the recorded odometry (refined) and by registration alone."""
    root = tmp_path_factory.mktemp("real_odom")
    out = {}
    for name, extra in (("refined", []), ("registration", ["--pose-source", "registration"])):
        code, output = invoke(["map", str(real_log), "-o", str(root / name), *extra])
        assert code == 0, output
        out[name] = root / name
    return out


def test_info_says_odometry(real_log: Path) -> None:
    code, output = invoke(["info", str(real_log)])
    assert code == 0, output
    assert "poses:   tf odom -> base_link" in output


def test_map_paths_and_agreement(maps: dict[str, Path]) -> None:
    refined = read_trajectory(maps["refined"])
    registered = read_trajectory(maps["registration"])
    assert len(refined[0]) == len(registered[0]) == 225
    for _, poses in (refined, registered):
        assert abs(path_length(poses) - ODOMETRY_PATH_M) < 0.05 * ODOMETRY_PATH_M
    err = trajectory_error(registered[1], refined[1])
    assert err.ape_rmse < APE_BOUND_M, err


def test_refined_walls_are_single(real_log: Path, maps: dict[str, Path]) -> None:
    """The held-out agreement (even scans' map against the odd scans' hits, within 10 m) of the
    refined odometry beats the raw odometry's by far, and scans held still agree not at all."""
    beams, stamps, mount = sensor_beams(real_log, NEAR_M)
    times, refined = read_trajectory(maps["refined"])
    assert np.array_equal(times, stamps)
    with open_frames(real_log) as frames:
        raw = read_tf_buffer(frames.reader).planar("odom", "base_link", stamps)
    raw_poses = np.column_stack([raw.x, raw.y, raw.yaw])
    assert path_length(raw_poses) == pytest.approx(ODOMETRY_PATH_M, abs=0.1)
    good = held_out_agreement(beams, sensor_poses(refined, mount), RESOLUTION)
    drifting = held_out_agreement(beams, sensor_poses(raw_poses, mount), RESOLUTION)
    still = held_out_agreement(beams, np.zeros((len(stamps), 3)), RESOLUTION)
    assert good > 0.45 and good > 2 * drifting and still < 0.05, (good, drifting, still)


# --- the converter's parser on tiny crafted rawlogs -------------------------------------------

T0 = conv.FILETIME_EPOCH + 1_000_000_000 * 10_000_000  # 2001-09-09 in FILETIME ticks


def obj(name: str, version: int, payload: bytes, end: int = 0x88) -> bytes:
    """One MRPT object as the stream holds it."""
    return bytes([0x80 | len(name)]) + name.encode() + bytes([version]) + payload + bytes([end])


def scan(stamp: int, n: int = 5, mount_x: float = 0.5) -> bytes:
    matrix = np.eye(4)
    matrix[0, 3] = mount_x
    pose = obj("CPose3D", 1, obj("CMatrixD", 0, struct.pack("<II", 4, 4) + matrix.astype("<f8").tobytes()))
    ranges = np.full(n, 2.0, "<f4")
    valid = np.ones(n, np.uint8)
    valid[0] = 0
    data = struct.pack("<f?f", math.pi, True, 80.0) + pose + struct.pack("<I", n)
    data += ranges.tobytes() + valid.tobytes() + struct.pack("<fQf", 0.01, stamp, 0.004)
    data += struct.pack("<I", 0) + struct.pack("<d", 0.0)
    return obj("CSensoryFrame", 2, struct.pack("<I", 1) + obj("CObservation2DRangeScan", 6, data))


def motion(stamp: int, dx: float, dy: float, dyaw: float) -> bytes:
    data = struct.pack("<i", 0) + obj("CPose2D", 1, struct.pack("<ddd", dx, dy, dyaw))
    data += struct.pack("<i6fI4f2f", 0, *[0.0] * 6, 300, *[0.0] * 4, 0.0, 0.0)
    data += struct.pack("<?ff?ii", False, 0.0, 0.0, False, 0, 0) + struct.pack("<Q", stamp)
    return obj("CActionCollection", 0, struct.pack("<I", 1) + obj("CActionRobotMovement2D", 6, data))


def rawlog() -> bytes:
    step = 2_500_000  # 0.25 s
    return (
        scan(T0)
        + motion(T0 + step, 1.0, 0.0, math.pi / 2)
        + scan(T0 + 2 * step)
        + motion(T0 + 3 * step, 1.0, 0.0, 0.0)
        + scan(T0 + 4 * step)
    )


def test_parser_reads_scans_and_motions() -> None:
    items = list(conv.read_rawlog(gzip.compress(rawlog()), "tiny.rawlog"))
    kinds = [type(i).__name__ for i in items]
    assert kinds == ["RangeScan", "Motion", "RangeScan", "Motion", "RangeScan"]
    first = items[0]
    assert isinstance(first, conv.RangeScan)
    assert first.time_ns == 1_000_000_000 * 10**9
    assert first.valid.tolist() == [False, True, True, True, True]
    assert first.mount[0, 3] == 0.5 and first.max_range == 80.0


def test_converter_writes_scans_and_chained_odometry(tmp_path: Path) -> None:
    out = tmp_path / "tiny.mcap"
    done = conv.convert(rawlog(), "tiny.rawlog", out)
    assert (done.scans, done.motions, done.path_m) == (3, 2, 2.0)
    with open_frames(out) as frames:
        batches = [b for b in frames if isinstance(b, ScanBatch)]
        tf = read_tf_buffer(frames.reader)
    stamps = np.concatenate([b.stamp_ns for b in batches])
    ranges = np.concatenate([b.ranges for b in batches])
    assert len(stamps) == 3 and np.isinf(ranges[:, 0]).all() and (ranges[:, 1:] == 2.0).all()
    p = tf.planar("odom", "base_link", stamps)
    np.testing.assert_allclose(
        np.column_stack([p.x, p.y, p.yaw]),
        np.array([[0, 0, 0], [1, 0, math.pi / 2], [1, 1, math.pi / 2]]),
        atol=1e-9,
    )
    m = tf.planar("base_link", "laser", stamps[:1])
    assert m.x[0] == pytest.approx(0.5)
    assert sorted(os.listdir(tmp_path)) == ["tiny.mcap"]


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (rawlog()[:-7], "truncated"),
        (obj("CSomethingElse", 0, b""), "unsupported MRPT class 'CSomethingElse'"),
        (scan(T0).replace(b"CObservation2DRangeScan\x06", b"CObservation2DRangeScan\x03"), "version 3"),
        (scan(T0)[:-2] + b"\x00\x88", "does not end with 0x88"),
        (b"\x0dCSensoryFrame", "old-style class header"),
        (motion(T0, 1.0, 0.0, 0.0), "no CObservation2DRangeScan"),
        (scan(T0 + 10) + scan(T0), "time goes backwards"),
        (scan(T0) + scan(T0, mount_x=0.1), "another sensor pose"),
        (b"\x1f\x8b\x08\x00junk", "not a readable gzip stream"),
    ],
)
def test_bad_rawlog_is_one_line_error(
    tmp_path: Path, data: bytes, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "bad.rawlog"
    path.write_bytes(data)
    out = tmp_path / "out" / "bad.mcap"
    with pytest.raises(LogError, match=message):
        conv.convert(data, str(path), out)
    assert conv.main([str(path), "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"Error: {path}: ") and err.count("\n") == 1, err
    assert not out.exists() and os.listdir(out.parent) == []
