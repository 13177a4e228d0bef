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
characters by :func:`brief`, which never formats more of a value than it shows.
"""

from __future__ import annotations

import codecs
import math
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Final

from pcavoid.errors import ConfigError, PcavoidError
from pcavoid.text import one_line

MAX_BYTES: Final = 1 << 20
MAX_NODES: Final = 100_000
MAX_DEPTH: Final = 64
MAX_INT_DIGITS: Final = 100
#: How many characters of a value an error message shows.
BRIEF: Final = 60


class YamlError(Exception):
    """What is wrong with a document, and the line (from 1) where, when known."""

    def __init__(self, message: str, line: int | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.line = line

    def __str__(self) -> str:
        return f"line {self.line}: {self.message}" if self.line else self.message


class YamlMapping(dict[Any, Any]):
    """A mapping read from YAML, with the line (from 1) of each key in ``lines``."""

    def __init__(self) -> None:
        super().__init__()
        self.lines: dict[Any, int] = {}


def line_of(mapping: Any, key: Any) -> int | None:
    """The line of ``key`` in a mapping read by :func:`parse_yaml` (``None`` if not known)."""
    return mapping.lines.get(key) if isinstance(mapping, YamlMapping) else None


def brief(value: Any, limit: int = BRIEF) -> str:
    """``repr(value)`` cut to about ``limit`` characters, without formatting more than that.

    A value read from an alias bomb may stand for a billion items: ``repr`` of it would run
    for minutes and take gigabytes, this stops as soon as the text is long enough.
    """
    parts: list[str] = []
    size = 0

    def emit(text: str) -> bool:
        nonlocal size
        parts.append(text)
        size += len(text)
        return size <= limit

    def walk(v: Any, depth: int) -> bool:
        if isinstance(v, str):
            return emit(repr(v[: limit + 1]) if len(v) > limit else repr(v))
        if isinstance(v, int) and not isinstance(v, bool) and v.bit_length() > 256:
            return emit(f"<a number of about {int(v.bit_length() * 0.30103)} digits>")
        if isinstance(v, (list, tuple, dict)):
            if depth > 8:
                return emit("...")
            is_dict = isinstance(v, dict)
            if not emit("{" if is_dict else "["):
                return False
            items: Any = v.items() if isinstance(v, dict) else v
            for i, item in enumerate(items):
                if i and not emit(", "):
                    return False
                if is_dict:
                    if not walk(item[0], depth + 1) or not emit(": ") or not walk(item[1], depth + 1):
                        return False
                elif not walk(item, depth + 1):
                    return False
            return emit("}" if is_dict else "]")
        if isinstance(v, bytes):
            return emit(repr(v[: limit + 1]))
        return emit(repr(v) if isinstance(v, (bool, int, float, type(None))) else f"<{type(v).__name__}>")

    walk(value, 0)
    text = "".join(parts)
    return text if len(text) <= limit else text[: limit - 3] + "..."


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


# --- the loader -------------------------------------------------------------------------------


def _loader_class() -> type[Any]:
    """A PyYAML loader: libyaml's event parser where installed, and a bounded composer."""
    import importlib

    import yaml

    try:
        parsers: tuple[type[Any], ...] = (importlib.import_module("yaml._yaml").CParser,)
    except ImportError:  # PyYAML without libyaml: the pure-Python parser (slower, same result)
        parsers = (yaml.reader.Reader, yaml.scanner.Scanner, yaml.parser.Parser)

    class CoreResolver(yaml.resolver.BaseResolver):  # type: ignore[misc]
        """The YAML 1.2 core schema (plus '_' between digits and a bare ``inf``)."""

    implicit = [
        ("tag:yaml.org,2002:bool", r"^(?:true|True|TRUE|false|False|FALSE)$", "tTfF"),
        ("tag:yaml.org,2002:null", r"^(?:~|null|Null|NULL|)$", ["~", "n", "N", ""]),
        (
            "tag:yaml.org,2002:int",
            r"^(?:[-+]?[0-9][0-9_]*|0x[0-9a-fA-F_]+|0o[0-7_]+|0b[01_]+)$",
            "-+0123456789",
        ),
        (
            "tag:yaml.org,2002:float",
            r"^(?:[-+]?(?:[0-9][0-9_]*\.[0-9_]*|\.[0-9][0-9_]*|[0-9][0-9_]*(?=[eE]))"
            r"(?:[eE][-+]?[0-9]+)?|[-+]?\.?(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$",
            "-+0123456789.iIn",
        ),
        ("tag:yaml.org,2002:merge", r"^(?:<<)$", "<"),
    ]
    for tag, pattern, first in implicit:
        CoreResolver.add_implicit_resolver(tag, re.compile(pattern), list(first))

    class BoundedComposer(yaml.composer.Composer):  # type: ignore[misc]
        """PyYAML's composer, counting every value an alias stands for, and the depth."""

        max_nodes = MAX_NODES

        def __init__(self) -> None:
            super().__init__()
            self._nodes = 0
            self._depth = 0
            self._sizes: dict[int, int] = {}

        def _count(self, n: int, event: Any) -> None:
            self._nodes += n
            if self._nodes > self.max_nodes:
                raise YamlError(
                    f"more than {self.max_nodes:,} values (an alias counts as every value it "
                    "repeats: an alias bomb?)",
                    _line(event),
                )

        def compose_node(self, parent: Any, index: Any) -> Any:
            event = self.peek_event()
            if isinstance(event, yaml.events.AliasEvent):
                node = super().compose_node(parent, index)
                size = self._sizes.get(id(node))
                if size is None:
                    where = _line(event)
                    raise YamlError(f"alias *{event.anchor[:40]} is inside the value it names", where)
                self._count(size, event)
                return node
            if self._depth >= MAX_DEPTH:
                raise YamlError(f"nested more than {MAX_DEPTH} levels deep", _line(event))
            before = self._nodes
            self._count(1, event)
            self._depth += 1
            node = super().compose_node(parent, index)
            self._depth -= 1
            if event.anchor is not None:
                self._sizes[id(node)] = self._nodes - before
            return node

    class CoreConstructor(yaml.constructor.SafeConstructor):  # type: ignore[misc]
        """Only the core tags; numbers, booleans and keys checked, with the line of a problem."""

        yaml_constructors: dict[Any, Any] = {}  # noqa: RUF012 - PyYAML's class registry

        def construct_core_str(self, node: Any) -> str:
            return str(self.construct_scalar(node))

        def construct_core_null(self, node: Any) -> None:
            value = self.construct_scalar(node)
            if value not in ("", "~", "null", "Null", "NULL"):
                raise YamlError(f"!!null {brief(value)} is not null", _line(node))

        def construct_core_bool(self, node: Any) -> bool:
            value = str(self.construct_scalar(node))
            if value.lower() not in ("true", "false"):
                raise YamlError(f"!!bool {brief(value)}: expected true or false", _line(node))
            return value.lower() == "true"

        def construct_core_int(self, node: Any) -> int:
            text = str(self.construct_scalar(node)).replace("_", "")
            sign, body = (-1, text[1:]) if text[:1] == "-" else (1, text.lstrip("+"))
            if len(body) > MAX_INT_DIGITS:
                raise YamlError(f"a number of {len(body):,} digits (at most {MAX_INT_DIGITS})", _line(node))
            base = {"0x": 16, "0o": 8, "0b": 2}.get(body[:2].lower(), 10)
            try:
                return sign * int(body[2:] if base != 10 else body, base)
            except ValueError:
                raise YamlError(f"{brief(text)} is not a whole number", _line(node)) from None

        def construct_core_float(self, node: Any) -> float:
            text = str(self.construct_scalar(node)).replace("_", "")
            low = text.lower().lstrip("+")
            if low.lstrip("-").lstrip(".") == "inf":
                return -math.inf if low.startswith("-") else math.inf
            if low == ".nan":
                return math.nan
            if len(text) > 400:
                raise YamlError(f"a number of {len(text):,} characters", _line(node))
            try:
                return float(text)
            except ValueError:
                raise YamlError(f"{brief(text)} is not a number", _line(node)) from None

        def construct_core_seq(self, node: Any) -> Iterator[list[Any]]:
            data: list[Any] = []
            yield data
            data.extend(self.construct_object(child) for child in node.value)

        def construct_core_map(self, node: Any) -> Iterator[YamlMapping]:
            data = YamlMapping()
            yield data
            first: dict[Any, int] = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self._key(key_node)
                line = key_node.start_mark.line + 1
                if key in first:
                    raise YamlError(f"key {brief(key)} is given twice (first on line {first[key]})", line)
                first[key] = line
            self.flatten_mapping(node)
            for key_node, value_node in node.value:
                key = self._key(key_node)
                data[key] = self.construct_object(value_node)
                data.lines[key] = key_node.start_mark.line + 1

        def _key(self, key_node: Any) -> Any:
            key = self.construct_object(key_node, deep=True)
            if isinstance(key, (list, dict)):
                raise YamlError("a key that is a list or a mapping", _line(key_node))
            return key

        def construct_core_undefined(self, node: Any) -> Any:
            tag = str(node.tag).replace("tag:yaml.org,2002:", "!!")
            raise YamlError(f"unsupported tag {clip(tag)} (only the core tags are read)", _line(node))

    for core_tag, method in [
        ("tag:yaml.org,2002:str", CoreConstructor.construct_core_str),
        ("tag:yaml.org,2002:null", CoreConstructor.construct_core_null),
        ("tag:yaml.org,2002:bool", CoreConstructor.construct_core_bool),
        ("tag:yaml.org,2002:int", CoreConstructor.construct_core_int),
        ("tag:yaml.org,2002:float", CoreConstructor.construct_core_float),
        ("tag:yaml.org,2002:seq", CoreConstructor.construct_core_seq),
        ("tag:yaml.org,2002:map", CoreConstructor.construct_core_map),
        (None, CoreConstructor.construct_core_undefined),
    ]:
        CoreConstructor.add_constructor(core_tag, method)

    class BoundedLoader(BoundedComposer, *parsers, CoreConstructor, CoreResolver):  # type: ignore[misc]
        def __init__(self, stream: str, max_nodes: int) -> None:
            for parser in parsers:
                parser.__init__(self, stream)
            BoundedComposer.__init__(self)
            CoreConstructor.__init__(self)
            CoreResolver.__init__(self)
            self.max_nodes = max_nodes

    return BoundedLoader


