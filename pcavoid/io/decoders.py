"""Which decoder reads the scans of a channel, by message type and encoding."""

from __future__ import annotations

import math
from collections.abc import Callable

from pcavoid.errors import DecodeError
from pcavoid.io.cloud import CLOUD_TYPES, cloud_to_fields
from pcavoid.io.foxglove import FOXGLOVE_TYPES, json_decoder, protobuf_decoder
from pcavoid.io.laserscan import Fields, make_decoder, make_message_decoder
from pcavoid.io.limits import payload_limit
from pcavoid.io.reader import Channel


def decoder_for(
    ch: Channel, z_band: tuple[float, float] = (-math.inf, math.inf)
) -> Callable[[bytes | memoryview], Fields]:
    """The scan decoder of a channel: LaserScan (fast path or rosbags), Foxglove, or a cloud."""
    if ch.msgtype in CLOUD_TYPES:
        return _cloud_decoder(ch.msgtype, ch.msgdef, ch.encoding, z_band)
    if ch.msgtype in FOXGLOVE_TYPES:
        return foxglove_decoder(ch)
    return make_decoder(ch.msgtype, ch.msgdef, ch.encoding, ch.digest)


def foxglove_decoder(ch: Channel) -> Callable[[bytes | memoryview], Fields]:
    if ch.encoding == "json":
        return json_decoder()
    if ch.encoding == "protobuf":
        return protobuf_decoder(ch.schema_data)
    raise DecodeError(
        f"message encoding {ch.encoding!r} of foxglove.LaserScan is not supported (json, protobuf)"
    )


def _cloud_decoder(
    msgtype: str, msgdef: str, encoding: str, z_band: tuple[float, float]
) -> Callable[[bytes | memoryview], Fields]:
    decode_msg = make_message_decoder(msgtype, msgdef, encoding)

    def decode(data: bytes | memoryview) -> Fields:
        try:
            return cloud_to_fields(decode_msg(data), *z_band)
        except (AttributeError, TypeError, ValueError) as err:
            raise DecodeError(f"message does not decode as {msgtype}: {err}") from err

    return decode


def _payload_limit(ch: Channel, fast: bool, max_beams: int) -> int | None:
    """The largest payload of ``ch`` worth decoding: ``None`` for clouds (points, not beams;
    the chunk limit bounds them)."""
    if ch.msgtype in CLOUD_TYPES:
        return None
    if ch.msgtype in FOXGLOVE_TYPES:  # float64 ranges and intensities; JSON spells them out
        return payload_limit(max_beams, 64 if ch.encoding == "json" else 16)
    return payload_limit(max_beams, 8 if fast else 16)
