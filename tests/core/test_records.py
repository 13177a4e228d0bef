"""Batches are read-only: every array of every ScanBatch and ConeBatch, whoever builds it."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from pcavoid.core.fused import FusedBatch
from pcavoid.core.records import Batch, ConeBatch, ScanBatch, batch_scans, read_only
from pcavoid.frames.pipeline import open_frames
from pcavoid.frames.spec import Source
from pcavoid.sim.scenes import corridor_run

SAMPLES = Path(__file__).resolve().parents[2] / "sample_logs"
LOGS = sorted(
    [p for p in SAMPLES.iterdir() if p.suffix in (".mcap", ".bag")]
    + [p for p in SAMPLES.iterdir() if (p / "metadata.yaml").exists()]
)


def _arrays(batch: ScanBatch | ConeBatch | FusedBatch) -> dict[str, np.ndarray]:
    out = {f.name: getattr(batch, f.name) for f in dataclasses.fields(batch)}
    return {k: v for k, v in out.items() if isinstance(v, np.ndarray)}


def assert_read_only(batch: Batch) -> None:
    assert isinstance(batch, ScanBatch | ConeBatch | FusedBatch)
    arrays = _arrays(batch)
    expected = {"ranges", "time_ns", "stamp_ns", "frame"}
    if isinstance(batch, FusedBatch):
        expected = {"phi", "ox", "oy", "raw", "rmin", "rmax", "present", "time_ns", "stamp_ns", "frame"}
    elif isinstance(batch, ConeBatch):
        expected = {"values", "reported", "center", "half_width", "range_min", "range_max"} | expected - {
            "ranges"
        }
    assert set(arrays) == expected
    for name, a in arrays.items():
        assert not a.flags.writeable, name
        if a.size:
            with pytest.raises(ValueError, match="read-only"):
                a.flat[0] = a.flat[0]
        with pytest.raises(ValueError, match="WRITEABLE"):  # nor through a view of it
            a.view().setflags(write=True)


def _batches(log: Path) -> list[Batch]:
    seen: list[Batch] = []
    source = Source(fuse=True) if log.name == "amr.mcap" else Source()  # several sensors: fused
    with open_frames(log, source, batch_frames=64) as frames:
        for batch in frames:
            seen += [batch, batch.take(slice(0, 3)), batch.take([0])]
    return seen


@pytest.mark.parametrize("log", LOGS, ids=[p.name for p in LOGS])
def test_every_batch_of_every_sample_log_is_read_only(log: Path) -> None:
    batches = _batches(log)
    assert len(batches) >= 3
    for batch in batches:
        assert_read_only(batch)


def test_hand_made_batches_are_read_only_and_the_caller_arrays_stay_theirs() -> None:
    for batch in batch_scans(corridor_run(7), max_frames=3):
        assert_read_only(batch)
    mine = np.ones((2, 4), dtype=np.float32)
    times = np.arange(2, dtype=np.int64)
    batch = ScanBatch("/s", "laser", -1.0, 0.5, 0.1, 10.0, 0.0, mine[:, :], times[:], times[:], times[:])
    assert_read_only(batch)
    assert mine.flags.writeable and times.flags.writeable  # views of the caller's arrays: copied
    mine[0, 0] = 7.0
    times[0] = 9
    assert batch.ranges[0, 0] == 1.0 and batch.time_ns[0] == 0  # the batch did not change
    owned = np.zeros((2, 3))
    cones = ConeBatch(
        "/ring",
        ("a", "b", "c"),
        np.zeros(3),
        np.full(3, 0.2),
        np.full(3, 0.1),
        np.full(3, 3.0),
        owned,
        times.copy(),
        times.copy(),
        times.copy(),
        np.ones((2, 3), dtype=bool),
    )
    assert_read_only(cones)
    assert cones.values is owned and not owned.flags.writeable  # owned arrays: frozen in place


def test_read_only_copies_views_of_writable_memory_only() -> None:
    frozen_bytes = np.frombuffer(b"\0" * 16, dtype=np.float32)
    assert read_only(frozen_bytes) is frozen_bytes  # read-only memory: no copy
    shared = bytearray(16)
    view = np.frombuffer(shared, dtype=np.float32)
    out = read_only(view)
    assert out is not view and view.flags.writeable  # the bytearray stays its owner's
    shared[0:4] = np.float32(5.0).tobytes()
    assert out[0] == 0.0 and view[0] == 5.0
    base = np.arange(6.0)
    base.setflags(write=False)
    sliced = base[1:4]
    assert read_only(sliced) is sliced  # a view of a frozen array: kept as it is
