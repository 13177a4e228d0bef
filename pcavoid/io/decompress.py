"""The one chunk decompressor of every reader (MCAP chunks, ROS 1 chunks, indexed or salvaged).

One contract: a compression name, the compressed bytes, the uncompressed size the chunk
declares and a limit in; the uncompressed bytes, exactly that size, out, or a
:class:`DecompressError` whose text is the reason (each reader words and counts it its own way).
The one place that imports the compression libraries: the MCAP writer's zstd compressor is
here too (:func:`zstd_compressor`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pcavoid.io.limits import MAX_CHUNK_BYTES
from pcavoid.text import one_line


class DecompressError(ValueError):
    """A chunk's records cannot be had; the message is the reason (``declares ...``, ``lz4 data
    is damaged (...)``)."""


def too_large(size: int, limit: int = MAX_CHUNK_BYTES) -> str:
    """Why a chunk of ``size`` bytes is not read (the words of every reader)."""
    return f"declares an uncompressed size of {size} bytes (more than the {limit >> 20} MiB limit)"


def decompress(
    compression: str, data: bytes | memoryview, size: int, limit: int = MAX_CHUNK_BYTES
) -> bytes | memoryview:
    """The ``size`` bytes that ``data``, compressed with ``compression`` (``none`` or ``""``,
    ``zstd``, ``lz4`` or ``bz2``), holds; :class:`DecompressError` with the reason otherwise.

    A size above ``limit`` is refused before anything is allocated for it, and the decompressors
    are told to stop at ``size`` + 1 bytes, whatever the compressed data claims: a damaged or
    hostile chunk (a "zstd bomb") cannot make pcavoid allocate more than the limit. Only the
    size is checked: an lz4 or bz2 stream that ends early, or goes on past ``size`` + 1 bytes,
    is read as far as that (MCAP's CRC, where a chunk has one, is the caller's to check).
    """
    if size > limit:
        raise DecompressError(too_large(size, limit))
    cap = size + 1
    try:
        if compression in ("", "none"):
            out: bytes | memoryview = data
        elif compression == "zstd":
            import zstandard

            declared = zstandard.frame_content_size(bytes(data[:18]))
            if declared not in (-1, size):  # -1: the frame does not say
                raise DecompressError(f"its zstd frame holds {declared} bytes, not the declared {size}")
            out = zstandard.ZstdDecompressor().decompress(data, max_output_size=max(size, 1))
        elif compression == "lz4":
            import lz4.frame

            out = lz4.frame.LZ4FrameDecompressor().decompress(bytes(data), max_length=cap)
        elif compression == "bz2":
            import bz2

            out = bz2.BZ2Decompressor().decompress(bytes(data), max_length=cap)
        else:
            raise DecompressError(f"compression {compression!r} is not supported")
    except DecompressError:
        raise
    except Exception as err:  # zstd/lz4/bz2 errors on damaged data
        raise DecompressError(f"{compression} data is damaged ({one_line(err)})") from err
    if len(out) != size:
        raise DecompressError(
            f"decompresses to {len(out)}{'+' if len(out) == cap else ''} bytes, not the declared {size}"
        )
    return out


def zstd_compressor(level: int, *, checksum: bool = False) -> Callable[[Any], bytes]:
    """A zstd compressor at ``level`` (negative: faster): a buffer in, one zstd frame (with its
    content size, and with ``checksum`` the content's checksum, which decompressors check) out;
    calls from one thread at a time (any thread)."""
    import zstandard

    compressor = zstandard.ZstdCompressor(level=level, write_checksum=checksum)
    compress: Callable[[Any], bytes] = compressor.compress
    return compress
