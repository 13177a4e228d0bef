"""pcavoid.runs.dask_pool on real Dask clusters: a LocalCluster of worker processes, and a scheduler and
a worker started here as `dask scheduler` / `dask worker` subprocesses on loopback.

Every test is bounded in time (SIGALRM) and tears its clusters and subprocesses down. The task
functions of this module run on LocalCluster workers by reference: the workers are spawned with
this process's sys.path, on which the checkout is (tests/conftest.py).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from types import FrameType
from typing import Any, TypeVar

import numpy as np
import pytest

from pcavoid.core import config_grid, parse_kernel
from pcavoid.errors import ConfigError, LogError
from pcavoid.frames.spec import RunSpec
from pcavoid.io.loglists import find_logs
from pcavoid.io.worlds import load_worlds
from pcavoid.jobs.sweep import LogResult, SweepPlan, pooled, sweep_log
from pcavoid.runs.dask_connect import (
    HANDSHAKE_MAX_BYTES,
    SCHEDULER_FILE_MAX_BYTES,
    ClusterError,
    read_scheduler_file,
)
from pcavoid.runs.dask_pool import DaskPool, parse_address
from pcavoid.runs.tasks import TaskFailed
from pcavoid.sim.loop import RunResult, SimSettings
from pcavoid.sim.world import World
from pcavoid.studies.simulate import SimPlan, WorldRuns, simulate_one
from tests.conftest import SAMPLES
from tests.loopback import fake_scheduler

distributed = pytest.importorskip("distributed", reason="the dask extra: pip install '.[dask]'")

T = TypeVar("T")
TIMINGS = ("compute_s", "compute_frames")  # MetricSums fields that are timings, not results
KERNELS = ["greedy", "gaussian"]


@pytest.fixture(autouse=True)
def _bounded() -> Iterator[None]:
    """Fail a test that takes more than 120 s (a hung cluster), and let its teardown run."""

    def expire(_signum: int, _frame: FrameType | None) -> None:
        raise TimeoutError("the test took more than 120 s")

    old = signal.signal(signal.SIGALRM, expire)
    signal.alarm(120)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


@pytest.fixture(scope="module")
def local2() -> Iterator[DaskPool]:
    with DaskPool("local:2") as pool:
        yield pool


def sweep_plan() -> SweepPlan:
    return SweepPlan(RunSpec(config_grid([parse_kernel(k) for k in KERNELS])))


def sim_plan(trials: int = 2) -> SimPlan:
    return SimPlan(
        RunSpec(config_grid([parse_kernel(k) for k in KERNELS])), SimSettings(time_limit=6.0), trials
    )


def in_order(pairs: Iterator[tuple[int, T | TaskFailed]], n: int) -> list[T]:
    """Results by index; every index once, none failed."""
    got: dict[int, T | TaskFailed] = {}
    for index, result in pairs:
        assert index not in got
        got[index] = result
    assert sorted(got) == list(range(n))
    failed = [r for r in got.values() if isinstance(r, TaskFailed)]
    assert not failed, failed
    return [got[i] for i in range(n)]  # type: ignore[misc]


def assert_same_logs(dask: Sequence[LogResult], serial: Sequence[LogResult]) -> None:
    assert [r.log for r in dask] == [r.log for r in serial]
    for a, b in zip(dask, serial, strict=False):
        assert (a.topic, a.error, a.problems, a.notes) == (b.topic, b.error, b.problems, b.notes)
        assert (a.readings, a.dropped_nan, a.dropped_out_of_range) == (
            b.readings,
            b.dropped_nan,
            b.dropped_out_of_range,
        )
        assert (a.sums is None) == (b.sums is None)
    total, expected = pooled(dask), pooled(serial)
    assert total is not None and expected is not None
    for f in dataclasses.fields(total):
        if f.name not in TIMINGS:
            assert np.array_equal(getattr(total, f.name), getattr(expected, f.name)), f.name


def run_key(r: RunResult) -> tuple[Any, ...]:
    return (r.world, r.world_index, r.config, r.seed, r.outcome, r.time_s, r.path_m, r.score, r.steps,
            r.blocked_steps, r.contact)  # fmt: skip


def assert_same_runs(dask: Sequence[WorldRuns], serial: Sequence[WorldRuns]) -> None:
    a = [r for w in dask for r in w.results]
    b = [r for w in serial for r in w.results]
    assert [run_key(r) for r in a] == [run_key(r) for r in b]
    assert all(np.array_equal(x.trace, y.trace) for x, y in zip(a, b, strict=False))
    assert [w.steps for w in dask] == [w.steps for w in serial]


def worlds() -> list[World]:
    return load_worlds(str(SAMPLES / "worlds.json"))


# -- task functions of these tests (module level: workers import them by name) ---------------------
def fail_counting(item: tuple[str, str]) -> str:
    """Append a line to the file ``item[0]``, then raise unless the message ``item[1]`` is "ok"."""
    counter, message = item
    with open(counter, "a") as f:
        f.write("attempt\n")
    if message != "ok":
        raise LogError(f"{message}\nsecond line")
    return message


def square(x: int) -> int:
    return x * x


def set_version(version: str | None) -> None:
    """On a worker: pretend its pcavoid is ``version``, or that it has none (None)."""
    import pcavoid

    if version is None:
        sys.modules["pcavoid"] = None  # type: ignore[assignment]
    else:
        pcavoid.__version__ = version


# -- tests ---------------------------------------------------------------------------------------------
def _worker_settings() -> tuple[str | None, bool]:
    import dask

    profiled = bool(dask.config.get("distributed.worker.profile.enabled"))
    return os.environ.get("MALLOC_TRIM_THRESHOLD_"), profiled


def test_local_workers_keep_glibcs_malloc_and_run_no_profiler(local2: DaskPool) -> None:
    # Dask's MALLOC_TRIM_THRESHOLD_ made a sweep's workers spend a third of their time unmapping
    # numpy's temporaries; the profiler samples every 10 ms (pcavoid.runs.dask_pool.LOCAL_WORKER_CONFIG)
    settings = local2.client.run(_worker_settings)
    assert len(settings) == 2
    assert all(profiled is False for _, profiled in settings.values())
    cluster = local2._cluster
    assert cluster is not None
    nannies = list(cluster.workers.values())
    assert len(nannies) == 2  # what each nanny spawns its worker with (the tests' own environment aside)
    assert all("MALLOC_TRIM_THRESHOLD_" not in n.pre_spawn_env for n in nannies)
    assert all("OMP_NUM_THREADS" in n.pre_spawn_env for n in nannies)  # Dask's others kept


def test_a_local_cluster_without_its_dashboard() -> None:
    with DaskPool("local:1", dashboard=False) as pool:
        assert pool.dashboard is None and pool.workers == 1


def test_sweep_and_simulate_on_a_local_cluster_equal_serial(local2: DaskPool) -> None:
    assert local2.workers == 2
    assert (local2.dashboard or "").startswith("http://127.0.0.1:")  # bokeh is in the test extra
    logs = find_logs([str(SAMPLES)])
    assert len(logs) >= 6  # .mcap, .bag, the ROS 2 folders
    plan = sweep_plan()
    serial = [sweep_log(p, plan) for p in logs]
    assert any(r.error for r in serial) and any(r.sums is not None for r in serial)  # both kinds travel
    dask = in_order(local2.map_unordered(functools.partial(sweep_log, plan=plan), enumerate(logs)), len(logs))
    assert_same_logs(dask, serial)

    splan = sim_plan()
    ws = worlds()
    serial_runs = [simulate_one(w, splan) for w in ws]
    dask_runs = in_order(
        local2.map_unordered(functools.partial(simulate_one, plan=splan), enumerate(ws)), len(ws)
    )
    assert_same_runs(dask_runs, serial_runs)
    assert local2.in_flight() == 0 and local2.running() == 0


def test_items_are_read_as_tasks_are_submitted(local2: DaskPool) -> None:
    pulled = 0
    most = 0

    def items() -> Iterator[tuple[int, int]]:
        nonlocal pulled
        for i in range(200):
            pulled += 1
            yield i, i

    out: dict[int, int | TaskFailed] = {}
    for index, result in local2.map_unordered(square, items()):
        most = max(most, local2.in_flight())
        if not out:
            assert pulled <= 12  # 3 per worker thread (2 threads), not the whole list
        out[index] = result
    assert out == {i: i * i for i in range(200)}
    assert most <= 12
    assert local2.in_flight() == 0


def test_a_raising_task_is_retried_then_failed(local2: DaskPool, tmp_path: Path) -> None:
    bad, good = tmp_path / "bad.count", tmp_path / "good.count"
    got = dict(local2.map_unordered(fail_counting, [(0, (str(bad), "no such log")), (1, (str(good), "ok"))]))
    assert got[1] == "ok"
    assert got[0] == TaskFailed("LogError: no such log second line")  # in one line
    assert bad.read_text().count("attempt") == 1 + local2.retries == 3
    assert good.read_text().count("attempt") == 1

    with DaskPool(str(local2.client.scheduler.address), retries=0) as once:  # the same cluster, no retry
        [(_, failed)] = once.map_unordered(fail_counting, [(7, (str(tmp_path / "once"), "broken"))])
    assert failed == TaskFailed("LogError: broken second line")
    assert (tmp_path / "once").read_text().count("attempt") == 1


def test_a_killed_worker_is_replaced_and_the_run_completes() -> None:
    ws = worlds()
    plan = sim_plan(trials=8)  # 0.2-0.8 s a world: a worker is busy when it is killed
    items = [(i, ws[i % len(ws)]) for i in range(12)]
    serial = [simulate_one(w, plan) for _, w in items]
    with DaskPool("local:2") as pool:
        client = pool.client
        before = client.run(os.getpid)
        killed: int | None = None
        got: dict[int, WorldRuns | TaskFailed] = {}
        for index, result in pool.map_unordered(functools.partial(simulate_one, plan=plan), items):
            got[index] = result
            if killed is None:
                busy = [w for w, keys in client.processing().items() if keys]
                assert busy
                killed = before[busy[0]]
                os.kill(killed, signal.SIGKILL)
        assert killed is not None
        after = client.run(os.getpid)
        settings = client.run(_worker_settings)
    assert killed not in after.values() and len(after) == 2  # the nanny started a new worker
    assert all(profiled is False for _, profiled in settings.values())  # the new one has pcavoid's settings
    assert_same_runs(in_order(iter(got.items()), len(items)), serial)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _stop(procs: Sequence[subprocess.Popen[bytes]]) -> None:
    """SIGTERM the process groups of ``procs`` (ours: started in their own sessions), SIGKILL after 10 s."""
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    end = time.monotonic() + 10
    for p in procs:
        try:
            p.wait(timeout=max(0.1, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=5)


def test_a_scheduler_and_a_worker_on_loopback(tmp_path: Path) -> None:
    dask = Path(sys.executable).parent / "dask"
    assert dask.is_file(), dask
    file = tmp_path / "scheduler.json"
    procs: list[subprocess.Popen[bytes]] = []
    log = (tmp_path / "dask.log").open("wb")
    try:
        start = {"cwd": tmp_path, "stdout": log, "stderr": subprocess.STDOUT, "start_new_session": True}
        procs.append(
            subprocess.Popen(
                [
                    dask,
                    "scheduler",
                    "--host",
                    "127.0.0.1",
                    "--port",
                    "0",
                    "--scheduler-file",
                    file,
                    "--no-dashboard",
                ],
                **start,  # type: ignore[call-overload]
            )
        )
        end = time.monotonic() + 30
        while not (file.exists() and file.stat().st_size):
            assert time.monotonic() < end, "no scheduler file in 30 s"
            assert procs[0].poll() is None, "the scheduler exited"
            time.sleep(0.1)
        address = json.loads(file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        procs.append(
            subprocess.Popen(
                [
                    dask,
                    "worker",
                    "--nworkers",
                    "1",
                    "--nthreads",
                    "1",
                    "--scheduler-file",
                    file,
                    "--no-dashboard",
                ],
                **start,  # type: ignore[call-overload]
            )
        )
        with distributed.Client(address, timeout=10) as c:
            c.wait_for_workers(1, timeout=30)
            [(worker, info)] = c.scheduler_info()["workers"].items()
        for kind, other in (("worker", worker), ("nanny", info["nanny"])):  # not the scheduler
            with pytest.raises(ClusterError) as not_it:
                DaskPool(other).__enter__()
            assert str(not_it.value) == (
                f"--scheduler {other}: {other.removeprefix('tcp://')} is a Dask {kind}, not the"
                " scheduler: give the scheduler's address (`dask scheduler` prints it; its"
                " scheduler file holds it)"
            )

        logs = [SAMPLES / "corridor.mcap", SAMPLES / "corridor_ros2", SAMPLES / "amr.mcap"]
        plan = sweep_plan()
        with DaskPool(address) as pool:
            assert pool.workers == 1
            assert pool.dashboard is None  # --no-dashboard
            dask_results = in_order(
                pool.map_unordered(functools.partial(sweep_log, plan=plan), enumerate(logs)), 3
            )
        assert_same_logs(dask_results, [sweep_log(p, plan) for p in logs])

        with DaskPool(str(file)) as by_file:  # the scheduler file is an address too
            got = dict(by_file.map_unordered(square, [(0, 3)]))
        # The scheduler unpickles the tasks: it cannot import this module (not on its sys.path).
        assert isinstance(got[0], TaskFailed)
        assert got[0].message.startswith("RuntimeError: Error during deserialization of the task graph.")
    finally:
        _stop(procs)
        log.close()
    assert all(p.returncode is not None for p in procs)


def test_a_worker_with_another_pcavoid_is_refused() -> None:
    cluster = distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0"
    )
    try:
        with distributed.Client(cluster) as client:
            [worker] = client.nthreads()
            client.run(set_version, "0.0.9")
            with pytest.raises(ClusterError) as err:
                DaskPool(cluster.scheduler_address).__enter__()
            message = str(err.value)
            assert message == (
                f"worker {worker} has pcavoid 0.0.9, this machine has pcavoid {pool_version()}:"
                " install the same pcavoid on every worker"
                " (Dask's documentation: workers need the packages the tasks use)"
            )
            client.run(set_version, None)
            with pytest.raises(
                ClusterError, match=rf"^worker {worker} has pcavoid missing \(ModuleNotFoundError"
            ) as e2:
                DaskPool(cluster.scheduler_address).__enter__()
            assert "\n" not in str(e2.value)
    finally:
        cluster.close(timeout=10)


def pool_version() -> str:
    import pcavoid

    return pcavoid.__version__


@pytest.mark.parametrize(
    ("address", "message"),
    [
        ("local:x", "--scheduler local:x: N must be a positive integer"),
        ("local:0", "--scheduler local:0: N must be a positive integer"),
        ("  ", "--scheduler: give an address (tcp://host:8786) or local:N"),
    ],
)
def test_bad_addresses_are_config_errors(address: str, message: str) -> None:
    with pytest.raises(ConfigError) as err:
        DaskPool(address)
    assert str(err.value) == message


def test_address_forms() -> None:
    assert parse_address(" local:3 ").workers == 3  # type: ignore[union-attr]
    assert parse_address("tcp://10.0.0.1:8786") == "tcp://10.0.0.1:8786"
    with pytest.raises(ConfigError, match=r"^--scheduler foo://x:1: ValueError: unknown address scheme"):
        DaskPool("foo://x:1").__enter__()
    with pytest.raises(ConfigError, match="retries"):
        DaskPool("local:1", retries=-1)


def test_an_unreachable_scheduler_is_refused_quickly() -> None:
    address = f"tcp://127.0.0.1:{_free_port()}"
    t0 = time.monotonic()
    with pytest.raises(ClusterError) as err:
        DaskPool(address, connect_timeout=1.0).__enter__()
    assert time.monotonic() - t0 < 10
    assert str(err.value).startswith(f"--scheduler {address}: no scheduler answered within 1 s")
    assert "\n" not in str(err.value)


def test_importing_pcavoid_loads_no_dask() -> None:
    code = (
        "import sys, pcavoid, pcavoid.runs.dask_pool, pcavoid.jobs.sweep, pcavoid.studies.simulate\n"
        "import pcavoid_cli.main\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd="/")
    assert out.stdout.strip() == "[]"


CTRL_C = textwrap.dedent(
    """
    import signal, sys, time
    from pcavoid.runs.dask_pool import DaskPool

    def slow(x):  # of __main__: sent by value
        time.sleep(0.5)
        return x

    signal.signal(signal.SIGINT, signal.default_int_handler)  # a background job starts with it ignored
    if __name__ == "__main__":
        try:
            with DaskPool("local:2") as pool:
                for i, r in pool.map_unordered(slow, enumerate(range(100))):
                    print("done", i, flush=True)
        except KeyboardInterrupt:
            print("interrupted", flush=True)
            sys.exit(130)
    """
)


def test_ctrl_c_stops_the_local_cluster_quietly(tmp_path: Path) -> None:
    script = tmp_path / "run.py"
    script.write_text(CTRL_C)
    proc = subprocess.Popen(
        [sys.executable, str(script)], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        start_new_session=True, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()  # the first result: the workers run
        assert line.startswith("done"), line + proc.stderr.read() if proc.stderr else ""
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C reaches the whole process group
        t0 = time.monotonic()
        out, err = proc.communicate(timeout=30)
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    assert out.splitlines()[-1] == "interrupted"
    assert "Traceback" not in err, err  # no worker prints one
    assert took < 10


NOT_DASK = "does not speak Dask's protocol"


@pytest.mark.parametrize(
    ("mode", "says", "within"),
    [
        ("silent", "accepted the connection but sent nothing in 1 s: not a Dask scheduler", 5.0),
        ("http", f"{NOT_DASK} (it sent b'HTTP/1.1', not the start of a Dask message)", 5.0),
        ("banner", f"{NOT_DASK} (it sent b'HTTP/1.1', not the start of a Dask message)", 5.0),
        ("garbage", f"{NOT_DASK} (it sent b", 5.0),  # b'...' or b"..."
        ("close", f"{NOT_DASK} (it closed the connection", 5.0),
        ("length", "did not answer as a Dask scheduler within 1 s", 6.0),
        ("frames", f"{NOT_DASK} (its handshake does not decode: ", 5.0),
    ],
)
def test_a_server_that_is_not_a_scheduler_is_refused_in_time(mode: str, says: str, within: float) -> None:
    """Dask's own connect waits for the handshake without a timeout (a silent server: more than
    400 s), and allocates the length that starts it (HTTP: exabytes, a MemoryError). The bounds
    leave room for a loaded machine; the answers that are not Dask's take well under a second."""
    with fake_scheduler(mode) as address:
        t0 = time.monotonic()
        with pytest.raises(ClusterError) as err:
            DaskPool(address, connect_timeout=1.0).__enter__()
        took = time.monotonic() - t0
    message = str(err.value)
    at = address.removeprefix("tcp://")
    assert message.startswith(f"--scheduler {address}: "), message
    assert says in message and at in message.removeprefix(f"--scheduler {address}: "), message
    assert "8786" in message and "\n" not in message and len(message) < 1000
    assert took < within, took


