"""One of each: the chunk decompressor every reader uses, the magic bytes of the formats, the
name spellings, a library error as one line."""

from __future__ import annotations

import bz2
import re
import struct
from pathlib import Path

import lz4.frame
import pytest
import zstandard

from pcavoid.io import mcap_chunks, mcap_scan, ros1_chunks, ros1_records
from pcavoid.io.decompress import DecompressError, decompress, too_large
from pcavoid.io.limits import MAX_CHUNK_BYTES
from pcavoid.io.names import normalize_frame_id, normalize_msgtype
from pcavoid.io.ros1_salvage import Ros1SalvageReader
from pcavoid.text import one_line

from .conftest import REPO

PAYLOAD = bytes(range(256)) * 40  # 10,240 bytes
PACKED = {
    "none": PAYLOAD,
    "": PAYLOAD,
    "zstd": zstandard.ZstdCompressor().compress(PAYLOAD),
    "lz4": lz4.frame.compress(PAYLOAD),
    "bz2": bz2.compress(PAYLOAD),
}


@pytest.mark.parametrize("compression", sorted(PACKED))
def test_decompress_gives_exactly_the_declared_bytes(compression: str) -> None:
    assert bytes(decompress(compression, PACKED[compression], len(PAYLOAD))) == PAYLOAD
    assert bytes(decompress(compression, memoryview(PACKED[compression]), len(PAYLOAD))) == PAYLOAD


@pytest.mark.parametrize(
    ("compression", "data", "size", "reason"),
    [
        ("none", b"abc", 5, "decompresses to 3 bytes, not the declared 5"),
        ("lz4", PACKED["lz4"], 4096, "decompresses to 4097+ bytes, not the declared 4096"),
        ("bz2", PACKED["bz2"], 4096, "decompresses to 4097+ bytes, not the declared 4096"),
        ("lz4", PACKED["lz4"], 20_000, "decompresses to 10240 bytes, not the declared 20000"),
        ("zstd", PACKED["zstd"], 4096, "its zstd frame holds 10240 bytes, not the declared 4096"),
        ("lz4", b"not lz4 at all", 10, "lz4 data is damaged ("),
        ("bz2", b"not bz2 at all", 10, "bz2 data is damaged (Invalid data stream)"),
        ("zstd", b"not zstd at all", 10, "zstd data is damaged ("),
        ("brotli", b"", 0, "compression 'brotli' is not supported"),
        ("none", b"", MAX_CHUNK_BYTES + 1, too_large(MAX_CHUNK_BYTES + 1)),
    ],
)
def test_decompress_refuses_with_the_reason(compression: str, data: bytes, size: int, reason: str) -> None:
    with pytest.raises(DecompressError) as caught:
        decompress(compression, data, size)
    assert str(caught.value).startswith(reason)
    assert "\n" not in str(caught.value)
    assert isinstance(caught.value, ValueError)  # what the readers catch


def test_the_limit_is_the_callers_and_is_checked_before_the_data() -> None:
    with pytest.raises(
        DecompressError, match=r"^declares an uncompressed size of 10240 bytes \(more than the 0 MiB"
    ):
        decompress("lz4", b"never looked at", len(PAYLOAD), limit=1000)
    assert len(decompress("lz4", PACKED["lz4"], len(PAYLOAD), limit=len(PAYLOAD))) == len(PAYLOAD)


def test_every_reader_decompresses_with_the_one_decompressor() -> None:
    for module in (mcap_chunks, ros1_chunks, mcap_scan, ros1_records):
        assert module.decompress is decompress, module.__name__
    importing = re.compile(r"^\s*(?:import|from)\s+(?:zstandard|lz4|bz2)\b", re.M)
    decompressors = sorted(
        str(p.relative_to(REPO))
        for p in (REPO / "pcavoid").rglob("*.py")
        if importing.search(p.read_text(encoding="utf-8"))
    )
    assert decompressors == ["pcavoid/io/decompress.py"]


