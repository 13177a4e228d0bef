"""Where a log's poses come from: logs written with TF, Odometry, amcl_pose and /map in MCAP
(CDR), ROS 1 and ROS 2 bags, read back as pose tracks; a simulated run log; the real logs."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pytest

from pcavoid.errors import ConfigError, LogError
from pcavoid.io.goal import read_goal_track
from pcavoid.io.occupancy import read_occupancy_grid
from pcavoid.io.poses import PoseTrack, pose_sources, read_pose_track
from pcavoid.io.sources import open_log
from pcavoid.io.writers import MessageSerializer
from tests.conftest import real_log
from tests.hostile import run_cli

T0 = 1_700_000_000_000_000_000
S = 1_000_000_000
TF = "tf2_msgs/msg/TFMessage"
ODOM = "nav_msgs/msg/Odometry"
AMCL = "geometry_msgs/msg/PoseWithCovarianceStamped"
GRID = "nav_msgs/msg/OccupancyGrid"

#: A message to write: topic, type, log time, and a builder from (types, ros1) to the message.
Build = Callable[[Any, bool], Any]


class Out(NamedTuple):
    topic: str
    msgtype: str
    log_ns: int
    build: Build


def _stamp(t: Any, ns: int) -> Any:
    sec, nanosec = divmod(ns, S)
    return t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)


def _header(t: Any, ros1: bool, ns: int, frame: str) -> Any:
    return t["std_msgs/msg/Header"](**({"seq": 0} if ros1 else {}), stamp=_stamp(t, ns), frame_id=frame)


def _pose(t: Any, x: float, y: float, yaw: float) -> Any:
    return t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
        orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
    )


def tf_msg(ns: int, *edges: tuple[str, str, float, float, float]) -> Build:
    def build(t: Any, ros1: bool) -> Any:
        transforms = [
            t["geometry_msgs/msg/TransformStamped"](
                header=_header(t, ros1, ns, parent),
                child_frame_id=child,
                transform=t["geometry_msgs/msg/Transform"](
                    translation=t["geometry_msgs/msg/Vector3"](x=x, y=y, z=0.1),
                    rotation=t["geometry_msgs/msg/Quaternion"](
                        x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
                    ),
                ),
            )
            for parent, child, x, y, yaw in edges
        ]
        return t[TF](transforms=transforms)

    return build


def cov(t: Any, p: Any) -> Any:
    return t["geometry_msgs/msg/PoseWithCovariance"](pose=p, covariance=np.zeros(36))


def odom_msg(ns: int, x: float, y: float, yaw: float, frame: str = "odom", child: str = "base_link") -> Build:
    def build(t: Any, ros1: bool) -> Any:
        zero = t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        twist = t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36)
        )
        return t[ODOM](
            header=_header(t, ros1, ns, frame),
            child_frame_id=child,
            pose=cov(t, _pose(t, x, y, yaw)),
            twist=twist,
        )

    return build


def amcl_msg(ns: int, x: float, y: float, yaw: float) -> Build:
    return lambda t, ros1: t[AMCL](header=_header(t, ros1, ns, "map"), pose=cov(t, _pose(t, x, y, yaw)))


def grid_msg(ns: int, cells: np.ndarray[Any, Any], width: int, height: int, res: float = 0.05) -> Build:
    def build(t: Any, ros1: bool) -> Any:
        info = t["nav_msgs/msg/MapMetaData"](
            map_load_time=_stamp(t, ns),
            resolution=res,
            width=width,
            height=height,
            origin=_pose(t, -1.0, -2.0, 0.5),
        )
        return t[GRID](header=_header(t, ros1, ns, "map"), info=info, data=np.asarray(cells, np.int8))

    return build


def write_log(path: Path, fmt: str, messages: Sequence[Out]) -> Path:
    """``messages`` as an MCAP file (ROS 2 CDR), a ROS 1 bag or a ROS 2 bag folder, with the
    real writers (mcap; rosbags)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ordered = sorted(messages, key=lambda m: m.log_ns)
    ros1 = fmt == "ros1"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if TF not in store.types:
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF))
    t = store.types
    if fmt == "mcap":
        from mcap.writer import Writer

        sers = {m.msgtype: MessageSerializer(m.msgtype, store) for m in ordered}
        with path.open("wb") as f:
            w = Writer(f)
            w.start(profile="ros2", library="test")
            schemas = {k: w.register_schema(k, "ros2msg", s.msgdef.encode()) for k, s in sers.items()}
            channels: dict[str, int] = {}
            for i, m in enumerate(ordered):
                if m.topic not in channels:
                    channels[m.topic] = w.register_channel(m.topic, "cdr", schemas[m.msgtype])
                w.add_message(channels[m.topic], m.log_ns, sers[m.msgtype](m.build(t, False)), m.log_ns, i)
            w.finish()  # type: ignore[no-untyped-call]
        return path
    if ros1:
        from rosbags.rosbag1 import Writer as Bag1

        writer: Any = Bag1(path)
    else:
        from rosbags.rosbag2 import Writer as Bag2

        writer = Bag2(path, version=9)
    with writer:
        conns: dict[str, Any] = {}
        for m in ordered:
            if m.topic not in conns:
                conns[m.topic] = writer.add_connection(m.topic, m.msgtype, typestore=store)
            msg = m.build(t, ros1)
            data = store.serialize_ros1(msg, m.msgtype) if ros1 else store.serialize_cdr(msg, m.msgtype)
            writer.write(conns[m.topic], m.log_ns, data)
    return path


