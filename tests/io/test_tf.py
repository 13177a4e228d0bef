"""Mounts from the log's TF: chains composed up to the base frame; a layout overrides them."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pcavoid.core import BatchResult, Settings, config_grid, parse_kernel
from pcavoid.core.records import Mount
from pcavoid.frames.spec import RunSpec, Source
from pcavoid.io.tf import Transform, compose, planar_mount, quaternion_matrix
from pcavoid.io.writers import LaserScanSerializer
from pcavoid.jobs.replay import replay
from pcavoid.sim.scenes import profile_scan

T0 = 1_700_000_000_000_000_000


def _quat(roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0) -> tuple[float, float, float, float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def _tr(parent: str, child: str, xyz: tuple[float, float, float], **rpy: float) -> Transform:
    return Transform(parent, child, quaternion_matrix(*_quat(**rpy)), np.array(xyz))


def test_chains_compose_to_known_poses() -> None:
    tfs = {
        "mast": _tr("base_link", "mast", (0.2, 0.0, 0.5), yaw=math.pi / 2),
        "laser": _tr("mast", "laser", (0.0, 0.1, 0.0), yaw=math.pi / 4),
    }
    chain = compose(tfs, "laser", "base_link")
    assert chain is not None
    rotation, translation = chain
    assert translation == pytest.approx(
        [0.1, 0.0, 0.5]
    )  # mast's y offset turned by 90 deg, plus (0.2, 0, 0.5)
    mount = planar_mount(rotation)
    assert mount.yaw == pytest.approx(3 * math.pi / 4) and not mount.flipped
    assert compose(tfs, "camera", "base_link") is None
    assert (
        compose({"a": _tr("b", "a", (0, 0, 0)), "b": _tr("a", "b", (0, 0, 0))}, "a", "base_link") is None
    )  # loop


def test_a_sensor_rolled_by_pi_in_tf_is_flipped() -> None:
    tfs = {"laser": _tr("/base_link", "/laser", (0.0, 0.0, 0.3), roll=math.pi, yaw=0.3)}
    chain = compose(tfs, "/laser", "base_link")
    assert chain is not None
    mount = planar_mount(chain[0])
    assert mount.flipped and mount.yaw == pytest.approx(
        0.3
    )  # x axis still at 0.3; its scan runs the other way


def _log_with_tf(path: Path, yaw: float) -> None:
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    t = store.types
    tf_def, _ = store.generate_msgdef("tf2_msgs/msg/TFMessage", ros_version=2)
    ser = LaserScanSerializer("cdr")
    r = np.full(36, 1.0)
    r[30] = 9.0  # open at 62.5 deg left, in the laser's frame
    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        tf_schema = w.register_schema("tf2_msgs/msg/TFMessage", "ros2msg", tf_def.encode())
        tf_chan = w.register_channel("/tf_static", "cdr", tf_schema)
        qx, qy, qz, qw = _quat(yaw=yaw)
        stamp = t["builtin_interfaces/msg/Time"](sec=0, nanosec=0)
        ts = t["geometry_msgs/msg/TransformStamped"](
            header=t["std_msgs/msg/Header"](stamp=stamp, frame_id="base_link"),
            child_frame_id="laser",
            transform=t["geometry_msgs/msg/Transform"](
                translation=t["geometry_msgs/msg/Vector3"](x=0.3, y=0.0, z=0.2),
                rotation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
            ),
        )
        msg = t["tf2_msgs/msg/TFMessage"](transforms=[ts])
        w.add_message(
            tf_chan,
            log_time=T0,
            data=bytes(store.serialize_cdr(msg, "tf2_msgs/msg/TFMessage")),
            publish_time=T0,
        )
        scan_schema = w.register_schema("sensor_msgs/msg/LaserScan", "ros2msg", ser.msgdef.encode())
        scan_chan = w.register_channel("/scan", "cdr", scan_schema)
        for k in range(3):
            s = profile_scan(r, time_ns=T0 + 1 + k)._replace(frame_id="laser")
            w.add_message(scan_chan, log_time=s.time_ns, data=ser(s), publish_time=s.time_ns)
        w.finish()  # type: ignore[no-untyped-call]


def _heading(path: Path, **source: Any) -> float:
    results: list[BatchResult] = []
    run = RunSpec(config_grid([parse_kernel("greedy")], betas=[0.0], widths_deg=[5.0]), Settings(fov_deg=360))
    replay(path, run, Source(**source), sinks=[results.append])
    return round(math.degrees(float(results[0].heading[0, 0])), 3)


def test_tf_static_in_the_log_turns_the_scan(tmp_path: Path) -> None:
    p = tmp_path / "tf.mcap"
    _log_with_tf(p, yaw=math.pi / 2)
    assert _heading(p, base_frame=None) == 62.5  # TF ignored: the laser's own frame
    assert _heading(p) == 152.5  # laser turned 90 deg left on the robot
    assert _heading(p, mounts={"laser": Mount(yaw=0.0)}) == 62.5  # the layout overrides TF
    assert _heading(p, base_frame="odom") == 62.5  # no chain to that frame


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
