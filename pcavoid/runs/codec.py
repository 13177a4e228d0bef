"""A finished task's result as data only, and back: a sweep's log (:class:`~pcavoid.jobs.sweep.LogResult`)
or a study's world (:class:`~pcavoid.studies.simulate.WorldRuns`), in the ``pcavoid-task-result``
format (:mod:`pcavoid.runs.data_format`: ``result.json`` and ``.npy`` arrays in an ``.npz``).

``result.json`` holds every string, count and scalar of the result; the arrays are a log's
metric sums (every field of :class:`~pcavoid.core.metrics.MetricSums`, taken from its dataclass
fields: an array whose values are mostly zero, such as a histogram, is kept as the flat positions
and values of its nonzero elements) and a world's trajectories (float32, one array for all its
runs). Decoding builds each result with its own constructor from values whose types, dtypes and
shapes it checks first; a file names no code and none is run. The encoder and the decoder are a
plain pair (bytes out, bytes in), for the store of ``--resume`` (:class:`pcavoid.runs.tasks.TaskStore`)
and for results that come back from workers.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Final

import numpy as np

from pcavoid.runs.data_format import (
    Archive,
    OtherStampError,
    ResultError,
    as_bool,
    as_counts,
    as_float,
    as_int,
    as_list,
    as_obj,
    as_str,
    check_keys,
    text_of,
    write_archive,
)

if TYPE_CHECKING:
    from pcavoid.core.metrics import MetricSums
    from pcavoid.jobs.sweep import LogResult
    from pcavoid.studies.simulate import WorldRuns

__all__ = [
    "SWEEP_LOG",
    "WORLD_RUNS",
    "Expect",
    "OtherStampError",
    "ResultError",
    "decode_result",
    "encode_result",
]

#: The result types, by the names the files give them.
SWEEP_LOG: Final = "sweep-log"
WORLD_RUNS: Final = "world-runs"
#: Without the expected number of configurations (:class:`Expect`), a log's sums may decode to
#: at most this many bytes.
MAX_DECODED_BYTES: Final = 1 << 30


@dataclass(frozen=True)
class Expect:
    """What a valid result must also be: of type ``kind`` (:data:`SWEEP_LOG`, :data:`WORLD_RUNS`),
    of ``configs`` configurations, with ``runs`` runs (a world's configurations x seeds)."""

    kind: str
    configs: int | None = None
    runs: int | None = None


def encode_result(result: LogResult | WorldRuns, stamp: Mapping[str, str] | None = None) -> bytes:
    """``result`` as the bytes of a ``pcavoid-task-result`` file; ``stamp`` (e.g. the plan's
    fingerprint and the task's key) is saved with it, for :func:`decode_result` to check."""
    from pcavoid.jobs.sweep import LogResult

    arrays: dict[str, np.ndarray] = {}
    if isinstance(result, LogResult):
        return write_archive(SWEEP_LOG, stamp or {}, _log_to_json(result, arrays), arrays)
    from pcavoid.studies.simulate import WorldRuns  # not imported by a sweep

    if isinstance(result, WorldRuns):
        return write_archive(WORLD_RUNS, stamp or {}, _world_to_json(result, arrays), arrays)
    raise TypeError(f"not a task result pcavoid saves: {type(result).__name__}")


def decode_result(
    data: bytes, stamp: Mapping[str, str] | None = None, expect: Expect | None = None
) -> LogResult | WorldRuns:
    """The result ``data`` holds. ``stamp``: the values its stamp must have (a differing one is
    :class:`OtherStampError`); ``expect``: its type and sizes.

    Raises:
        ResultError: ``data`` is not a valid result of that stamp and those sizes.
    """
    try:
        archive = Archive(data)
        try:
            archive.check_stamp(stamp or {})
            if expect is not None and archive.kind != expect.kind:
                raise ResultError(f"a {text_of(archive.kind)} result, not a {expect.kind} one")
            result: LogResult | WorldRuns
            if archive.kind == SWEEP_LOG:
                result = _log_from_json(archive, expect)
            elif archive.kind == WORLD_RUNS:
                result = _world_from_json(archive, expect)
            else:
                raise ResultError(f"unknown result type {text_of(archive.kind)}")
            archive.check_all_read()
            return result
        finally:
            archive.close()
    except ResultError:
        raise
    except (MemoryError, RecursionError) as err:
        raise ResultError(f"not a pcavoid task result ({type(err).__name__})") from None
    except Exception as err:  # whatever a damaged zip or JSON raises, as one line
        from pcavoid.runs.tasks import one_line

        raise ResultError(f"not a pcavoid task result ({one_line(err)})") from None


# -- a sweep's log ------------------------------------------------------------------------------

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


def _log_from_json(archive: Archive, expect: Expect | None) -> LogResult:
    from pcavoid.jobs.sweep import LogResult

    body = archive.body
    check_keys(body, "result", _LOG_KEYS)
    configs = expect.configs if expect is not None else None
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
    from pcavoid.core.metrics import MetricSums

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
    from pcavoid.core.metrics import MetricSums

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


# -- a study's world ----------------------------------------------------------------------------

_RUN_KEYS: Final = (
    "world",
    "world_index",
    "config",
    "seed",
    "outcome",
    "time_s",
    "path_m",
    "score",
    "steps",
    "blocked_steps",
    "contact",
    "trace_rows",
)


def _world_to_json(w: WorldRuns, arrays: dict[str, np.ndarray]) -> dict[str, object]:
    rs = w.results
    traces = [np.asarray(r.trace, dtype=np.float32).reshape(-1, 3) for r in rs]
    arrays["runs/trace"] = np.concatenate(traces) if traces else np.zeros((0, 3), dtype=np.float32)
    runs = {
        "world": [str(r.world) for r in rs],
        "world_index": [int(r.world_index) for r in rs],
        "config": [int(r.config) for r in rs],
        "seed": [int(r.seed) for r in rs],
        "outcome": [r.outcome.value for r in rs],
        "time_s": [float(r.time_s) for r in rs],
        "path_m": [float(r.path_m) for r in rs],
        "score": [float(r.score) for r in rs],
        "steps": [int(r.steps) for r in rs],
        "blocked_steps": [int(r.blocked_steps) for r in rs],
        "contact": [None if r.contact is None else [float(r.contact[0]), float(r.contact[1])] for r in rs],
        "trace_rows": [len(t) for t in traces],
    }
    return {"world": str(w.world), "seconds": float(w.seconds), "steps": int(w.steps), "runs": runs}


#: The most steps a stored run may have (1000 s, pcavoid.sim.loop's MAX_TIME_LIMIT, at a 0.1 ms
#: control period), and the most trace rows a stored world may have in all (192 MB of float32;
#: a study of 100 configurations x 10 seeds at 1000 s holds 2 million).
MAX_RUN_STEPS = 10_000_000
MAX_WORLD_TRACE_ROWS = 16_000_000


def _world_from_json(archive: Archive, expect: Expect | None) -> WorldRuns:
    from pcavoid.sim.loop import Outcome, RunResult
    from pcavoid.studies.simulate import WorldRuns

    body = archive.body
    check_keys(body, "result", ("world", "seconds", "steps", "runs"))
    runs = as_obj(body["runs"], "runs")
    check_keys(runs, "runs", _RUN_KEYS)
    n = len(as_list(runs["world"], "runs.world", expect.runs if expect is not None else None))
    cols = {k: as_list(runs[k], f"runs.{k}", n) for k in _RUN_KEYS}
    top = None if expect is None or expect.configs is None else expect.configs - 1
    # a run's trace holds a pose every trace_every steps and its last one: at most steps + 1 rows,
    # and a run has at most MAX_RUN_STEPS steps: bounded before the array is read
    steps_of = [as_int(x, "runs.steps", 0, MAX_RUN_STEPS) for x in cols["steps"]]
    rows = [as_int(x, "runs.trace_rows", 0, s + 1) for x, s in zip(cols["trace_rows"], steps_of, strict=True)]
    if sum(rows) > MAX_WORLD_TRACE_ROWS:
        raise ResultError(f"runs.trace_rows: {sum(rows)} rows in all, more than {MAX_WORLD_TRACE_ROWS}")
    trace = archive.array("runs/trace", np.dtype(np.float32), (sum(rows), 3))
    outcomes = {o.value: o for o in Outcome}
    results = []
    start = 0
    for i in range(n):
        what = f"runs[{i}]"
        outcome = cols["outcome"][i]
        if not isinstance(outcome, str) or outcome not in outcomes:
            raise ResultError(f"{what}.outcome: not one of {', '.join(outcomes)}")
        contact = cols["contact"][i]
        if contact is not None:
            x, y = as_list(contact, f"{what}.contact", 2)
            contact = (as_float(x, f"{what}.contact"), as_float(y, f"{what}.contact"))
        results.append(
            RunResult(
                world=as_str(cols["world"][i], f"{what}.world"),
                world_index=as_int(cols["world_index"][i], f"{what}.world_index"),
                config=as_int(cols["config"][i], f"{what}.config", 0, top),
                seed=as_int(cols["seed"][i], f"{what}.seed"),
                outcome=outcomes[outcome],
                time_s=as_float(cols["time_s"][i], f"{what}.time_s"),
                path_m=as_float(cols["path_m"][i], f"{what}.path_m"),
                score=as_float(cols["score"][i], f"{what}.score"),
                steps=as_int(cols["steps"][i], f"{what}.steps", 0),
                blocked_steps=as_int(cols["blocked_steps"][i], f"{what}.blocked_steps", 0),
                contact=contact,
                trace=trace[start : start + rows[i]].copy(),
            )
        )
        start += rows[i]
    return WorldRuns(
        world=as_str(body["world"], "world"),
        results=results,
        seconds=as_float(body["seconds"], "seconds"),
        steps=as_int(body["steps"], "steps", 0),
    )
