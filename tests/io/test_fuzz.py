"""Fuzzing the readers and the core: damaged logs must give a PcavoidError or a result, nothing else,
within a resource budget (:data:`BUDGET_SECONDS` of wall time, :data:`BUDGET_MB` of peak memory
growth per example: the resident peak, reset through ``/proc/self/clear_refs`` on Linux).

CI runs a few examples per target (fixed sequence under CI); run longer with, e.g.,
``PCAVOID_FUZZ_EXAMPLES=5000 python -m pytest tests/io/test_fuzz.py``.
"""

from __future__ import annotations

import faulthandler
import math
import os
import re
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from functools import cache
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from pcavoid.core import config_grid, parse_kernel
from pcavoid.errors import PcavoidError
from pcavoid.frames.spec import RunSpec
from pcavoid.io.writers import write_mcap, write_ros1_bag
from pcavoid.jobs.info import describe
from pcavoid.jobs.replay import replay
from pcavoid.sim.scenes import corridor_run

EXAMPLES = int(os.environ.get("PCAVOID_FUZZ_EXAMPLES", "60"))
CONFIGS = RunSpec(config_grid([parse_kernel("greedy"), parse_kernel("gaussian")]))

#: What replaying and describing one damaged seed file (a few KB) may cost at most. The readers'
#: limits (pcavoid/io/limits.py) bound what any file can make them allocate; a damaged length
#: that slipped past them shows here as memory, a superlinear step as time.
BUDGET_SECONDS = 20.0
BUDGET_MB = 256.0


def _kib(field: str) -> int:
    with open("/proc/self/status", encoding="ascii") as f:
        match = re.search(rf"^{field}:\s+(\d+) kB", f.read(), re.M)
    assert match is not None
    return int(match.group(1))


def _memory_meter() -> Callable[[], float]:
    """Start measuring; the returned function gives the peak growth since, in MB."""
    try:
        with open("/proc/self/clear_refs", "w", encoding="ascii") as f:
            f.write("5")  # resets VmHWM, the peak resident size, to the current one
        base = _kib("VmRSS")
        return lambda: (_kib("VmHWM") - base) / 1024
    except OSError:  # not Linux: count Python's and numpy's allocations instead
        tracemalloc.start()

        def traced() -> float:
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
            return peak / 2**20

        return traced


@cache
def seed_file(kind: str) -> bytes:
    scans = list(corridor_run(24, seed=11))
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / f"seed.{kind}"
        if kind == "mcap":
            write_mcap(p, scans, chunk_size=12_000)
        elif kind == "mcap-raw":
            write_mcap(p.with_suffix(".mcap"), scans, compression="none", chunk_size=12_000)
            p = p.with_suffix(".mcap")
        else:
            write_ros1_bag(p, scans, compression="lz4" if kind == "bag-lz4" else None)
        return p.read_bytes()


@st.composite
def damaged(draw: st.DrawFn, kind: str) -> bytes:
    data = bytearray(seed_file(kind))
    for _ in range(draw(st.integers(1, 4))):
        if not data:
            break
        op = draw(st.sampled_from(["cut", "flip", "u64", "u32", "splice", "zero"]))
        at = draw(st.integers(0, len(data) - 1))
        if op == "cut":
            del data[at:]
        elif op == "flip":
            data[at] ^= draw(st.integers(1, 255))
        elif op in ("u64", "u32"):
            width = 8 if op == "u64" else 4
            value = draw(st.sampled_from([0, 1, 2**31, 2**32 - 1, 2**63, 2 ** (8 * width) - 1]))
            data[at : at + width] = value.to_bytes(8, "little")[:width]
        elif op == "splice":
            end = min(len(data), at + draw(st.integers(1, 4096)))
            del data[at:end]
        else:
            end = min(len(data), at + draw(st.integers(1, 64)))
            data[at:end] = bytes(end - at)
    return bytes(data)


def _check(data: bytes, suffix: str) -> None:
    faulthandler.dump_traceback_later(120, exit=True)  # a hang fails loudly instead of stalling CI
    try:
        with tempfile.TemporaryDirectory() as tmp:
            p = Path(tmp) / f"fuzz{suffix}"
            p.write_bytes(data)
            t = time.perf_counter()
            peak_mb = _memory_meter()
            for run in (lambda: replay(p, CONFIGS), lambda: describe(p)):
                message = ""
                try:
                    run()
                except PcavoidError as err:
                    message = str(err).strip()
                assert "\n" not in message, message
            grew = peak_mb()
            assert time.perf_counter() - t < BUDGET_SECONDS
            assert grew < BUDGET_MB, f"{grew:.0f} MB for a {len(data)}-byte file"
    finally:
        faulthandler.cancel_dump_traceback_later()


FUZZ = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))


@FUZZ
@given(damaged("mcap"))
def test_fuzz_mcap_zstd(data: bytes) -> None:
    _check(data, ".mcap")


@FUZZ
@given(damaged("mcap-raw"))
def test_fuzz_mcap_uncompressed(data: bytes) -> None:
    _check(data, ".mcap")


@FUZZ
@given(damaged("bag"))
def test_fuzz_ros1_bag(data: bytes) -> None:
    _check(data, ".bag")


@FUZZ
@given(damaged("bag-lz4"))
def test_fuzz_ros1_bag_lz4(data: bytes) -> None:
    _check(data, ".bag")


@FUZZ
@given(
    st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=1, max_size=400),
    st.floats(-10, 10),
    st.one_of(st.floats(-1, 1), st.sampled_from([0.0, math.nan, math.inf])),
    st.one_of(st.floats(0, 50), st.just(math.nan)),
    st.one_of(st.floats(0, 100), st.sampled_from([math.nan, math.inf])),
)
def test_fuzz_core_on_any_scan(
    ranges: list[float], amin: float, inc: float, rmin: float, rmax: float
) -> None:
    """Any values a driver may write: a result or a clean skip, never an exception or NaN heading."""
    from pcavoid.core import Evaluator
    from pcavoid.core.records import Scan

    scan = Scan("/s", 0, 0, "f", amin, inc, rmin, rmax, np.array(ranges, dtype=np.float32))
    # the readers skip scans with an unusable geometry before the core sees them
    assume(bool(np.isfinite(inc) and inc != 0 and np.isfinite(rmax) and np.isfinite(amin)))
    (res,) = Evaluator(CONFIGS.configs).run([scan])
    ok = res.sector >= 0
    assert np.isfinite(res.heading[ok]).all()
    assert np.isnan(res.heading[~ok]).all()