def _line(thing: Any) -> int | None:
    mark = getattr(thing, "start_mark", None)
    return mark.line + 1 if mark is not None else None


_LOADER: type[Any] | None = None


def parse_yaml(text: str, *, max_nodes: int = MAX_NODES) -> Any:
    """The one document in ``text``, bounded as the module says; :class:`YamlError` if not usable.

    Mappings are :class:`YamlMapping` (a ``dict`` that knows the line of each key).
    """
    import yaml

    global _LOADER
    if _LOADER is None:
        _LOADER = _loader_class()
    loader = _LOADER(text, max_nodes)
    try:
        return loader.get_single_data()
    except YamlError:
        raise
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        if "nesting depth" in str(err.problem):  # libyaml's own limit (1000), past ours
            raise YamlError(f"nested more than {MAX_DEPTH} levels deep", _line_of_mark(mark)) from None
        parts = [" ".join(str(x).split()) for x in (err.context, err.problem) if x]
        what = ", ".join(parts) or "a syntax error"
        raise YamlError(f"not valid YAML: {clip(what, 160)}", _line_of_mark(mark)) from None
    except yaml.YAMLError as err:
        raise YamlError(f"not valid YAML: {clip(one_line(err), 160)}") from None
    except RecursionError:  # the depth is bounded; this is a safety net for a tiny stack
        raise YamlError(f"nested more than {MAX_DEPTH} levels deep") from None
    finally:
        loader.dispose()


def _line_of_mark(mark: Any) -> int | None:
    return mark.line + 1 if mark is not None else None


def clip(text: str, limit: int = BRIEF) -> str:
    """``text`` cut to ``limit`` characters (``...`` at the end when cut)."""
    return text if len(text) <= limit else text[: limit - 3] + "..."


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
    when it cannot be read or is larger."""
    try:
        with path.open("rb") as f:
            data = f.read(max_bytes + 1)
    except OSError as err:
        raise error(f"{path}: {err.strerror or err}") from err
    if len(data) > max_bytes:
        raise error(f"{path}: larger than {_size(max_bytes)}, too large for {what}")
    return data


def _size(n: int) -> str:
    return f"{n >> 20} MiB" if n >= 1 << 20 and n % (1 << 20) == 0 else f"{n:,} bytes"
