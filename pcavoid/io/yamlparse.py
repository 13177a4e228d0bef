"""The bounded YAML parser behind :mod:`pcavoid.io.yamlfile` (which says what is bounded and
why): :func:`parse_yaml`, PyYAML's events composed under the limits on values, depth and
numbers, in the YAML 1.2 core schema; its errors (:class:`YamlError`), the mappings it makes
(:class:`YamlMapping`, which know their lines), and the helpers its messages use (:func:`brief`,
and :func:`pcavoid.text.clip`, imported here).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from typing import Any, Final

from pcavoid.text import clip, one_line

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
    """The one document in ``text``, bounded as :mod:`pcavoid.io.yamlfile` says; :class:`YamlError`
    if not usable.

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
