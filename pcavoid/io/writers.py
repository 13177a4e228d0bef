"""Write LaserScans to real log formats with the real writers (mcap, rosbags).

Used to make the sample logs, test fixtures and benchmark logs; also handy to turn simulated or
filtered scans into logs that Foxglove, PlotJuggler or rosbags open.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Literal

import numpy as np

from pcavoid.core.records import Scan

LASERSCAN = "sensor_msgs/msg/LaserScan"


def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """The unit quaternion (x, y, z, w) of a rotation by ``yaw`` about z."""
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def transform_stamped(
    types: Any,
    time_ns: int,
    parent: str,
    child: str,
    xyz: tuple[float, float, float],
    q: tuple[float, float, float, float],
    *,
    ros1: bool = False,
) -> Any:
    """A ``geometry_msgs/TransformStamped`` of the rosbags typestore ``types`` (its ``.types``):
    ``child`` at ``xyz`` with rotation ``q`` (x, y, z, w) in ``parent``, stamped ``time_ns``
    (``seq`` 0 in a ROS 1 header). The one builder of every TF message pcavoid writes."""
    sec, nanosec = divmod(int(time_ns), 1_000_000_000)
    stamp = types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)
    header = types["std_msgs/msg/Header"](**({"seq": 0} if ros1 else {}), stamp=stamp, frame_id=parent)
    return types["geometry_msgs/msg/TransformStamped"](
        header=header,
        child_frame_id=child,
        transform=types["geometry_msgs/msg/Transform"](
            translation=types["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1], z=xyz[2]),
            rotation=types["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        ),
    )


def _stores(ros1: bool) -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)


class LaserScanSerializer:
    """Serialise :class:`Scan` records as sensor_msgs/LaserScan in CDR or ROS 1 encoding."""

    def __init__(self, encoding: Literal["cdr", "ros1"] = "cdr") -> None:
        self.encoding = encoding
        self.store = _stores(encoding == "ros1")
        types = self.store.types
        self._scan = types[LASERSCAN]
        self._header = types["std_msgs/msg/Header"]
        self._time = types["builtin_interfaces/msg/Time"]
        text, digest = self.store.generate_msgdef(LASERSCAN, ros_version=1 if encoding == "ros1" else 2)
        self.msgdef: str = text
        self.digest: str = digest
        self._seq = 0

    def __call__(self, scan: Scan, intensities: np.ndarray[Any, Any] | None = None) -> bytes:
        sec, nanosec = divmod(int(scan.stamp_ns), 1_000_000_000)
        stamp = self._time(sec=sec, nanosec=nanosec)
        if self.encoding == "ros1":
            header = self._header(seq=self._seq, stamp=stamp, frame_id=scan.frame_id)
            self._seq += 1
        else:
            header = self._header(stamp=stamp, frame_id=scan.frame_id)
        n = int(scan.ranges.shape[0])
        msg = self._scan(
            header=header,
            angle_min=scan.angle_min,
            angle_max=scan.angle_min + max(n - 1, 0) * scan.angle_increment,
            angle_increment=scan.angle_increment,
            time_increment=0.0,
            scan_time=0.1,
            range_min=scan.range_min,
            range_max=scan.range_max,
            ranges=np.asarray(scan.ranges, dtype=np.float32),
            intensities=np.zeros(0, np.float32)
            if intensities is None
            else np.asarray(intensities, np.float32),
        )
        if self.encoding == "ros1":
            return bytes(self.store.serialize_ros1(msg, LASERSCAN))
        return bytes(self.store.serialize_cdr(msg, LASERSCAN))


class MessageSerializer:
    """Serialise messages of one ROS 2 type (rosbags' Humble typestore) to CDR.

    ``types`` are the typestore's message classes (to build messages with); ``msgdef`` is the
    type's full definition, dependencies included, as an MCAP ``ros2msg`` schema holds it.
    """

    def __init__(self, msgtype: str, store: Any = None) -> None:
        self.msgtype = msgtype
        self.store = _stores(False) if store is None else store
        self.types: Any = self.store.types
        text, _digest = self.store.generate_msgdef(msgtype, ros_version=2)
        self.msgdef: str = text

    def __call__(self, msg: Any) -> bytes:
        return bytes(self.store.serialize_cdr(msg, self.msgtype))


def write_mcap(
    path: str | Path,
    scans: Iterable[Scan],
    *,
    encoding: Literal["cdr", "ros1"] = "cdr",
    compression: Literal["zstd", "lz4", "none"] = "zstd",
    chunk_size: int = 1024 * 1024,
    **writer_options: Any,
) -> int:
    """Write scans (any topics) to a plain MCAP file; returns the number of messages.

    ``writer_options`` go to :class:`mcap.writer.Writer` (e.g. ``index_types``,
    ``repeat_channels``, ``enable_crcs``: the tests write damaged and unindexed files with them).
    """
    from mcap.writer import CompressionType, Writer

    ser = LaserScanSerializer(encoding)
    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[
        compression
    ]
    count = 0
    with Path(path).open("wb") as f:
        writer = Writer(f, compression=comp, chunk_size=chunk_size, **writer_options)
        writer.start(profile="ros1" if encoding == "ros1" else "ros2", library="pcavoid")
        schema_name = "sensor_msgs/LaserScan" if encoding == "ros1" else LASERSCAN
        schema = writer.register_schema(
            name=schema_name,
            encoding="ros1msg" if encoding == "ros1" else "ros2msg",
            data=ser.msgdef.encode(),
        )
        channels: dict[str, int] = {}
        for scan in scans:
            cid = channels.get(scan.topic)
            if cid is None:
                cid = channels[scan.topic] = writer.register_channel(scan.topic, encoding, schema)
            writer.add_message(
                cid, log_time=scan.time_ns, data=ser(scan), publish_time=scan.time_ns, sequence=count
            )
            count += 1
        writer.finish()  # type: ignore[no-untyped-call]
    return count


def _write_rosbags(writer: Any, ser: LaserScanSerializer, scans: Iterable[Scan]) -> int:
    """Write scans through an open rosbags writer (ROS 1 or ROS 2), one connection per topic."""
    conns: dict[str, Any] = {}
    count = 0
    for scan in scans:
        conn = conns.get(scan.topic)
        if conn is None:
            conn = conns[scan.topic] = writer.add_connection(scan.topic, LASERSCAN, typestore=ser.store)
        writer.write(conn, scan.time_ns, ser(scan))
        count += 1
    return count


def write_ros1_bag(path: str | Path, scans: Iterable[Scan], *, compression: str | None = None) -> int:
    """Write scans to a ROS 1 bag (rosbags' writer); returns the number of messages."""
    from rosbags.rosbag1 import Writer

    writer = Writer(Path(path))
    if compression:
        writer.set_compression(getattr(Writer.CompressionFormat, compression.upper()))
    with writer:
        return _write_rosbags(writer, LaserScanSerializer("ros1"), scans)


def write_ros2_bag(
    path: str | Path, scans: Iterable[Scan], *, storage: Literal["sqlite3", "mcap"] = "sqlite3"
) -> int:
    """Write scans to a ROS 2 bag folder (rosbags' writer, with type definitions inside)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(Path(path), version=9, storage_plugin=plugin) as writer:
        return _write_rosbags(writer, LaserScanSerializer("cdr"), scans)


def write_sonar_bag(
    path: str | Path,
    readings: Iterable[tuple[int, int, float]],
    *,
    sensors: int,
    fov: float,
    max_range: float,
    radius: float = 0.25,
    base_frame: str = "base_link",
    min_range: float = 0.02,
) -> int:
    """A ROS 1 bag of a sonar ring: ``/sonar/NN`` Range topics (one per sensor) and /tf_static.

    ``readings`` are ``(time_ns, sensor, range)``; sensor ``i`` faces ``2 pi i / sensors`` at
    ``radius`` m from the base frame's origin, in frame ``sonar_NN_link``; every reading has the
    cone ``fov`` (rad) and the limits ``min_range``, ``max_range``.
    """
    import math

    from rosbags.rosbag1 import Writer
    from rosbags.typesys import get_types_from_msg

    store = _stores(True)
    if "tf2_msgs/msg/TFMessage" not in store.types:  # not in rosbags' noetic store
        store.register(
            get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage")
        )
    t = store.types
    first = True
    count = 0
    with Writer(Path(path)) as writer:
        tf_conn = writer.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=store, latching=1)
        conns = [
            writer.add_connection(f"/sonar/{i:02d}", "sensor_msgs/msg/Range", typestore=store)
            for i in range(sensors)
        ]
        for time_ns, i, value in readings:
            sec, nanosec = divmod(int(time_ns), 1_000_000_000)
            stamp = t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)
            if first:
                transforms = []
                for k in range(sensors):
                    yaw = 2 * math.pi * k / sensors
                    transforms.append(
                        transform_stamped(
                            t,
                            int(time_ns),
                            base_frame,
                            f"sonar_{k:02d}_link",
                            (radius * math.cos(yaw), radius * math.sin(yaw), 0.2),
                            yaw_quaternion(yaw),
                            ros1=True,
                        )
                    )
                msg = t["tf2_msgs/msg/TFMessage"](transforms=transforms)
                writer.write(tf_conn, time_ns, store.serialize_ros1(msg, "tf2_msgs/msg/TFMessage"))
                first = False
            header = t["std_msgs/msg/Header"](seq=count, stamp=stamp, frame_id=f"sonar_{i:02d}_link")
            reading = t["sensor_msgs/msg/Range"](
                header=header,
                radiation_type=0,
                field_of_view=fov,
                min_range=min_range,
                max_range=max_range,
                range=value,
            )
            writer.write(conns[i], time_ns, store.serialize_ros1(reading, "sensor_msgs/msg/Range"))
            count += 1
    return count


def write_amr_mcap(path: str | Path, seconds: float = 10.0) -> int:
    """The AMR of :func:`pcavoid.sim.scenes.amr_run` as a plain MCAP file: its two scanners
    (``/scan_front_left``, ``/scan_rear_right``), its sonars (``/sonar/<i>``, Range), the mounts
    on ``/tf_static`` (``base_link`` -> each sensor, offset from the centre) and its pose on
    ``/tf`` (``odom`` -> ``base_link``). Returns the number of messages."""
    from mcap.writer import CompressionType, Writer

    from pcavoid.sim.scenes import amr_run, amr_sensors

    scan_ser = LaserScanSerializer("cdr")
    store = scan_ser.store
    tf_ser = MessageSerializer("tf2_msgs/msg/TFMessage", store)
    range_ser = MessageSerializer("sensor_msgs/msg/Range", store)
    t = store.types

    def stamp(ns: int) -> Any:
        sec, nsec = divmod(ns, 1_000_000_000)
        return t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)

    def transform(ns: int, parent: str, child: str, x: float, y: float, yaw: float) -> Any:
        return transform_stamped(t, ns, parent, child, (x, y, 0.3), yaw_quaternion(yaw))

    count = 0
    with Path(path).open("wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library="pcavoid")
        schemas = {
            name: writer.register_schema(name=name, encoding="ros2msg", data=ser.msgdef.encode())
            for name, ser in ((LASERSCAN, scan_ser), (tf_ser.msgtype, tf_ser), (range_ser.msgtype, range_ser))
        }
        channels: dict[str, int] = {}

        def channel(topic: str, msgtype: str) -> int:
            if topic not in channels:
                channels[topic] = writer.register_channel(
                    topic=topic, message_encoding="cdr", schema_id=schemas[msgtype]
                )
            return channels[topic]

        sensors = amr_sensors()
        first = True
        for time_ns, (x, y, yaw), readings in amr_run(seconds):
            if first:
                static = [
                    transform(time_ns, "base_link", s.name, s.x, s.y, math.radians(s.yaw_deg))
                    for s in sensors
                ]
                msg = t["tf2_msgs/msg/TFMessage"](transforms=static)
                writer.add_message(channel("/tf_static", tf_ser.msgtype), time_ns, tf_ser(msg), time_ns)
                count += 1
                first = False
            pose = t["tf2_msgs/msg/TFMessage"](
                transforms=[transform(time_ns, "odom", "base_link", x, y, yaw)]
            )
            writer.add_message(channel("/tf", tf_ser.msgtype), time_ns, tf_ser(pose), time_ns)
            count += 1
            for r in readings:
                s = r.sensor
                if s.beams:
                    fov = math.radians(s.fov_deg)
                    scan = Scan(
                        topic="/scan_" + s.name.removeprefix("laser_"),
                        time_ns=r.time_ns,
                        stamp_ns=r.time_ns,
                        frame_id=s.name,
                        angle_min=-fov / 2,
                        angle_increment=fov / (s.beams - 1),
                        range_min=s.range_min,
                        range_max=s.range_max,
                        ranges=r.ranges,
                    )
                    data, topic, msgtype = scan_ser(scan), scan.topic, LASERSCAN
                else:
                    msg = t["sensor_msgs/msg/Range"](
                        header=t["std_msgs/msg/Header"](stamp=stamp(r.time_ns), frame_id=s.name),
                        radiation_type=0,
                        field_of_view=math.radians(s.fov_deg),
                        min_range=s.range_min,
                        max_range=s.range_max,
                        range=float(r.ranges[0]) if math.isfinite(float(r.ranges[0])) else s.range_max,
                    )
                    data, topic, msgtype = (
                        range_ser(msg),
                        "/sonar/" + s.name.removeprefix("sonar_"),
                        range_ser.msgtype,
                    )
                writer.add_message(channel(topic, msgtype), r.time_ns, data, r.time_ns)
                count += 1
        writer.finish()  # type: ignore[no-untyped-call]
    return count