def truth(k: float, dt: float = 0.05) -> tuple[int, float, float, float]:
    """The robot drives a circle of 2 m radius at 0.5 rad/s: stamp and pose of sample k."""
    s = k * dt
    a = 0.5 * s
    return T0 + round(s * S), 2 * math.sin(a), 2 - 2 * math.cos(a), math.remainder(a, 2 * math.pi)


def robot(
    n: int = 401, *, odom_tf: bool = True, odometry: bool = False, localised: bool = False
) -> list[Out]:
    """20 Hz of circle; /tf_static base_link -> laser; odom -> base_link on /tf or /odom; with
    ``localised``, map -> odom (a fixed offset: x + 5, y - 1, yaw + 0.3) at 5 Hz, amcl_pose at
    2 Hz and a /map."""
    out = [Out("/tf_static", TF, T0, tf_msg(T0, ("base_link", "laser", 0.2, 0.0, 0.0)))]
    for k in range(n):
        ns, x, y, yaw = truth(k)
        if odom_tf:
            out.append(Out("/tf", TF, ns + 1000, tf_msg(ns, ("odom", "base_link", x, y, yaw))))
        if odometry:
            out.append(Out("/odom", ODOM, ns + 1000, odom_msg(ns, x, y, yaw)))
        if localised and k % 4 == 0:
            out.append(Out("/tf", TF, ns + 2000, tf_msg(ns, ("map", "odom", 5.0, -1.0, 0.3))))
        if localised and k % 10 == 0:
            mx, my, myaw = in_map(x, y, yaw)
            out.append(Out("/amcl_pose", AMCL, ns + 3000, amcl_msg(ns, mx, my, myaw)))
    if localised:
        cells = np.full(30 * 20, -1, np.int8)
        cells[:20] = 100
        cells[20:40] = 0
        out.append(Out("/map", GRID, T0 + 5, grid_msg(T0, cells, 30, 20)))
    return out


def in_map(x: float, y: float, yaw: float) -> tuple[float, float, float]:
    c, s = math.cos(0.3), math.sin(0.3)
    return 5.0 + c * x - s * y, -1.0 + s * x + c * y, math.remainder(yaw + 0.3, 2 * math.pi)


def track(path: Path, **kw: Any) -> tuple[PoseTrack | None, Any]:
    with open_log(path) as reader:
        return read_pose_track(reader, **kw), reader.problems


def sources(path: Path, **kw: Any) -> list[Any]:
    with open_log(path) as reader:
        return pose_sources(reader, **kw)


FORMATS = {"mcap": "log.mcap", "ros1": "log.bag", "ros2": "bag2"}


