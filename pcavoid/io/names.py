"""Names from a log, spelled one way: message types the ROS 2 way, frame ids without a slash."""

from __future__ import annotations


def normalize_msgtype(msgtype: str) -> str:
    """``sensor_msgs/LaserScan`` -> ``sensor_msgs/msg/LaserScan`` (ROS 2 spelling); any other
    spelling (``foxglove.LaserScan``, already ROS 2) is returned unchanged."""
    parts = msgtype.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return msgtype


def normalize_frame_id(frame_id: str) -> str:
    """A frame id without its leading slashes (``/base_link`` and ``base_link`` are one frame,
    as in tf2)."""
    return frame_id.lstrip("/")
