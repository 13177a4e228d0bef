"""``pcavoid map``'s job and files on real logs: a simulated run (true poses on /tf), the same run
with drifting odometry, the AMR's two fused scanners, a log too sparse to register, and the
shared real log without odometry."""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from pcavoid.core.records import Scan
from pcavoid.errors import ConfigError, LogError
from pcavoid.frames.spec import Source
from pcavoid.io.maps import read_map
from pcavoid.io.poses import read_pose_track
from pcavoid.io.sources import open_log
from pcavoid.io.writers import write_amr_mcap, write_mcap
from pcavoid.jobs.map import MapResult, MapSettings, build_map, render_map
from pcavoid.mapping import trajectory_error
from pcavoid.mapping.grid import FREE, OCCUPIED, UNKNOWN, occupancy_image
from pcavoid.reports.map_png import write_map_folder
from tests.conftest import real_log


def simulated_log(folder: Path) -> Path:
    """A 5 s run of the Jackal in BARN world 1 (10 Hz, 720 beams, true poses on /tf)."""
    from pcavoid_cli.main import main

    args = [
        "simulate",
        "barn:1",
        "--kernel",
        "gaussian",
        "--trials",
        "1",
        "--keep-logs",
        "all",
        "-o",
        str(folder),
    ]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    (log,) = folder.glob("run_*.mcap")
    return log


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return simulated_log(tmp_path_factory.mktemp("sim"))


@pytest.fixture(scope="module")
def true_map(sim_log: Path) -> MapResult:
    return build_map(sim_log, settings=MapSettings(pose_source="tf", refine=False))


def _true_poses(log: Path, stamps: np.ndarray[Any, Any]) -> np.ndarray[Any, Any]:
    with open_log(log) as reader:
        track = read_pose_track(reader, prefer="tf", base_frame="base_link")
    assert track is not None
    return track.at(stamps)


def test_tf_poses_make_a_map_that_pcavoid_reads_back(
    sim_log: Path, true_map: MapResult, tmp_path: Path
) -> None:
    r = true_map
    assert (r.pose_source, r.frame, r.refined, r.quality) == ("tf", "odom", False, None)
    assert len(r.poses) == 51 and r.skipped == 0
    np.testing.assert_allclose(r.poses, _true_poses(sim_log, r.time_ns))
    names = write_map_folder(tmp_path / "out", r)
    assert names == ["map.pgm", "map.png", "map.yaml", "trajectory.csv", "trajectory.mcap", "trajectory.tum"]
    out = tmp_path / "out"
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary left
    image = occupancy_image(r.grid)
    pgm = (out / "map.pgm").read_bytes()
    head = f"P5\n{image.shape[1]} {image.shape[0]}\n255\n".encode()
    assert pgm.startswith(head) and pgm[len(head) :] == image.tobytes()
    assert set(np.unique(image).tolist()) == {OCCUPIED, UNKNOWN, FREE}
    yaml = (out / "map.yaml").read_text()
    assert "image: map.pgm\n" in yaml and "negate: 0\n" in yaml
    assert "occupied_thresh: 0.65\n" in yaml and "free_thresh: 0.196\n" in yaml
    read = read_map(out / "map.yaml")  # as pcavoid simulate MAP.yaml reads it
    assert read.resolution == 0.05 and read.origin == (*r.grid.origin, 0.0)
    np.testing.assert_array_equal(read.occupied, image[::-1] == OCCUPIED)
    # the robot drove through free space; the world's walls are occupied cells near the path
    for x, y, _ in r.poses:
        assert not read.is_occupied(x, y)
    assert 200 < int(read.occupied.sum()) < 5000
    assert "poses:   tf (odom -> base)" in render_map(r)


