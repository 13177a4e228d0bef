"""TF over time: logs written with known motions, read back and looked up between samples."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pytest

from pcavoid.errors import TopicError
from pcavoid.io.sources import open_log
from pcavoid.io.tf import tf_mounts
from pcavoid.io.tf_time import TfBuffer, read_tf_buffer
from pcavoid.io.writers import MessageSerializer

T0 = 1_700_000_000_000_000_000
S = 1_000_000_000
TF = "tf2_msgs/msg/TFMessage"
DT = 0.05  # 20 Hz


class Tf(NamedTuple):
    parent: str
    child: str
    stamp_ns: int
    xyz: tuple[float, float, float]
    q: tuple[float, float, float, float]  # x y z w


class Msg(NamedTuple):
    topic: str
    log_ns: int
    transforms: Sequence[Tf]


def quat(roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0) -> tuple[float, float, float, float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def _stamped(t: Any, tr: Tf, ros1: bool) -> Any:
    sec, nanosec = divmod(tr.stamp_ns, S)
    stamp = t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)
    header = t["std_msgs/msg/Header"](**({"seq": 0} if ros1 else {}), stamp=stamp, frame_id=tr.parent)
    return t["geometry_msgs/msg/TransformStamped"](
        header=header,
        child_frame_id=tr.child,
        transform=t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](x=tr.xyz[0], y=tr.xyz[1], z=tr.xyz[2]),
            rotation=t["geometry_msgs/msg/Quaternion"](x=tr.q[0], y=tr.q[1], z=tr.q[2], w=tr.q[3]),
        ),
    )


def write_tf_mcap(path: Path, messages: Sequence[Msg]) -> Path:
    """An MCAP log (ROS 2, CDR) of TF messages, written with the project's MessageSerializer."""
    from mcap.writer import Writer

    ser = MessageSerializer(TF)
    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        schema = w.register_schema(TF, "ros2msg", ser.msgdef.encode())
        channels: dict[str, int] = {}
        for i, m in enumerate(sorted(messages, key=lambda m: m.log_ns)):
            if m.topic not in channels:
                channels[m.topic] = w.register_channel(m.topic, "cdr", schema)
            msg = ser.types[TF](transforms=[_stamped(ser.types, tr, False) for tr in m.transforms])
            w.add_message(
                channels[m.topic], log_time=m.log_ns, data=ser(msg), publish_time=m.log_ns, sequence=i
            )
        w.finish()  # type: ignore[no-untyped-call]
    return path