def test_the_default_timeout_bounds_a_silent_scheduler() -> None:
    with fake_scheduler("silent") as address:
        t0 = time.monotonic()
        with pytest.raises(ClusterError, match="accepted the connection but sent nothing in 10 s"):
            DaskPool(address).__enter__()
        took = time.monotonic() - t0
    assert 9.5 < took < 15, took


def test_a_scheduler_file_names_its_address_in_the_errors(tmp_path: Path) -> None:
    file = tmp_path / "scheduler.json"
    with fake_scheduler("silent") as address:
        file.write_text(json.dumps({"type": "Scheduler", "address": address}))
        with pytest.raises(ClusterError) as err:
            DaskPool(str(file), connect_timeout=0.5).__enter__()
    assert str(err.value).startswith(
        f"--scheduler {file} (address {address}): {address.removeprefix('tcp://')} accepted the"
        " connection but sent nothing in 0.5 s"
    )


def _nested(path: Path) -> None:
    path.write_text("[" * 100_000 + "]" * 100_000)


@pytest.mark.parametrize(
    ("content", "says"),
    [
        (b"not json", "not a scheduler file (not JSON: JSONDecodeError: Expecting value"),
        (b"\xff\xfe{}", "not a scheduler file (not JSON: "),
        (b'{"type": "Scheduler"}', "not a scheduler file (no address in it; `dask scheduler"),
        (b'["tcp://127.0.0.1:1"]', "not a scheduler file (no address in it"),
        (b'{"address": 8786}', "not a scheduler file (its address is int, not text"),
        (b'{"address": "  "}', "not a scheduler file (its address is str, not text"),
        (None, "not a scheduler file (JSON nested too deeply)"),
        (b" " * (SCHEDULER_FILE_MAX_BYTES + 1), "not a scheduler file (1048577 bytes; one is about 1 KB"),
    ],
)
def test_a_malformed_scheduler_file_is_a_config_error(
    tmp_path: Path, content: bytes | None, says: str
) -> None:
    file = tmp_path / "scheduler.json"
    if content is None:
        _nested(file)
    else:
        file.write_bytes(content)
    for where in (lambda: read_scheduler_file(file), lambda: DaskPool(str(file)).__enter__()):
        with pytest.raises(ConfigError) as err:
            where()
        assert str(err.value).startswith(f"--scheduler {file}: {says}"), str(err.value)
        assert "\n" not in str(err.value) and len(str(err.value)) < 1000


