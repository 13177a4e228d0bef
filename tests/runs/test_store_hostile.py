"""Nothing in a results folder runs code, nor is mixed in unasked (issue 23, items 1, 2, 5, 6).

A sweep's or study's store (``OUT/.pcavoid-work``) holds data only (pcavoid.runs.codec: JSON and
``.npz`` arrays, each stamped with its plan's fingerprint and its task's key). Hostile files are
crafted in a real store, left by a real ``pcavoid sweep`` (``--strict`` refuses a damaged log
after the good one is saved), and the real command is run on it: every payload would create a
marker file if it ran. What the user sees is what docs/bad-inputs.md says (a store that cannot
be verified is refused, exit 2; a saved result that is not valid runs again, with one note).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import os
import pickle
import shlex
import shutil
import signal
import socket
import struct
import subprocess
import sys
import time
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from pcavoid.core import config_grid, parse_kernel
from pcavoid.frames.spec import RunSpec
from pcavoid.io.worlds import load_worlds
from pcavoid.io.writers import write_mcap
from pcavoid.jobs.log_result import log_codec
from pcavoid.jobs.sweep import LogResult, SweepPlan, sweep_log
from pcavoid.outputs.files import WORK_FOLDER
from pcavoid.runs.codec import ResultError, decode_result, encode_result
from pcavoid.runs.lock import LOCK_FILE
from pcavoid.sim.loop import SimSettings
from pcavoid.sim.scenes import corridor_run
from pcavoid.studies.simulate import SimPlan, WorldRuns, simulate_one
from pcavoid.studies.world_runs import world_codec
from tests.conftest import SAMPLES
from tests.hostile import pcavoid_command, run_cli

GRID = ["--kernel", "greedy", "--kernel", "gaussian", "--strict"]


# -- payloads ---------------------------------------------------------------------------------


def _text(s: str) -> bytes:
    b = s.encode()
    return b"X" + struct.pack("<I", len(b)) + b  # BINUNICODE


def reduce_pickle(module: str, name: str, arg: str) -> bytes:
    """A protocol-4 pickle that calls ``module.name(arg)`` when loaded (a dotted ``name`` is
    looked up attribute by attribute, as ``pcavoid.runs.tasks`` + ``os.system`` was)."""
    return b"\x80\x04" + _text(module) + _text(name) + b"\x93" + _text(arg) + b"\x85R."


def payloads(marker: Path) -> dict[str, bytes]:
    touch = f"touch {shlex.quote(str(marker))}"
    return {
        "builtins.exec": reduce_pickle("builtins", "exec", f"open({str(marker)!r}, 'w').close()"),
        "pcavoid.runs.tasks.os.system": reduce_pickle("pcavoid.runs.tasks", "os.system", touch),
        "numpy.f2py.os.system": reduce_pickle("numpy.f2py", "os.system", touch),
    }


class _Exec:
    """An object whose pickle runs ``code`` (what an object array in an .npy holds)."""

    def __init__(self, code: str) -> None:
        self.code = code

    def __reduce__(self) -> tuple[object, tuple[str]]:
        return (exec, (self.code,))


def test_the_payloads_are_live(tmp_path: Path) -> None:
    # the control: loaded by pickle, the payload does create its marker (nothing below loads it)
    marker = tmp_path / "ran"
    pickle.loads(payloads(marker)["builtins.exec"])
    assert marker.exists()


# -- a real store to tamper with ------------------------------------------------------------------


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("logs")
    write_mcap(folder / "good.mcap", corridor_run(40, seed=3))
    (folder / "damaged.mcap").write_bytes((SAMPLES / "corridor.mcap").read_bytes()[:150_000])
    return folder


@pytest.fixture(scope="module")
def pristine(logs: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``OUT``, holding the store of a sweep that saved good.mcap's result, then was refused."""
    cwd = tmp_path_factory.mktemp("pristine")
    run = run_cli(["sweep", str(logs / "good.mcap"), str(logs / "damaged.mcap"), *GRID, "-o", "sw"], cwd, 120)
    assert run.code == 1 and "(refused: --strict)" in run.stderr, run.stderr
    store = cwd / "sw" / WORK_FOLDER
    assert sorted(p.suffix for p in store.iterdir()) == [".json", ".npz"]
    return cwd / "sw"


@pytest.fixture(scope="module")
def clean_rows(logs: Path, tmp_path_factory: pytest.TempPathFactory) -> list[dict[str, str]]:
    cwd = tmp_path_factory.mktemp("clean")
    run = run_cli(["sweep", str(logs / "good.mcap"), *GRID, "-o", "sw"], cwd, 120)
    assert run.code == 0, run.stderr
    return _rows(cwd / "sw" / "results.csv")


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return [{k: v for k, v in row.items() if k != "compute_us"} for row in csv.DictReader(f)]


