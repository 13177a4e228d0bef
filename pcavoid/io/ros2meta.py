"""A ROS 2 bag folder's ``metadata.yaml``, checked before rosbags reads it.

rosbags loads the whole file (with no bound on its size or on what its aliases expand to) and
indexes into it trusting the types; a value of the wrong type then fails deep inside rosbags or
pcavoid. So the file is first read here, bounded like every YAML file pcavoid reads
(:mod:`pcavoid.io.yamlfile`, with limits sized for large bags), and every field rosbags uses is
checked: a problem is one :class:`LogError` line naming the file and the field.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, Final

from pcavoid.errors import LogError
from pcavoid.io.yamlfile import decode, read_bounded
from pcavoid.io.yamlparse import YamlError, brief, parse_yaml

#: A bag with 3,000 topics and 1,000 split files writes about 1 MB.
MAX_METADATA_BYTES: Final = 4 << 20
MAX_METADATA_NODES: Final = 1_000_000
_INT64: Final = 1 << 63


class _FieldError(Exception):
    """A field that is missing or of the wrong type: its path and what is wrong."""


def _get(mapping: dict[Any, Any], key: str, where: str, *, optional: bool = False) -> Any:
    if key not in mapping:
        if optional:
            return None
        raise _FieldError(f"{where}{key}: missing")
    return mapping[key]


def _mapping(value: Any, where: str) -> dict[Any, Any]:
    if not isinstance(value, dict):
        raise _FieldError(f"{where}: expected a mapping, got {brief(value)}")
    return value


def _list(value: Any, where: str) -> list[Any]:
    if not isinstance(value, list):
        raise _FieldError(f"{where}: expected a list, got {brief(value)}")
    return value


def _text(value: Any, where: str, *, null: bool = False) -> str | None:
    if value is None and null:
        return None
    if not isinstance(value, str):
        raise _FieldError(f"{where}: expected text, got {brief(value)}")
    return value


def _int(value: Any, where: str, *, low: int = 0, high: int = _INT64) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise _FieldError(f"{where}: expected a whole number, got {brief(value)}")
    if not low <= value < high:
        raise _FieldError(f"{where}: {brief(value)} is out of range")
    return value


def _field(
    mapping: dict[Any, Any], key: str, where: str, check: Callable[[Any, str], Any], *, optional: bool = False
) -> Any:
    if optional and key not in mapping:
        return None
    return check(_get(mapping, key, where), f"{where}{key}")


def _qos(value: Any, where: str) -> None:
    """``offered_qos_profiles``: a list of mappings, or (metadata up to version 8) YAML text of one."""
    if value is None or value == "":
        return
    if isinstance(value, str):
        try:
            value = parse_yaml(value, max_nodes=MAX_METADATA_NODES)
        except YamlError as err:
            raise _FieldError(f"{where}: in its YAML text, {err}") from None
        if value is None:
            return
    for i, item in enumerate(_list(value, where)):
        at = f"{where}[{i}]."
        profile = _mapping(item, f"{where}[{i}]")
        for key in ("history", "reliability", "durability", "liveliness"):
            v = profile.get(key)
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, str))):
                raise _FieldError(f"{at}{key}: expected a number or a name, got {brief(v)}")
        if "depth" in profile:
            _int(profile["depth"], f"{at}depth", low=-_INT64)
        for key in ("deadline", "lifespan", "liveliness_lease_duration"):
            if key in profile:
                span = _mapping(profile[key], f"{at}{key}")
                for part in ("sec", "nsec"):
                    if part in span:
                        _int(span[part], f"{at}{key}.{part}", low=-_INT64)


def _check(doc: Any) -> None:
    top = _mapping(doc, "the document")
    info = _mapping(_get(top, "rosbag2_bagfile_information", ""), "rosbag2_bagfile_information")
    _field(info, "version", "", lambda v, w: _int(v, w, low=1))
    for i, name in enumerate(_field(info, "relative_file_paths", "", _list)):
        _text(name, f"relative_file_paths[{i}]")
    _field(info, "storage_identifier", "", _text)
    _field(info, "compression_format", "", lambda v, w: _text(v, w, null=True), optional=True)
    _field(info, "compression_mode", "", _text, optional=True)
    for i, entry in enumerate(_field(info, "topics_with_message_count", "", _list)):
        where = f"topics_with_message_count[{i}]"
        topic = _mapping(entry, where)
        _field(topic, "message_count", f"{where}.", _int)
        meta = _mapping(_get(topic, "topic_metadata", f"{where}."), f"{where}.topic_metadata")
        at = f"{where}.topic_metadata."
        for key in ("name", "type", "serialization_format"):
            _field(meta, key, at, _text)
        _field(meta, "type_description_hash", at, _text, optional=True)
        if "offered_qos_profiles" in meta:
            _qos(meta["offered_qos_profiles"], f"{at}offered_qos_profiles")
    duration = _field(info, "duration", "", _mapping)
    _field(duration, "nanoseconds", "duration.", _int)
    start = _field(info, "starting_time", "", _mapping)
    _field(start, "nanoseconds_since_epoch", "starting_time.", lambda v, w: _int(v, w, low=-_INT64))
    _field(info, "message_count", "", _int)
    if "files" in info:
        for i, item in enumerate(_list(info["files"], "files")):
            _mapping(item, f"files[{i}]")
    _field(info, "ros_distro", "", lambda v, w: _text(v, w, null=True), optional=True)
    custom = info.get("custom_data")
    if custom is not None:
        _mapping(custom, "custom_data")


def check_metadata(folder: Path) -> None:
    """Refuse a ``metadata.yaml`` that rosbags should not be given, with one line naming it."""
    path = folder / "metadata.yaml"
    if not path.is_file():
        raise LogError(f"{path}: not a file")
    data = read_bounded(path, MAX_METADATA_BYTES, LogError, "bag metadata")
    try:
        if data.startswith((b"\xff\xfe", b"\xfe\xff")):
            raise YamlError("UTF-16 text (rosbag2 writes metadata.yaml in UTF-8)")
        doc = parse_yaml(decode(data), max_nodes=MAX_METADATA_NODES)
        _check(doc)
    except YamlError as err:
        raise LogError(f"{path}: {err}") from None
    except _FieldError as err:
        raise LogError(f"{path}: {err}") from None


def check_connections(path: Path, connections: list[Any]) -> None:
    """What rosbags made of the metadata: topics and types are text, counts whole numbers.

    rosbags reads the file with its own YAML loader, which may type a value differently from
    the check above (a timestamp, say); this catches what would otherwise fail later.
    """
    meta = path / "metadata.yaml"
    for conn in connections:
        for name, value in (("name", conn.topic), ("type", conn.msgtype)):
            if not isinstance(value, str):
                raise LogError(f"{meta}: topic_metadata.{name}: expected text, got {brief(value)}")
        count = conn.msgcount
        if count is not None and (isinstance(count, bool) or not isinstance(count, int)):
            raise LogError(f"{meta}: message_count: expected a whole number, got {brief(count)}")
