"""What a log is (its magic bytes, or a bag folder) and which reader opens it: :func:`open_log`
and its dispatch table, :data:`OPENERS`."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from types import TracebackType

from pcavoid.errors import LogError
from pcavoid.io.inputs import open_regular
from pcavoid.io.magic import MCAP_MAGIC, ROS1_ANY_VERSION, ROS1_MAGIC, SQLITE_MAGIC
from pcavoid.io.mcap_log import McapLog
from pcavoid.io.reader import LogReader
from pcavoid.io.ros1_bag import open_ros1
from pcavoid.io.ros2_bag import Ros2BagLog
from pcavoid.io.rosbags_log import rosbags_reason

#: What a log is, for the message that refuses a FIFO or a device.
LOG_IS = "a log is an MCAP file, a ROS 1 bag or a ROS 2 bag folder"


def _sniff(path: Path) -> str:
    if path.is_dir():
        if (path / "metadata.yaml").exists():
            return "ros2"
        raise LogError(f"{path}: a folder without metadata.yaml is not a ROS 2 bag")
    if not path.exists():
        raise LogError(f"{path}: no such file or folder")
    with open_regular(path, LogError, LOG_IS) as f:
        head = f.read(16)
    if not head:
        raise LogError(f"{path}: the file is empty")
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if head.startswith(b"\x89MC") or head[1:5] == b"MCAP":
        raise LogError(f"{path}: starts like an MCAP file but its magic is wrong ({head[:8].hex(' ')})")
    if head.startswith(ROS1_MAGIC):
        return "ros1"
    if head.startswith(ROS1_ANY_VERSION):
        version = head.split(b"V", 1)[1].split(b"\n", 1)[0].decode("ascii", "replace")
        raise LogError(f"{path}: ROS 1 bag format version {version} is not supported (only 2.0 is)")
    if head.startswith(SQLITE_MAGIC):
        if (path.parent / "metadata.yaml").exists():
            return "ros2-file"
        raise LogError(f"{path}: an sqlite3 file without metadata.yaml beside it; pass the ROS 2 bag folder")
    raise LogError(
        f"{path}: not a log pcavoid can read (expected an MCAP file, a ROS 1 bag or a ROS 2 bag folder)"
    )


#: Format name -> opener. A new format is one new entry.
OPENERS: dict[str, Callable[[Path], LogReader]] = {
    "mcap": McapLog,
    "ros1": open_ros1,
    "ros2": Ros2BagLog,
    "ros2-file": lambda p: Ros2BagLog(p.parent),
}


class open_log:  # noqa: N801 - used like open()
    """Open a log by what it is (magic bytes, or a bag folder), as a context manager."""

    def __init__(self, path: str | Path) -> None:
        p = Path(path)
        kind = _sniff(p)
        try:
            self.reader: LogReader = OPENERS[kind](p)
        except LogError:
            raise
        except Exception as err:
            raise LogError(f"{p}: {rosbags_reason(err)}") from err

    def __enter__(self) -> LogReader:
        return self.reader

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.reader.close()
