"""Convert MRPT's Malaga campus loop (a real SICK laser log with odometry) to a ROS 2 MCAP.

    python bench/convert_mrpt_rawlog.py RAWLOG [-o OUT.mcap]
    python bench/convert_mrpt_rawlog.py --git GITDIR [--commit SHA] [-o OUT.mcap]

Issue 25's "real log with odometry": ../shared's real logs have no odometry, so this one comes
from a public repository and is converted here, never copied into the repo.

Where it comes from (printed on every run):

- repository: https://github.com/mrpt-ros-pkg/mrpt_navigation (licence: BSD, the repository's
  LICENSE.txt and mrpt_rawlog/package.xml), file
  ``mrpt_rawlog/tutorial/2006-01-21-malaga_campus_loop.rawlog`` (169 KB gzip), added by Jose
  Luis Blanco in 4934d6e (2014, "Fix demo_play with a sample .rawlog"), last present at
  60ee1a7b40fb8158a7d8150ecaaa1646d0929edd (deleted later);
- the recording: MRPT's dataset of the University of Malaga's campus, 2006-01-21 (the MAPIR
  lab, Jose Luis Blanco-Claraco): one SICK scanner (361 beams over 180 degrees, 80 m) on a
  wheeled robot, and its wheel odometry as increments between scans; 225 scans, 76.4 m of
  odometry.

How to get it: ``fetch`` github:mrpt-ros-pkg/mrpt_navigation with the search tool (or
``git clone`` it), then ``--git <its git dir>`` (the commit above is the default), or extract it
yourself: ``git -C GITDIR show 60ee1a7b...:mrpt_rawlog/tutorial/2006-01-21-malaga_campus_loop.rawlog
> malaga.rawlog``. The output goes to ``/tmp/pcavoid-real/malaga_campus_loop.mcap`` by default,
where tests/jobs/test_map_real_odometry.py looks (or ``$PCAVOID_REAL_ODOM_LOG``).

The format: an MRPT rawlog is a (gzip) stream of serialised objects, each a byte ``0x80 | n``,
an ``n``-byte class name, a version byte, the data and an end byte ``0x88``. This log
alternates ``CSensoryFrame`` (v2: ``CObservation2DRangeScan`` v6 or v7) and
``CActionCollection`` (v0: ``CActionRobotMovement2D`` v6, an odometry increment ``CPose2D``
v1). Only these classes and versions are read, every length is checked against the bytes
there, and anything else is a one-line error naming the file and the byte offset. Timestamps
are MRPT's (Windows FILETIME, 100 ns since 1601).

The MCAP (ROS 2, CDR): ``/scan`` (sensor_msgs/LaserScan, frame ``laser``, readings MRPT marks
invalid as +inf, REP 117's no return), ``/tf`` (``odom -> base_link`` at each scan's stamp: the
increments chained from the first scan, at the origin) and ``/tf_static`` (``base_link ->
laser``, the scan's ``sensorPose``).
"""

from __future__ import annotations

import argparse
import gzip
import io
import math
import os
import struct
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.records import Scan
from pcavoid.errors import LogError
from pcavoid.io.writers import (
    LASERSCAN,
    LaserScanSerializer,
    MessageSerializer,
    transform_stamped,
    yaw_quaternion,
)

