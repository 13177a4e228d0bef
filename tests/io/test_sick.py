"""The SICK LMS1xx bag: its `/cloud` is its `/sick_lms_1xx/scan`, beam for beam (docs/decisions.md).

The two topics are one sweep written twice by sick_scan_xd: message k of each has the same stamp,
seq and frame, and cloud point k is beam k (same range, bearing within 1e-5 rad, same intensity).
The decisions differed from frame 55 on because the cloud's bearing bins moved the beams that lie
on sector boundaries (every 5 deg) one sector clockwise: the driver writes them a few 1e-6 rad
below the boundary. pcavoid.io.cloud now bins them with the LaserScan's boundary tolerance.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np
from click.testing import CliRunner
from pcavoid_cli.main import main

from pcavoid.core.sectors import BOUNDARY_TOLERANCE
from pcavoid.io.cloud import BINS, cloud_to_fields
from tests.conftest import real_log

BAG = "ros1/sick_lms1xx_radar.bag"
SCAN, CLOUD = "/sick_lms_1xx/scan", "/cloud"
BEAMS = 541


def _messages(bag: Path) -> tuple[list[Any], list[Any], list[Any]]:
    """The scans, clouds and /tf messages of the bag, in log order."""
    from rosbags.highlevel import AnyReader

    out: dict[str, list[Any]] = {SCAN: [], CLOUD: [], "/tf": []}
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic in out]
        for conn, _, raw in reader.messages(connections=conns):
            out[conn.topic].append(reader.deserialize(raw, conn.msgtype))
    return out[SCAN], out[CLOUD], out["/tf"]


def _xyzi(cloud: Any) -> np.ndarray:
    return np.frombuffer(bytes(cloud.data), dtype="<f4").reshape(-1, 4).astype(np.float64)


def _replay(bag: Path, tmp_path: Path, name: str, args: list[str]) -> list[dict[str, str]]:
    out = tmp_path / f"{name}.csv"
    common = ["--fov", "270", "--horizon", "25"]
    result = CliRunner().invoke(main, ["replay", str(bag), *common, *args, "-o", str(out)])
    assert result.exit_code == 0, result.stderr
    return list(csv.DictReader(out.open()))


def test_cloud_k_is_scan_k_beam_for_beam() -> None:
    scans, clouds, tfs = _messages(real_log(BAG))
    assert len(scans) == len(clouds) == 89
    for scan, cloud in zip(scans, clouds, strict=True):
        assert (cloud.header.stamp.sec, cloud.header.stamp.nanosec) == (
            scan.header.stamp.sec,
            scan.header.stamp.nanosec,
        )
        assert cloud.header.seq == scan.header.seq
        assert cloud.header.frame_id == scan.header.frame_id == "cloud"
        # one organised row of 541 points, x y z intensity as float32: no second echo, no layers
        assert (cloud.height, cloud.width, cloud.point_step, cloud.row_step) == (1, BEAMS, 16, 16 * BEAMS)
        assert [(f.name, f.offset, f.datatype) for f in cloud.fields] == [
            ("x", 0, 7),
            ("y", 4, 7),
            ("z", 8, 7),
            ("intensity", 12, 7),
        ]
        pts, ranges = _xyzi(cloud), np.asarray(scan.ranges, dtype=np.float64)
        assert len(ranges) == BEAMS and np.all(pts[:, 2] == 0.0)
        assert np.array_equal(pts[:, 3], np.asarray(scan.intensities, dtype=np.float64))
        planar = np.hypot(pts[:, 0], pts[:, 1])
        assert np.abs(planar - ranges).max() < 1e-6  # measured: 2.1e-7 m
        hit = planar >= 0.01
        beam = np.radians(-135.0 + 0.5 * np.arange(BEAMS))
        offset = np.arctan2(pts[:, 1], pts[:, 0])[hit] - beam[hit]
        assert np.abs(offset).max() < BOUNDARY_TOLERANCE  # measured: -8.4e-6 .. +5.3e-6 rad
        assert (offset < 0).mean() > 0.75  # measured: 37314 of 45708 points lie below their beam
    # the only TF is /cloud -> /radar, the identity, throughout: both topics share one frame
    for tf in tfs:
        for t in tf.transforms:
            assert (t.header.frame_id, t.child_frame_id) == ("/cloud", "/radar")
            assert (t.transform.rotation.w, t.transform.translation.x, t.transform.translation.y) == (1, 0, 0)


def test_every_cloud_point_lands_in_the_bin_of_its_beam() -> None:
    """Beam k at -135 + 0.5 k deg must open bin (beam + 180) / 0.25: the bin starting at its angle.

    Before the fix, a beam written a few 1e-6 rad below its angle fell into the bin before, on
    the other side of a sector boundary for every 10th beam (42-43 beams a frame).
    """
    _, clouds, _ = _messages(real_log(BAG))
    expected = ((np.arange(BEAMS) * 0.5 + 45.0) / (360.0 / BINS)).astype(np.intp)
    for k, cloud in enumerate(clouds):
        pts = _xyzi(cloud)
        planar = np.hypot(pts[:, 0], pts[:, 1])
        hit = planar >= 0.01
        ranges = cloud_to_fields(cloud, -math.inf, math.inf).ranges
        assert np.array_equal(ranges[expected[hit]], planar[hit].astype(np.float32)), f"frame {k}"
        assert np.isfinite(ranges).sum() == hit.sum()


def test_frame_55_is_where_beam_minus_50_deg_first_returns() -> None:
    """What changed at frame 55: the beam on the -50 deg boundary turns from 'no return' to 2.17 m."""
    scans, _, _ = _messages(real_log(BAG))
    beam = 170  # -135 + 0.5 * 170 = -50 deg, the boundary of 5 deg sectors 16 and 17
    before = [float(s.ranges[beam]) for s in scans[:55]]
    assert max(before) < 0.05 and abs(float(scans[55].ranges[beam]) - 2.174) < 1e-3


def test_the_cloud_and_the_scan_decide_alike(tmp_path: Path) -> None:
    """With matching 'no return' options the two topics make the same decisions."""
    bag = real_log(BAG)
    grid = ["--kernel", "greedy", "--kernel", "gaussian", "--kernel", "erosion", "--kernel", "median"]
    grid += ["--sector-width", "1,2,5,10,15", "--alpha", "1,2", "--beta", "0,1"]
    cloud = _replay(bag, tmp_path, "cloud", ["--topic", CLOUD, "--no-return", "nan", *grid])
    scan = _replay(bag, tmp_path, "scan", ["--topic", SCAN, "--no-return", "zero", *grid])
    assert len(cloud) == len(scan) == 89 * 80
    differ = [(a, b) for a, b in zip(cloud, scan, strict=True) if a["sector"] != b["sector"]]
    # measured: 7114 of 7120 agree (was 5864); the 6 others are exact ties in the scan (margin 0),
    # broken the other way by the cloud's 2-5 cm housing hits at 120-135 deg (below the scan's
    # range_min), which change the normalising sum in its last bits
    assert len(differ) <= 6
    assert all(float(b["margin"]) == 0.0 and float(a["margin"]) < 1e-7 for a, b in differ)


def test_the_no_return_options_must_match(tmp_path: Path) -> None:
    """Scan zeros and empty cloud bins are the same 'no return': read both as free, or neither."""
    bag = real_log(BAG)
    sectors = {
        name: [row["sector"] for row in _replay(bag, tmp_path, name, args)]
        for name, args in {
            "cloud_nan": ["--topic", CLOUD, "--no-return", "nan"],
            "scan_zero": ["--topic", SCAN, "--no-return", "zero"],
            "cloud": ["--topic", CLOUD],
            "scan": ["--topic", SCAN],
        }.items()
    }
    assert sectors["cloud_nan"] == sectors["scan_zero"]  # 178 of 178 (was 113: greedy frames 0-54 only)
    assert sectors["cloud"] == sectors["scan"]  # 178 of 178
    mixed = sum(a != b for a, b in zip(sectors["cloud_nan"], sectors["scan"], strict=True))
    assert mixed > 0  # measured: 8 of 178 differ


def test_a_point_just_below_a_bin_edge_is_binned_above_it() -> None:
    """The fix on a made-up cloud: the LaserScan's 1e-5 rad tolerance, and no more."""
    from rosbags.typesys import Stores, get_typestore

    t = get_typestore(Stores.ROS2_HUMBLE).types
    edge = math.radians(10.0)  # a bin edge and a 5 deg sector boundary
    bearings = [edge - 3e-6, edge - 5e-5]
    pts = np.array([(2 * math.cos(b), 2 * math.sin(b), 0.0) for b in bearings], dtype="<f4")
    field = t["sensor_msgs/msg/PointField"]
    fields = [field(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate("xyz")]
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="l")
    msg = t["sensor_msgs/msg/PointCloud2"](
        header=header,
        height=1,
        width=2,
        fields=fields,
        is_bigendian=False,
        point_step=12,
        row_step=24,
        data=np.frombuffer(pts.tobytes(), np.uint8),
        is_dense=True,
    )
    f = cloud_to_fields(msg, -1.0, 1.0)
    first = round((10.0 + 180.0) / (360.0 / BINS))
    assert np.flatnonzero(np.isfinite(f.ranges)).tolist() == [first - 1, first]
    assert f.angle_min + first * f.angle_increment > edge  # the bin above the edge
