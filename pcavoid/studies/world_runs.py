"""One world's runs in a study (:class:`WorldRuns`: every configuration x seed of it, a task's
result) and how it is kept as data (:func:`world_codec`, a
:class:`pcavoid.runs.codec.ResultCodec`), for the store of ``--resume``.

``result.json`` holds every run's strings, counts and scalars, column by column; the
trajectories are one float32 array for all the world's runs. Decoding bounds every count (the
steps of a run, the trace rows of a world) before an array is read, and checks every value
before the runs are built.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Final

import numpy as np

from pcavoid.runs.codec import ResultCodec
from pcavoid.runs.data_format import (
    Archive,
    ResultError,
    as_float,
    as_int,
    as_list,
    as_obj,
    as_str,
    check_keys,
)
from pcavoid.sim.loop import Outcome, RunResult

#: The result type, by the name the files give it.
WORLD_RUNS: Final = "world-runs"


@dataclass
class WorldRuns:
    """The runs of one world, and how long they took (wall clock, in their worker)."""

    world: str
    results: list[RunResult]
    seconds: float
    steps: int


def world_codec(configs: int | None = None, runs: int | None = None) -> ResultCodec[WorldRuns]:
    """The codec of a study's world results; ``configs``: the configurations of the study, ``runs``
    the runs every world has (configurations x seeds)."""
    read = functools.partial(_world_from_json, configs=configs, runs_n=runs)
    return ResultCodec(WORLD_RUNS, WorldRuns, _world_to_json, read)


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


def _world_from_json(archive: Archive, configs: int | None, runs_n: int | None) -> WorldRuns:
    body = archive.body
    check_keys(body, "result", ("world", "seconds", "steps", "runs"))
    runs = as_obj(body["runs"], "runs")
    check_keys(runs, "runs", _RUN_KEYS)
    n = len(as_list(runs["world"], "runs.world", runs_n))
    cols = {k: as_list(runs[k], f"runs.{k}", n) for k in _RUN_KEYS}
    top = None if configs is None else configs - 1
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
