"""PointCloud2 as a planar scan: points of a height band, by range and bearing."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np
from click.testing import CliRunner
from pcavoid_cli.main import main

from pcavoid.io.cloud import BINS, cloud_to_fields
from tests.conftest import real_log


def _cloud(points: list[tuple[float, float, float]]) -> Any:
    from rosbags.typesys import Stores, get_typestore

    t = get_typestore(Stores.ROS2_HUMBLE).types
    fields = [
        t["sensor_msgs/msg/PointField"](name=n, offset=4 * i, datatype=7, count=1)
        for i, n in enumerate("xyz")
    ]
    data = np.array(points, dtype="<f4").tobytes()
    header = t["std_msgs/msg/Header"](
        stamp=t["builtin_interfaces/msg/Time"](sec=1, nanosec=5), frame_id="lidar"
    )
    return t["sensor_msgs/msg/PointCloud2"](
        header=header,
        height=1,
        width=len(points),
        fields=fields,
        is_bigendian=False,
        point_step=12,
        row_step=12 * len(points),
        data=np.frombuffer(data, np.uint8),
        is_dense=True,
    )


def test_points_in_the_band_become_beams_by_bearing() -> None:
    a = math.radians(30)
    msg = _cloud(
        [(2 * math.cos(a), 2 * math.sin(a), 0.5), (3.0, 0.0, 5.0), (0.0, 0.0, 0.5), (1.0, -1.0, 0.2)]
    )
    f = cloud_to_fields(msg, 0.0, 1.0)
    assert f.stamp_ns == 1_000_000_005 and f.frame_id == "lidar"
    assert f.ranges.shape == (BINS,) and f.angle_increment == 2 * math.pi / BINS
    angles = f.angle_min + np.arange(BINS) * f.angle_increment
    hit = np.flatnonzero(np.isfinite(f.ranges))
    assert len(hit) == 2  # the point above the band and the (0, 0) point are left out
    found = sorted((round(math.degrees(angles[i])), round(float(f.ranges[i]), 3)) for i in hit)
    assert found == [(-45, 1.414), (30, 2.0)]


def test_the_sick_cloud_decides_like_its_laserscan_on_most_frames(tmp_path: Path) -> None:
    bag = real_log("ros1/sick_lms1xx_radar.bag")
    common = ["--fov", "270", "--horizon", "25"]
    runs = {
        "cloud": ["--topic", "/cloud", "--no-return", "nan"],
        "scan": ["--topic", "/sick_lms_1xx/scan", "--no-return", "zero"],
    }
    rows = {}
    for name, args in runs.items():
        out = tmp_path / f"{name}.csv"
        result = CliRunner().invoke(main, ["replay", str(bag), *common, *args, "-o", str(out)])
        assert result.exit_code in (0, 3), result.stderr
        rows[name] = list(csv.DictReader(out.open()))
    pairs = list(zip(rows["cloud"], rows["scan"], strict=True))
    same = sum(1 for a, b in pairs if a["sector"] == b["sector"])
    # 178 of 178 since the cloud's bins take the scan's boundary tolerance (115 before:
    # docs/decisions.md, "The SICK LMS1xx bag")
    assert same == len(pairs) == 178


def test_a_pointcloud2_log_written_with_rosbags_replays(tmp_path: Path) -> None:
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    a = math.radians(42)
    bag = tmp_path / "cloud_bag"
    with Writer(bag, version=9) as w:
        conn = w.add_connection("/points", "sensor_msgs/msg/PointCloud2", typestore=store)
        for k in range(3):
            near = [d for d in np.arange(-90, 90, 1.0) if not 40 <= d < 45]  # a gap in the wall at 40..45 deg
            pts = [(1.0 * math.cos(b), 1.0 * math.sin(b), 0.3) for b in np.radians(near)]
            pts += [(6 * math.cos(a), 6 * math.sin(a), 0.3), (2.0, 0.0, 3.0)]  # far and open; above the band
            msg = _cloud(pts)
            w.write(
                conn, 1_700_000_000_000_000_000 + k, store.serialize_cdr(msg, "sensor_msgs/msg/PointCloud2")
            )
    out = tmp_path / "d.csv"
    args = [
        "replay",
        str(bag),
        "--beta",
        "0",
        "--kernel",
        "greedy",
        "--z-max",
        "1",
        "--horizon",
        "8",
        "-o",
        str(out),
    ]
    result = CliRunner().invoke(main, args)
    assert result.exit_code in (0, 3), result.stderr
    headings = {line.split(",")[10] for line in out.read_text().splitlines()[1:]}
    assert headings == {"42.500"}  # the sector holding the far point at 42 deg
