"""sensor_msgs/PointCloud2 as a planar scan: the points of a height band, by range and bearing.

The points with ``z_min <= z <= z_max`` (in the cloud's frame) are projected onto the xy plane
and binned into :data:`BINS` equal bearing bins over the full circle; a bin's range is its
nearest point, a bin without points reads NaN (no return: ``--no-return nan`` reads it as free).
The result is a LaserScan-like record, so every command reads clouds like scans.

A point within :data:`~pcavoid.core.sectors.BOUNDARY_TOLERANCE` (1e-5 rad) *below* a bin edge
is binned above it, the rule a LaserScan beam meets at a sector boundary: a sector boundary at
a multiple of 0.25 deg is a bin edge, and a driver that writes a scan as a float32 cloud puts
the beams meant to lie on it up to 1e-5 rad below. Without it, every such beam of the SICK
bag's ``/cloud`` fell one sector clockwise of its LaserScan twin (docs/decisions.md, "The SICK
LMS1xx bag: scan and cloud").
"""

from __future__ import annotations

import math
from typing import Any, Final

import numpy as np

from pcavoid.core.sectors import BOUNDARY_TOLERANCE
from pcavoid.errors import DecodeError
from pcavoid.io.laserscan import Fields

CLOUD_TYPES: Final = frozenset({"sensor_msgs/msg/PointCloud2", "sensor_msgs/PointCloud2"})
BINS: Final = 1440  # 0.25 deg
#: range_max of a projected cloud (clouds state none); pass --horizon to cap decisions.
CLOUD_RANGE_MAX: Final = 100.0
#: Points nearer than this (in the plane) are a driver's "no return" written as (0, 0, 0).
#: (Hits on a sensor's own housing, a few centimetres out, are kept as obstacles.)
CLOUD_RANGE_MIN: Final = 0.01
_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def cloud_points(msg: Any) -> np.ndarray:
    """(N, 3) float64 x, y, z of a decoded PointCloud2 (NaN points dropped)."""
    fields = {f.name: f for f in msg.fields}
    if not {"x", "y", "z"} <= set(fields):
        raise DecodeError("the cloud has no x, y and z fields")
    end = ">" if msg.is_bigendian else "<"
    step = int(msg.point_step)
    n = int(msg.width) * int(msg.height)
    data = np.asarray(msg.data, dtype=np.uint8)
    if step <= 0 or n * step > data.size:
        raise DecodeError(f"the cloud declares {n} points of {step} bytes but holds {data.size} bytes")
    rows = (
        data[: n * step].reshape(n, step)
        if int(msg.height) == 1 or int(msg.row_step) == int(msg.width) * step
        else None
    )
    if rows is None:  # rows with padding
        rs = int(msg.row_step)
        rows = np.vstack(
            [
                data[r * rs : r * rs + int(msg.width) * step].reshape(int(msg.width), step)
                for r in range(int(msg.height))
            ]
        )
    cols = []
    for name in ("x", "y", "z"):
        f = fields[name]
        kind = _DTYPES.get(int(f.datatype))
        if kind is None:
            raise DecodeError(f"the cloud's {name} field has an unknown datatype {f.datatype}")
        width = np.dtype(kind).itemsize
        off = int(f.offset)
        if off + width > step:
            raise DecodeError(f"the cloud's {name} field lies outside its point")
        cols.append(
            np.ascontiguousarray(rows[:, off : off + width]).view(f"{end}{kind}")[:, 0].astype(np.float64)
        )
    pts = np.stack(cols, axis=1)
    return pts[np.isfinite(pts).all(axis=1)]


def cloud_to_fields(msg: Any, z_min: float, z_max: float) -> Fields:
    """A decoded cloud as the fields of a 360 deg scan of :data:`BINS` beams."""
    pts = cloud_points(msg)
    planar = np.hypot(pts[:, 0], pts[:, 1])
    band = pts[(pts[:, 2] >= z_min) & (pts[:, 2] <= z_max) & (planar >= CLOUD_RANGE_MIN)]
    ranges = np.full(BINS, np.nan, dtype=np.float32)
    if band.size:
        r = np.hypot(band[:, 0], band[:, 1])
        bearing = np.arctan2(band[:, 1], band[:, 0])
        turn = (bearing + math.pi + BOUNDARY_TOLERANCE) / (2 * math.pi)
        idx = np.floor(turn * BINS).astype(np.intp) % BINS
        low = np.full(BINS, np.inf)
        np.minimum.at(low, idx, r)
        ranges = np.where(np.isfinite(low), low, np.nan).astype(np.float32)
    stamp = msg.header.stamp
    inc = 2 * math.pi / BINS
    return Fields(
        int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec),
        str(msg.header.frame_id),
        -math.pi + inc / 2,
        inc,
        CLOUD_RANGE_MIN,
        CLOUD_RANGE_MAX,
        ranges,
    )