def test_trajectory_files(true_map: MapResult, tmp_path: Path) -> None:
    r = true_map
    write_map_folder(tmp_path, r)
    csv = np.loadtxt(tmp_path / "trajectory.csv", delimiter=",", skiprows=1, dtype=np.float64)
    assert (tmp_path / "trajectory.csv").read_text().startswith("time_ns,x,y,yaw\n")
    np.testing.assert_array_equal(csv[:, 0].astype(np.int64), r.time_ns)
    np.testing.assert_allclose(csv[:, 1:], r.poses, atol=1e-6)
    lines = (tmp_path / "trajectory.tum").read_text().splitlines()
    assert len(lines) == len(r.poses)
    number = r"-?\d+\.\d+"
    for line, t, (x, y, yaw) in zip(lines, r.time_ns.tolist(), r.poses, strict=True):
        assert re.fullmatch(rf"\d+\.\d{{9}}( {number}){{7}}", line), line
        fields = line.split(" ")
        assert fields[0] == f"{t // 10**9}.{t % 10**9:09d}"
        tx, ty, tz, qx, qy, qz, qw = (float(v) for v in fields[1:])
        assert abs(tx - x) < 1e-6 and abs(ty - y) < 1e-6 and tz == qx == qy == 0.0
        assert abs(math.hypot(qz, qw) - 1) < 1e-8
        assert abs(math.remainder(2 * math.atan2(qz, qw) - yaw, 2 * math.pi)) < 1e-8
    try:
        from evo.tools import file_interface  # type: ignore[import-not-found]
    except ImportError:
        pass
    else:
        traj = file_interface.read_tum_trajectory_file(str(tmp_path / "trajectory.tum"))
        np.testing.assert_allclose(traj.positions_xyz[:, :2], r.poses[:, :2], atol=1e-6)


def test_trajectory_mcap_holds_foxglove_poses(true_map: MapResult, tmp_path: Path) -> None:
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from mcap.reader import make_reader

    write_map_folder(tmp_path, true_map)
    with (tmp_path / "trajectory.mcap").open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == len(true_map.poses)
        got = []
        for schema, channel, message in reader.iter_messages():
            assert schema is not None
            assert (schema.name, schema.encoding, channel.topic) == (
                "foxglove.PoseInFrame",
                "protobuf",
                "/pcavoid/pose",
            )
            pose = PoseInFrame.FromString(message.data)
            assert pose.frame_id == "map"
            assert pose.timestamp.seconds * 10**9 + pose.timestamp.nanos == message.log_time
            q = pose.pose.orientation
            got.append(
                (message.log_time, pose.pose.position.x, pose.pose.position.y, 2 * math.atan2(q.z, q.w))
            )
    arr = np.array(got)
    np.testing.assert_array_equal(arr[:, 0].astype(np.int64), true_map.time_ns)
    np.testing.assert_allclose(arr[:, 1:3], true_map.poses[:, :2])


def test_registration_follows_the_true_path(sim_log: Path, true_map: MapResult) -> None:
    r = build_map(sim_log, settings=MapSettings(pose_source="registration"))
    assert (r.pose_source, r.frame, r.refined) == ("registration", "first scan", False)
    assert r.quality is not None and r.quality.registered_share == 1.0
    np.testing.assert_array_equal(r.time_ns, true_map.time_ns)
    err = trajectory_error(r.poses, true_map.poses)
    assert err.ape_rmse < 0.01 * err.length, err  # the target: under 1 % of the path
    assert "quality: 51 of 51 scans registered" in render_map(r)


def _drifting_copy(log: Path, out: Path, scale: float = 1.05, yaw_rate: float = 0.03) -> Path:
    """``log`` with its odom -> base_link TF integrated from increments that are ``scale`` too
    long and turn ``yaw_rate`` rad/s too fast: wheel odometry that drifts."""
    from mcap.reader import make_reader
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    last: tuple[float, float, float, float, float, float, int] | None = None  # true x y yaw, drifted x y yaw
    with log.open("rb") as f, out.open("wb") as g:
        reader = make_reader(f)
        writer = Writer(g)
        writer.start(profile="ros2", library="test")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in reader.iter_messages():
            assert schema is not None
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schemas[schema.id]
                )
            data = bytes(message.data)
            if channel.topic == "/tf":
                msg: Any = store.deserialize_cdr(data, "tf2_msgs/msg/TFMessage")
                for tr in msg.transforms:
                    p, q = tr.transform.translation, tr.transform.rotation
                    yaw = 2 * math.atan2(q.z, q.w)
                    t = tr.header.stamp.sec * 10**9 + tr.header.stamp.nanosec
                    if last is None:
                        last = (p.x, p.y, yaw, p.x, p.y, yaw, t)
                    tx, ty, tyaw, dx, dy, dyaw, t0 = last
                    c, s = math.cos(tyaw), math.sin(tyaw)
                    fx, fy = c * (p.x - tx) + s * (p.y - ty), -s * (p.x - tx) + c * (p.y - ty)
                    turn = (yaw - tyaw) + yaw_rate * (t - t0) / 1e9
                    c, s = math.cos(dyaw), math.sin(dyaw)
                    nx, ny = dx + scale * (c * fx - s * fy), dy + scale * (s * fx + c * fy)
                    last = (p.x, p.y, yaw, nx, ny, dyaw + turn, t)
                    p.x, p.y = nx, ny
                    q.z, q.w = math.sin((dyaw + turn) / 2), math.cos((dyaw + turn) / 2)
                data = bytes(store.serialize_cdr(msg, "tf2_msgs/msg/TFMessage"))
            writer.add_message(channels[channel.id], message.log_time, data, message.publish_time)
        writer.finish()  # type: ignore[no-untyped-call]
    return out