def test_a_scheduler_file_that_is_not_a_file_is_refused_at_once(tmp_path: Path) -> None:
    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)  # no writer: reading it would wait for good
    with pytest.raises(ConfigError, match=r"not a scheduler file \(not a regular file\)$"):
        read_scheduler_file(fifo)
    (tmp_path / "dir.json").mkdir()
    with pytest.raises(ConfigError, match=r"not a scheduler file \(not a regular file\)$"):
        read_scheduler_file(tmp_path / "dir.json")
    with pytest.raises(ConfigError, match=r"cannot read the scheduler file \(No such file or directory\)$"):
        read_scheduler_file(tmp_path / "missing.json")


def test_a_real_handshake_is_within_the_length_allowed(local2: DaskPool) -> None:
    """The limit on a first message is far above what a scheduler sends (its handshake)."""
    import asyncio

    from distributed.comm import connect

    async def first() -> int:
        comm = await connect(local2.client.scheduler.address, timeout=10)
        try:
            return len(json.dumps(comm.remote_info, default=str))
        finally:
            comm.abort()

    assert asyncio.run(first()) < HANDSHAKE_MAX_BYTES // 100


@pytest.mark.parametrize("address", ["tcp://:", "tcp://127.0.0.1:99999", "tcp://127.0.0.1:abc"])
def test_an_address_that_is_none_is_one_line(address: str) -> None:
    """No Python wording leaks (``invalid literal for int()``), and nothing is dialled."""
    from pcavoid.runs.dask_connect import check_scheduler

    t = time.perf_counter()
    with pytest.raises(ConfigError, match=r"not a scheduler address|not a TCP port") as err:
        check_scheduler(address, f"--scheduler {address}")
    assert "int()" not in str(err.value) and "\n" not in str(err.value)
    assert time.perf_counter() - t < 5
