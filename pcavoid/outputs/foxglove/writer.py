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
  sector, ``heading_deg``, ``q_max``, ``margin``, ``status``, ``r_m``, ``label``, and the arrays
  per sector ``r`` (the range R), ``p`` (P) and ``q`` (Q, normalised), so that Foxglove's Plot
  panel plots e.g. ``/pcavoid/c0/decision.q[17]``. P and Q are the evaluator's own arrays, handed
  over by the replay (:meth:`FoxgloveWriter.observe_group`); a writer fed results without them
  writes ``null`` there. A number that JSON cannot hold (NaN, an infinite range) is ``null``.

Protobuf with the precompiled Foxglove schemas (each schema's data a serialized
``FileDescriptorSet`` with its dependencies, as Foxglove decodes it), JSON with its JSON schema.
Numbers in the JSON records are fixed point: ``p``, ``q``, ``q_max`` and ``margin`` (all in
[0, 1]) to :data:`PQ_DECIMALS` decimals, ``r`` and ``r_m`` (metres) to :data:`R_DECIMALS`,
``heading_deg`` to :data:`HEADING_DECIMALS` (a number too large for 64-bit fixed point is
written exactly, 17 significant digits); the scan's ranges and the scene's poses are the
doubles themselves (protobuf).

Speed: the file is not written message by message through the ``mcap`` writer. Each batch
becomes one chunk of :mod:`pcavoid.outputs.foxglove.chunks` (compressed and written by a worker
thread while the next batch is evaluated: memory stays flat), its messages serialized together:
protobuf from precomputed pieces (:mod:`~pcavoid.outputs.foxglove.protobuf`), JSON numbers a whole
batch at a time from lookup tables (:mod:`~pcavoid.outputs.foxglove.json_fields`), laid out in
rows of one width (:mod:`~pcavoid.outputs.foxglove.batch`). The file is written under a hidden
temporary name beside the target and renamed over it only when the replay succeeds.

Topic names, frames, colours and the decision schema are :mod:`pcavoid.outputs.foxglove.schema`'s.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Collection, Iterator, Sequence
from pathlib import Path
from typing import IO, Any, Final

import numpy as np
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LaserScan_pb2 import LaserScan
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.well_known import MessageEncoding, SchemaEncoding
from numpy.typing import NDArray

from pcavoid.core.engine import BatchResult, Config, GroupWork
from pcavoid.core.records import ScanBatch
from pcavoid.io.reader import ReadProblems
from pcavoid.outputs.contract import SinkContext
from pcavoid.outputs.files import atomic_binary
from pcavoid.outputs.foxglove.batch import ScenePieces, frames_layout
from pcavoid.outputs.foxglove.chunks import ChunkedMcap, MessageChunks, single_message
from pcavoid.outputs.foxglove.json_fields import (
    HEADING_DECIMALS,
    PQ_DECIMALS,
    R_DECIMALS,
    RecordRows,
    decimal_fields,
    fixed_fields,
    int_fields,
    json_arrays,
)
from pcavoid.outputs.foxglove.protobuf import (
    Pieces,
    field_key,
    field_number,
    file_descriptor_set,
    set_timestamp,
    set_yaw,
    stamp_pieces,
    varint,
)
from pcavoid.outputs.foxglove.schema import (
    BASE_FRAME,
    DECISION_SCHEMA,
    DECISION_SCHEMA_NAME,
    TF_TOPIC,
    WORLD_TOPIC,
    decision_topic,
    scene_topic,
)


