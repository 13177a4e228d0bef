"""The magic bytes that tell the log formats apart: what :func:`pcavoid.io.sources.open_log`
sniffs, and what the readers that open a file themselves check again (and name in their errors)."""

from __future__ import annotations

from typing import Final

#: An MCAP file (format version 0), at its start and at its end.
MCAP_MAGIC: Final = b"\x89MCAP0\r\n"
#: The start of the MCAP magic, whatever the format version.
MCAP_ANY_VERSION: Final = MCAP_MAGIC[:5]
#: A ROS 1 bag of format 2.0, the only version read.
ROS1_MAGIC: Final = b"#ROSBAG V2.0\n"
#: The start of a ROS 1 bag's magic line, whatever its version (1.2 wrote ``#ROSRECORD``).
ROS1_ANY_VERSION: Final = (b"#ROSRECORD V", b"#ROSBAG V")
#: An SQLite database: the storage of a ROS 2 bag (``.db3``).
SQLITE_MAGIC: Final = b"SQLite format 3\x00"
