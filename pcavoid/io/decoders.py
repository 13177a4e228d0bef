"""Which decoder reads the scans of a channel: one table, by message type (:data:`SCAN_DECODERS`).

As the mcap library's decoder factories do (``DecoderFactory.decoder_for(message_encoding,
schema)``), an entry makes the decoder of a channel from its message encoding and what the log
says of the type (its definition, or a protobuf schema), and refuses an encoding it does not
read; it also knows the largest payload worth decoding. :func:`scan_decoding` looks a type up.
A new scan type is one new entry.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Final

from pcavoid.errors import DecodeError
from pcavoid.io.cloud import CLOUD_TYPES, cloud_to_fields
from pcavoid.io.foxglove import FOXGLOVE_TYPES, json_decoder, protobuf_decoder
from pcavoid.io.laserscan import LASERSCAN_TYPES, Fields, make_decoder, make_message_decoder
from pcavoid.io.limits import payload_limit
from pcavoid.io.reader import Channel

#: A scan decoder: one payload to the LaserScan fields (:class:`DecodeError` when it does not decode).
Decoder = Callable[[bytes | memoryview], Fields]
#: The heights (z_min, z_max) of a cloud's points that make its planar scan.
ZBand = tuple[float, float]
FULL_BAND: Final = (-math.inf, math.inf)


@dataclass(frozen=True)
class ScanDecoding:
    """How the scans of one message type are decoded.

    ``factories`` make a channel's decoder, by message encoding (raising :class:`DecodeError`
    when its definition or schema is refused); ``unsupported`` is the error for any other
    encoding (``{encoding!r}`` filled in); ``beam_bytes`` gives the payload bytes per beam that
    bound a message worth decoding, from the encoding and whether the fast path reads it
    (``None``: no bound by beams).
    """

    factories: Mapping[str, Callable[[Channel, ZBand], Decoder]]
    unsupported: str
    beam_bytes: Callable[[str, bool], int | None]

    def decoder(self, ch: Channel, z_band: ZBand = FULL_BAND) -> Decoder:
        """The decoder of ``ch``; :class:`DecodeError` for an encoding or definition refused."""
        make = self.factories.get(ch.encoding)
        if make is None:
            raise DecodeError(self.unsupported.format(encoding=ch.encoding))
        return make(ch, z_band)

    def payload_limit(self, ch: Channel, fast: bool, max_beams: int) -> int | None:
        """The largest payload of ``ch`` worth decoding (``None``: none, the chunk limit bounds it)."""
        per_beam = self.beam_bytes(ch.encoding, fast)
        return None if per_beam is None else payload_limit(max_beams, per_beam)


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


_ROS_ENCODINGS: Final = ("cdr", "ros1")
_ROS_UNSUPPORTED: Final = "message encoding {encoding!r} is not supported (expected cdr or ros1)"

#: sensor_msgs/LaserScan: the fast path when the definition is the standard one, else rosbags.
LASERSCAN: Final = ScanDecoding(
    factories=dict.fromkeys(
        _ROS_ENCODINGS, lambda ch, _z: make_decoder(ch.msgtype, ch.msgdef, ch.encoding, ch.digest)
    ),
    unsupported=_ROS_UNSUPPORTED,
    beam_bytes=lambda _encoding, fast: 8 if fast else 16,
)
#: foxglove.LaserScan, JSON or protobuf: float64 ranges and intensities; JSON spells them out.
FOXGLOVE: Final = ScanDecoding(
    factories={
        "json": lambda _ch, _z: json_decoder(),
        "protobuf": lambda ch, _z: protobuf_decoder(ch.schema_data),
    },
    unsupported="message encoding {encoding!r} of foxglove.LaserScan is not supported (json, protobuf)",
    beam_bytes=lambda encoding, _fast: 64 if encoding == "json" else 16,
)
#: sensor_msgs/PointCloud2, the points of a height band as a scan: points, not beams, so no
#: bound by beams (the chunk limit bounds them).
CLOUD: Final = ScanDecoding(
    factories=dict.fromkeys(
        _ROS_ENCODINGS, lambda ch, z: _cloud_decoder(ch.msgtype, ch.msgdef, ch.encoding, z)
    ),
    unsupported=_ROS_UNSUPPORTED,
    beam_bytes=lambda _encoding, _fast: None,
)

#: Message type -> how its scans are decoded.
SCAN_DECODERS: Final[Mapping[str, ScanDecoding]] = {
    **dict.fromkeys(sorted(LASERSCAN_TYPES - FOXGLOVE_TYPES), LASERSCAN),
    **dict.fromkeys(sorted(FOXGLOVE_TYPES), FOXGLOVE),
    **dict.fromkeys(sorted(CLOUD_TYPES), CLOUD),
}


def scan_decoding(msgtype: str) -> ScanDecoding:
    """The entry of ``msgtype`` in :data:`SCAN_DECODERS`. A type the table does not name is read
    as a LaserScan (the readers choose scan topics by type; a caller's other type meets the
    LaserScan decoder and its errors, as it always has)."""
    return SCAN_DECODERS.get(msgtype, LASERSCAN)