def test_refinement_takes_the_drift_out_of_odometry(
    sim_log: Path, true_map: MapResult, tmp_path: Path
) -> None:
    drifting = _drifting_copy(sim_log, tmp_path / "drift.mcap")
    raw = build_map(drifting, settings=MapSettings(refine=False))
    refined = build_map(drifting)  # auto: odometry (tf) is refined
    assert (raw.pose_source, raw.refined, refined.pose_source, refined.refined) == ("tf", False, "tf", True)
    truth = true_map.poses
    drift = np.hypot(*(raw.poses[:, :2] - truth[:, :2]).T).max()
    left = np.hypot(*(refined.poses[:, :2] - truth[:, :2]).T).max()
    assert drift > 0.4  # the odometry is 5 % long and turns 0.03 rad/s: about 0.5 m off at the end
    assert left < 0.1 * drift, (drift, left)


def test_fused_scanners_with_mounts(tmp_path: Path) -> None:
    log = tmp_path / "amr.mcap"
    write_amr_mcap(log, seconds=4.0)
    r = build_map(log, Source(fuse=True, topics=("/scan_front_left", "/scan_rear_right")))
    assert r.pose_source == "tf" and r.streams == ["fused"] and len(r.poses) > 30
    image = occupancy_image(r.grid)
    assert (image == OCCUPIED).sum() > 100 and (image == FREE).sum() > 1000


def test_a_log_too_sparse_to_register_is_refused(tmp_path: Path) -> None:
    log = tmp_path / "empty.mcap"
    ranges = np.full(360, np.inf, np.float32)
    ranges[:5] = 2.0  # five returns a scan: too few to register
    scans = [
        Scan(
            "/scan", 10**9 + i * 10**8, 10**9 + i * 10**8, "laser", -math.pi, math.pi / 180, 0.1, 10.0, ranges
        )
        for i in range(20)
    ]
    write_mcap(log, scans)
    with pytest.raises(
        LogError, match=r"empty\.mcap: cannot register the scans: only 0 of 20 have at least 10 points"
    ):
        build_map(log, Source(base_frame=None))
    with pytest.raises(LogError, match=r"no tf poses"):
        build_map(log, settings=MapSettings(pose_source="tf"))


def test_the_window_and_the_limits(sim_log: Path) -> None:
    r = build_map(sim_log, Source(start="+1", end="+3"), MapSettings(pose_source="tf", resolution=0.1))
    assert len(r.poses) == 20 and r.grid.resolution == 0.1
    with pytest.raises(ConfigError, match="resolution"):
        MapSettings(resolution=0.001)
    with pytest.raises(ConfigError, match="--pose-source"):
        MapSettings(pose_source="gps")
    with pytest.raises(ConfigError, match="--max-range"):
        MapSettings(max_range=math.nan)
    with pytest.raises(ConfigError, match="over the limit of 1,000"):
        build_map(sim_log, settings=MapSettings(pose_source="tf", max_cells=1000))


def test_the_shared_real_log_by_registration(tmp_path: Path) -> None:
    log = real_log("ros1/hokuyo_scan_matcher_demo.bag")
    r = build_map(log)
    assert r.pose_source == "registration" and len(r.poses) == 360
    assert r.quality is not None and r.quality.registered_share == 1.0 and r.quality.step_max < 0.1
    assert 4.0 < r.path_length < 10.0
    write_map_folder(tmp_path, r)
    assert read_map(tmp_path / "map.yaml").occupied.sum() > 300
