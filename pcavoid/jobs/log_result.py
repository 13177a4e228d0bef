"""One log's sweep result (:class:`LogResult`: its figures per configuration, or why it
failed) and how a sweep's task result is kept as data (:func:`log_codec`, a
:class:`pcavoid.runs.codec.ResultCodec`), for the store of ``--resume``.

``result.json`` holds every string, count and scalar of the result; the arrays are the log's
metric sums: every field of :class:`~pcavoid.core.metrics.MetricSums`, taken from its dataclass
fields (an array whose values are mostly zero, such as a histogram, is kept as the flat
positions and values of its nonzero elements). Decoding checks every value's type, dtype and
shape before the result is built.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from pcavoid.core.metrics import MetricSums
from pcavoid.runs.codec import ResultCodec
from pcavoid.runs.data_format import (
    Archive,
    ResultError,
    as_bool,
    as_counts,
    as_float,
    as_int,
    as_list,
    as_obj,
    as_str,
    check_keys,
)

#: The result type, by the name the files give it.
SWEEP_LOG: Final = "sweep-log"
#: Without the expected number of configurations, a log's sums may decode to at most this many bytes.
MAX_DECODED_BYTES: Final = 1 << 30


@dataclass
class LogResult:
    """One log's sweep: its figures per configuration, or why it failed."""

    log: str
    topic: str = ""
    sums: MetricSums | None = None
    error: str | None = None
    problems: dict[str, int] = field(default_factory=dict)
    notes: dict[str, int] = field(default_factory=dict)  # oddities that lose nothing (warnings only)
    seconds: float = 0.0
    readings: int = 0  # in the field of view
    dropped_nan: int = 0  # invalid readings dropped (data, not losses)
    dropped_out_of_range: int = 0
    values: list[dict[str, float]] | None = None  # per configuration, once the sums are pooled
    frames: int = 0

    @property
    def ok(self) -> bool:
        return self.error is None and (self.sums is not None or self.values is not None)

    def metric_values(self, config: int) -> dict[str, float]:
        """The figures of configuration ``config`` on this log."""
        if self.values is not None:
            return dict(self.values[config])
        assert self.sums is not None, "a failed log has no figures"
        return self.sums.values(config)

    def compact(self) -> LogResult:
        """This result without its sums (once added into the total): the figures per
        configuration and the frame count only, so that a sweep of many logs keeps little per log."""
        if self.sums is None:
            return self
        values = [self.sums.values(c) for c in range(len(self.sums.frames))]
        return dataclasses.replace(self, sums=None, values=values, frames=int(self.sums.frames[0]))


def log_codec(configs: int | None = None) -> ResultCodec[LogResult]:
    """The codec of a sweep's log results; ``configs``: the configurations every result must have."""
    return ResultCodec(SWEEP_LOG, LogResult, _log_to_json, functools.partial(_log_from_json, configs=configs))


_LOG_KEYS: Final = (
    "log",
    "topic",
    "error",
    "problems",
    "notes",
    "seconds",
    "readings",
    "dropped_nan",
    "dropped_out_of_range",
    "frames",
    "values",
    "sums",
)


def _log_to_json(r: LogResult, arrays: dict[str, np.ndarray]) -> dict[str, object]:
    return {
        "log": str(r.log),
        "topic": str(r.topic),
        "error": None if r.error is None else str(r.error),
        "problems": {str(k): int(n) for k, n in r.problems.items()},
        "notes": {str(k): int(n) for k, n in r.notes.items()},
        "seconds": float(r.seconds),
        "readings": int(r.readings),
        "dropped_nan": int(r.dropped_nan),
        "dropped_out_of_range": int(r.dropped_out_of_range),
        "frames": int(r.frames),
        "values": None if r.values is None else [{str(k): float(x) for k, x in v.items()} for v in r.values],
        "sums": None if r.sums is None else _sums_to_json(r.sums, arrays),
    }


def _log_from_json(archive: Archive, configs: int | None) -> LogResult:
    body = archive.body
    check_keys(body, "result", _LOG_KEYS)
    values = None
    if body["values"] is not None:
        values = [
            {as_str(k, "values"): as_float(x, f"values[{i}]") for k, x in as_obj(v, f"values[{i}]").items()}
            for i, v in enumerate(as_list(body["values"], "values", configs))
        ]
    sums = None if body["sums"] is None else _sums_from_json(as_obj(body["sums"], "sums"), archive, configs)
    error = body["error"]
    if sums is None and values is None and error is None:
        raise ResultError("a log result with neither figures nor an error")
    return LogResult(
        log=as_str(body["log"], "log"),
        topic=as_str(body["topic"], "topic"),
        sums=sums,
        error=None if error is None else as_str(error, "error"),
        problems=as_counts(body["problems"], "problems"),
        notes=as_counts(body["notes"], "notes"),
        seconds=as_float(body["seconds"], "seconds"),
        readings=as_int(body["readings"], "readings"),
        dropped_nan=as_int(body["dropped_nan"], "dropped_nan"),
        dropped_out_of_range=as_int(body["dropped_out_of_range"], "dropped_out_of_range"),
        values=values,
        frames=as_int(body["frames"], "frames"),
    )