REPOSITORY: Final = "https://github.com/mrpt-ros-pkg/mrpt_navigation"
RAWLOG_PATH: Final = "mrpt_rawlog/tutorial/2006-01-21-malaga_campus_loop.rawlog"
COMMIT: Final = "60ee1a7b40fb8158a7d8150ecaaa1646d0929edd"
LICENCE: Final = "BSD (mrpt_navigation's LICENSE.txt, mrpt_rawlog/package.xml)"
AUTHOR: Final = "Jose Luis Blanco-Claraco, MAPIR lab, University of Malaga (MRPT datasets, 2006)"
DEFAULT_OUT: Final = Path("/tmp/pcavoid-real/malaga_campus_loop.mcap")
#: The most a rawlog may hold once decompressed (this one: 0.5 MB).
MAX_BYTES: Final = 256 * 1024 * 1024
#: Windows FILETIME of the Unix epoch (100 ns ticks since 1601-01-01).
FILETIME_EPOCH: Final = 116_444_736_000_000_000
END: Final = 0x88
#: The classes and versions read: name -> versions.
VERSIONS: Final = {
    "CSensoryFrame": (2,),
    "CObservation2DRangeScan": (6, 7),
    "CActionCollection": (0,),
    "CActionRobotMovement2D": (6,),
    "CPose3D": (1,),
    "CMatrixD": (0,),
    "CPose2D": (1,),
}


@dataclass(frozen=True)
class RangeScan:
    """One CObservation2DRangeScan: ``ranges`` (N,) metres, ``valid`` (N,), from right to left
    when ``right_to_left``, over ``aperture`` rad; ``mount`` the 4x4 sensor pose on the robot."""

    time_ns: int
    ranges: NDArray[np.float32]
    valid: NDArray[np.bool_]
    aperture: float
    right_to_left: bool
    max_range: float
    mount: NDArray[np.float64]


@dataclass(frozen=True)
class Motion:
    """One CActionRobotMovement2D's odometry increment (dx, dy in m, dyaw in rad) in the robot's
    frame before it moved."""

    time_ns: int
    delta: tuple[float, float, float]


class _Stream:
    """A cursor over the rawlog's bytes; every read checks the bytes are there."""

    def __init__(self, data: bytes, name: str) -> None:
        self.data, self.name, self.pos = data, name, 0

    def fail(self, what: str, at: int | None = None) -> LogError:
        return LogError(f"{self.name}: {what} at byte {self.pos if at is None else at}")

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > len(self.data):
            raise self.fail(f"truncated: {n} bytes needed, {len(self.data) - self.pos} left")
        out = self.data[self.pos : self.pos + n]
        self.pos += n
        return out

    def unpack(self, fmt: str) -> tuple[Any, ...]:
        return struct.unpack("<" + fmt, self.take(struct.calcsize("<" + fmt)))

    def header(self, expect: tuple[str, ...] | None = None) -> tuple[str, int]:
        """An object's class name and version, checked against :data:`VERSIONS` (and ``expect``)."""
        at = self.pos
        (lead,) = self.unpack("B")
        if not lead & 0x80:
            raise self.fail("not an MRPT object in the current format (old-style class header)", at)
        raw = self.take(lead & 0x7F)
        name = raw.decode("ascii", "replace")
        (version,) = self.unpack("B")
        if name not in VERSIONS or (expect is not None and name not in expect):
            want = ", ".join(expect or tuple(VERSIONS))
            raise self.fail(f"unsupported MRPT class {name!r} (this converter reads {want})", at)
        if version not in VERSIONS[name]:
            raise self.fail(f"unsupported {name} version {version} (reads {VERSIONS[name]})", at)
        return name, version

    def end(self, name: str) -> None:
        (flag,) = self.unpack("B")
        if flag != END:
            raise self.fail(
                f"{name} does not end with 0x88 (got 0x{flag:02x}): a layout this converter does not read",
                self.pos - 1,
            )

    def time(self) -> int:
        (ticks,) = self.unpack("Q")
        if ticks < FILETIME_EPOCH:
            raise self.fail(f"timestamp {ticks} is before 1970 (not a Windows FILETIME)", self.pos - 8)
        return int(ticks - FILETIME_EPOCH) * 100