class FoxgloveWriter:
    """A replay sink writing the Foxglove MCAP described in the module's docstring to ``stream``.

    ``rows`` counts decision records (frames x configurations), as the tables count rows. A
    replay calls :meth:`observe_group` with each width group's P and Q of a batch, then
    :meth:`write` with the batch's result. Call :meth:`finish` once the replay is done (it writes
    the MCAP's index and footer), or :meth:`abort` when it failed.
    """

    def __init__(
        self, stream: IO[bytes], configs: Sequence[Config], *, source_topics: Collection[str] = ()
    ) -> None:
        from pcavoid._version import __version__

        self.configs = list(configs)
        self.rows = 0
        self.skipped_scans = 0  # frames of batches that are not laser scans: no scan re-logged
        self.scan_topics: list[str] = []  # the topics re-logged as foxglove.LaserScan, in order
        self.copied = 0  # messages of the source copied through (--with-source)
        self.source_problems = ReadProblems()  # what that copy lost (damaged chunks, on every topic)
        # a source copied through brings its own TF tree: /tf_static is then not written twice
        self._own_tf = not ({"/tf", TF_TOPIC} & set(source_topics))
        self._mcap = ChunkedMcap(stream, f"pcavoid {__version__}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._tf_frames: set[str] = set()
        self._slots = _slots(self.configs)
        self._p: dict[tuple[int, int], NDArray[np.uint8]] = {}  # (group, ab index) -> P rows as JSON
        self._q: dict[tuple[int, int, int], NDArray[np.uint8]] = {}  # (group, ab, kernel) -> Q rows
        decision = json.dumps(DECISION_SCHEMA).encode()
        self._decision_schema = self._mcap.schema(DECISION_SCHEMA_NAME, SchemaEncoding.JSONSchema, decision)
        self._scene_ch = [self._proto_channel(scene_topic(c), SceneUpdate) for c in range(len(self.configs))]
        self._decision_ch = [
            self._mcap.channel(decision_topic(c), MessageEncoding.JSON, self._decision_schema)
            for c in range(len(self.configs))
        ]
        self._scenes = [ScenePieces(c, cfg.label) for c, cfg in enumerate(self.configs)]
        self._heads = [
            b'{"config": %d, "label": %s, "topic": ' % (c, json.dumps(cfg.label).encode())
            for c, cfg in enumerate(self.configs)
        ]

    def _proto_channel(self, topic: str, cls: Any) -> int:
        channel = self._channels.get(topic)
        if channel is None:
            name = cls.DESCRIPTOR.full_name
            schema = self._schemas.get(name)
            if schema is None:
                data = file_descriptor_set(cls)
                schema = self._mcap.schema(name, SchemaEncoding.Protobuf, data)
                self._schemas[name] = schema
            channel = self._mcap.channel(topic, MessageEncoding.Protobuf, schema)
            self._channels[topic] = channel
        return channel

    def observe_group(self, work: GroupWork) -> None:
        """Keeps (as JSON text) the P and Q of the configurations of one width group of the batch
        about to be written (the ``observe`` callback of :meth:`Evaluator.evaluate`)."""
        for gi, ai, ki in self._slots:
            if gi != work.index:
                continue
            if (gi, ai) not in self._p:
                self._p[gi, ai] = json_arrays(work.p[ai], PQ_DECIMALS)
            if (gi, ai, ki) not in self._q:
                self._q[gi, ai, ki] = json_arrays(work.q[ki, ai], PQ_DECIMALS)

    def write(self, result: BatchResult) -> None:
        b = result.batch
        times = b.time_ns.astype(np.int64)
        stamps = b.stamp_ns.astype(np.int64)
        stamp_fields = stamp_pieces(stamps)
        scene_stamps = Pieces(len(stamps)).nested(b"\x0a", stamp_fields, stamp_fields.width() > 0).compact()
        scan = b if isinstance(b, ScanBatch) else None
        scan_column: tuple[int, Pieces, NDArray[Any]] | None = None
        if scan is not None:
            tf = self._tf(scan)
            if tf is not None:
                self._mcap.chunk(
                    *single_message(self._proto_channel(TF_TOPIC, FrameTransforms), int(times[0]), tf)
                )
            scan_column = (
                self._proto_channel(scan.topic, LaserScan),
                self._scans(scan, stamp_fields),
                scan.ranges,
            )
        else:
            self.skipped_scans += len(times)
        fields = _batch_fields(result)
        r_json: dict[int, NDArray[np.uint8]] = {}  # R of each frame as JSON, once per width group
        columns = []
        for c in range(len(self.configs)):
            g, ai, ki = self._slots[c]
            if g not in r_json:
                r_json[g] = json_arrays(result.ranges[g], R_DECIMALS)
            p, q = self._p.get((g, ai)), self._q.get((g, ai, ki))
            records = self._records(c, result, fields, r_json[g], p, q)
            scenes = self._scenes[c].messages(
                scene_stamps, result.heading[c], result.r_chosen[c], result.sector[c], result.blocked[c]
            )
            columns.append((self._decision_ch[c], records, self._scene_ch[c], scenes))
        self._p.clear()
        self._q.clear()
        if len(times):
            self._mcap.chunk(*frames_layout(times, stamps, scan_column, columns))
        self.rows += len(times) * len(self.configs)

    def _tf(self, scan: ScanBatch) -> bytes | None:
        if scan.topic not in self.scan_topics:
            self.scan_topics.append(scan.topic)
        if not self._own_tf or scan.frame_id in self._tf_frames or scan.frame_id == BASE_FRAME:
            return None
        self._tf_frames.add(scan.frame_id)
        msg = FrameTransforms()
        tf = msg.transforms.add()
        set_timestamp(tf.timestamp, 0)  # static: valid at every time
        tf.parent_frame_id = BASE_FRAME
        tf.child_frame_id = scan.frame_id
        tf.translation.SetInParent()  # present (zero): readers that want every field get it
        set_yaw(tf.rotation, scan.yaw)
        data: bytes = msg.SerializeToString()
        return data

    def _scans(self, scan: ScanBatch, stamp_fields: Pieces) -> Pieces:
        """Each scan as ``foxglove.LaserScan`` up to its ranges (the last field, packed doubles:
        :func:`frames_layout` writes them): the fields shared by the batch are serialized once,
        and each frame's stamp added (protobuf messages concatenate)."""
        beams = scan.ranges.shape[1]
        msg = LaserScan()
        msg.frame_id = scan.frame_id
        msg.pose.position.SetInParent()
        msg.pose.orientation.w = 1.0
        msg.start_angle = scan.angle_min
        msg.end_angle = scan.angle_min + scan.angle_increment * (beams - 1)
        fixed = msg.SerializeToString()
        ranges_key = field_key(LaserScan.RANGES_FIELD_NUMBER, 2) + varint(8 * beams)
        ts_key = field_key(field_number(LaserScan, "timestamp"), 2)
        stamp = Pieces(len(scan.ranges)).nested(ts_key, stamp_fields).compact()
        return stamp.const(fixed + ranges_key)

    def _records(
        self,
        c: int,
        result: BatchResult,
        fields: dict[str, NDArray[np.uint8]],
        r_json: NDArray[np.uint8],
        p: NDArray[np.uint8] | None,
        q: NDArray[np.uint8] | None,
    ) -> NDArray[np.uint8]:
        """The batch's JSON decision records of configuration ``c``: (F, W) uint8, one width
        (``fields``: the batch's numbers as text, :func:`_batch_fields`)."""
        row = RecordRows(len(result.batch.frame))
        row.text(self._heads[c] + json.dumps(result.batch.topic).encode() + b', "frame": ')
        row.field(fields["frame"])
        row.text(b', "stamp_ns": ')
        row.field(fields["stamp_ns"])
        row.text(b', "sector": ')
        row.field(fields["sector"][c])
        row.text(b', "heading_deg": ')
        row.field(fields["heading_deg"][c])
        for key in ("q_max", "margin", "r_m"):
            row.text(b', "%s": ' % key.encode())
            row.field(fields[key][c])
        row.text(b', "status": ')
        row.field(fields["status"][c])
        row.text(b', "r": ')
        row.field(r_json)
        for name, values in ((b"p", p), (b"q", q)):
            row.text(b', "%s": ' % name)
            if values is None:
                row.text(b"null")
            else:
                row.field(values)
        row.text(b"}")
        return row.build()

    def finish(self) -> None:
        self._mcap.finish()

    def abort(self) -> None:
        self._mcap.abort()


_OK: Final = np.frombuffer(b'     "ok"', np.uint8)  # a record's "status", as wide as "blocked"
_BLOCKED: Final = np.frombuffer(b'"blocked"', np.uint8)


def _batch_fields(result: BatchResult) -> dict[str, NDArray[np.uint8]]:
    """The numbers of a batch's decision records as text fields, every configuration at once:
    ``frame``, ``stamp_ns`` (F, w); ``sector``, ``heading_deg``, ``q_max``, ``margin`` (to
    :data:`PQ_DECIMALS`, as ``q``), ``r_m`` (to :data:`R_DECIMALS`, as ``r``), ``status``
    (C, F, w); ``null`` where no sector."""
    b = result.batch
    none = result.sector < 0
    heading = np.rint(np.degrees(result.heading) * 10.0**HEADING_DECIMALS)
    return {
        "frame": int_fields(b.frame.astype(np.int64)),
        "stamp_ns": int_fields(b.stamp_ns.astype(np.int64)),
        "sector": int_fields(result.sector.astype(np.int64), none),
        "heading_deg": decimal_fields(np.where(none, 0, heading).astype(np.int64), none, HEADING_DECIMALS),
        "q_max": fixed_fields(np.where(none, np.nan, result.q_max), PQ_DECIMALS),
        "margin": fixed_fields(np.where(none, np.nan, result.margin), PQ_DECIMALS),
        "r_m": fixed_fields(np.where(none, np.nan, result.r_chosen), R_DECIMALS),
        "status": np.where(result.blocked[..., None], _BLOCKED, _OK),
    }


def _slots(configs: Sequence[Config]) -> list[tuple[int, int, int]]:
    """(width group, (alpha, beta) index, kernel index) of each configuration, as the Evaluator
    groups them (:attr:`Evaluator.slots`: groups, pairs and kernels in order of appearance)."""
    widths: list[float] = []
    pairs: list[list[tuple[float, float]]] = []
    kernels: list[list[Any]] = []
    slots = []
    for cfg in configs:
        if cfg.sector_width_deg not in widths:
            widths.append(cfg.sector_width_deg)
            pairs.append([])
            kernels.append([])
        g = widths.index(cfg.sector_width_deg)
        if (cfg.alpha, cfg.beta) not in pairs[g]:
            pairs[g].append((cfg.alpha, cfg.beta))
        if cfg.kernel not in kernels[g]:
            kernels[g].append(cfg.kernel)
        slots.append((g, pairs[g].index((cfg.alpha, cfg.beta)), kernels[g].index(cfg.kernel)))
    return slots


def copy_source(writer: FoxgloveWriter, log: Path) -> int:
    """``--with-source``: every message of ``log`` but the scan topics re-logged (as
    ``foxglove.LaserScan``), copied unchanged with its schema and channel; how many. What the
    copy lost (a damaged chunk's messages, on any topic) is in ``writer.source_problems``."""
    from pcavoid.io.passthrough import SourceLog, copy_into

    target = MessageChunks(writer._mcap)
    with SourceLog(log) as source:
        n = copy_into(target, source.messages(skip_topics=writer.scan_topics))
        writer.source_problems = source.problems
    target.flush()
    return n


@contextlib.contextmanager
def open_foxglove(path: Path, context: SinkContext) -> Iterator[FoxgloveWriter]:
    """The ``.mcap`` sink: a :class:`FoxgloveWriter` into ``path``, atomically, with
    ``--with-source`` the log's other topics, and ``<stem>.layout.json`` beside it (a layout for
    Foxglove and Lichtblick: :mod:`pcavoid.outputs.foxglove.layout`)."""
    from pcavoid.outputs.foxglove.layout import write_layout

    topics: list[str] = []
    if context.with_source:
        from pcavoid.io.passthrough import SourceLog

        with SourceLog(context.log) as source:
            topics = source.topics()
    with atomic_binary(path) as stream:
        writer = FoxgloveWriter(stream, context.run.configs, source_topics=topics)
        try:
            yield writer
            if context.with_source:
                writer.copied = copy_source(writer, context.log)
                if context.strict:
                    from pcavoid.frames.pipeline import refuse_damaged

                    refuse_damaged(context.log, writer.source_problems.counts)
        except BaseException:
            writer.abort()
            raise
        writer.finish()
    extra = [t for t in (WORLD_TOPIC,) if t in topics]  # a kept simulated run's world
    write_layout(path, [*writer.scan_topics, *extra], [c.label for c in context.run.configs])
