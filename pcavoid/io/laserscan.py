"""Decode sensor_msgs/LaserScan payloads (CDR or ROS 1) into :class:`pcavoid.core.Scan`.

Two ways, one result:

- a fast path that reads the fixed layout of the standard LaserScan with ``struct`` and numpy
  views at computed offsets (no per-beam work), used only when the connection's definition is
  the standard one (compared field by field, or by md5 for ROS 1);
- rosbags' generated deserializers, built from the definition embedded in the log, for anything
  else. The tests check that both agree on every sample and real log.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from functools import lru_cache
from typing import Any, Final, NamedTuple

import numpy as np

from pcavoid.errors import DecodeError
from pcavoid.io.limits import definition_problem
from pcavoid.io.names import normalize_msgtype
from pcavoid.text import one_line

LASERSCAN_TYPES: Final = frozenset(
    {"sensor_msgs/msg/LaserScan", "sensor_msgs/LaserScan", "foxglove.LaserScan"}
)
ROS1_LASERSCAN_MD5: Final = "90c7ef2dc6895d81024acba2ac42f369"

_LE_STAMP = struct.Struct("<iII")
_BE_STAMP = struct.Struct(">iII")
_LE_BODY = struct.Struct("<7fI")
_BE_BODY = struct.Struct(">7fI")
_ROS1_HEAD = struct.Struct("<IIII")
_LE_F4 = np.dtype("<f4")
_BE_F4 = np.dtype(">f4")


class Fields(NamedTuple):
    """The LaserScan fields pcavoid uses, as decoded from one message (in :class:`Scan` order)."""

    stamp_ns: int
    frame_id: str
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: np.ndarray[Any, np.dtype[np.float32]]


def decode_cdr_fast(data: bytes | memoryview) -> Fields:
    """Standard ROS 2 LaserScan in plain CDR (little- or big-endian)."""
    if len(data) < 16:
        raise DecodeError(f"message is truncated ({len(data)} bytes)")
    try:
        if data[0] != 0 or data[1] > 1:
            raise DecodeError(f"unsupported CDR encapsulation {bytes(data[:2]).hex()}")
        little = data[1] == 1
        sec, nanosec, flen = (_LE_STAMP if little else _BE_STAMP).unpack_from(data, 4)
        start = 16
        frame_id = bytes(data[start : start + max(flen - 1, 0)]).decode("utf-8", "replace")
        pos = start + flen
        pos = 4 + ((pos - 4 + 3) & ~3)  # CDR alignment is relative to the payload after the header
        amin, _amax, ainc, _ti, _st, rmin, rmax, n = (_LE_BODY if little else _BE_BODY).unpack_from(data, pos)
        pos += 32
        if n * 4 > len(data) - pos:
            raise DecodeError(f"ranges declares {n} beams but only {len(data) - pos} bytes follow")
        ranges = np.frombuffer(data, dtype=_LE_F4 if little else _BE_F4, count=n, offset=pos)
    except struct.error as err:
        raise DecodeError(f"message is truncated ({len(data)} bytes)") from err
    return Fields(sec * 1_000_000_000 + nanosec, frame_id, amin, ainc, rmin, rmax, ranges)


def decode_ros1_fast(data: bytes | memoryview) -> Fields:
    """Standard ROS 1 LaserScan (little-endian, unaligned)."""
    try:
        _seq, secs, nsecs, flen = _ROS1_HEAD.unpack_from(data, 0)
        frame_id = bytes(data[16 : 16 + flen]).decode("utf-8", "replace")
        pos = 16 + flen
        amin, _amax, ainc, _ti, _st, rmin, rmax, n = _LE_BODY.unpack_from(data, pos)
        pos += 32
        if n * 4 > len(data) - pos:
            raise DecodeError(f"ranges declares {n} beams but only {len(data) - pos} bytes follow")
        ranges = np.frombuffer(data, dtype=_LE_F4, count=n, offset=pos)
    except struct.error as err:
        raise DecodeError(f"message is truncated ({len(data)} bytes)") from err
    return Fields(secs * 1_000_000_000 + nsecs, frame_id, amin, ainc, rmin, rmax, ranges)


def _from_msg(msg: Any) -> Fields:
    stamp = msg.header.stamp
    return Fields(
        int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec),
        str(msg.header.frame_id),
        float(msg.angle_min),
        float(msg.angle_increment),
        float(msg.range_min),
        float(msg.range_max),
        np.asarray(msg.ranges, dtype=np.float32),
    )


@lru_cache(maxsize=64)
def _typestore(msgdef: str, msgtype: str, ros1: bool) -> Any:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    if msgdef.strip():
        store = get_typestore(Stores.EMPTY)
        store.register(get_types_from_msg(msgdef, normalize_msgtype(msgtype)))
        return store
    return get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.LATEST)


_SEPARATOR = "=" * 80
_LASERSCAN_BODY = (
    "std_msgs/Header header\nfloat32 angle_min\nfloat32 angle_max\nfloat32 angle_increment\n"
    "float32 time_increment\nfloat32 scan_time\nfloat32 range_min\nfloat32 range_max\n"
    "float32[] ranges\nfloat32[] intensities\n"
)
#: The standard LaserScan definition as rosbags generates it (``generate_msgdef``) from its
#: ROS 2 Humble store, which is what rosbags and pcavoid write: written out here, because
#: loading that store takes about 0.1 s (a test checks it is rosbags' text, character for character).
ROS2_LASERSCAN_MSGDEF: Final = (
    f"{_LASERSCAN_BODY}{_SEPARATOR}\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\n"
    f"string frame_id\n{_SEPARATOR}\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
)
#: The same from rosbags' ROS 1 Noetic store.
ROS1_LASERSCAN_MSGDEF: Final = (
    f"{_LASERSCAN_BODY}{_SEPARATOR}\nMSG: std_msgs/Header\nuint32 seq\ntime stamp\nstring frame_id\n"
)


def _standard_fields(ros1: bool) -> object:
    return _parsed_fields(_standard_msgdef(ros1), ros1)


def _standard_msgdef(ros1: bool) -> str:
    return ROS1_LASERSCAN_MSGDEF if ros1 else ROS2_LASERSCAN_MSGDEF


@lru_cache(maxsize=64)
def _parsed_fields(msgdef: str, ros1: bool) -> object:
    from rosbags.typesys import get_types_from_msg

    types = get_types_from_msg(msgdef, "sensor_msgs/msg/LaserScan")
    return sorted((name, repr(fields)) for name, (_consts, fields) in types.items())


def is_standard(msgdef: str, encoding: str, digest: str = "") -> bool:
    """Whether a connection's LaserScan definition is the standard one (fast path allowed)."""
    ros1 = encoding == "ros1"
    if ros1 and digest:
        return digest == ROS1_LASERSCAN_MD5
    if not msgdef.strip():
        return True  # no definition in the log: the standard type is all anyone can assume
    if msgdef == _standard_msgdef(ros1):
        return True  # the standard text itself (as rosbags and pcavoid write it): nothing to parse
    try:
        return _parsed_fields(msgdef, ros1) == _standard_fields(ros1)
    except Exception:  # an unparsable definition goes to the slow path, which reports it
        return False