def write_tf_ros1(path: Path, messages: Sequence[Msg]) -> Path:
    """A ROS 1 bag of TF messages (rosbags' writer, as pcavoid.io.writers.write_sonar_bag)."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    if TF not in store.types:
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF))
    with Writer(path) as writer:
        conns: dict[str, Any] = {}
        for m in sorted(messages, key=lambda m: m.log_ns):
            if m.topic not in conns:
                conns[m.topic] = writer.add_connection(m.topic, TF, typestore=store)
            msg = store.types[TF](transforms=[_stamped(store.types, tr, True) for tr in m.transforms])
            writer.write(conns[m.topic], m.log_ns, store.serialize_ros1(msg, TF))
    return path


def pan(t: float) -> float:
    return 0.5 * math.sin(t)


MOUNT = Tf("base_link", "laser_mount", T0, (0.2, 0.0, 0.3), quat(yaw=math.pi / 2))


def panning_log(
    path: Path, *, seconds: float = 4.0, stop: float | None = None, lag_ns: int = 3_000_000
) -> Path:
    """/tf_static base_link -> laser_mount (turned 90 deg left); /tf laser_mount -> laser at 20 Hz,
    panning as yaw = 0.5 sin(t) and sliding out as x = 0.05 + 0.01 t. Each message is logged
    ``lag_ns`` after its header stamp; every other quaternion is written as -q (the same rotation)."""
    msgs = [Msg("/tf_static", T0, [MOUNT])]
    n = round(seconds / DT)
    for k in range(n + 1):
        t = k * DT
        if stop is not None and t > stop + 1e-9:
            break
        q = quat(yaw=pan(t))
        if k % 2:
            q = (-q[0], -q[1], -q[2], -q[3])
        stamp = T0 + round(t * S)
        msgs.append(
            Msg("/tf", stamp + lag_ns, [Tf("laser_mount", "laser", stamp, (0.05 + 0.01 * t, 0, 0), q)])
        )
    return write_tf_mcap(path, msgs)


def read(path: Path, **kw: Any) -> tuple[TfBuffer, Any]:
    with open_log(path) as reader:
        return read_tf_buffer(reader, **kw), reader.problems


def no_transform_notes(problems: Any) -> dict[str, int]:
    return {k: n for k, n in problems.notes.items() if "no transform" in k}


def test_a_panning_mount_is_interpolated_between_samples_within_the_slerp_bound(tmp_path: Path) -> None:
    buf, problems = read(panning_log(tmp_path / "pan.mcap"))
    assert set(buf.static) == {"laser_mount"} and set(buf.dynamic) == {"laser"}
    series = buf.dynamic["laser"]
    assert series.stamps_ns.shape == (81,) and series.stamps_ns[0] == T0  # header stamps, not log times
    # mid-way between every pair of samples: where linear interpolation errs most
    t = np.arange(80) * DT + DT / 2
    pose = buf.planar("base_link", "laser", T0 + np.round(t * S).astype(np.int64))
    assert pose.valid.all() and not pose.flipped.any()
    err = np.abs(pose.yaw - (math.pi / 2 + 0.5 * np.sin(t)))
    # slerp between two turns about z is linear in yaw: the error is that of linear interpolation
    # of 0.5 sin(t) over 50 ms, at most |f''| dt^2 / 8
    bound = 0.5 * DT**2 / 8
    assert err.max() <= bound + 1e-12
    assert err.max() > 0.95 * bound  # and the bound is tight (near the peaks of the swing)
    # the laser slides out along the mount's x axis, which points along base_link's y
    assert pose.x == pytest.approx(np.full(80, 0.2), abs=1e-12)
    assert pose.y == pytest.approx(0.05 + 0.01 * t, abs=1e-12)
    # at arbitrary times the same bound holds, and the 3D pose agrees with the planar one
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(0.0, 4.0, 500))
    times = T0 + np.round(t * S).astype(np.int64)
    pose = buf.planar("base_link", "laser", times)
    assert np.abs(pose.yaw - (math.pi / 2 + 0.5 * np.sin(t))).max() <= bound + 1e-9
    full = buf.lookup("base_link", "laser", times.reshape(20, 25))
    assert full.rotation.shape == (20, 25, 3, 3) and full.translation.shape == (20, 25, 3)
    assert full.valid.shape == (20, 25) and full.valid.all()
    assert full.translation[..., 2] == pytest.approx(np.full((20, 25), 0.3))
    assert np.arctan2(full.rotation[..., 1, 0], full.rotation[..., 0, 0]).ravel() == pytest.approx(pose.yaw)
    assert not problems.notes and not problems.counts


def test_the_lookup_takes_the_header_stamp_not_the_log_time(tmp_path: Path) -> None:
    lag = 20_000_000  # logged 20 ms after the stamp: a yaw 10 mrad off at t = 0 if the log time were used
    buf, _ = read(panning_log(tmp_path / "pan.mcap", lag_ns=lag))
    assert buf.dynamic["laser"].stamps_ns[1] == T0 + round(DT * S)
    pose = buf.planar("laser_mount", "laser", T0 + round(0.3 * S))
    assert pose.yaw.shape == () and float(pose.yaw) == pytest.approx(pan(0.3), abs=0.5 * DT**2 / 8)


def test_a_zero_stamp_falls_back_to_the_log_time(tmp_path: Path) -> None:
    msgs = [
        Msg("/tf", T0 + k * S, [Tf("base_link", "laser", 0, (float(k), 0, 0), (0, 0, 0, 1))])
        for k in range(3)
    ]
    buf, _ = read(write_tf_mcap(tmp_path / "zero.mcap", msgs))
    assert buf.dynamic["laser"].stamps_ns.tolist() == [T0, T0 + S, T0 + 2 * S]
    pose = buf.lookup("base_link", "laser", T0 + 3 * S // 2)
    assert pose.translation == pytest.approx([1.5, 0, 0])


def test_a_lookup_down_the_tree_is_the_inverse(tmp_path: Path) -> None:
    buf, _ = read(panning_log(tmp_path / "pan.mcap"))
    times = T0 + np.arange(0, 4 * S, S // 7)
    up = buf.lookup("base_link", "laser", times)
    down = buf.lookup("laser", "base_link", times)
    assert (up.rotation @ down.rotation) == pytest.approx(np.broadcast_to(np.eye(3), up.rotation.shape))
    # the base origin seen from the laser, mapped back, is the origin again
    back = np.einsum("nij,nj->ni", up.rotation, down.translation) + up.translation
    assert back == pytest.approx(np.zeros_like(back), abs=1e-12)
    same = buf.lookup("laser", "laser", times)
    assert same.valid.all() and same.translation == pytest.approx(np.zeros((len(times), 3)))


def test_a_namespaced_tree_is_read_with_its_topic(tmp_path: Path) -> None:
    # a ROS 1 bag (tf1 frame ids, with a slash) with the robot's tree under /robot and a decoy on /tf
    msgs = [
        Msg("/robot/tf_static", T0, [Tf("/base_link", "/laser", T0, (0.3, 0.1, 0.2), quat(yaw=0.4))]),
        Msg("/tf", T0, [Tf("/base_link", "/decoy", T0, (1.0, 0, 0), quat())]),
    ]
    msgs += [
        Msg(
            "/robot/tf",
            T0 + k * S,
            [Tf("/odom", "/base_link", T0 + k * S, (0.5 * k, 0, 0), quat(yaw=0.1 * k))],
        )
        for k in range(5)
    ]
    path = write_tf_ros1(tmp_path / "robot.bag", msgs)

    default, problems = read(path)
    assert not default.static and set(default.dynamic) == {"decoy"}  # only /tf: its decoy
    assert default.parent("/decoy") == "base_link" and default.frames == {"base_link", "decoy"}
    assert not default.lookup("base_link", "laser", T0).valid

    buf, problems = read(path, tf_topics=["/robot/tf"])  # brings /robot/tf_static
    assert set(buf.static) == {"laser"} and set(buf.dynamic) == {"base_link"} and "decoy" not in buf.frames
    assert buf.chain("/laser") == ["laser", "base_link", "odom"]
    pose = buf.planar("/base_link", "laser", T0 + 2 * S)
    assert (float(pose.x), float(pose.y), float(pose.yaw)) == pytest.approx((0.3, 0.1, 0.4))
    in_odom = buf.planar("odom", "laser", T0 + 5 * S // 2)  # half way between k = 2 and k = 3
    assert float(in_odom.yaw) == pytest.approx(0.25 + 0.4)
    c, s = math.cos(0.25), math.sin(0.25)
    assert (float(in_odom.x), float(in_odom.y)) == pytest.approx(
        (1.25 + 0.3 * c - 0.1 * s, 0.3 * s + 0.1 * c)
    )
    assert not no_transform_notes(problems)

    with open_log(path) as reader, pytest.raises(TopicError, match=r"robot\.bag: no TF topic '/nope'"):
        read_tf_buffer(reader, tf_topics=["/nope"])


def test_the_default_topics_are_replaced_by_the_given_ones(tmp_path: Path) -> None:
    msgs = [
        Msg("/tf_static", T0, [Tf("base_link", "decoy", T0, (1.0, 0, 0), quat())]),
        Msg("/robot/tf", T0, [Tf("base_link", "laser", T0, (0.1, 0, 0), quat())]),
    ]
    path = write_tf_mcap(tmp_path / "both.mcap", msgs)
    default, _ = read(path)
    assert set(default.static) == {"decoy"} and not default.dynamic
    given, _ = read(path, tf_topics=["robot/tf"])  # the topic without its slash is the same topic
    assert not given.static and set(given.dynamic) == {"laser"}


def test_a_chain_that_breaks_mid_log_is_a_counted_note(tmp_path: Path) -> None:
    buf, problems = read(panning_log(tmp_path / "stop.mcap", stop=2.0))
    assert buf.dynamic["laser"].stamps_ns[-1] == T0 + 2 * S
    t = np.arange(51) / 10  # 0 .. 5 s
    times = T0 + np.round(t * S).astype(np.int64)
    pose = buf.planar("base_link", "laser", times)
    held = t <= 2.5 + 1e-9  # the last sample is held for the tolerance, 0.5 s
    assert pose.valid.tolist() == held.tolist()
    assert float(pose.yaw[22]) == pytest.approx(math.pi / 2 + pan(2.0))  # 2.2 s: the sample of 2 s
    assert np.isnan(pose.x[~held]).all() and not pose.flipped[~held].any()
    assert no_transform_notes(problems) == {"readings of laser with no transform to base_link": 25}
    assert not problems.counts  # a note: nothing lost
    # a tighter tolerance drops more; the same note counts them on
    strict = buf.lookup("base_link", "laser", times, tolerance_ns=100_000_000)
    assert int(strict.valid.sum()) == 22  # 0 .. 2.1 s
    assert np.isnan(strict.rotation[~strict.valid]).all()
    assert no_transform_notes(problems) == {"readings of laser with no transform to base_link": 25 + 29}
    # no path at all (a frame the log does not have): every time, no exception
    assert not buf.lookup("base_link", "camera", times).valid.any()
    assert no_transform_notes(problems)["readings of camera with no transform to base_link"] == 51


def test_a_gap_longer_than_twice_the_tolerance_is_a_break(tmp_path: Path) -> None:
    msgs = [
        Msg("/tf", T0 + k * S, [Tf("base_link", "laser", T0 + k * S, (float(k), 0, 0), quat())])
        for k in (0, 1, 4)
    ]
    buf, problems = read(write_tf_mcap(tmp_path / "gap.mcap", msgs))
    t = np.array([0.5, 1.4, 1.6, 2.5, 3.4, 3.6])
    pose = buf.lookup("base_link", "laser", T0 + np.round(t * S).astype(np.int64))
    assert pose.valid.tolist() == [True, True, False, False, False, True]
    assert pose.translation[[0, 1, 5], 0] == pytest.approx([0.5, 1.0, 4.0])  # interpolated, held, held
    assert no_transform_notes(problems) == {"readings of laser with no transform to base_link": 3}


def test_a_mount_rolled_by_pi_reads_flipped_and_one_facing_down_has_no_pose(tmp_path: Path) -> None:
    msgs = [
        Msg(
            "/tf_static",
            T0,
            [
                Tf("base_link", "upside_down", T0, (0.0, 0.0, 0.3), quat(roll=math.pi, yaw=0.3)),
                Tf("base_link", "down", T0, (0.0, 0.0, 0.3), quat(pitch=math.pi / 2)),
            ],
        ),
        Msg("/tf", T0, [Tf("base_link", "tilting", T0, (0, 0, 0), quat())]),
        Msg("/tf", T0 + S, [Tf("base_link", "tilting", T0 + S, (0, 0, 0), quat(roll=math.pi))]),
    ]
    buf, problems = read(write_tf_mcap(tmp_path / "tilt.mcap", msgs))
    pose = buf.planar("base_link", "upside_down", [T0, T0 + 10 * S])  # static: at any time
    assert pose.flipped.tolist() == [True, True] and pose.yaw == pytest.approx([0.3, 0.3])
    down = buf.planar("base_link", "down", T0)
    assert not down.valid and not down.flipped
    assert problems.notes["readings of down not facing sideways in base_link (no mount)"] == 1
    # rolling from upright to upside down: the scan mirrors once z passes the horizontal
    tilt = buf.planar("base_link", "tilting", T0 + np.array([0, 4, 6, 10]) * (S // 10))
    assert tilt.flipped.tolist() == [False, False, True, True] and tilt.yaw == pytest.approx(np.zeros(4))


def test_interpolation_takes_the_shortest_path_across_a_quaternion_sign_flip(tmp_path: Path) -> None:
    def flip(q: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
        return (-q[0], -q[1], -q[2], -q[3])

    msgs = [
        Msg("/tf", T0, [Tf("base_link", "a", T0, (0, 0, 0), quat(yaw=0.1))]),
        Msg("/tf", T0 + S, [Tf("base_link", "a", T0 + S, (0, 0, 0), flip(quat(yaw=0.3)))]),  # -q
        # across yaw = pi: 3.1 and -3.1 are 0.083 rad apart the short way round (their dot is < 0)
        Msg("/tf", T0, [Tf("base_link", "b", T0, (0, 0, 0), quat(yaw=3.1))]),
        Msg("/tf", T0 + S, [Tf("base_link", "b", T0 + S, (0, 0, 0), quat(yaw=-3.1))]),
    ]
    buf, _ = read(write_tf_mcap(tmp_path / "flip.mcap", msgs))
    quarter = T0 + np.array([0, 1, 2, 3, 4]) * (S // 4)
    a = buf.planar("base_link", "a", quarter)
    assert a.yaw == pytest.approx([0.1, 0.15, 0.2, 0.25, 0.3])
    b = buf.planar("base_link", "b", quarter)
    short = 2 * math.pi - 6.2  # the way round through pi
    expected = np.array([3.1 + k * short / 4 for k in range(5)])
    assert np.angle(np.exp(1j * (b.yaw - expected))) == pytest.approx(np.zeros(5), abs=1e-12)
    rot = buf.lookup("base_link", "b", quarter).rotation
    assert np.linalg.det(rot) == pytest.approx(np.ones(5))  # proper rotations, not a collapsed average


def test_dynamic_transforms_beyond_the_bound_are_a_counted_note(tmp_path: Path) -> None:
    path = panning_log(tmp_path / "pan.mcap")  # 81 /tf messages
    buf, problems = read(path, max_messages=10)
    assert buf.dynamic["laser"].stamps_ns.shape == (10,)
    assert problems.notes == {"TF messages past the first 10 dynamic transforms (ignored)": 71}
    assert buf.planar("base_link", "laser", T0 + 4 * S // 10).valid  # 0.45 s + 0.5 s tolerance
    assert not buf.planar("base_link", "laser", T0 + 2 * S).valid


def test_the_first_transform_mounts_are_unchanged(tmp_path: Path) -> None:
    # tf_mounts still takes each frame's first /tf transform as its mount (today's commands)
    with open_log(panning_log(tmp_path / "pan.mcap", seconds=1.0)) as reader:
        mounts = tf_mounts(reader, "base_link")
    assert mounts["laser"].yaw == pytest.approx(math.pi / 2) and not mounts["laser"].flipped


def test_a_second_parent_and_dynamic_transforms_of_a_static_frame_are_noted_and_ignored(
    tmp_path: Path,
) -> None:
    msgs = [
        Msg("/tf_static", T0, [Tf("base_link", "laser", T0, (0.1, 0, 0), quat())]),
        Msg("/tf", T0, [Tf("base_link", "laser", T0, (9.0, 0, 0), quat())]),
        Msg("/tf", T0, [Tf("odom", "base_link", T0, (0, 0, 0), quat())]),
        Msg("/tf", T0 + 1, [Tf("map", "base_link", T0 + 1, (5.0, 0, 0), quat())]),
    ]
    buf, problems = read(write_tf_mcap(tmp_path / "odd.mcap", msgs))
    assert buf.parent("base_link") == "odom" and buf.dynamic["base_link"].stamps_ns.tolist() == [T0]
    assert buf.lookup("base_link", "laser", T0).translation == pytest.approx([0.1, 0, 0])
    assert problems.notes == {
        "dynamic transforms of the static frame laser (ignored)": 1,
        "transforms giving base_link a second parent (ignored; its parent: odom)": 1,
    }
