"""The table of scan decoders (pcavoid/io/decoders.py): every scan type the readers choose has
an entry, and an encoding an entry does not read is refused with its message."""

from __future__ import annotations

import pytest

from pcavoid.errors import DecodeError
from pcavoid.io.cloud import CLOUD_TYPES
from pcavoid.io.decoders import CLOUD, FOXGLOVE, LASERSCAN, SCAN_DECODERS, scan_decoding
from pcavoid.io.laserscan import LASERSCAN_TYPES, decode_cdr_fast, decode_ros1_fast
from pcavoid.io.reader import Channel


def test_every_scan_type_has_one_entry() -> None:
    assert set(SCAN_DECODERS) == LASERSCAN_TYPES | CLOUD_TYPES
    assert scan_decoding("foxglove.LaserScan") is FOXGLOVE
    assert all(scan_decoding(t) is CLOUD for t in CLOUD_TYPES)
    assert scan_decoding("pkg/msg/Other") is LASERSCAN  # as the readers always read it


@pytest.mark.parametrize(
    ("msgtype", "encoding", "message"),
    [
        (
            "sensor_msgs/msg/LaserScan",
            "json",
            "message encoding 'json' is not supported (expected cdr or ros1)",
        ),
        (
            "sensor_msgs/msg/PointCloud2",
            "xyz",
            "message encoding 'xyz' is not supported (expected cdr or ros1)",
        ),
        (
            "foxglove.LaserScan",
            "cdr",
            "message encoding 'cdr' of foxglove.LaserScan is not supported (json, protobuf)",
        ),
    ],
)
def test_an_encoding_not_read_is_refused(msgtype: str, encoding: str, message: str) -> None:
    with pytest.raises(DecodeError) as caught:
        scan_decoding(msgtype).decoder(Channel(1, "/t", msgtype, encoding))
    assert str(caught.value) == message


def test_the_standard_laserscan_gets_the_fast_path_and_its_payload_limit() -> None:
    for encoding, fast in (("cdr", decode_cdr_fast), ("ros1", decode_ros1_fast)):
        ch = Channel(1, "/scan", "sensor_msgs/msg/LaserScan", encoding)
        assert LASERSCAN.decoder(ch) is fast
        fast_limit, slow_limit = (LASERSCAN.payload_limit(ch, f, 100) or 0 for f in (True, False))
        assert 0 < fast_limit < slow_limit
    assert CLOUD.payload_limit(Channel(1, "/c", "sensor_msgs/msg/PointCloud2", "cdr"), False, 100) is None
