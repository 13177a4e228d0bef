"""PGM map images (binary P5 and plain P2), read within fixed bounds of memory and time.

A map image is untrusted input: its header can declare any size, and plain text can be made
of anything. The cells are bounded before anything is allocated for them (at most
``MAX_MAP_CELLS``), a binary image is read for the bytes its header declares and no more, and
a plain image is parsed as it is read, in blocks of ``BLOCK_BYTES``, straight into the pixel
array: it never exists as a list of values (120 MB of P2 text was 2.3 GB that way). Memory
is the pixels (one or two bytes a cell) and a block's work; docs/bad-inputs.md lists the
limits.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO, Final

import numpy as np
from numpy.typing import NDArray

from pcavoid.errors import LogError
from pcavoid.io.inputs import open_regular
from pcavoid.io.yamlparse import brief

#: The most bytes of a map image read (a 10^4 x 10^4 map is 100 MB in P5, 200-600 MB in P2).
MAX_IMAGE_BYTES: Final = 512 << 20
#: The most cells a map may have: 10^4 x 10^4 (500 m x 500 m at 5 cm).
MAX_MAP_CELLS: Final = 100_000_000
#: The header (magic, width, height, maxval and their comments) lies in the first 1 MiB.
HEADER_BYTES: Final = 1 << 20
#: Plain (P2) text is parsed in blocks of this many bytes.
BLOCK_BYTES: Final = 1 << 20
#: The longest pixel value of a plain image, in characters (65535 is 5; leading zeros allowed).
MAX_TOKEN_CHARS: Final = 4096
#: Digits of a value summed exactly (int64); a digit further left that is not 0 is out of range.
_PLACES: Final = 18

_SPACE = np.zeros(256, dtype=bool)
_SPACE[list(b" \t\n\r\x0b\x0c")] = True  # what bytes.split() splits on
_COMMENT = re.compile(rb"#[^\n\r]*")
_POWERS = 10 ** np.arange(_PLACES, dtype=np.int64)

Pixels = NDArray[np.uint8] | NDArray[np.uint16]


def read_pgm(path: Path) -> tuple[NDArray[np.uint16], int]:
    """The pixels (H, W) of a PGM image, row 0 at the top, and its maxval.

    Reads binary (P5, 8 or 16 bits per pixel, big-endian) and plain (P2) PGM; raises
    :class:`LogError` naming the file when it is not PGM, is truncated or is out of bounds.
    """
    pixels, maxval = read_pixels(path)
    return pixels.astype(np.uint16), maxval


def read_pixels(path: Path) -> tuple[Pixels, int]:
    """As :func:`read_pgm`, in the narrowest type: uint8 when maxval < 256 (and for P5 a view of
    the bytes read, big-endian for 16 bits), so that a map costs one or two bytes a cell."""
    with _open(path) as f:
        head = _read_upto(f, HEADER_BYTES)
        magic = head[:2]
        if magic not in (b"P5", b"P2"):
            other = {b"P1": "a PBM", b"P4": "a PBM", b"P3": "a PPM", b"P6": "a PPM"}.get(magic)
            what = f"{other} image, not a grey PGM" if other else "not a PGM image"
            raise LogError(f"{path}: {what} (pcavoid reads P5 and P2 PGM map images)")
        try:
            (width, height, maxval), pos = _pgm_header(head, path)
        except LogError:
            if len(head) == HEADER_BYTES:  # the file goes on: not cut, just not a header
                raise LogError(
                    f"{path}: not a PGM image: no complete header in its first {HEADER_BYTES >> 20} MiB"
                ) from None
            raise
        if width * height > MAX_MAP_CELLS:
            raise LogError(
                f"{path}: {width} x {height} cells, more than the {MAX_MAP_CELLS:,} a map may have"
                " (crop it, or use a coarser resolution)"
            )
        if magic == b"P5":
            pixels = _binary(f, head[pos + 1 :], path, width, height, maxval)
        else:
            pixels = _plain(f, head[pos:], path, width, height, maxval)
    return pixels.reshape(height, width), maxval


def _pgm_header(data: bytes, path: Path) -> tuple[tuple[int, int, int], int]:
    """(width, height, maxval) and the offset of the whitespace byte that ends the header."""
    pos = 2
    fields: list[int] = []
    names = ("width", "height", "maxval")
    while len(fields) < 3:
        while pos < len(data) and (data[pos : pos + 1].isspace() or data[pos : pos + 1] == b"#"):
            if data[pos : pos + 1] == b"#":
                while pos < len(data) and data[pos : pos + 1] not in (b"\n", b"\r"):
                    pos += 1
            else:
                pos += 1
        start = pos
        while pos < len(data) and data[pos : pos + 1].isdigit() and pos - start < 12:
            pos += 1
        if pos == start:
            if pos >= len(data):
                raise LogError(
                    f"{path}: truncated PGM image: the header ends before its {names[len(fields)]}"
                )
            raise LogError(f"{path}: not a PGM image: the header's {names[len(fields)]} is not a number")
        fields.append(int(data[start:pos]))
    width, height, maxval = fields
    if width < 1 or height < 1:
        raise LogError(f"{path}: bad PGM image: {width} x {height} pixels")
    if not 1 <= maxval <= 65535:
        raise LogError(f"{path}: bad PGM image: maxval {maxval} is not in 1-65535")
    if pos >= len(data) or not data[pos : pos + 1].isspace():
        raise LogError(f"{path}: truncated PGM image: nothing follows the header")
    return (width, height, maxval), pos


def _open(path: Path) -> BinaryIO:
    """The file, opened for reading once it is known to be a regular file (a FIFO would block)."""
    return open_regular(path, LogError, "a map image is a PGM file")


def _read_upto(f: BinaryIO, n: int) -> bytes:
    out = f.read(n)
    return out if out is not None else b""


def _binary(f: BinaryIO, have: bytes, path: Path, width: int, height: int, maxval: int) -> Pixels:
    """The pixels of a P5 image: exactly the bytes its header declares, read into one buffer."""
    depth = 1 if maxval < 256 else 2
    need = width * height * depth
    buf = np.empty(need, dtype=np.uint8)
    got = min(len(have), need)
    buf[:got] = np.frombuffer(have, dtype=np.uint8, count=got)
    while got < need:
        piece = _read_upto(f, min(need - got, 16 << 20))
        if not piece:
            break
        buf[got : got + len(piece)] = np.frombuffer(piece, dtype=np.uint8)
        got += len(piece)
    if got < need:
        raise LogError(
            f"{path}: truncated PGM image: {width} x {height} pixels need {need:,} bytes "
            f"of data, the file has {got:,}"
        )
    pixels: Pixels = buf if depth == 1 else buf.view(">u2")
    if pixels.size and int(pixels.max()) > maxval:
        raise LogError(
            f"{path}: bad PGM image: a pixel value {int(pixels.max())} is above the maxval {maxval}"
        )
    return pixels


def _plain(f: BinaryIO, have: bytes, path: Path, width: int, height: int, maxval: int) -> Pixels:
    """The pixels of a P2 image, parsed block by block into the pixel array."""
    count = width * height
    out: Pixels = np.empty(count, dtype=np.uint8 if maxval < 256 else np.uint16)
    filled = 0
    for text in _texts(f, have, path):
        filled += _values(text, out, filled, path, maxval)
        if filled == count:
            return out
    raise LogError(f"{path}: truncated PGM image: {width} x {height} pixels, the file has {filled:,} values")


def _texts(f: BinaryIO, first: bytes, path: Path) -> Iterator[bytes]:
    """The pixel text in pieces that end between values, comments (``#`` to the end of the
    line, anywhere) blanked out as map_server's reader skips them; at most ``MAX_IMAGE_BYTES``
    of the file are read."""
    carry, in_comment, total, block = b"", False, len(first), first
    while True:
        last = not block
        if in_comment:  # a comment left open by the last block
            end = _line_end(block)
            block, in_comment = (b"", True) if end < 0 else (block[end:], False)
        buf = carry + block
        hash_at = buf.rfind(b"#")
        if hash_at >= 0 and _line_end(buf[hash_at:]) < 0:
            in_comment = True  # the last comment runs on into the next block
        text = _COMMENT.sub(b" ", buf)
        carry = b""
        if not last and text and not _SPACE[text[-1]]:  # a value may go on in the next block
            cut = _last_space(text) + 1
            text, carry = text[:cut], text[cut:]
            if len(carry) > MAX_TOKEN_CHARS:
                _refuse_token(carry, path)
        if text:
            yield text
        if last:
            return
        block = _read_upto(f, BLOCK_BYTES)
        total += len(block)
        if total > MAX_IMAGE_BYTES:
            raise LogError(f"{path}: larger than {MAX_IMAGE_BYTES >> 20} MiB, too large for a map image")


def _line_end(data: bytes) -> int:
    """The offset of the first line end (LF or CR) in ``data`` (-1: none)."""
    ends = [i for i in (data.find(b"\n"), data.find(b"\r")) if i >= 0]
    return min(ends) if ends else -1


def _last_space(text: bytes) -> int:
    """The offset of the last whitespace byte of ``text`` (-1: none)."""
    spaces = np.flatnonzero(_SPACE[np.frombuffer(text, dtype=np.uint8)])
    return int(spaces[-1]) if spaces.size else -1


def _refuse_token(token: bytes, path: Path) -> None:
    if token.isdigit():
        raise LogError(f"{path}: bad PGM image: a pixel value of more than {MAX_TOKEN_CHARS:,} digits")
    value = brief(token.decode("latin-1"))
    raise LogError(f"{path}: not a PGM image: the pixel value {value} is not a number")


def _values(text: bytes, out: Pixels, filled: int, path: Path, maxval: int) -> int:
    """Parse the whole values of ``text`` into ``out`` from ``filled`` on, at most up to its
    end (values past the image's count are not read); the number stored."""
    arr = np.frombuffer(text, dtype=np.uint8)
    solid = ~_SPACE[arr]
    edge = np.diff(solid.astype(np.int8), prepend=np.int8(0), append=np.int8(0))
    starts, ends = np.flatnonzero(edge == 1), np.flatnonzero(edge == -1)
    take = min(starts.size, out.size - filled)
    if take == 0:
        return 0
    starts, ends = starts[:take], ends[:take]
    arr, solid = arr[: ends[-1]], solid[: ends[-1]]
    digit = (arr >= 48) & (arr <= 57)
    odd = np.flatnonzero(solid & ~digit)
    if odd.size:
        k = int(np.searchsorted(starts, odd[0], side="right")) - 1
        _refuse_token(text[starts[k] : ends[k]], path)
    lengths = ends - starts
    if int(lengths.max()) > MAX_TOKEN_CHARS:
        k = int(np.flatnonzero(lengths > MAX_TOKEN_CHARS)[0])
        _refuse_token(text[starts[k] : ends[k]], path)
    # every byte of a value is a digit: a value is the sum of its digits times 10^(place)
    at = np.flatnonzero(digit)
    token = np.searchsorted(starts, at, side="right") - 1
    place = ends[token] - 1 - at
    first = np.searchsorted(at, starts)
    far = place >= _PLACES  # leading zeros, or a value far out of range
    if far.any():
        big = far & (arr[at] != 48)
        if big.any():
            k = int(token[np.flatnonzero(big)[0]])
            digits = len(text[starts[k] : ends[k]].lstrip(b"0"))
            raise LogError(
                f"{path}: bad PGM image: a pixel value of {digits} digits is above the maxval {maxval}"
            )
        place = np.minimum(place, _PLACES - 1)  # the digit there is 0
    values = np.add.reduceat((arr[at] - 48).astype(np.int64) * _POWERS[place], first)
    top = int(values.max())
    if top > maxval:
        raise LogError(f"{path}: bad PGM image: a pixel value {top} is above the maxval {maxval}")
    out[filled : filled + take] = values
    return take
