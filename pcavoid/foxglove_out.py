"""A replay's decisions as an MCAP that Foxglove and Lichtblick open as it is (``-o decisions.mcap``).

What the file holds, every message at the log time of the frame it comes from (the replayed
log's own ``time_ns``):

- the replayed scan, re-logged on its own topic as ``foxglove.LaserScan`` in its own frame
  (laser scans only: a sonar ring or a fused frame has no scan to re-log);
- ``/tf_static``: ``foxglove.FrameTransforms``, ``base_link`` -> each scan's frame, turned by the
  scan's mounting yaw (the only part of the mount a replay knows; fused frames are in
  ``base_link`` already);
- per configuration ``c``: ``/pcavoid/c<c>/scene``, a ``foxglove.SceneUpdate`` with an arrow
  along the chosen heading in ``base_link`` (coloured per configuration, as long as the chosen
  sector's range R, at most :data:`MAX_ARROW_M`) and a red sphere when the frame is blocked;
  and ``/pcavoid/c<c>/decision``, a JSON record (JSON schema ``pcavoid.Decision``) with the
  sector, ``heading_deg``, ``q_max``, ``margin``, ``status``, ``r_m``, ``label`` and ``r``, the
  range R of every sector (P and Q are not written: they would need the evaluator's work
  arrays). A number that JSON cannot hold (NaN, an infinite range) is ``null``.

Protobuf through the plain ``mcap`` writer with the precompiled Foxglove schemas; each schema's
data is a serialized ``FileDescriptorSet`` with its dependencies, as Foxglove decodes it. One
batch is written at a time (memory stays flat), into a hidden temporary file beside the target
that is renamed over it only when the replay succeeds.
"""

from __future__ import annotations

import contextlib
import json
import math
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import IO, Any, Final

import numpy as np
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LaserScan_pb2 import LaserScan
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from mcap_protobuf.schema import build_file_descriptor_set

from pcavoid.core.engine import BatchResult, Config
from pcavoid.core.records import ScanBatch
from pcavoid.output import atomic_binary
from pcavoid.sinks import SinkContext

BASE_FRAME: Final = "base_link"
TF_TOPIC: Final = "/tf_static"
MAX_ARROW_M: Final = 5.0  # an arrow as long as the chosen range, at most this (metres)
#: RGBA per configuration, in turn (a colour-blind-safe palette: Okabe and Ito).
PALETTE: Final = (
    (0.0, 0.447, 0.698),
    (0.902, 0.624, 0.0),
    (0.0, 0.620, 0.451),
    (0.800, 0.475, 0.655),
    (0.337, 0.706, 0.914),
    (0.835, 0.369, 0.0),
    (0.941, 0.894, 0.259),
    (0.6, 0.6, 0.6),
)
BLOCKED_RGBA: Final = (0.9, 0.1, 0.1, 0.9)
DECISION_SCHEMA_NAME: Final = "pcavoid.Decision"
_NUMBER_OR_NULL: Final = {"type": ["number", "null"]}
#: The JSON schema of ``/pcavoid/c<c>/decision`` (every record has every property).
DECISION_SCHEMA: Final[dict[str, Any]] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": DECISION_SCHEMA_NAME,
    "description": "One configuration's decision on one frame of a pcavoid replay.",
    "type": "object",
    "properties": {
        "config": {"type": "integer", "minimum": 0, "description": "configuration index"},
        "label": {"type": "string", "description": "kernel, alpha, beta, sector width"},
        "topic": {"type": "string", "description": "the replayed topic"},
        "frame": {"type": "integer", "minimum": 0, "description": "the topic's frame count from 0"},
        "stamp_ns": {"type": "integer", "description": "the frame's header stamp, ns"},
        "sector": {"type": ["integer", "null"], "description": "chosen sector; null: none"},
        "heading_deg": {**_NUMBER_OR_NULL, "description": "chosen heading, degrees, robot frame"},
        "q_max": {**_NUMBER_OR_NULL, "description": "the chosen sector's Q"},
        "margin": {**_NUMBER_OR_NULL, "description": "Q of the chosen sector minus the runner-up's"},
        "r_m": {**_NUMBER_OR_NULL, "description": "the chosen sector's range R, metres"},
        "status": {"enum": ["ok", "blocked"]},
        "r": {"type": "array", "items": _NUMBER_OR_NULL, "description": "range R per sector, metres"},
    },
    "required": [
        "config",
        "label",
        "topic",
        "frame",
        "stamp_ns",
        "sector",
        "heading_deg",
        "q_max",
        "margin",
        "r_m",
        "status",
        "r",
    ],
    "additionalProperties": False,
}


