"""Reading YAML from users (grids, layouts) and from logs (ROS 2 ``metadata.yaml``), bounded.

Every document is bounded before and while it is parsed, so that no file of any content can
take more than a few seconds or a few tens of MB (docs/decisions.md, "YAML files"):

- its size: at most ``max_bytes`` (1 MiB unless the caller says otherwise), checked before it
  is read, and never more than that is read;
- its text: UTF-8 (a byte-order mark is allowed), or UTF-16 with a byte-order mark; any other
  bytes are refused with the offset of the first bad one;
- its values: at most ``max_nodes`` (100,000) scalars, sequences and mappings, where an alias
  counts as every value of what it names (an "alias bomb" of a few hundred bytes that would
  expand to a billion values is refused after a few hundred events), at most 64 levels deep, no
  recursive aliases, integers of at most 100 digits;
- its schema: the YAML 1.2 core schema, so numbers read as users write them (``1e9``,
  ``1E-3``, ``.5``, ``+2``, ``1_000``, ``0x1f``, ``.inf``; also ``inf``), only ``true`` and
  ``false`` are booleans, a leading zero is not octal, there are no timestamps, and only the
  core tags (``!!str``, ``!!int``, ``!!float``, ``!!bool``, ``!!null``, ``!!seq``, ``!!map``)
  are read; a key given twice in one mapping is refused with both lines.

Errors are one line naming the file and the line; a value echoed in a message is cut to 60
characters by :func:`pcavoid.io.yamlparse.brief`, which never formats more of a value than it shows.
"""

from __future__ import annotations

import codecs
from pathlib import Path
from typing import Any, Final

from pcavoid.errors import ConfigError, PcavoidError
from pcavoid.io.inputs import open_regular
from pcavoid.io.yamlparse import MAX_NODES, YamlError, parse_yaml

MAX_BYTES: Final = 1 << 20


def kind(value: Any) -> str:
    """What a value read from YAML is, in words, for messages (``a list``, ``text``, ...)."""
    if value is None:
        return "nothing (null)"
    if isinstance(value, bool):
        return "true/false"
    if isinstance(value, (int, float)):
        return "a number"
    if isinstance(value, str):
        return "text"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, dict):
        return "a mapping"
    return type(value).__name__


def decode(data: bytes) -> str:
    """UTF-8 (with or without a byte-order mark) or UTF-16 with one; :class:`YamlError` otherwise."""
    if data.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)) and not data.startswith(
        codecs.BOM_UTF32_LE
    ):
        encoding, body = "utf-16", data
    else:
        encoding, body = "utf-8-sig", data
        if b"\x00" in data:
            at = data.index(b"\x00")
            raise YamlError(
                f"holds a NUL byte at offset {at} (UTF-16 or UTF-32 without a byte-order mark, "
                "or not text at all); save it as UTF-8"
            )
    try:
        return body.decode(encoding)
    except UnicodeDecodeError as err:
        name = "UTF-16" if encoding == "utf-16" else "UTF-8"
        bad = err.object[err.start : err.start + 1].hex()
        raise YamlError(
            f"not {name} text (byte 0x{bad} at offset {err.start} does not decode); save it as UTF-8"
        ) from None


def read_yaml(
    path: Path,
    *,
    max_bytes: int = MAX_BYTES,
    max_nodes: int = MAX_NODES,
    error: type[PcavoidError] = ConfigError,
    what: str = "a grid or layout file",
) -> Any:
    """The parsed document at ``path``, bounded as the module says.

    Raises ``error`` (:class:`ConfigError` unless told) naming the file and the line when it
    cannot be read, is too large, is not text, or is not a usable YAML document.
    """
    data = read_bounded(path, max_bytes, error, what)
    try:
        return parse_yaml(decode(data), max_nodes=max_nodes)
    except YamlError as err:
        raise error(f"{path}: {err}") from None


def read_bounded(path: Path, max_bytes: int, error: type[PcavoidError], what: str) -> bytes:
    """At most ``max_bytes`` of the file at ``path`` (never more is read); ``error`` naming it
    when it cannot be read or is larger, or at once when it is not a regular file (a FIFO, a
    device: :func:`pcavoid.io.inputs.open_regular`)."""
    try:
        with open_regular(path, error) as f:
            data = f.read(max_bytes + 1)
    except OSError as err:
        raise error(f"{path}: {err.strerror or err}") from err
    if len(data) > max_bytes:
        raise error(f"{path}: larger than {_size(max_bytes)}, too large for {what}")
    return data


def _size(n: int) -> str:
    return f"{n >> 20} MiB" if n >= 1 << 20 and n % (1 << 20) == 0 else f"{n:,} bytes"