@pytest.mark.parametrize("fmt", FORMATS)
def test_tf_odometry_is_read_as_a_track_and_interpolated_on_the_circle(tmp_path: Path, fmt: str) -> None:
    log = write_log(tmp_path / FORMATS[fmt], fmt, robot())
    (src,) = sources(log)
    assert (src.kind, src.frame, src.child, src.chain) == ("tf", "odom", "base_link", ("odom", "base_link"))
    assert src.count == 401 and not src.estimated
    assert src.rate_hz == pytest.approx(20.0)
    assert src.describe() == "tf odom -> base_link (401 transforms, 20.0 Hz)"
    tr, problems = track(log)
    assert tr is not None and len(tr) == 401 and not problems.notes
    assert (tr.source, tr.frame, tr.child) == ("tf", "odom", "base_link")
    # between samples, at 1/3 of the way: the circle's pose within the chord's error
    ks = range(0, 400, 7)
    between = np.array([truth(k)[0] for k in ks]) + S // 60
    want = np.array([truth(k + 1 / 3)[1:] for k in ks])
    got = tr.at(between)
    assert np.abs(got[:, :2] - want[:, :2]).max() < 1e-3
    assert np.abs(np.remainder(got[:, 2] - want[:, 2] + np.pi, 2 * np.pi) - np.pi).max() < 1e-9
    # yaw crosses pi at s = 2 pi (sample 125.66): interpolated the short way round
    t_pi = T0 + round(2 * math.pi * S)
    assert abs(abs(tr.at([t_pi])[0, 2]) - math.pi) < 1e-6
    # outside the track, past the tolerance: NaN; just past its end: held
    end = int(tr.time_ns[-1])
    held, far, before = tr.at([end + S // 10, end + S, T0 - S])
    assert np.allclose(held, (tr.x[-1], tr.y[-1], tr.yaw[-1]))
    assert np.isnan(far).all() and np.isnan(before).all()


@pytest.mark.parametrize("fmt", ["mcap", "ros1"])
def test_a_localised_log_offers_map_tf_first_then_amcl_then_tf(tmp_path: Path, fmt: str) -> None:
    log = write_log(tmp_path / FORMATS[fmt], fmt, robot(localised=True))
    kinds = [s.kind for s in sources(log)]
    assert kinds == ["map+tf", "amcl", "tf"]
    tr, _ = track(log)
    assert tr is not None and (tr.source, tr.frame, tr.child) == ("map+tf", "map", "base_link")
    assert len(tr) == 401  # at every odometry stamp: map -> odom held between its 5 Hz samples
    want = np.array([in_map(*truth(k)[1:]) for k in range(401)])
    assert np.abs(np.c_[tr.x, tr.y] - want[:, :2]).max() < 1e-9
    assert np.abs(np.remainder(tr.yaw - want[:, 2] + np.pi, 2 * np.pi) - np.pi).max() < 1e-9
    odo, _ = track(log, prefer="tf")
    assert odo is not None and odo.frame == "odom" and odo.x[10] == pytest.approx(truth(10)[1])
    amcl, _ = track(log, prefer="map", start_ns=T0, end_ns=T0 + 20 * S)
    assert amcl is not None and amcl.source == "map+tf"
    with open_log(log) as reader:
        only = next(s for s in pose_sources(reader) if s.kind == "amcl")
        assert only.describe() == "amcl /amcl_pose in map (41 messages, 2.0 Hz)"
        with pytest.raises(LogError, match=r"no odometry poses in the log \(it offers: map\+tf map -> odom"):
            read_pose_track(reader, prefer="odometry")
        with pytest.raises(ConfigError, match="pose source 'gps'"):
            read_pose_track(reader, prefer="gps")
        grid = read_occupancy_grid(reader)
    assert grid is not None and (grid.width, grid.height, grid.frame) == (30, 20, "map")
    assert grid.image.dtype == np.int8 and (grid.image[0, :20] == 100).all()
    assert (grid.image[0, 20:] == 0).all() and (grid.image[1, :10] == 0).all()
    assert (grid.image[1, 10:] == -1).all() and (grid.image[2:] == -1).all()
    assert (grid.origin_x, grid.origin_y, grid.origin_yaw) == pytest.approx((-1.0, -2.0, 0.5))
    assert grid.resolution == pytest.approx(0.05)


def test_amcl_alone_is_read_in_map_and_interpolated_across_its_sparse_updates(tmp_path: Path) -> None:
    msgs = [m for m in robot(localised=True) if m.topic in ("/amcl_pose", "/map")]
    log = write_log(tmp_path / "amcl.mcap", "mcap", msgs)
    tr, _ = track(log)
    assert tr is not None and tr.source == "amcl" and len(tr) == 41 and tr.max_gap_ns is None
    mid = tr.at([(int(tr.time_ns[3]) + int(tr.time_ns[4])) // 2])
    assert np.isfinite(mid).all()


@pytest.mark.parametrize("fmt", FORMATS)
def test_nav_msgs_odometry_is_read_in_each_format(tmp_path: Path, fmt: str) -> None:
    log = write_log(tmp_path / FORMATS[fmt], fmt, robot(odom_tf=False, odometry=True))
    (src,) = sources(log)
    assert (src.kind, src.topics, src.frame, src.child) == ("odometry", ("/odom",), "odom", "base_link")
    assert src.describe() == "odometry /odom (odom -> base_link) (401 messages, 20.0 Hz)"
    tr, _ = track(log, start_ns=T0 + 5 * S, end_ns=T0 + 10 * S)
    assert tr is not None and tr.source == "odometry"
    assert tr.time_ns[0] == truth(60)[0] and tr.time_ns[-1] == truth(239)[0]  # 2 s pad each side
    k = 150
    assert tr.at([truth(k)[0]])[0] == pytest.approx(truth(k)[1:])


def test_bad_odometry_is_dropped_sorted_or_skipped_with_a_note(tmp_path: Path) -> None:
    msgs = robot(n=50, odom_tf=False, odometry=True)
    msgs.append(Out("/odom", ODOM, T0 + 10 * S, odom_msg(T0 + S // 40, math.nan, 0.0, 0.0)))
    msgs.append(Out("/odom", ODOM, T0 + 11 * S, odom_msg(T0 + S // 80, 1.0, 2.0, 0.0)))  # late
    msgs.append(Out("/odom", ODOM, T0 + 12 * S, odom_msg(T0 + S, 0.0, 0.0, 0.0, frame="world")))
    log = write_log(tmp_path / "bad.mcap", "mcap", msgs)
    tr, problems = track(log)
    assert tr is not None and len(tr) == 51
    assert tr.at([T0 + S // 80])[0] == pytest.approx((1.0, 2.0, 0.0))
    notes = dict(problems.notes)
    assert notes["poses of /odom that are not finite (ignored)"] == 1
    assert notes["poses of /odom out of time order (sorted)"] == 1
    assert notes["messages on /odom not of odom -> base_link (ignored)"] == 1
    nan = [Out("/odom", ODOM, T0 + k, odom_msg(T0 + k, math.nan, 0.0, 0.0)) for k in range(3)]
    log = write_log(tmp_path / "nan.mcap", "mcap", nan)
    tr, problems = track(log)
    assert tr is None
    assert "pose source odometry /odom (odom -> base_link): no finite pose (skipped)" in problems.notes
    with (
        open_log(log) as reader,
        pytest.raises(LogError, match=r"nan.mcap: pose source odometry /odom .*: no finite pose$"),
    ):
        read_pose_track(reader, prefer="odometry")


def test_a_busy_tf_keeps_only_the_chain_and_a_given_base_frame_is_followed(tmp_path: Path) -> None:
    """/tf with 40 other moving frames per message (an arm, wheels): the base's chain is found and
    composed through a static base_footprint -> base_link edge."""
    out = [Out("/tf_static", TF, T0, tf_msg(T0, ("base_footprint", "base_link", 0.0, 0.0, 0.0)))]
    for k in range(200):
        ns, x, y, yaw = truth(k)
        others = [(f"link_{i}", f"link_{i + 1}", 0.1, 0.0, 0.01 * k) for i in range(40)]
        out.append(Out("/tf", TF, ns, tf_msg(ns, ("odom", "base_footprint", x, y, yaw), *others)))
    log = write_log(tmp_path / "busy.mcap", "mcap", out)
    (src,) = sources(log, base_frame="base_link")
    assert src.chain == ("odom", "base_footprint", "base_link") and src.count == 200
    tr, _ = track(log, base_frame="base_link")
    assert tr is not None and tr.child == "base_link" and len(tr) == 200
    assert tr.at([truth(77)[0]])[0] == pytest.approx(truth(77)[1:])
    assert sources(log, base_frame="link_3") == []  # its chain reaches no odom or map frame


def test_a_gap_in_odometry_is_a_break_not_an_interpolation(tmp_path: Path) -> None:
    msgs = [m for m in robot(n=200) if not (T0 + 3 * S < m.log_ns < T0 + 6 * S)]
    tr, _ = track(write_log(tmp_path / "gap.mcap", "mcap", msgs))
    assert tr is not None
    assert np.isnan(tr.at([T0 + 4 * S])).all() and np.isfinite(tr.at([T0 + 2 * S])).all()


def test_bad_maps_are_refused_in_one_line_naming_the_topic(tmp_path: Path) -> None:
    short = write_log(
        tmp_path / "short.mcap", "mcap", [Out("/map", GRID, T0, grid_msg(T0, np.zeros(50), 30, 20))]
    )
    with open_log(short) as reader, pytest.raises(LogError) as err:
        read_occupancy_grid(reader)
    assert str(err.value) == f"{short}: /map: the map holds 50 cells but says it is 30x20 (600)"
    flat = write_log(
        tmp_path / "res.mcap", "mcap", [Out("/map", GRID, T0, grid_msg(T0, np.zeros(4), 2, 2, 0.0))]
    )
    with open_log(flat) as reader, pytest.raises(LogError, match=r"/map: the map's resolution 0.0 m"):
        read_occupancy_grid(reader)
    no_map = write_log(tmp_path / "none.mcap", "mcap", robot(n=5))
    with open_log(no_map) as reader:
        assert read_occupancy_grid(reader) is None


def test_a_simulated_run_log_gives_its_true_pose(tmp_path: Path) -> None:
    args = ["simulate", "barn:3", "--kernel", "greedy", "--keep-logs", "all", "-o", str(tmp_path / "out")]
    run = run_cli(args, tmp_path, timeout=300)
    assert run.code == 0, run.stderr[-2000:]
    log = next((tmp_path / "out").glob("*.mcap"))
    with open_log(log) as reader:
        (src,) = pose_sources(reader)
        tr = read_pose_track(reader)
        goal = read_goal_track(reader, "/goal_pose")
    assert src.kind == "tf" and tr is not None and len(tr) == src.count
    assert np.abs(tr.at(goal.pose_ns) - goal.pose).max() < 1e-9  # the /tf pose, as goal.py reads it


@pytest.mark.parametrize(
    "rel", ["ros1/utm30_tilt_laser.bag", "ros1/hokuyo_scan_matcher_demo.bag", "ros1/sick_lms1xx_radar.bag"]
)
def test_real_logs_without_odometry_offer_none(rel: str) -> None:
    """The tilt laser's /tf moves a tilt axis and the SICK's a radar: neither reaches an odom or
    map frame, so neither is a pose source (the map command registers their scans)."""
    with open_log(real_log(rel)) as reader:
        assert pose_sources(reader) == []
        assert read_pose_track(reader) is None


def test_info_says_which_pose_source_a_log_offers(tmp_path: Path, samples: Path) -> None:
    log = write_log(tmp_path / "loc.mcap", "mcap", robot(localised=True))
    run = run_cli(["info", str(log)], tmp_path)
    assert run.code == 0, run.stderr[-2000:]
    lines = run.stdout.splitlines()
    assert lines[lines.index(next(x for x in lines if x.startswith("topics:"))) + 1] == (
        "poses:   map+tf map -> odom -> base_link (401 transforms, 20.0 Hz); also amcl /amcl_pose,"
        " tf odom -> base_link; map recorded on /map (1 message)"
    )
    run = run_cli(["info", str(samples / "corridor.mcap")], tmp_path)
    assert "poses:   none (the map command will register the scans)\n" in run.stdout
    run = run_cli(["info", str(samples / "amr.mcap")], tmp_path)
    assert "poses:   tf odom -> base_link (800 transforms, 80.0 Hz); no /map\n" in run.stdout


def test_a_long_tf_is_probed_in_part_and_its_count_estimated(tmp_path: Path) -> None:
    poses = [truth(k, 0.01) for k in range(4500)]  # 45 s at 100 Hz
    out = [Out("/tf", TF, ns, tf_msg(ns, ("odom", "base_link", x, y, yaw))) for ns, x, y, yaw in poses]
    log = write_log(tmp_path / "long.mcap", "mcap", out)
    (src,) = sources(log)
    assert src.estimated and src.count == 4500 and src.rate_hz == pytest.approx(100.0)
    assert src.describe() == "tf odom -> base_link (about 4,500 transforms, 100.0 Hz)"
    tr, _ = track(log)
    assert tr is not None and len(tr) == 4500  # the track itself reads all of /tf
