"""ROS 2 bag folders (:class:`Ros2BagLog`): sqlite3 or MCAP storage, read through rosbags once
the bag's metadata.yaml (:mod:`pcavoid.io.ros2meta`) and its MCAP chunks' sizes are checked."""

from __future__ import annotations

import re
from pathlib import Path

from pcavoid.errors import LogError
from pcavoid.io.limits import MAX_CHUNK_BYTES
from pcavoid.io.rosbags_log import RosbagsLog


class Ros2BagLog(RosbagsLog):
    """A ROS 2 bag folder (sqlite3 or MCAP storage), via rosbags."""

    def _before_open(self) -> None:
        from pcavoid.io.ros2meta import check_metadata

        check_metadata(self.path)  # a ROS 2 bag: its metadata.yaml is checked before rosbags reads it

    def _after_open(self) -> None:
        from pcavoid.io.ros2meta import check_connections

        check_connections(self.path, self._reader.connections)
        self.format = f"ros2 bag ({_storage(self.path)})"
        _check_mcap_storage(self.path)


def _check_mcap_storage(path: Path) -> None:
    """Refuse a ROS 2 bag whose MCAP storage holds a chunk above the limit: rosbags would
    decompress it whole (it cannot be told to skip one)."""
    from pcavoid.io.mcap_scan import largest_chunk

    for storage in sorted(path.glob("*.mcap")) if path.is_dir() else []:
        with storage.open("rb") as f:
            declared = largest_chunk(f, storage.stat().st_size)
        if declared > MAX_CHUNK_BYTES:
            raise LogError(
                f"{path}: its storage file {storage.name} holds a chunk declaring {declared} bytes "
                f"uncompressed (more than the {MAX_CHUNK_BYTES >> 20} MiB limit); not read"
            )


def _storage(path: Path) -> str:
    meta = path / "metadata.yaml"
    try:
        text = meta.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return "unknown storage"
    match = re.search(r"storage_identifier:\s*(\S+)", text)
    return match.group(1) if match else "unknown storage"
