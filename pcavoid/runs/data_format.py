"""The container of a finished task's result (``pcavoid-task-result``, docs/decisions.md, "Fleet
scale"): an ordinary ``.npz`` file (a zip archive that ``np.load(f, allow_pickle=False)`` reads)
holding ``result.json`` (UTF-8 JSON) and one ``.npy`` member per array; written and read here
within fixed limits, with the checks of its JSON values. :mod:`pcavoid.runs.codec` puts each
result type in it.

Reading runs nothing that a file names: the zip's members are read as bytes, the JSON as data,
and each array's header is parsed (by numpy, as a literal) and checked against the dtype and
shape expected *before* its data is read, so a file cannot make pcavoid allocate more than its
expected arrays, however much it declares. Every failure is a :class:`ResultError` (one line).
"""

from __future__ import annotations

import io
import json
import math
import zipfile
from collections.abc import Mapping
from typing import IO, Any, Final

import numpy as np

from pcavoid.signals import deferred

FORMAT: Final = "pcavoid-task-result"
FORMAT_VERSION: Final = 1

#: A result file larger than this is not read (a world's trajectories of 1,000 configurations x
#: 10 seeds at the default time limit are about 20 MB; a log's sums of 1,000 configurations,
#: dense, 170 MB).
MAX_RESULT_BYTES: Final = 256 << 20
#: ``result.json`` larger than this is not parsed.
MAX_JSON_BYTES: Final = 64 << 20
#: Most members a result file may have.
MAX_MEMBERS: Final = 256
#: Most bytes of a ``.npy`` header (numpy's own default bound).
MAX_NPY_HEADER: Final = 10_000

_JSON: Final = "result.json"
_EPOCH: Final = (1980, 1, 1, 0, 0, 0)  # every member's date: the same result, the same bytes


class ResultError(ValueError):
    """Bytes that are not a valid task result; the message says why, in one line."""


class OtherStampError(ResultError):
    """A valid result, stamped for another plan or task (``field`` names which stamp differs)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


def write_archive(
    kind: str, stamp: Mapping[str, str], body: object, arrays: Mapping[str, np.ndarray]
) -> bytes:
    """The bytes of a result file: ``result.json`` (the format, ``kind``, ``stamp``, ``body``)
    and each of ``arrays`` as ``NAME.npy``. Built in memory with signals held back: a Ctrl-C
    inside ``zipfile``'s ``open`` leaves the archive with a writing handle, and closing it then
    raises a ``ValueError`` that would hide the interrupt."""
    head = {"format": FORMAT, "version": FORMAT_VERSION, "type": kind, "stamp": dict(stamp), "result": body}
    out = io.BytesIO()
    with deferred(), zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        zf.writestr(_member(_JSON), json.dumps(head, separators=(",", ":")).encode())
        for name, arr in arrays.items():
            with zf.open(_member(f"{name}.npy"), "w", force_zip64=arr.nbytes > 1 << 30) as f:
                np.lib.format.write_array(f, np.ascontiguousarray(arr), allow_pickle=False)
    return out.getvalue()


def _member(name: str) -> zipfile.ZipInfo:
    info = zipfile.ZipInfo(name, date_time=_EPOCH)
    info.compress_type = zipfile.ZIP_DEFLATED
    return info


class Archive:
    """A result file being read: its ``result.json`` checked (:attr:`kind`, :attr:`stamp`,
    :attr:`body`), its arrays read on demand, each once and within its checked size."""

    def __init__(self, data: bytes) -> None:
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise ResultError(f"expected bytes, got {type(data).__name__}")
        if len(data) > MAX_RESULT_BYTES:
            raise ResultError(f"{len(data):,} bytes, more than the limit of {MAX_RESULT_BYTES:,}")
        try:
            self.zf = zipfile.ZipFile(io.BytesIO(data))
        except zipfile.BadZipFile:
            raise ResultError("not a pcavoid task result (not a zip/.npz file)") from None
        members = self.zf.infolist()
        if len(members) > MAX_MEMBERS:
            raise ResultError(f"{len(members)} members, more than the limit of {MAX_MEMBERS}")
        self.names = {i.filename for i in members}
        if len(self.names) != len(members):
            raise ResultError("a member is listed twice")
        self.read: set[str] = set()
        with self._open(_JSON) as f:
            text = f.read(MAX_JSON_BYTES + 1)
        if len(text) > MAX_JSON_BYTES:
            raise ResultError(f"{_JSON} is over the limit of {MAX_JSON_BYTES:,} bytes")
        head = as_obj(json.loads(text), _JSON)
        if head.get("format") != FORMAT:
            raise ResultError(f"not a {FORMAT} file")
        if head.get("version") != FORMAT_VERSION:
            version = text_of(head.get("version"))
            raise ResultError(f"{FORMAT} version {version} (this pcavoid reads {FORMAT_VERSION})")
        check_keys(head, _JSON, ("format", "version", "type", "stamp", "result"))
        self.kind = as_str(head["type"], "type")
        self.stamp = as_obj(head["stamp"], "stamp")
        self.body = as_obj(head["result"], "result")

    def close(self) -> None:
        self.zf.close()

    def check_stamp(self, stamp: Mapping[str, str]) -> None:
        """:class:`OtherStampError` unless every entry of ``stamp`` is the file's."""
        for name, want in stamp.items():
            if self.stamp.get(name) != want:
                raise OtherStampError(name, f"its {name} is not this run's (a result of another {name})")

    def check_all_read(self) -> None:
        unread = self.names - self.read
        if unread:
            raise ResultError(f"unexpected member {text_of(min(unread))}")

    def _open(self, name: str) -> IO[bytes]:
        if name not in self.names:
            raise ResultError(f"member {name} is missing")
        if name in self.read:
            raise ResultError(f"member {name} is read twice")
        self.read.add(name)
        return self.zf.open(name)

    def header(self, name: str) -> tuple[tuple[int, ...], bool, np.dtype[Any]]:
        """The shape, order and dtype that member ``NAME.npy`` declares (its header only)."""
        member = f"{name}.npy"
        if member not in self.names:
            raise ResultError(f"member {member} is missing")
        with self.zf.open(member) as f:
            return _npy_header(f, member)

    def array(self, name: str, dtype: np.dtype[Any], shape: tuple[int, ...]) -> np.ndarray:
        """Member ``NAME.npy``, which must be an array of ``dtype`` and ``shape``."""
        member = f"{name}.npy"
        with self._open(member) as f:
            found, fortran, kind = _npy_header(f, member)
            if kind != dtype or found != shape:
                raise ResultError(f"{member}: an array of {kind} {found}, expected {dtype} {shape}")
            count = math.prod(shape)
            raw = f.read(count * dtype.itemsize)
            if len(raw) != count * dtype.itemsize or f.read(1):  # read to its end: its CRC is checked
                raise ResultError(f"{member}: its data is not {count} values")
        arr = np.frombuffer(raw, dtype=dtype).reshape(shape, order="F" if fortran else "C")
        return np.array(arr, order="C")  # writable, and its own