def _pose3d(s: _Stream) -> NDArray[np.float64]:
    s.header(("CPose3D",))
    s.header(("CMatrixD",))
    rows, cols = s.unpack("II")
    if (rows, cols) != (4, 4):
        raise s.fail(f"a CPose3D's matrix is {rows} x {cols}, not 4 x 4")
    m = np.frombuffer(s.take(128), "<f8").reshape(4, 4).astype(np.float64)
    s.end("CMatrixD")
    s.end("CPose3D")
    if not np.isfinite(m).all() or not np.allclose(m[3], [0, 0, 0, 1]):
        raise s.fail("a sensor pose is not a rigid transform")
    return m


def _scan(s: _Stream, version: int) -> RangeScan:
    aperture, right_to_left, max_range = s.unpack("f?f")
    mount = _pose3d(s)
    (n,) = s.unpack("I")
    if n < 2 or 4 * n + n > len(s.data) - s.pos:
        raise s.fail(f"a scan declares {n} readings; {len(s.data) - s.pos} bytes left")
    ranges = np.frombuffer(s.take(4 * n), "<f4").copy()
    valid = np.frombuffer(s.take(n), np.uint8) != 0
    s.unpack("f")  # stdError
    stamp = s.time()
    s.unpack("f")  # beamAperture
    (label,) = s.unpack("I")
    s.take(label)
    s.unpack("d")  # deltaPitch (a double in the MRPT that wrote v6)
    if version >= 7:
        (intensity,) = s.unpack("?")
        if intensity:
            s.take(4 * n)
    s.end("CObservation2DRangeScan")
    if not (
        math.isfinite(aperture) and 0 < aperture <= 2 * math.pi and math.isfinite(max_range) and max_range > 0
    ):
        raise s.fail(f"a scan's aperture {aperture} or max range {max_range} is not usable")
    return RangeScan(stamp, ranges, valid, float(aperture), bool(right_to_left), float(max_range), mount)


def _motion(s: _Stream) -> Motion:
    (method,) = s.unpack("i")
    if method != 0:
        raise s.fail(f"a CActionRobotMovement2D estimated by method {method}, not odometry (0)")
    s.header(("CPose2D",))
    dx, dy, dyaw = s.unpack("ddd")
    s.end("CPose2D")
    s.unpack("i6fI4f2f")  # the motion model's configuration (v5+)
    s.unpack("?ff?ii")  # velocities and encoders
    stamp = s.time()
    s.end("CActionRobotMovement2D")
    if not all(math.isfinite(v) for v in (dx, dy, dyaw)):
        raise s.fail("an odometry increment is not finite")
    return Motion(stamp, (dx, dy, dyaw))


def read_rawlog(data: bytes, name: str) -> Iterator[RangeScan | Motion]:
    """The scans and odometry increments of a rawlog's bytes (gzip or plain), in file order.

    Raises:
        LogError: a class, version or layout this converter does not read, or truncated data.
    """
    if data[:2] == b"\x1f\x8b":
        try:
            with gzip.GzipFile(fileobj=io.BytesIO(data)) as f:
                data = f.read(MAX_BYTES + 1)
        except (OSError, EOFError) as err:
            raise LogError(f"{name}: not a readable gzip stream ({err})") from None
    if len(data) > MAX_BYTES:
        raise LogError(f"{name}: more than {MAX_BYTES >> 20} MiB decompressed")
    s = _Stream(data, name)
    if not data:
        raise LogError(f"{name}: empty file")
    while s.pos < len(data):
        kind, _ = s.header(("CSensoryFrame", "CActionCollection"))
        (count,) = s.unpack("I")
        if count > len(data) - s.pos:
            raise s.fail(f"a {kind} declares {count} entries")
        for _ in range(count):
            if kind == "CSensoryFrame":
                _, version = s.header(("CObservation2DRangeScan",))
                yield _scan(s, version)
            else:
                s.header(("CActionRobotMovement2D",))
                yield _motion(s)
        s.end(kind)


def compose(
    pose: tuple[float, float, float], delta: tuple[float, float, float]
) -> tuple[float, float, float]:
    """``pose ⊕ delta`` in SE(2): the increment is in the frame of ``pose``."""
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy, dyaw = delta
    return x + c * dx - s * dy, y + s * dx + c * dy, math.atan2(math.sin(yaw + dyaw), math.cos(yaw + dyaw))


