"""A map recorded in a log: the last ``nav_msgs/OccupancyGrid`` on its map topic (``/map``).

A robot that localises against a map (AMCL, a SLAM node) publishes it on ``/map``, latched, so a
recording holds it once or a few times (SLAM updates it). :func:`read_occupancy_grid` keeps the
last one: its cells as in the message (``-1`` unknown, ``0..100`` the occupancy in percent), row
``i`` being the cells at ``y = i`` cells above the origin (so drawn as an image it is upside
down), with its resolution, origin and frame. Only one payload is held at a time, and a message
larger than :data:`MAX_GRID_CELLS` cells is refused before it is decoded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from pcavoid.errors import DecodeError, LogError
from pcavoid.io.laserscan import make_message_decoder
from pcavoid.io.names import normalize_frame_id
from pcavoid.io.reader import LogReader, TopicInfo
from pcavoid.mapping.grid import MAX_CELLS_LIMIT

OCCUPANCY_TYPES: Final = frozenset({"nav_msgs/msg/OccupancyGrid"})
#: Most cells a recorded map may have (as many as pcavoid's own maps may: 268 M, 268 MB).
MAX_GRID_CELLS: Final = MAX_CELLS_LIMIT
#: Bytes of an OccupancyGrid message besides its cells (header, frame id, metadata).
_OVERHEAD: Final = 64 << 10


@dataclass(frozen=True)
class RecordedMap:
    """A recorded occupancy grid: ``image`` shape (height, width), int8, as in the message.

    ``image[i, j]`` is the cell ``j`` cells along the origin's x axis and ``i`` along its y
    axis (``-1`` unknown, ``0..100`` occupied in percent). ``resolution`` is metres per cell;
    ``origin_x``, ``origin_y`` (metres) and ``origin_yaw`` (radians) place the cell (0, 0)'s
    outer corner in ``frame``. ``time_ns`` is the message's log time.
    """

    topic: str
    frame: str
    time_ns: int
    resolution: float
    origin_x: float
    origin_y: float
    origin_yaw: float
    image: NDArray[np.int8]

    @property
    def width(self) -> int:
        return int(self.image.shape[1])

    @property
    def height(self) -> int:
        return int(self.image.shape[0])

    def describe(self) -> str:
        """``/map 384x384 cells at 0.05 m (19.2 x 19.2 m) in map``: for ``pcavoid info``."""
        w, h, r = self.width, self.height, self.resolution
        return f"{self.topic} {w}x{h} cells at {r:g} m ({w * r:.1f} x {h * r:.1f} m) in {self.frame}"


def map_topic(reader: LogReader) -> TopicInfo | None:
    """The log's map topic: an OccupancyGrid topic named ``map`` (``/map``), else one whose
    name ends in ``/map`` (a namespaced robot's); costmaps and other grids are not maps."""
    grids = [t for t in reader.topics if t.msgtype in OCCUPANCY_TYPES]
    exact = [t for t in grids if t.name.strip("/") == "map"]
    namespaced = [t for t in grids if t.name.endswith("/map")]
    found = exact or namespaced
    return found[0] if found else None


def read_occupancy_grid(reader: LogReader) -> RecordedMap | None:
    """The last message of the log's map topic (:func:`map_topic`); ``None`` when it has none.

    Raises:
        LogError: the map does not decode, or its cells disagree with its size, or its size or
            resolution is absurd (a one-line message naming the log and the topic).
    """
    topic = map_topic(reader)
    if topic is None:
        return None
    where = f"{reader.path}: {topic.name}"
    limit = MAX_GRID_CELLS + _OVERHEAD
    last: tuple[int, int, bytes] | None = None
    for raw in reader.messages([topic.name]):
        if len(raw.data) > limit:
            raise LogError(
                f"{where}: a map message of {len(raw.data):,} bytes, more than the {MAX_GRID_CELLS:,}"
                " cells pcavoid reads"
            )
        last = (raw.channel.key, raw.time_ns, bytes(raw.data))
    if last is None:
        return None
    key, time_ns, data = last
    channel = next(c for c in topic.channels if c.key == key)
    try:
        msg = make_message_decoder(channel.msgtype, channel.msgdef, channel.encoding)(data)
    except DecodeError as err:
        raise LogError(f"{where}: the map does not decode ({err})") from err
    return _grid(msg, topic.name, time_ns, where)


def _grid(msg: Any, topic: str, time_ns: int, where: str) -> RecordedMap:
    info = msg.info
    width, height, resolution = int(info.width), int(info.height), float(info.resolution)
    cells = np.asarray(msg.data).view(np.int8).reshape(-1)
    if width <= 0 or height <= 0:
        raise LogError(f"{where}: the map is {width}x{height} cells: empty")
    if width * height > MAX_GRID_CELLS:
        raise LogError(f"{where}: the map is {width}x{height} cells, more than {MAX_GRID_CELLS:,}")
    if cells.shape[0] != width * height:
        raise LogError(
            f"{where}: the map holds {cells.shape[0]:,} cells but says it is {width}x{height}"
            f" ({width * height:,})"
        )
    if not (math.isfinite(resolution) and 1e-4 <= resolution <= 100.0):
        raise LogError(f"{where}: the map's resolution {resolution} m per cell is not usable")
    pose = info.origin
    p, q = pose.position, pose.orientation
    origin = (float(p.x), float(p.y))
    quat = [float(q.x), float(q.y), float(q.z), float(q.w)]
    if not all(math.isfinite(v) for v in (*origin, *quat)):
        raise LogError(f"{where}: the map's origin is not finite")
    x, y, z, w = quat
    yaw = math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)  # any scale of quaternion
    image = cells.reshape(height, width).copy()
    image[(image < -1) | (image > 100)] = -1  # outside the message's range: unknown
    image.flags.writeable = False
    frame = normalize_frame_id(str(msg.header.frame_id)) or "map"
    return RecordedMap(topic, frame, time_ns, resolution, origin[0], origin[1], yaw, image)
