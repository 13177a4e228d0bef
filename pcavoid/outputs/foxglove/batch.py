"""One replay batch's messages as a chunk's data: the scenes, the decision records, the scans."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.ArrowPrimitive_pb2 import ArrowPrimitive
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.SpherePrimitive_pb2 import SpherePrimitive
from numpy.typing import NDArray

from pcavoid.outputs.foxglove.chunks import MESSAGE_HEAD_DTYPE, Indexed, message_heads
from pcavoid.outputs.foxglove.json_fields import SPACE
from pcavoid.outputs.foxglove.protobuf import Pieces, field_key, field_number, nested_field, varint
from pcavoid.outputs.foxglove.schema import BASE_FRAME, BLOCKED_RGBA, MAX_ARROW_M, PALETTE


class ScenePieces:
    """One configuration's ``SceneUpdate``, serialized from bytes made once: per frame only the
    entity's timestamp, the arrow's orientation and length vary (fixed-size doubles)."""

    def __init__(self, config: int, label: str) -> None:
        entity = SceneEntity()
        entity.frame_id = BASE_FRAME
        entity.id = f"c{config}"
        entity.frame_locked = True
        entity.lifetime.SetInParent()  # zero: until the next update replaces it
        meta = entity.metadata.add()
        meta.key, meta.value = "label", label
        self.fixed = entity.SerializeToString()
        arrow = ArrowPrimitive()
        arrow.shaft_diameter = 0.04
        arrow.head_length = 0.15
        arrow.head_diameter = 0.1
        arrow.color.r, arrow.color.g, arrow.color.b = PALETTE[config % len(PALETTE)]
        arrow.color.a = 1.0
        self.arrow_rest = arrow.SerializeToString()
        # pose {position {} orientation {z w}}, then shaft_length: 4 + 2 + 2 + 18 + 9 bytes
        self.pose_head = field_key(field_number(ArrowPrimitive, "pose"), 2) + varint(2 + 2 + 18)
        self.pose_head += nested_field(1, b"") + field_key(2, 2) + varint(18)
        self.arrow_head = field_key(field_number(SceneEntity, "arrows"), 2)
        self.arrow_head += varint(len(self.pose_head) + 18 + 9 + len(self.arrow_rest))
        self.shaft_key = field_key(field_number(ArrowPrimitive, "shaft_length"), 1)
        sphere = SpherePrimitive()
        sphere.pose.position.SetInParent()
        sphere.pose.orientation.w = 1.0
        sphere.size.x = sphere.size.y = sphere.size.z = 0.3
        sphere.color.r, sphere.color.g, sphere.color.b, sphere.color.a = BLOCKED_RGBA
        self.sphere = nested_field(field_number(SceneEntity, "spheres"), sphere.SerializeToString())
        self.entity_key = field_key(field_number(SceneUpdate, "entities"), 2)

    def messages(
        self,
        stamps: Pieces,
        heading: NDArray[np.float64],
        r_chosen: NDArray[np.float64],
        sector: NDArray[np.intp],
        blocked: NDArray[np.bool_],
    ) -> Pieces:
        """One serialized ``SceneUpdate`` per frame (``stamps``: each frame's timestamp fields)."""
        frames = len(heading)
        length = np.where(np.isfinite(r_chosen) & (r_chosen > 0), np.minimum(r_chosen, MAX_ARROW_M), 1.0)
        doubles = np.empty((frames, 3), "<f8")
        doubles[:, 0] = np.sin(heading / 2)
        doubles[:, 1] = np.cos(heading / 2)
        doubles[:, 2] = np.maximum(length - 0.15, 0.05)
        raw = doubles.view(np.uint8)
        chosen = sector >= 0
        entity = Pieces(frames)
        entity.extend(stamps).const(self.fixed)  # stamps: the field (key, length, fields), or none
        entity.const(self.arrow_head + self.pose_head + b"\x19", chosen).rows(raw[:, 0:8], chosen)
        entity.const(b"\x21", chosen).rows(raw[:, 8:16], chosen)
        entity.const(self.shaft_key, chosen).rows(raw[:, 16:24], chosen).const(self.arrow_rest, chosen)
        entity.const(self.sphere, blocked)
        return Pieces(frames).nested(self.entity_key, entity)


def frames_layout(
    log: NDArray[np.int64],
    publish: NDArray[np.int64],
    scan: tuple[int, Pieces, NDArray[Any]] | None,
    configs: Sequence[tuple[int, NDArray[np.uint8], int, Pieces]],
) -> tuple[NDArray[np.uint8], list[Indexed], Callable[[], None] | None]:
    """A batch's messages as a chunk's data, frame by frame: the scan, then per configuration its
    decision record and its scene (``scan``: its channel, each message but its ranges, the
    ranges (F, beams); ``configs``: decision channel, the records (F, W) uint8, scene channel,
    the scenes' protobuf).

    Every frame takes one row of one width, in which the big parts have fixed columns: the
    scan's ranges (its last field) start the row, and each decision record's JSON (a
    configuration's records have one width) follows at a fixed column. What lies between (a
    record's head, the scene before it; after the last record: the last scene, the next frame's
    scan up to its ranges) ends at a fixed column, and spaces after a record's JSON take up the
    difference. The first frame's scan up to its ranges comes before the rows. The ranges
    themselves are left to the returned ``fill``, which the writer's thread calls before it
    compresses the chunk."""
    frames = len(log)
    head = MESSAGE_HEAD_DTYPE.itemsize
    scenes = [
        Pieces(frames).rows(message_heads(ch, log, publish, scene.width())).extend(scene)
        for _, _, ch, scene in configs
    ]
    between: list[Pieces] = [Pieces(frames), *scenes]  # each before a record's head; the last after all
    lead = np.empty(0, np.uint8)
    beams = 0
    if scan is not None:
        channel, pieces, ranges = scan
        beams = 8 * ranges.shape[1]
        start = Pieces(frames).rows(message_heads(channel, log, publish, pieces.width() + beams))
        start.extend(pieces)
        first = start.first()
        lead_row = np.empty((1, int(first.width()[0])), np.uint8)
        first.put(lead_row, lead_row.shape[1])
        lead = lead_row[0]
        last_scene = between[-1].width()
        between[-1].extend(start.shifted(-1))
    widths = [p.width() + (head if c < len(configs) else 0) for c, p in enumerate(between)]
    ends, col = [], beams
    for c, width in enumerate(widths):
        col += int(width.max(initial=0))
        ends.append(col)  # where what lies before record c (c < C) ends
        if c < len(configs):
            col += configs[c][1].shape[1]
    row = ends[-1] = -(-col // 8) * 8  # whole doubles: the rows of ranges aligned (faster)
    raw = np.empty(8 + len(lead) + frames * row, np.uint8)
    skip = -(raw.ctypes.data + len(lead)) % 8
    data = raw[skip : skip + len(lead) + frames * row]
    data[: len(lead)] = lead
    out = data[len(lead) :].reshape(frames, row)
    fill = None
    if scan is not None:
        ranges_at, ranges = out[:, :beams], scan[2]

        def fill() -> None:  # the scans' ranges, the bulk of the bytes: on the writer's thread
            try:
                np.copyto(ranges_at.view("<f8"), ranges)
            except ValueError:  # a view of the rows as doubles is not possible here
                ranges_at[:] = ranges.astype("<f8").view(np.uint8).reshape(frames, beams)

    base = len(lead) + np.arange(frames, dtype=np.int64) * row
    indexes: list[Indexed] = []
    if scan is not None:
        at = np.concatenate([[0], (base + row - widths[-1] + last_scene)[:-1]])
        indexes.append(Indexed(scan[0], log, at.astype(np.int64)))
    for c, piece in enumerate(between):
        if c < len(configs):
            channel, records, _, _ = configs[c]
            json_end = ends[c] + records.shape[1]
            next_start = ends[c + 1] - widths[c + 1]
            piece.rows(message_heads(channel, log, publish, next_start - ends[c]))
            out[:, json_end : ends[c + 1]] = SPACE
        piece.put(out, ends[c])
        if c > 0:
            indexes.append(Indexed(configs[c - 1][2], log, base + ends[c] - widths[c]))
        if c < len(configs):
            indexes.append(Indexed(configs[c][0], log, base + ends[c] - head))
    for c, (_, records, _, _) in enumerate(configs):  # after the pieces: spaces they spilt are covered
        out[:, ends[c] : ends[c] + records.shape[1]] = records
    return data, indexes, fill