def quaternion(r: NDArray[np.float64]) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (Shepperd's method, the largest diagonal first)."""
    t = float(np.trace(r))
    if t > 0:
        s = 2.0 * math.sqrt(1.0 + t)
        return (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4
    i = int(np.argmax(np.diag(r)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2.0 * math.sqrt(max(1.0 + r[i, i] - r[j, j] - r[k, k], 1e-12))
    q = [0.0, 0.0, 0.0]
    q[i] = s / 4
    q[j] = (r[j, i] + r[i, j]) / s
    q[k] = (r[k, i] + r[i, k]) / s
    return q[0], q[1], q[2], (r[k, j] - r[j, k]) / s


@dataclass(frozen=True)
class Converted:
    """What :func:`convert` wrote: scans, the odometry's path (m) and last pose, the mount."""

    scans: int
    motions: int
    path_m: float
    end_pose: tuple[float, float, float]
    mount: NDArray[np.float64]


class _Writer:
    """The ROS 2 MCAP: /scan, /tf and /tf_static through pcavoid's serialisers."""

    def __init__(self, f: Any) -> None:
        from mcap.writer import CompressionType, Writer

        self.scan_ser = LaserScanSerializer("cdr")
        self.tf_ser = MessageSerializer("tf2_msgs/msg/TFMessage", self.scan_ser.store)
        self.t = self.scan_ser.store.types
        self.writer = Writer(f, compression=CompressionType.ZSTD)
        self.writer.start(profile="ros2", library="pcavoid bench/convert_mrpt_rawlog.py")
        schema = {
            name: self.writer.register_schema(name=name, encoding="ros2msg", data=ser.msgdef.encode())
            for name, ser in ((LASERSCAN, self.scan_ser), (self.tf_ser.msgtype, self.tf_ser))
        }
        self.channels = {
            topic: self.writer.register_channel(topic=topic, message_encoding="cdr", schema_id=schema[kind])
            for topic, kind in (
                ("/scan", LASERSCAN),
                ("/tf", self.tf_ser.msgtype),
                ("/tf_static", self.tf_ser.msgtype),
            )
        }
        self.count = 0

    def _add(self, topic: str, ns: int, data: bytes) -> None:
        self.writer.add_message(
            self.channels[topic], log_time=ns, data=data, publish_time=ns, sequence=self.count
        )
        self.count += 1

    def static(self, ns: int, mount: NDArray[np.float64]) -> None:
        xyz = (float(mount[0, 3]), float(mount[1, 3]), float(mount[2, 3]))
        msg = self.t["tf2_msgs/msg/TFMessage"](
            transforms=[transform_stamped(self.t, ns, "base_link", "laser", xyz, quaternion(mount[:3, :3]))]
        )
        self._add("/tf_static", ns, self.tf_ser(msg))

    def pose(self, ns: int, pose: tuple[float, float, float]) -> None:
        x, y, yaw = pose
        msg = self.t["tf2_msgs/msg/TFMessage"](
            transforms=[transform_stamped(self.t, ns, "odom", "base_link", (x, y, 0.0), yaw_quaternion(yaw))]
        )
        self._add("/tf", ns, self.tf_ser(msg))

    def scan(self, obs: RangeScan) -> None:
        n = len(obs.ranges)
        ranges = np.where(obs.valid, obs.ranges, np.float32(np.inf)).astype(np.float32)
        if not obs.right_to_left:  # MRPT's left to right: beam 0 at +aperture/2
            ranges = ranges[::-1].copy()
        scan = Scan(
            topic="/scan",
            time_ns=obs.time_ns,
            stamp_ns=obs.time_ns,
            frame_id="laser",
            angle_min=-obs.aperture / 2,
            angle_increment=obs.aperture / (n - 1),
            range_min=0.0,
            range_max=obs.max_range,
            ranges=ranges,
        )
        self._add("/scan", obs.time_ns, self.scan_ser(scan))

    def finish(self) -> None:
        self.writer.finish()  # type: ignore[no-untyped-call]


def convert(data: bytes, name: str, out: Path) -> Converted:
    """Write the rawlog's bytes as a ROS 2 MCAP at ``out`` (under a temporary name, renamed when
    complete; nothing is left behind on an error).

    Raises:
        LogError: unreadable input (see :func:`read_rawlog`), no scans, a second sensor pose,
            or time going backwards.
    """
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    pose, path, scans, motions = (0.0, 0.0, 0.0), 0.0, 0, 0
    mount: NDArray[np.float64] | None = None
    last = -1
    try:
        with tmp.open("wb") as f:
            w = _Writer(f)
            for item in read_rawlog(data, name):
                if item.time_ns < last:
                    raise LogError(f"{name}: time goes backwards at entry {scans + motions}")
                last = item.time_ns
                if isinstance(item, Motion):
                    pose = compose(pose, item.delta)
                    path += math.hypot(item.delta[0], item.delta[1])
                    motions += 1
                    continue
                if mount is None:
                    mount = item.mount
                    w.static(item.time_ns, mount)
                elif not np.allclose(mount, item.mount):
                    raise LogError(f"{name}: scan {scans} has another sensor pose (one mount is converted)")
                w.pose(item.time_ns, pose)
                w.scan(item)
                scans += 1
            if mount is None:
                raise LogError(f"{name}: no CObservation2DRangeScan in the file")
            w.finish()
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return Converted(scans, motions, path, pose, mount)


def read_input(args: argparse.Namespace) -> tuple[bytes, str]:
    """The rawlog's bytes and a name for messages: a file, or ``git show`` of the fetched repo."""
    if args.git is not None:
        spec = f"{args.commit}:{RAWLOG_PATH}"
        proc = subprocess.run(["git", "-C", str(args.git), "show", spec], capture_output=True, check=False)
        if proc.returncode != 0:
            msg = proc.stderr.decode(errors="replace").strip().splitlines()
            raise LogError(f"{args.git}: git show {spec} failed: {msg[-1] if msg else proc.returncode}")
        return proc.stdout, f"{args.git}@{args.commit[:7]}:{RAWLOG_PATH}"
    path = Path(args.rawlog)
    try:
        size = path.stat().st_size
        if size > MAX_BYTES:
            raise LogError(f"{path}: {size} bytes, more than {MAX_BYTES >> 20} MiB")
        return path.read_bytes(), str(path)
    except OSError as err:
        raise LogError(f"{path}: cannot read ({err.strerror or err})") from None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("rawlog", nargs="?", help="the .rawlog file (gzip or plain)")
    src.add_argument("--git", type=Path, help="the git dir of mrpt-ros-pkg/mrpt_navigation")
    parser.add_argument("--commit", default=COMMIT, help=f"with --git (default {COMMIT[:7]})")
    parser.add_argument("-o", "--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    print(f"source:  {REPOSITORY} {RAWLOG_PATH} @ {COMMIT}")
    print(f"licence: {LICENCE}")
    print(f"author:  {AUTHOR}")
    try:
        data, name = read_input(args)
        done = convert(data, name, args.out)
    except LogError as err:
        print(f"Error: {err}", file=sys.stderr)
        return 1
    x, y, yaw = done.end_pose
    print(f"wrote:   {args.out}: {done.scans} scans, {done.motions} odometry increments")
    print(f"odometry: {done.path_m:.1f} m, ends at ({x:.2f}, {y:.2f}, {math.degrees(yaw):.1f} deg)")
    print("mount:   base_link -> laser at ({:.2f}, {:.2f}, {:.2f}) m".format(*done.mount[:3, 3]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
