"""Foxglove's ``foxglove.LaserScan`` in MCAP, JSON or protobuf encoded, as LaserScan fields.

Foxglove's schema: ``timestamp`` (sec, nsec), ``frame_id``, ``pose`` (the scan's origin in
``frame_id``), ``start_angle``, ``end_angle``, ``ranges``, ``intensities``. Beam ``k`` of ``n``
lies at ``start_angle + k * (end_angle - start_angle) / (n - 1)``, turned by the pose's yaw. The
schema states no range limits: ``range_max`` is 100 m (pass ``--horizon``), ``range_min`` 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Final

import numpy as np

from pcavoid.errors import DecodeError
from pcavoid.io.laserscan import Fields

FOXGLOVE_TYPES: Final = frozenset({"foxglove.LaserScan"})
FOXGLOVE_RANGE_MAX: Final = 100.0


def _yaw(orientation: Any) -> float:
    if orientation is None:
        return 0.0
    x, y, z, w = (
        float(orientation.get(k, 0.0) if isinstance(orientation, dict) else getattr(orientation, k))
        for k in ("x", "y", "z", "w")
    )
    if not any((x, y, z, w)):
        return 0.0
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _fields(
    stamp_sec: int, stamp_nsec: int, frame_id: str, yaw: float, start: float, end: float, ranges: Any
) -> Fields:
    r = np.asarray(ranges, dtype=np.float32)
    n = int(r.shape[0])
    if n == 0:
        raise DecodeError("the scan has no ranges")
    if not (math.isfinite(start) and math.isfinite(end)):
        raise DecodeError("start_angle or end_angle is not finite")
    inc = (end - start) / (n - 1) if n > 1 else 0.0
    if n == 1:
        inc = 1e-6  # one beam: any increment places it at start_angle
    return Fields(
        stamp_sec * 1_000_000_000 + stamp_nsec, frame_id, yaw + start, inc, 0.0, FOXGLOVE_RANGE_MAX, r
    )


def json_decoder() -> Callable[[bytes | memoryview], Fields]:
    import json  # here: only JSON-encoded foxglove scans need it (start-up)

    def decode(data: bytes | memoryview) -> Fields:
        try:
            msg = json.loads(bytes(data))
            ts = msg.get("timestamp") or {}
            pose = msg.get("pose") or {}
            return _fields(
                int(ts.get("sec", 0)),
                int(ts.get("nsec", 0)),
                str(msg.get("frame_id", "")),
                _yaw(pose.get("orientation")),
                float(msg["start_angle"]),
                float(msg["end_angle"]),
                msg["ranges"],
            )
        except DecodeError:
            raise
        except (ValueError, KeyError, TypeError, AttributeError) as err:
            raise DecodeError(f"message does not decode as foxglove.LaserScan (JSON): {err}") from err

    return decode


def protobuf_decoder(schema_data: bytes) -> Callable[[bytes | memoryview], Fields]:
    """A decoder built from the FileDescriptorSet the MCAP schema carries."""
    try:
        from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    except ImportError as err:  # pragma: no cover - protobuf is a dependency
        raise DecodeError("protobuf-encoded messages need the protobuf package") from err
    try:
        fds = descriptor_pb2.FileDescriptorSet.FromString(bytes(schema_data))
        pool = descriptor_pool.DescriptorPool()
        for fd in fds.file:
            pool.Add(fd)
        cls = message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.LaserScan"))
    except Exception as err:
        raise DecodeError(f"the protobuf schema of foxglove.LaserScan does not load ({err})") from err

    def decode(data: bytes | memoryview) -> Fields:
        try:
            msg = cls.FromString(bytes(data))
            return _fields(
                int(msg.timestamp.seconds),
                int(msg.timestamp.nanos),
                str(msg.frame_id),
                _yaw(msg.pose.orientation if msg.HasField("pose") else None),
                float(msg.start_angle),
                float(msg.end_angle),
                list(msg.ranges),
            )
        except DecodeError:
            raise
        except Exception as err:
            raise DecodeError(f"message does not decode as foxglove.LaserScan (protobuf): {err}") from err

    return decode