def make_decoder(
    msgtype: str, msgdef: str, encoding: str, digest: str = ""
) -> Callable[[bytes | memoryview], Fields]:
    """A decoder for one connection: the fast path when the definition is standard."""
    if encoding not in ("cdr", "ros1"):
        raise DecodeError(f"message encoding {encoding!r} is not supported (expected cdr or ros1)")
    ros1 = encoding == "ros1"
    if not (ros1 and digest):  # the definition is parsed to compare it: bound that work first
        check_definition(msgtype, msgdef)
    if is_standard(msgdef, encoding, digest):
        return decode_ros1_fast if ros1 else decode_cdr_fast
    return make_slow_decoder(msgtype, msgdef, encoding)


def check_definition(msgtype: str, msgdef: str) -> None:
    """Refuse (:class:`DecodeError`) a definition too large for a real message, before any
    parser sees it (rosbags' takes seconds for tens of thousands of fields)."""
    problem = definition_problem(msgdef)
    if problem is not None:
        raise DecodeError(f"the message definition of {msgtype} is refused: {problem}")


def make_message_decoder(msgtype: str, msgdef: str, encoding: str) -> Callable[[bytes | memoryview], Any]:
    """rosbags' deserializer of any type, from the definition in the log (or a default store)."""
    ros1 = encoding == "ros1"
    if encoding not in ("cdr", "ros1"):
        raise DecodeError(f"message encoding {encoding!r} is not supported (expected cdr or ros1)")
    name = normalize_msgtype(msgtype)
    check_definition(msgtype, msgdef)
    try:
        store = _typestore(msgdef, msgtype, ros1)
    except Exception as err:
        raise DecodeError(f"the message definition of {msgtype} does not parse ({one_line(err, 2)})") from err

    def decode(data: bytes | memoryview) -> Any:
        try:
            raw = bytes(data)
            return store.deserialize_ros1(raw, name) if ros1 else store.deserialize_cdr(raw, name)
        except Exception as err:
            raise DecodeError(f"message does not decode as {msgtype}: {err}") from err

    return decode


def make_slow_decoder(msgtype: str, msgdef: str, encoding: str) -> Callable[[bytes | memoryview], Fields]:
    """rosbags' deserializer for the definition in the log (also the fast path's reference)."""
    decode_msg = make_message_decoder(msgtype, msgdef, encoding)

    def decode(data: bytes | memoryview) -> Fields:
        msg = decode_msg(data)
        try:
            return _from_msg(msg)
        except Exception as err:
            raise DecodeError(f"message does not decode as {msgtype}: {err}") from err

    return decode