def _copy(pristine: Path, tmp: Path) -> tuple[Path, Path, str, str]:
    """A copy of the store: the output folder, its saved result's file, the plan and the key."""
    out = tmp / "sw"
    shutil.copytree(pristine, out)
    [saved] = (out / WORK_FOLDER).glob("*.npz")
    plan = json.loads((out / WORK_FOLDER / "store.json").read_text())["plan"]
    return out, saved, plan, saved.stem


def _resume(logs: Path, tmp: Path, *more: str) -> tuple[int, str]:
    run = run_cli(["sweep", str(logs / "good.mcap"), *GRID, "-o", "sw", *more], tmp, 120)
    assert "Traceback" not in run.stderr, run.stderr
    assert not run.peak_mb > 1024, run.peak_mb  # the limits of issue 23: 1 GiB, under a 6 GiB prlimit
    return run.code, run.stderr


def _error(stderr: str) -> str:
    [line] = [ln for ln in stderr.splitlines() if ln.startswith("Error:")]
    return line


def _archive(members: dict[str, bytes], compression: int = zipfile.ZIP_STORED) -> bytes:
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", compression) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return out.getvalue()


def _members(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as zf:
        return {n: zf.read(n) for n in zf.namelist()}


def _npy(arr: np.ndarray, allow_pickle: bool = False) -> bytes:
    f = io.BytesIO()
    np.lib.format.write_array(f, arr, allow_pickle=allow_pickle)
    return f.getvalue()


# -- pickles: never loaded ------------------------------------------------------------------------


@pytest.mark.parametrize("payload", ["builtins.exec", "pcavoid.runs.tasks.os.system", "numpy.f2py.os.system"])
@pytest.mark.parametrize("store_json", [True, False], ids=["with-store.json", "without-store.json"])
@pytest.mark.parametrize("resume", [True, False], ids=["--resume", "plain"])
def test_a_pickle_in_the_store_is_refused_unread(
    logs: Path, pristine: Path, tmp_path: Path, payload: str, store_json: bool, resume: bool
) -> None:
    out, saved, _, key = _copy(pristine, tmp_path)
    marker = tmp_path / "ran"
    (saved.parent / f"{key}.pkl").write_bytes(payloads(marker)[payload])
    saved.unlink()
    if not store_json:  # a shared, copied or unpacked results folder
        (out / WORK_FOLDER / "store.json").unlink()
    code, err = _resume(logs, tmp_path, *(["--resume"] if resume else []))
    assert not marker.exists()
    assert code == 2
    assert _error(err) == (
        f"Error: sw/{WORK_FOLDER}: holds 1 pickled task result (of an older pcavoid, or not pcavoid's),"
        f" which pcavoid does not load (a pickle can run code); remove sw/{WORK_FOLDER} to start again"
    )
    assert not (out / "results.csv").exists() and not (out / WORK_FOLDER / LOCK_FILE).exists()


# -- files that are not valid results: their task runs again ------------------------------------


def _hostile_files(saved: Path, marker: Path) -> dict[str, bytes]:
    members = _members(saved)
    head = json.loads(members["result.json"])

    def with_json(value: object) -> bytes:
        return _archive({**members, "result.json": json.dumps(value).encode()})

    def with_result(**changes: object) -> bytes:
        return with_json({**head, "result": {**head["result"], **changes}})

    obj = _npy(np.array([_Exec(f"open({str(marker)!r}, 'w').close()")], dtype=object), allow_pickle=True)
    huge = _npy(np.zeros(4, dtype=np.int64)).replace(b"(4,)", b"(1000000000000,)")
    return {
        "a pickle named .npz": payloads(marker)["builtins.exec"],
        "an object array": _archive({**members, "sums/frames.npy": obj}),
        "every array an object array": _archive(
            {n: obj if n.endswith(".npy") else d for n, d in members.items()}
        ),
        "result.json an int": with_json(3),
        "result.json a list": with_json([head]),
        "a result that is an int": with_json({**head, "result": 3}),
        "a result that is a list": with_json({**head, "result": [head["result"]]}),
        "a JSON of the wrong shape": with_result(problems=[1, 2], seconds="soon"),
        "sums of the wrong shape": with_result(sums={**head["result"]["sums"], "configs": 3}),
        "an array of 10^12 elements": _archive({**members, "sums/frames.npy": huge}),
        "another result type": with_json({**head, "type": "world-runs"}),
        "JSON nested 10^5 deep": _archive({**members, "result.json": b"[" * 100_000 + b"]" * 100_000}),
        "not UTF-8": _archive({**members, "result.json": b"\xff\xfe{"}),
        "a JSON bomb (100 MiB in 100 kB)": _archive(
            {**members, "result.json": b" " * (100 << 20)}, zipfile.ZIP_DEFLATED
        ),
        "empty": b"",
    }


def test_a_saved_result_that_is_not_valid_runs_again(
    logs: Path, pristine: Path, tmp_path: Path, clean_rows: list[dict[str, str]]
) -> None:
    _, model, _, key = _copy(pristine, tmp_path / "model")
    marker = tmp_path / "ran"
    files = _hostile_files(model, marker)
    for i, (what, data) in enumerate(files.items()):
        cwd = tmp_path / f"case{i}"
        out, saved, _, _ = _copy(pristine, cwd)
        saved.write_bytes(data)
        t0 = time.monotonic()
        code, err = _resume(logs, cwd, "--resume")
        assert code == 0, (what, err)
        assert time.monotonic() - t0 < 30, what
        [note] = [ln for ln in err.splitlines() if ln.startswith("note:")]
        assert note.startswith(f"note: sw/{WORK_FOLDER}: 1 saved result not valid, run again ({key}.npz: "), (
            what
        )
        assert len(note) <= 1000 and "resuming:" not in err, what
        assert _rows(out / "results.csv") == clean_rows, what  # swept again: the very figures
        assert not (out / WORK_FOLDER).exists()
    assert not marker.exists()


@pytest.mark.parametrize("kind", ["symlink to /dev/zero", "FIFO", "folder"])
def test_a_saved_result_that_is_no_file_is_not_read(
    logs: Path, pristine: Path, tmp_path: Path, kind: str
) -> None:
    _, saved, _, key = _copy(pristine, tmp_path)
    saved.unlink()
    if kind == "FIFO":
        os.mkfifo(saved)
    elif kind == "folder":
        saved.mkdir()
        (saved / "x").write_text("x")
    else:
        saved.symlink_to("/dev/zero")
    t0 = time.monotonic()
    code, err = _resume(logs, tmp_path, "--resume")
    assert time.monotonic() - t0 < 30
    assert f"1 saved result not valid, run again ({key}.npz: " in err
    if kind == "folder":  # its rerun cannot replace a folder: one line names it
        assert code == 1 and _error(err) == f"Error: sw/{WORK_FOLDER}/{key}.npz: Is a directory"
    else:
        assert code == 0, err


def test_a_pickle_in_a_studys_store_is_refused_unread(tmp_path: Path) -> None:
    marker = tmp_path / "ran"
    work = tmp_path / "st" / WORK_FOLDER
    work.mkdir(parents=True)
    for i, payload in enumerate(payloads(marker).values()):
        (work / f"{i:024x}.pkl").write_bytes(payload)
    for more in ([], ["--resume"]):
        run = run_cli(
            ["simulate", str(SAMPLES / "worlds.json"), "--trials", "1", "-o", "st", *more], tmp_path
        )
        assert run.code == 2 and "Traceback" not in run.stderr
        assert _error(run.stderr).startswith(f"Error: st/{WORK_FOLDER}: holds 3 pickled task results (")
    assert not marker.exists()


# -- another plan's results: refused, never merged ---------------------------------------------


def test_results_that_cannot_be_verified_are_refused(logs: Path, pristine: Path, tmp_path: Path) -> None:
    # results without store.json (a copied or half-shared store): not resumed unasked
    out, saved, _, key = _copy(pristine, tmp_path / "a")
    (out / WORK_FOLDER / "store.json").unlink()
    for more in ([], ["--resume"]):
        code, err = _resume(logs, tmp_path / "a", *more)
        assert code == 2 and _error(err) == (
            f"Error: sw/{WORK_FOLDER}: holds 1 saved result but no store.json: they cannot be checked"
            f" against this sweep and are not used; remove sw/{WORK_FOLDER} to start again"
        )
    # a result of another plan beside this plan's store.json: the store is refused, not mixed
    out, saved, _, key = _copy(pristine, tmp_path / "b")
    members = _members(saved)
    head = json.loads(members["result.json"])
    head["stamp"]["plan"] = "0" * 64
    saved.write_bytes(_archive({**members, "result.json": json.dumps(head).encode()}))
    code, err = _resume(logs, tmp_path / "b", "--resume")
    assert code == 2 and _error(err) == (
        f"Error: sw/{WORK_FOLDER}/{key}.npz: a result of another plan than this sweep's: the store"
        f" cannot be verified and is not used; remove sw/{WORK_FOLDER} to start again"
    )
    assert not (out / "results.csv").exists()
    # a store of another plan (other options): refused as before
    code, err = _resume(logs, tmp_path / "b", "--resume", "--alpha", "3")
    assert code == 2 and "had other options" in _error(err)


# -- the codec alone ------------------------------------------------------------------------------


def test_a_log_result_round_trips_bit_for_bit(logs: Path) -> None:
    plan = SweepPlan(RunSpec(config_grid([parse_kernel("greedy"), parse_kernel("gaussian")], [1.0, 2.0])))
    result = sweep_log(logs / "good.mcap", plan)
    assert result.sums is not None
    result.sums.regret_sum[0] = -0.0  # kept by its bits
    data = encode_result(result, log_codec(), {"plan": "p"})
    assert data == encode_result(result, log_codec(4), {"plan": "p"})  # the same result, the same bytes
    back = decode_result(data, log_codec(configs=4), {"plan": "p"})
    assert isinstance(back, LogResult) and back.sums is not None
    assert dataclasses.replace(back, sums=None) == dataclasses.replace(result, sums=None)
    for name in result.sums.__dataclass_fields__:
        a, b = getattr(result.sums, name), getattr(back.sums, name)
        assert np.array_equal(a, b) and getattr(a, "dtype", None) == getattr(b, "dtype", None), name
        assert np.asarray(a).tobytes() == np.asarray(b).tobytes(), name
    # np.load reads it without pickles
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        assert np.array_equal(npz["sums/frames"], result.sums.frames)
    for codec, says in [
        (log_codec(configs=3), "sums of 4 configurations, expected 3"),
        (world_codec(), "a 'sweep-log' result, not a world-runs one"),
    ]:
        with pytest.raises(ResultError, match=says):
            decode_result(data, codec)  # type: ignore[arg-type]
    with pytest.raises(ResultError, match="its plan is not this run's"):
        decode_result(data, log_codec(), {"plan": "q"})
    with pytest.raises(TypeError, match="not a world-runs result"):
        encode_result(result, world_codec())  # type: ignore[misc]


def test_a_worlds_runs_round_trip_and_bad_ones_are_refused() -> None:
    [world] = load_worlds(str(SAMPLES / "worlds.json"))[:1]
    plan = SimPlan(
        RunSpec(config_grid([parse_kernel("greedy"), parse_kernel("gaussian")])), SimSettings(), trials=2
    )
    runs = simulate_one(world, plan)
    data = encode_result(runs, world_codec(), {"plan": "p", "key": "k"})
    back = decode_result(data, world_codec(configs=2, runs=4), {"plan": "p", "key": "k"})
    assert isinstance(back, WorldRuns)
    assert back.world == runs.world and back.steps == runs.steps and back.seconds == runs.seconds
    for a, b in zip(runs.results, back.results, strict=True):
        assert {k: v for k, v in vars(a).items() if k != "trace"} == {
            k: v for k, v in vars(b).items() if k != "trace"
        }
        assert a.trace.dtype == b.trace.dtype and a.trace.tobytes() == b.trace.tobytes()
    members = _members_of(data)
    head = json.loads(members["result.json"])

    def tampered(**runs_changes: object) -> bytes:
        body = {**head["result"], "runs": {**head["result"]["runs"], **runs_changes}}
        return _archive({**members, "result.json": json.dumps({**head, "result": body}).encode()})

    n = len(runs.results)
    cases = {
        "config": (tampered(config=[5] * n), "runs\\[0\\].config: 5 is out of range"),
        "outcome": (tampered(outcome=["exploded"] * n), "not one of success, collision, timeout"),
        "contact": (tampered(contact=[[1.0]] * n), "expected 2 entries"),
        "rows": (tampered(trace_rows=[10**9] * n), r"runs.trace_rows: 1000000000 is out of range"),
        # a trace that declares more rows than its run has steps is refused before it is read: a
        # file of a few hundred KB of zeros would otherwise inflate to gigabytes (a review found)
        "rows_over_steps": (
            tampered(trace_rows=[s + 2 for s in head["result"]["runs"]["steps"]]),
            r"runs.trace_rows: \d+ is out of range",
        ),
        "steps": (tampered(steps=[10**12] * n), r"runs.steps: 1000000000000 is out of range"),
        "int64": (tampered(blocked_steps=[2**70] * n), "is out of range"),
        "count": (tampered(world=["w"]), "runs.world: expected 4 entries, got 1"),
    }
    for what, (bad, says) in cases.items():
        with pytest.raises(ResultError, match=says):
            decode_result(bad, world_codec(configs=2, runs=4))
        assert what


def _members_of(data: bytes) -> dict[str, bytes]:
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        return {n: zf.read(n) for n in zf.namelist()}


# -- concurrent runs ------------------------------------------------------------------------------


@pytest.fixture
def three_logs(tmp_path: Path) -> Path:
    folder = tmp_path / "data"
    folder.mkdir()
    for i in range(3):
        write_mcap(folder / f"log{i}.mcap", corridor_run(200, seed=i))
    return folder


@pytest.fixture
def stopped() -> Iterator[Callable[[list[str], Path, Callable[[], bool]], subprocess.Popen[str]]]:
    """Start ``pcavoid ARGS`` and stop it (SIGSTOP) once ``ready()``; continued at the end."""
    procs: list[subprocess.Popen[str]] = []

    def start(args: list[str], cwd: Path, ready: Callable[[], bool]) -> subprocess.Popen[str]:
        proc = subprocess.Popen(
            [*pcavoid_command(), *args], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        procs.append(proc)
        end = time.monotonic() + 60
        while not ready():
            assert proc.poll() is None and time.monotonic() < end, "the first run ended before it was ready"
            time.sleep(0.005)
        proc.send_signal(signal.SIGSTOP)
        return proc

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGCONT)
            proc.kill()
            proc.wait()


def test_a_second_run_into_the_folder_says_another_run_is_writing(
    tmp_path: Path, three_logs: Path, stopped: Callable[..., subprocess.Popen[str]]
) -> None:
    args = ["sweep", str(three_logs), "--kernel", "greedy", "--jobs", "1", "-o", "out"]
    lock = tmp_path / "out" / WORK_FOLDER / LOCK_FILE
    says = (
        "Error: out: another pcavoid run (process {pid}) is writing there; wait for it to end, or choose"
        f" another folder (if no run is, remove out/{WORK_FOLDER}/{LOCK_FILE})"
    )
    # into one new folder: the first has the lock; the second says so (not "not a pcavoid sweep")
    first = stopped(args, tmp_path, lock.exists)
    second = run_cli(args, tmp_path, 60)
    assert second.code == 2 and _error(second.stderr) == says.format(pid=first.pid), second.stderr
    first.send_signal(signal.SIGCONT)
    assert first.wait(120) == 0
    assert not lock.exists() and not lock.parent.exists()
    # into an existing sweep folder whose run has saved a result (not "holds 1 finished task")
    again = stopped(args, tmp_path, lambda: any(lock.parent.glob("*.npz")))
    for more in ([], ["--resume"]):
        second = run_cli([*args, *more], tmp_path, 60)
        assert second.code == 2 and _error(second.stderr) == says.format(pid=again.pid), second.stderr
    again.send_signal(signal.SIGCONT)
    assert again.wait(120) == 0
    assert run_cli(args, tmp_path, 120).code == 0


def test_a_killed_runs_lock_is_taken_over(tmp_path: Path) -> None:
    log = tmp_path / "a.mcap"
    write_mcap(log, corridor_run(20))
    lock = tmp_path / "out" / WORK_FOLDER / LOCK_FILE
    lock.parent.mkdir(parents=True)
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()  # its process id is free now
    lock.write_text(
        json.dumps({"tool": "pcavoid", "pid": gone.pid, "host": socket.gethostname(), "started": 1})
    )
    run = run_cli(["sweep", str(log), "--kernel", "greedy", "-o", "out"], tmp_path, 60)
    assert run.code == 0, run.stderr
    assert not lock.parent.exists()
    # a lock of another machine cannot be checked from here: refused, saying what to do
    lock.parent.mkdir()
    lock.write_text(json.dumps({"tool": "pcavoid", "pid": 4242, "host": "rover-7", "started": 1}))
    run = run_cli(["sweep", str(log), "--kernel", "greedy", "-o", "out"], tmp_path, 60)
    assert run.code == 2 and _error(run.stderr) == (
        "Error: out: another pcavoid run (process 4242 on rover-7) is writing there; wait for it to"
        f" end, or choose another folder (if no run is, remove out/{WORK_FOLDER}/{LOCK_FILE})"
    )
    # garbage where the lock is: refused the same way, never a traceback
    lock.write_bytes(b"\xff" * 10)
    run = run_cli(["sweep", str(log), "--kernel", "greedy", "-o", "out"], tmp_path, 60)
    assert run.code == 2 and "another pcavoid run is writing there" in _error(run.stderr)
    assert "Traceback" not in run.stderr