def test_the_magic_bytes_are_written_once() -> None:
    """The magics of MCAP, ROS 1 bags and SQLite are spelled in io/magic.py alone (the sniffing
    of open_log and the readers' own checks import them)."""
    magic = re.compile(r"""b["'](?:\\x89MCAP|#ROSBAG V|#ROSRECORD V|SQLite format 3)""")
    spelling = sorted(
        str(p.relative_to(REPO))
        for p in (REPO / "pcavoid").rglob("*.py")
        if magic.search(p.read_text(encoding="utf-8"))
    )
    assert spelling == ["pcavoid/io/magic.py"]


def _record(fields: dict[bytes, bytes], data: bytes) -> bytes:
    header = b"".join(struct.pack("<I", len(k) + 1 + len(v)) + k + b"=" + v for k, v in fields.items())
    return struct.pack("<I", len(header)) + header + struct.pack("<I", len(data)) + data


def test_the_salvage_reader_reads_what_the_indexed_readers_read(tmp_path: Path) -> None:
    """An lz4 chunk whose stream stops after its last block (no end mark) but holds the declared
    bytes: read by the salvage reader as by the indexed ones (one decompressor, one contract);
    an unknown compression is still the salvage reader's own kind of damage."""
    conn = _record(
        {b"conn": struct.pack("<I", 3), b"op": b"\x07", b"topic": b"/t"},
        b"".join(struct.pack("<I", len(x)) + x for x in (b"type=std_msgs/String", b"md5sum=abc")),
    )
    message = _record(
        {b"conn": struct.pack("<I", 3), b"op": b"\x02", b"time": struct.pack("<II", 1, 5)}, b"one"
    )
    body = conn + message
    cut = lz4.frame.compress(body, content_checksum=False)[:-4]  # the end mark dropped
    with pytest.raises(RuntimeError):
        lz4.frame.decompress(cut)  # the library's one-shot call refuses it
    assert decompress("lz4", cut, len(body)) == body

    def chunk(compression: bytes, data: bytes) -> bytes:
        return _record(
            {b"compression": compression, b"op": b"\x05", b"size": struct.pack("<I", len(body))}, data
        )

    path = tmp_path / "cut.bag"
    path.write_bytes(b"#ROSBAG V2.0\n" + chunk(b"lz4", cut) + chunk(b"zstd", zstandard.compress(body)))
    reader = Ros1SalvageReader(path)
    assert [(c.topic, t, bytes(d)) for c, t, d in reader.messages()] == [("/t", 1_000_000_005, b"one")]
    assert reader.report.damaged == {"unknown compression": 1}


def test_one_line_of_an_error() -> None:
    assert one_line(ValueError("  first  \n\n second \nthird")) == "first"
    assert one_line(ValueError("\n first\t\n second \nthird"), 2) == "first second"
    assert one_line(ValueError("only"), 2) == "only"
    assert one_line(KeyError()) == "KeyError"
    assert one_line(OSError(" \n ")) == "OSError"
    assert one_line(ValueError("x" * 50), limit=50) == "x" * 50
    assert one_line(ValueError("x" * 51 + "\nmore"), 2, limit=50) == "x" * 47 + "..."


def test_names_are_spelled_one_way() -> None:
    assert normalize_msgtype("sensor_msgs/LaserScan") == "sensor_msgs/msg/LaserScan"
    for same in ("sensor_msgs/msg/LaserScan", "foxglove.LaserScan", "LaserScan", "a/b/c/d"):
        assert normalize_msgtype(same) == same
    assert normalize_frame_id("/base_link") == normalize_frame_id("base_link") == "base_link"
    assert normalize_frame_id("//laser/front") == "laser/front"
    assert normalize_frame_id("") == ""


def test_frame_ids_are_normalized_in_one_place() -> None:
    """The readers spell a frame id through :func:`normalize_frame_id` only."""
    stray = sorted(
        str(p.relative_to(REPO))
        for p in (REPO / "pcavoid" / "io").rglob("*.py")
        if p.name != "names.py" and 'lstrip("/")' in p.read_text(encoding="utf-8")
    )
    assert stray == []