def scene_topic(config: int) -> str:
    return f"/pcavoid/c{config}/scene"


def decision_topic(config: int) -> str:
    return f"/pcavoid/c{config}/decision"


def _finite(values: Sequence[float]) -> list[float | None]:
    return [v if math.isfinite(v) else None for v in values]


def _varint(value: int) -> bytes:
    out = bytearray()
    while value > 0x7F:
        out.append(value & 0x7F | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _stamp(msg_time: Any, ns: int) -> None:
    msg_time.seconds, msg_time.nanos = divmod(int(ns), 1_000_000_000)


def _yaw(quaternion: Any, yaw: float) -> None:
    quaternion.x, quaternion.y = 0.0, 0.0
    quaternion.z, quaternion.w = math.sin(yaw / 2), math.cos(yaw / 2)


class FoxgloveWriter:
    """A replay sink writing the Foxglove MCAP described in the module's docstring to ``stream``.

    ``rows`` counts decision records (frames x configurations), as the tables count rows.
    Call :meth:`finish` once the replay is done (it writes the MCAP's index and footer).
    """

    def __init__(self, stream: IO[bytes], configs: Sequence[Config]) -> None:
        from pcavoid import __version__

        self.configs = list(configs)
        self.rows = 0
        self.skipped_scans = 0  # frames of batches that are not laser scans: no scan re-logged
        self._mcap = McapWriter(stream, compression=CompressionType.ZSTD)
        self._mcap.start(profile="", library=f"pcavoid {__version__}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._tf_frames: set[str] = set()
        widths = list(dict.fromkeys(c.sector_width_deg for c in self.configs))
        self._group = [widths.index(c.sector_width_deg) for c in self.configs]  # as the Evaluator groups
        decision = json.dumps(DECISION_SCHEMA).encode()
        self._decision_schema = self._mcap.register_schema(DECISION_SCHEMA_NAME, "jsonschema", decision)
        self._scene_ch = [self._proto_channel(scene_topic(c), SceneUpdate) for c in range(len(self.configs))]
        self._decision_ch = [
            self._mcap.register_channel(decision_topic(c), "json", self._decision_schema)
            for c in range(len(self.configs))
        ]

    def _proto_channel(self, topic: str, cls: Any) -> int:
        channel = self._channels.get(topic)
        if channel is None:
            name = cls.DESCRIPTOR.full_name
            schema = self._schemas.get(name)
            if schema is None:
                data = build_file_descriptor_set(cls).SerializeToString()
                schema = self._mcap.register_schema(name, "protobuf", data)
                self._schemas[name] = schema
            channel = self._mcap.register_channel(topic, "protobuf", schema)
            self._channels[topic] = channel
        return channel

    def _add(self, channel: int, log_time: int, publish_time: int, data: bytes) -> None:
        self._mcap.add_message(channel, log_time=log_time, data=data, publish_time=publish_time)

    def write(self, result: BatchResult) -> None:
        b = result.batch
        times = b.time_ns.tolist()
        stamps = b.stamp_ns.tolist()
        frames = b.frame.tolist()
        scan = b if isinstance(b, ScanBatch) else None
        if scan is not None:
            self._write_tf(scan, times[0])
            self._write_scans(scan, times, stamps)
        else:
            self.skipped_scans += len(times)
        heading = np.degrees(result.heading)
        r_json: dict[int, list[str]] = {}  # R of each frame as JSON, once per width group
        for c, cfg in enumerate(self.configs):
            g = self._group[c]
            if g not in r_json:
                r_json[g] = [json.dumps(_finite(row)) for row in result.ranges[g].tolist()]
            self._write_config(c, cfg, result, heading[c], r_json[g], b.topic, times, stamps, frames)

    def _write_tf(self, scan: ScanBatch, log_time: int) -> None:
        if scan.frame_id in self._tf_frames or scan.frame_id == BASE_FRAME:
            return
        self._tf_frames.add(scan.frame_id)
        msg = FrameTransforms()
        tf = msg.transforms.add()
        _stamp(tf.timestamp, 0)  # static: valid at every time
        tf.parent_frame_id = BASE_FRAME
        tf.child_frame_id = scan.frame_id
        tf.translation.SetInParent()  # present (zero): readers that want every field get it
        _yaw(tf.rotation, scan.yaw)
        self._add(self._proto_channel(TF_TOPIC, FrameTransforms), log_time, log_time, msg.SerializeToString())

    def _write_scans(self, scan: ScanBatch, times: list[int], stamps: list[int]) -> None:
        """Each scan as ``foxglove.LaserScan``: the fields shared by the batch are serialized
        once, and each frame's stamp and packed ranges appended (protobuf messages concatenate)."""
        channel = self._proto_channel(scan.topic, LaserScan)
        beams = scan.ranges.shape[1]
        msg = LaserScan()
        msg.frame_id = scan.frame_id
        msg.pose.position.SetInParent()
        msg.pose.orientation.w = 1.0
        msg.start_angle = scan.angle_min
        msg.end_angle = scan.angle_min + scan.angle_increment * (beams - 1)
        fixed = msg.SerializeToString()
        ranges_key = _varint(LaserScan.RANGES_FIELD_NUMBER << 3 | 2) + _varint(8 * beams)
        stamp = LaserScan()
        rows = scan.ranges.astype("<f8")
        for f in range(len(times)):
            _stamp(stamp.timestamp, stamps[f])
            data = b"".join((stamp.SerializeToString(), fixed, ranges_key, rows[f].tobytes()))
            self._add(channel, times[f], stamps[f], data)

    def _write_config(
        self,
        c: int,
        cfg: Config,
        result: BatchResult,
        heading_deg: np.ndarray[Any, Any],
        r_json: list[str],
        topic: str,
        times: list[int],
        stamps: list[int],
        frames: list[int],
    ) -> None:
        label = cfg.label
        rgb = PALETTE[c % len(PALETTE)]
        sector = result.sector[c].tolist()
        heading_rad = result.heading[c].tolist()
        heading_l = heading_deg.tolist()
        q_max = result.q_max[c].tolist()
        margin = result.margin[c].tolist()
        r_chosen = result.r_chosen[c].tolist()
        blocked = result.blocked[c].tolist()
        scene_ch, decision_ch = self._scene_ch[c], self._decision_ch[c]
        for f, log_time in enumerate(times):
            none = sector[f] < 0
            r_m = r_chosen[f]
            record = {
                "config": c,
                "label": label,
                "topic": topic,
                "frame": frames[f],
                "stamp_ns": stamps[f],
                "sector": None if none else sector[f],
                "heading_deg": None if none else round(heading_l[f], 3),
                "q_max": None if none or not math.isfinite(q_max[f]) else q_max[f],
                "margin": None if none or not math.isfinite(margin[f]) else margin[f],
                "r_m": None if none or not math.isfinite(r_m) else r_m,
                "status": "blocked" if blocked[f] else "ok",
            }
            text = json.dumps(record, allow_nan=False)
            self._add(decision_ch, log_time, stamps[f], f'{text[:-1]}, "r": {r_json[f]}}}'.encode())
            update = SceneUpdate()
            entity = update.entities.add()
            _stamp(entity.timestamp, stamps[f])
            entity.frame_id = BASE_FRAME
            entity.id = f"c{c}"
            entity.frame_locked = True
            entity.lifetime.SetInParent()  # zero: until the next update replaces it
            meta = entity.metadata.add()
            meta.key, meta.value = "label", label
            if not none:
                arrow = entity.arrows.add()
                arrow.pose.position.SetInParent()
                _yaw(arrow.pose.orientation, heading_rad[f])
                length = min(r_m, MAX_ARROW_M) if math.isfinite(r_m) and r_m > 0 else 1.0
                arrow.shaft_length = max(length - 0.15, 0.05)
                arrow.shaft_diameter = 0.04
                arrow.head_length = 0.15
                arrow.head_diameter = 0.1
                arrow.color.r, arrow.color.g, arrow.color.b = rgb
                arrow.color.a = 1.0
            if blocked[f]:
                sphere = entity.spheres.add()
                sphere.pose.position.SetInParent()
                sphere.pose.orientation.w = 1.0
                sphere.size.x = sphere.size.y = sphere.size.z = 0.3
                sphere.color.r, sphere.color.g, sphere.color.b, sphere.color.a = BLOCKED_RGBA
            self._add(scene_ch, log_time, stamps[f], update.SerializeToString())
        self.rows += len(times)

    def finish(self) -> None:
        self._mcap.finish()  # type: ignore[no-untyped-call]


@contextlib.contextmanager
def open_foxglove(path: Path, context: SinkContext) -> Iterator[FoxgloveWriter]:
    """The ``.mcap`` sink: a :class:`FoxgloveWriter` into ``path``, atomically."""
    with atomic_binary(path) as stream:
        writer = FoxgloveWriter(stream, context.run.configs)
        yield writer
        writer.finish()
