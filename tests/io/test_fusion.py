"""Fusing several sensors into one robot-centred frame (issue 14), on real logs the writers make."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from pcavoid.core.engine import Config, Evaluator, Settings
from pcavoid.core.fused import Body, FusedBatch
from pcavoid.core.kernels import parse_kernel
from pcavoid.core.records import Mount
from pcavoid.core.sectors import BinningPolicy, SectorGrid
from pcavoid.frames.pipeline import open_frames
from pcavoid.frames.spec import GridOptions, Source
from pcavoid.io.writers import LaserScanSerializer, MessageSerializer
from pcavoid.jobs.replay import replay
from pcavoid.sim.geometry import cast_rays
from pcavoid.sim.obstacles import Obstacles
from tests.conftest import SAMPLES, real_log

FOV = math.radians(270)
BEAMS = 2161
T0 = 1_700_000_000_000_000_000


def _write(
    path: Path,
    sensors: dict[str, tuple[float, float, float]],
    world: Obstacles,
    *,
    frames: int = 5,
    stop: dict[str, int] | None = None,
    period_ns: int = 100_000_000,
) -> Path:
    """A log of scanners ``name -> (x, y, yaw)`` on a robot at the origin facing +x, each scan
    cast exactly against ``world`` from the sensor's pose; mounts on /tf_static. A sensor in
    ``stop`` publishes only its first ``stop[name]`` scans."""
    from mcap.writer import Writer

    from pcavoid.core.records import Scan

    ser = LaserScanSerializer("cdr")
    tf = MessageSerializer("tf2_msgs/msg/TFMessage", ser.store)
    t = ser.store.types
    stop = stop or {}
    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        s_scan = w.register_schema(
            name="sensor_msgs/msg/LaserScan", encoding="ros2msg", data=ser.msgdef.encode()
        )
        s_tf = w.register_schema(name="tf2_msgs/msg/TFMessage", encoding="ros2msg", data=tf.msgdef.encode())
        c_tf = w.register_channel(topic="/tf_static", message_encoding="cdr", schema_id=s_tf)
        transforms = []
        for name, (x, y, yaw) in sensors.items():
            transforms.append(
                t["geometry_msgs/msg/TransformStamped"](
                    header=t["std_msgs/msg/Header"](
                        stamp=t["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="base_link"
                    ),
                    child_frame_id=name,
                    transform=t["geometry_msgs/msg/Transform"](
                        translation=t["geometry_msgs/msg/Vector3"](x=x, y=y, z=0.0),
                        rotation=t["geometry_msgs/msg/Quaternion"](
                            x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
                        ),
                    ),
                )
            )
        w.add_message(c_tf, T0, tf(t["tf2_msgs/msg/TFMessage"](transforms=transforms)), T0)
        channels = {
            n: w.register_channel(topic=f"/scan_{n}", message_encoding="cdr", schema_id=s_scan)
            for n in sensors
        }
        for k in range(frames):
            for i, (name, (x, y, yaw)) in enumerate(sensors.items()):
                if k >= stop.get(name, frames):
                    continue
                ranges, _ = cast_rays(
                    world, np.array([[x, y, yaw]]), -FOV / 2, FOV / (BEAMS - 1), BEAMS, 30.0
                )
                time_ns = T0 + k * period_ns + i * 1_000_000
                scan = Scan(
                    f"/scan_{name}",
                    time_ns,
                    time_ns,
                    name,
                    -FOV / 2,
                    FOV / (BEAMS - 1),
                    0.01,
                    30.0,
                    ranges[0].astype(np.float32),
                )
                w.add_message(channels[name], time_ns, ser(scan), time_ns)
        w.finish()  # type: ignore[no-untyped-call]
    return path


WALL = Obstacles(segments=np.array([[[3.0, -50.0], [3.0, 50.0]]]))  # 3 m ahead of the centre


def _ranges(path: Path, source: Source, width: float = 5.0) -> np.ndarray:
    grid = SectorGrid.from_degrees(180.0, width)
    out = []
    with open_frames(path, source) as frames:
        for batch in frames:
            out.append(batch.sector_ranges([grid], BinningPolicy(horizon=10.0)).ranges[0])
    return np.vstack(out)


def test_two_offset_scanners_see_a_wall_as_one_scanner_at_the_centre(tmp_path: Path) -> None:
    two = _write(
        tmp_path / "two.mcap",
        {"fl": (0.3, 0.2, math.radians(45)), "rr": (-0.3, -0.2, math.radians(-135))},
        WALL,
    )
    one = _write(tmp_path / "one.mcap", {"c": (0.0, 0.0, 0.0)}, WALL)
    fused = _ranges(two, Source(fuse=True))
    centre = _ranges(one, Source(fuse=True))
    assert fused.shape[1] == 36
    # the wall's nearest point in each sector is where the sector's edge nearer the axis meets
    # it: the same point however many sensors see it, so the same R
    seen = np.isfinite(fused).all(axis=0)
    np.testing.assert_allclose(fused[-1], centre[-1], rtol=5e-3)  # up to the beams' spacing
    assert seen.all()
    # without the mounts' offsets (as before fusion: each scan about its own sensor) they differ
    assert np.abs(_ranges(two, Source(topics=("/scan_fl",)))[-1] - centre[-1]).max() > 0.1


def test_a_scanner_behind_the_centre_sees_an_obstacle_ahead_at_its_bearing(tmp_path: Path) -> None:
    post = Obstacles(np.array([[2.0, 1.0]]), np.array([0.05]))  # 26.6 deg left of the centre
    log = _write(tmp_path / "rear.mcap", {"back": (-1.0, 0.0, 0.0)}, post)  # 1 m behind, facing ahead
    r = _ranges(log, Source(fuse=True), width=1.0)[-1]
    nearest = int(np.argmin(np.where(r > 0, r, np.inf)))
    bearing = -90.0 + nearest + 0.5
    assert bearing == pytest.approx(math.degrees(math.atan2(1.0, 2.0)), abs=1.5)
    # seen from the sensor it would be at atan2(1, 3) = 18.4 deg
    assert abs(bearing - 18.4) > 5
    assert r[nearest] == pytest.approx(math.hypot(2.0, 1.0) - 0.05, abs=0.02)


def test_readings_inside_the_body_are_dropped_and_counted(tmp_path: Path) -> None:
    body = Obstacles(np.array([[0.0, 0.25]]), np.array([0.05]))  # part of the robot, left of the centre
    world = Obstacles(np.vstack([body.centers]), body.radii, WALL.segments)
    log = _write(tmp_path / "self.mcap", {"c": (0.2, 0.0, 0.0)}, world)
    without = _ranges(log, Source(fuse=True))[-1]
    with_fp = _ranges(log, Source(body=Body(length=0.8, width=0.7)))[-1]
    assert without.min() < 0.4  # the body blocks sectors
    assert with_fp.min() > 2.9  # only the wall is left
    with open_frames(log, Source(body=Body(length=0.8, width=0.7))) as frames:
        for _ in frames:
            pass
        notes = dict(frames.problems.notes)
    [(kind, n)] = [(k, v) for k, v in notes.items() if "--body" in k]
    assert n > 0 and "dropped" in kind


def test_a_sensor_that_stops_is_left_out_after_the_bound_and_reported(tmp_path: Path) -> None:
    log = _write(
        tmp_path / "stale.mcap",
        {"a": (0.0, 0.0, 0.0), "b": (0.0, 0.0, math.pi)},  # b looks backwards: its sectors are its own
        WALL,
        frames=20,
        stop={"b": 5},
        period_ns=100_000_000,
    )
    grid = SectorGrid.from_degrees(360.0, 10.0)
    known = []
    with open_frames(log, Source(fuse=True, clock="/scan_a")) as frames:
        for batch in frames:
            known.append(batch.sector_ranges([grid], BinningPolicy()).known[0])
        notes = dict(frames.problems.notes)
    k = np.vstack(known)
    behind = np.abs(grid.centers) > math.radians(150)
    assert not k[0, behind].any()  # the first tick comes before b's first scan
    assert k[1:5][:, behind].all()  # b's readings cover the back while it publishes
    assert not k[8:][:, behind].any()  # after 1.5 of its periods it is left out: unknown behind
    [n] = [v for key, v in notes.items() if "/scan_b" in key and "older" in key]
    assert n >= 14


def _sectors(source: Source) -> np.ndarray:
    run = GridOptions(kernels=(parse_kernel("greedy"), parse_kernel("gaussian"))).run()
    got: list[np.ndarray] = []
    replay(SAMPLES / "corridor.mcap", run, source, sinks=[lambda r: got.append(np.array(r.sector))])
    return np.hstack(got)


def test_fusing_one_sensor_at_the_origin_replays_byte_for_byte() -> None:
    plain, fused = _sectors(Source()), _sectors(Source(fuse=True))
    assert plain.shape == fused.shape == (2, 200)
    np.testing.assert_array_equal(plain, fused)


def test_the_sample_amr_fuses_its_scanners_and_sonars() -> None:
    log = SAMPLES / "amr.mcap"
    with open_frames(log, Source(fuse=True)) as frames:
        batches = list(frames)
        assert frames.streams == ["fused"]
    assert sum(len(b) for b in batches) > 100
    assert isinstance(batches[-1], FusedBatch)
    sources = set(batches[-1].sources)
    assert {"/scan_front_left", "/scan_rear_right"} <= sources
    assert sum(s.startswith("/sonar/") for s in sources) == 8
    ev = Evaluator([Config(parse_kernel("gaussian"))], Settings(fov_deg=360.0))
    r = ev.evaluate(batches[-1]).ranges[0][5:]  # (the first ticks come before every sensor spoke)
    assert r.shape[1] == 72 and (r > 0).any()
    # the chassis in view: without --body some sector reads the body (inside 0.7 m x 0.5 m)
    assert float(r.min()) < 0.35
    with open_frames(log, Source(body=Body(length=0.7, width=0.5))) as frames:
        last = list(frames)[-1]
    clean = ev.evaluate(last).ranges[0][5:]
    assert float(clean.min()) > 1.0  # the corridor's walls and posts only


def test_mounts_from_tf_carry_the_sensors_offsets() -> None:
    with open_frames(SAMPLES / "amr.mcap", Source(fuse=True)) as frames:
        m = frames.mounts["laser_front_left"]
    assert isinstance(m, Mount) and not m.flipped
    assert (m.yaw, m.x, m.y) == pytest.approx((math.radians(45), 0.30, 0.20))


@pytest.mark.real_logs
@pytest.mark.parametrize(
    "rel",
    [
        "ros1/sick_lms1xx_radar.bag",  # a scan, its cloud and radar clouds: several sources
        "ros1/hokuyo_scan_matcher_demo.bag",
        "ros1/tiago_laser.bag",
        "ros1/utm30_tilt_laser.bag",
        "ros2/lidar360_nov1",
    ],
)
def test_the_real_logs_fuse_without_error(rel: str) -> None:
    path = real_log(rel)
    run = GridOptions(kernels=(parse_kernel("gaussian"),)).run()
    outcome = replay(path, run, Source(fuse=True))
    assert outcome.frames > 50


@pytest.mark.real_logs
def test_a_fused_sonar_without_mounts_is_refused_as_the_ring_is() -> None:
    from pcavoid.errors import LogError

    run = GridOptions(kernels=(parse_kernel("gaussian"),)).run()
    with pytest.raises(LogError, match="no mounting pose for the range sensor frame"):
        replay(real_log("ros1/tiago_sonar.bag"), run, Source(fuse=True))


def test_a_sweeps_corridor_is_as_wide_as_the_robot_not_its_body() -> None:
    from pcavoid.core.robot import Footprint, Robot
    from pcavoid.frames.spec import RobotOptions
    from pcavoid.jobs.sweep import SweepPlan

    plan = SweepPlan.from_options(GridOptions(), Source(body=Body(length=0.9, width=0.62)))
    assert plan.options.robot == Robot() and plan.options.corridor_width == pytest.approx(0.33)  # the Jackal
    robot = RobotOptions(footprint=Footprint(length=0.9, width=0.62))
    plan = SweepPlan.from_options(GridOptions(robot=robot), Source())
    assert plan.options.robot.footprint == Footprint(length=0.9, width=0.62)
    assert plan.options.corridor_width == pytest.approx(0.62)
    assert plan.run.settings.binning.corridor_width == pytest.approx(0.62)  # --reduction corridor's too
    wide = GridOptions(robot_width=0.4, robot=RobotOptions(footprint=Footprint(radius=0.5)))
    plan = SweepPlan.from_options(wide, Source())
    assert plan.options.corridor_width == pytest.approx(0.4)  # --robot-width wins
    assert plan.run.settings.binning.corridor_width == pytest.approx(0.4)
    plan = SweepPlan.from_options(GridOptions(robot=RobotOptions(footprint=Footprint(radius=0.5))))
    assert plan.options.corridor_width == pytest.approx(1.0)  # a circle: its diameter


def test_a_layouts_body_is_the_default_body_and_footprint_its_old_spelling(tmp_path: Path) -> None:
    from pcavoid.errors import ConfigError
    from pcavoid.io.layout import load_body, load_layout

    sensors = "sensors:\n  laser: {yaw_deg: 0, x: 0.2}\n"
    for text, body in [
        ("body: {length: 0.7, width: 0.5}\n", Body(length=0.7, width=0.5)),
        ("body: 0.7x0.5\n", Body(length=0.7, width=0.5)),
        ("body: {radius: 0.4}\n", Body(radius=0.4)),
        ("footprint: {length: 0.7, width: 0.5}\n", Body(length=0.7, width=0.5)),  # the old spelling
        ("", None),
    ]:
        good = tmp_path / "layout.yaml"
        good.write_text(text + sensors)
        assert load_body(good) == body, text
        assert list(load_layout(good)) == ["laser"]
    for text, match in [
        ("body: {radius: 0}\n", r"bad\.yaml: body\.radius: expected a positive number"),
        ("footprint: {radius: -1}\n", r"bad\.yaml: footprint\.radius"),
        ("body: wide\n", r"bad\.yaml: body 'wide': expected LENGTHxWIDTH or a radius"),
        ("body: {length: 1}\n", r"bad\.yaml: body: expected \{length: L, width: W\} or \{radius: R\}"),
        ("body: 0.5\nfootprint: 0.5\n", r"bad\.yaml: body and footprint \(its old spelling\) are both given"),
    ]:
        bad = tmp_path / "bad.yaml"
        bad.write_text(text + sensors)
        with pytest.raises(ConfigError, match=match):
            load_body(bad)


def _panning_log(path: Path, *, tf_until_s: float = 10.0, prefix: str = "") -> Path:
    """A scanner on a panning mount: /tf_static base_link -> pan_mount (0.2 m ahead), /tf
    pan_mount -> laser at yaw 0.4 sin(t) (20 Hz, until ``tf_until_s``), scans at 10 Hz 25 ms
    after the transforms (between two of them), of one post 3 m ahead and 1 m left."""
    from mcap.writer import Writer

    from pcavoid.core.records import Scan

    ser = LaserScanSerializer("cdr")
    tf = MessageSerializer("tf2_msgs/msg/TFMessage", ser.store)
    t = ser.store.types
    post = Obstacles(np.array([[3.0, 1.0]]), np.array([0.05]))

    def transform(ns: int, parent: str, child: str, x: float, yaw: float) -> object:
        sec, nsec = divmod(ns, 1_000_000_000)
        return t["geometry_msgs/msg/TransformStamped"](
            header=t["std_msgs/msg/Header"](
                stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=parent
            ),
            child_frame_id=child,
            transform=t["geometry_msgs/msg/Transform"](
                translation=t["geometry_msgs/msg/Vector3"](x=x, y=0.0, z=0.0),
                rotation=t["geometry_msgs/msg/Quaternion"](
                    x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
                ),
            ),
        )

    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        s_scan = w.register_schema(
            name="sensor_msgs/msg/LaserScan", encoding="ros2msg", data=ser.msgdef.encode()
        )
        s_tf = w.register_schema(name="tf2_msgs/msg/TFMessage", encoding="ros2msg", data=tf.msgdef.encode())
        c_static = w.register_channel(topic=f"{prefix}/tf_static", message_encoding="cdr", schema_id=s_tf)
        c_tf = w.register_channel(topic=f"{prefix}/tf", message_encoding="cdr", schema_id=s_tf)
        c_scan = w.register_channel(topic="/scan", message_encoding="cdr", schema_id=s_scan)
        msg = t["tf2_msgs/msg/TFMessage"](transforms=[transform(T0, "base_link", "pan_mount", 0.2, 0.0)])
        w.add_message(c_static, T0, tf(msg), T0)
        for k in range(200):  # 10 s of events every 25 ms
            ns = T0 + k * 25_000_000
            secs = k * 0.025
            if k % 2 == 0 and secs <= tf_until_s:
                msg = t["tf2_msgs/msg/TFMessage"](
                    transforms=[transform(ns, "pan_mount", "laser", 0.0, 0.4 * math.sin(secs))]
                )
                w.add_message(c_tf, ns, tf(msg), ns)
            if k % 4 == 1:
                yaw = 0.4 * math.sin(secs)
                fov = math.radians(270)
                r, _ = cast_rays(post, np.array([[0.2, 0.0, yaw]]), -fov / 2, fov / (BEAMS - 1), BEAMS, 30.0)
                scan = Scan(
                    "/scan", ns, ns, "laser", -fov / 2, fov / (BEAMS - 1), 0.01, 30.0, r[0].astype(np.float32)
                )
                w.add_message(c_scan, ns, ser(scan), ns)
        w.finish()  # type: ignore[no-untyped-call]
    return path


def _post_bearings(path: Path, source: Source) -> np.ndarray:
    grid = SectorGrid.from_degrees(180.0, 0.5)
    out = []
    with open_frames(path, source) as frames:
        for batch in frames:
            r = batch.sector_ranges([grid], BinningPolicy(horizon=10.0)).ranges[0]
            out.append(np.degrees(grid.centers[np.argmin(np.where(r > 0, r, np.inf), axis=1)]))
    return np.concatenate(out)


def test_a_panning_mount_is_looked_up_at_each_scans_stamp(tmp_path: Path) -> None:
    log = _panning_log(tmp_path / "pan.mcap")
    truth = math.degrees(math.atan2(1.0, 3.0))  # the post seen from the base frame's origin
    moving = _post_bearings(log, Source(fuse=True))
    assert len(moving) == 50
    assert np.abs(moving - truth).max() <= 1.0  # interpolated at each stamp: the post stays put
    # taken as fixed at its first transform (the unfused reading of TF), it swings with the pan
    fixed = _post_bearings(log, Source())
    assert np.abs(fixed - truth).max() > 10


def test_a_tf_chain_that_breaks_mid_log_is_a_counted_note(tmp_path: Path) -> None:
    log = _panning_log(tmp_path / "broken.mcap", tf_until_s=2.0)
    with open_frames(log, Source(fuse=True)) as frames:
        n = sum(len(b) for b in frames)
        notes = dict(frames.problems.notes)
    assert 0 < n < 50  # the scans after the chain broke (2 s + 0.5 s held) make no frame
    [(kind, count)] = [(k, v) for k, v in notes.items() if "no transform" in k]
    assert "laser" in kind and count >= 20


def test_a_namespaced_tf_tree_is_read_with_tf_topic(tmp_path: Path) -> None:
    log = _panning_log(tmp_path / "ns.mcap", prefix="/robot")
    truth = math.degrees(math.atan2(1.0, 3.0))
    plain = _post_bearings(log, Source(fuse=True))  # no /tf: the laser is at the origin, fixed
    assert np.abs(plain - truth).max() > 5
    named = _post_bearings(log, Source(fuse=True, tf_topics=("/robot/tf",)))
    assert np.abs(named - truth).max() <= 1.0


def test_a_sensor_heard_once_goes_stale_and_a_late_one_is_reported(tmp_path: Path) -> None:
    """(review) A source heard once is bounded by the clock's period; one that starts late is
    counted in the frames made before it."""
    log = _write(
        tmp_path / "once.mcap",
        {"a": (0.0, 0.0, 0.0), "b": (0.0, 0.0, math.pi)},
        WALL,
        frames=20,
        stop={"b": 1},
    )
    grid = SectorGrid.from_degrees(360.0, 10.0)
    with open_frames(log, Source(fuse=True, clock="/scan_a")) as frames:
        known = np.vstack([b.sector_ranges([grid], BinningPolicy()).known[0] for b in frames])
        notes = dict(frames.problems.notes)
    behind = np.abs(grid.centers) > math.radians(150)
    assert not known[5:][:, behind].any()  # b spoke once at 0 s: stale after 1.5 clock periods
    assert any("/scan_b" in k and "older" in k for k in notes)


def test_the_self_filter_drops_too_close_readings_of_a_sensor_inside_the_body(tmp_path: Path) -> None:
    from pcavoid.core.records import Mount
    from pcavoid.io.fusion import FusionFramer
    from pcavoid.io.reader import ReadProblems

    framer = FusionFramer([], [], ReadProblems(), {}, body=Body(length=0.8, width=0.6))
    raw = np.array([np.inf, -np.inf, 0.05, 2.0, np.nan], dtype=np.float32)
    keep = framer._self_filter(np.zeros(5), raw, Mount(x=0.3, y=0.0))
    # -inf at a sensor inside the body: the body; 0.05 m ahead of it (0.35 m): the body; 2 m: not
    assert keep.tolist() == [True, False, False, True, True]
    assert framer.dropped_self == 2


def test_a_report_and_a_sweep_of_fused_frames(tmp_path: Path) -> None:
    """(review) report drew the scan of a fused frame with one frame's angles of every frame."""
    from tests.hostile import run_cli

    log = str(SAMPLES / "amr.mcap")
    rep = run_cli(["report", log, "--fuse", "--body", "0.7x0.5", "--kernel", "greedy", "-o", "rep"], tmp_path)
    assert rep.code == 0, rep.stderr
    assert (tmp_path / "rep" / "index.html").is_file()
    sw = run_cli(["sweep", log, "--fuse", "--body", "0.7x0.5", "--kernel", "greedy", "-o", "sw"], tmp_path)
    assert sw.code == 0, sw.stderr
    assert (tmp_path / "sw" / "results.csv").is_file()


def test_sectors_are_taken_about_the_reference_point(tmp_path: Path) -> None:
    log = _write(tmp_path / "ref.mcap", {"c": (0.0, 0.0, 0.0)}, WALL)  # the wall 3 m ahead
    ahead = _ranges(log, Source(fuse=True, reference_point=(1.0, 0.0)))[-1]
    assert float(ahead.min()) == pytest.approx(2.0, abs=0.01)  # from 1 m ahead, 2 m to the wall
    assert float(_ranges(log, Source(fuse=True))[-1].min()) == pytest.approx(3.0, abs=0.01)