def _npy_header(f: IO[bytes], member: str) -> tuple[tuple[int, ...], bool, np.dtype[Any]]:
    version = np.lib.format.read_magic(f)
    if version == (1, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_1_0(f, max_header_size=MAX_NPY_HEADER)
    elif version == (2, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_2_0(f, max_header_size=MAX_NPY_HEADER)
    else:
        raise ResultError(f"{member}: .npy version {version} is not read")
    return tuple(shape), bool(fortran), dtype


# -- checks of JSON values ------------------------------------------------------------------------


def text_of(v: object) -> str:
    """``repr(v)``, cut to 60 characters (for messages)."""
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


def as_obj(v: object, what: str) -> dict[str, Any]:
    if not isinstance(v, dict):
        raise ResultError(f"{what}: expected an object, got {type(v).__name__}")
    return v


def check_keys(v: Mapping[str, Any], what: str, keys: tuple[str, ...]) -> None:
    if set(v) != set(keys):
        odd = sorted(set(v) ^ set(keys))
        raise ResultError(f"{what}: expected the keys {', '.join(keys)} (not {text_of(odd[0])})")


def as_int(v: object, what: str, low: int | None = None, high: int | None = None) -> int:
    """A whole number as a saved result holds it: within ``[low, high]`` and an int64."""
    if not isinstance(v, int) or isinstance(v, bool):
        raise ResultError(f"{what}: expected an integer, got {type(v).__name__}")
    if not -(2**63) <= v < 2**63:
        raise ResultError(f"{what}: {text_of(v)} is out of range")
    if (low is not None and v < low) or (high is not None and v > high):
        raise ResultError(f"{what}: {text_of(v)} is out of range")
    return v


def as_float(v: object, what: str) -> float:
    """A number as a saved result holds it: finite, or NaN where a figure has no value."""
    if not isinstance(v, (int, float)) or isinstance(v, bool):
        raise ResultError(f"{what}: expected a number, got {type(v).__name__}")
    try:
        out = float(v)
    except OverflowError:
        raise ResultError(f"{what}: {text_of(v)} is out of range") from None
    if math.isinf(out):
        raise ResultError(f"{what}: {text_of(v)} is out of range")
    return out


def as_bool(v: object, what: str) -> bool:
    if not isinstance(v, bool):
        raise ResultError(f"{what}: expected true or false, got {type(v).__name__}")
    return v


def as_str(v: object, what: str) -> str:
    if not isinstance(v, str):
        raise ResultError(f"{what}: expected text, got {type(v).__name__}")
    return v


def as_list(v: object, what: str, n: int | None = None) -> list[Any]:
    if not isinstance(v, list):
        raise ResultError(f"{what}: expected a list, got {type(v).__name__}")
    if n is not None and len(v) != n:
        raise ResultError(f"{what}: expected {n} entries, got {len(v)}")
    return v


def as_counts(v: object, what: str) -> dict[str, int]:
    return {as_str(k, what): as_int(n, f"{what}[{text_of(k)}]") for k, n in as_obj(v, what).items()}