def _sums_fields() -> list[tuple[str, object]]:
    """Each field of :class:`MetricSums` with its value in a one-configuration ``zeros``: an
    array's dtype and trailing shape (its first axis is the configurations), or a scalar's type."""
    one = MetricSums.zeros(1)
    return [(f.name, getattr(one, f.name)) for f in dataclasses.fields(MetricSums)]


def _sums_to_json(sums: MetricSums, arrays: dict[str, np.ndarray]) -> dict[str, object]:
    configs = len(sums.frames)
    dense: list[str] = []
    sparse: list[str] = []
    scalars: dict[str, object] = {}
    for name, like in _sums_fields():
        value = getattr(sums, name)
        if isinstance(like, np.ndarray):
            arr = np.asarray(value)
            if arr.dtype != like.dtype or arr.shape != (configs, *like.shape[1:]):
                raise TypeError(f"MetricSums.{name}: a {arr.dtype} {arr.shape} array, expected {like.dtype}")
            flat = arr.reshape(-1)
            at = np.flatnonzero(flat.view(f"u{arr.dtype.itemsize}"))  # by the bits: -0.0 is kept
            if 2 * at.size < flat.size:
                sparse.append(name)
                arrays[f"sums/{name}.at"] = at.astype(np.int64)
                arrays[f"sums/{name}.nz"] = flat[at]
            else:
                dense.append(name)
                arrays[f"sums/{name}"] = arr
        elif isinstance(like, bool):
            scalars[name] = bool(value)
        elif isinstance(like, int):
            scalars[name] = int(value)
        elif isinstance(like, float):
            scalars[name] = float(value)
        else:
            raise TypeError(f"MetricSums.{name}: a {type(like).__name__} is not saved")
    return {"configs": configs, "dense": dense, "sparse": sparse, "scalars": scalars}


def _sums_from_json(body: dict[str, Any], archive: Archive, configs: int | None) -> MetricSums:
    check_keys(body, "sums", ("configs", "dense", "sparse", "scalars"))
    n = as_int(body["configs"], "sums.configs", 1)
    if configs is not None and n != configs:
        raise ResultError(f"sums of {n} configurations, expected {configs}")
    fields = _sums_fields()
    if configs is None:
        size = sum(n * like.nbytes for _, like in fields if isinstance(like, np.ndarray))
        if size > MAX_DECODED_BYTES:
            raise ResultError(
                f"sums of {n:,} configurations: {size:,} bytes, over the limit of {MAX_DECODED_BYTES:,}"
            )
    dense = {as_str(x, "sums.dense") for x in as_list(body["dense"], "sums.dense")}
    sparse = {as_str(x, "sums.sparse") for x in as_list(body["sparse"], "sums.sparse")}
    scalars = as_obj(body["scalars"], "sums.scalars")
    if dense & sparse or dense | sparse != {name for name, like in fields if isinstance(like, np.ndarray)}:
        raise ResultError("sums: the arrays listed are not those of MetricSums")
    if set(scalars) != {name for name, like in fields if not isinstance(like, np.ndarray)}:
        raise ResultError("sums: the scalars listed are not those of MetricSums")
    values: dict[str, object] = {}
    for name, like in fields:
        what = f"sums.{name}"
        if isinstance(like, np.ndarray):
            shape = (n, *like.shape[1:])
            if name in dense:
                values[name] = archive.array(f"sums/{name}", like.dtype, shape)
            else:
                values[name] = _sparse(archive, f"sums/{name}", like.dtype, shape)
        elif isinstance(like, bool):
            values[name] = as_bool(scalars[name], what)
        elif isinstance(like, int):
            values[name] = as_int(scalars[name], what)
        else:
            values[name] = as_float(scalars[name], what)
    return MetricSums(**values)  # type: ignore[arg-type]


def _sparse(archive: Archive, name: str, dtype: np.dtype[Any], shape: tuple[int, ...]) -> np.ndarray:
    """A mostly-zero array from its nonzero elements' flat positions (``.at``) and values (``.nz``)."""
    size = math.prod(shape)
    found, _, _ = archive.header(f"{name}.at")
    if len(found) != 1 or not 0 <= found[0] <= size:
        raise ResultError(f"{name}.at.npy: not the positions of at most {size} elements")
    k = found[0]
    at = archive.array(f"{name}.at", np.dtype(np.int64), (k,))
    nz = archive.array(f"{name}.nz", dtype, (k,))
    if k and (at[0] < 0 or at[-1] >= size or np.any(np.diff(at) <= 0)):
        raise ResultError(f"{name}.at.npy: positions not increasing within the array")
    arr = np.zeros(shape, dtype=dtype)
    arr.reshape(-1)[at] = nz
    return arr
