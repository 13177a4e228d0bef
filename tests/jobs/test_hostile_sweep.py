"""Hostile sweeps: lists of logs that never end, fan out, or name a million logs; FIFOs where a
file belongs; absurd ``--jobs`` and ``local:N``; many bad logs; huge error lines.

Each case is generated here (nothing large is committed) and run through the installed
``pcavoid`` in a fresh process under a 6 GiB address-space limit, checking the exit code, the
one line it prints, the wall time and the peak memory (docs/bad-inputs.md, "Lists of logs,
workers and messages", has the table with the measured figures).
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from pcavoid.errors import ConfigError
from pcavoid.io.loglists import DEFAULT_MAX_LOGS, MAX_LIST_BYTES, find_logs
from pcavoid.text import MAX_LINE
from tests.conftest import SAMPLES
from tests.hostile import PEAK_BUDGET_MB, Run, pcavoid_command, run_cli

LINUX = sys.platform.startswith("linux")
CORRIDOR = SAMPLES / "corridor.mcap"
GREEDY = ["--kernel", "greedy"]


def _lines(stderr: str, start: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith(start)]


def _one_error(run: Run, code: int, *parts: str) -> str:
    """The run exited ``code`` with exactly one ``Error:`` line holding ``parts``, no traceback,
    every line bounded; the line."""
    assert run.code == code, run.stderr[-2000:]
    errors = _lines(run.stderr, "Error:")
    assert len(errors) == 1, run.stderr[-2000:]
    for part in parts:
        assert part in errors[0], errors[0]
    assert "Traceback" not in run.stderr
    assert max(map(len, run.stderr.splitlines())) <= MAX_LINE
    return errors[0]


def _bounded(run: Run, seconds: float = 30.0) -> None:
    """Within ``seconds`` of CPU time (steady on a busy machine; twice that of wall time) and
    the peak memory budget."""
    assert run.cpu_seconds < seconds and run.seconds < 2 * seconds, (run.cpu_seconds, run.seconds)
    if LINUX:
        assert run.peak_mb < PEAK_BUDGET_MB, run.peak_mb


def _run_fed(args: list[str], tmp: Path, feed: Iterator[bytes], *, as_fd: bool = False) -> Run:
    """``pcavoid ARGS`` reading ``feed`` from a pipe: its stdin, or (``as_fd``) a descriptor
    named ``{fd}`` in ARGS, as bash's ``<(...)`` passes one; the writer stops when pcavoid
    closes the pipe."""
    read_end, write_end = os.pipe()
    args = [a.replace("{fd}", str(read_end)) for a in args]

    def write() -> None:
        try:
            with os.fdopen(write_end, "wb") as f:
                for block in feed:
                    f.write(block)
        except (BrokenPipeError, OSError):
            pass  # pcavoid has read all it wanted

    writer = threading.Thread(target=write, daemon=True)
    writer.start()
    t = time.perf_counter()
    proc = subprocess.run(
        [*pcavoid_command(), *args],
        stdin=None if as_fd else read_end,
        pass_fds=(read_end,) if as_fd else (),
        capture_output=True,
        text=True,
        cwd=tmp,
        timeout=60,
        check=False,
    )
    seconds = time.perf_counter() - t
    os.close(read_end)
    writer.join(5)
    return Run(proc.returncode, proc.stdout, proc.stderr, seconds, math.nan, math.nan)


def _fifo(path: Path) -> Path:
    if not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs here")
    os.mkfifo(path)
    return path


# --- lists that are not files, or never end ---------------------------------------------------


def test_dev_zero_as_a_list_is_refused_at_once(tmp_path: Path) -> None:
    if not Path("/dev/zero").exists():
        pytest.skip("no /dev/zero")
    run = run_cli(["sweep", "@/dev/zero", "-o", "out"], tmp_path, timeout=30)
    _one_error(run, 2, "/dev/zero: a character device, not a list of logs")
    _bounded(run, 5)
    assert not (tmp_path / "out").exists()


def test_a_pipe_of_zeros_or_endless_lines_is_read_within_the_bound(tmp_path: Path) -> None:
    zeros = (b"\0" * (1 << 20) for _ in range(200))
    run = _run_fed(["sweep", "@/dev/stdin", "-o", "out"], tmp_path, zeros)
    _one_error(run, 2, "/dev/stdin: holds a NUL byte at offset 0")
    assert run.seconds < 10
    endless = (b"corridor.mcap\n" * 75_000 for _ in range(200))  # 200 MB, one name over and over
    run = _run_fed(["sweep", "@/dev/stdin", "-o", "out"], tmp_path, endless)
    _one_error(run, 2, f"larger than {MAX_LIST_BYTES >> 20} MiB, too large for a list of logs")
    assert run.seconds < 20


def test_a_list_from_a_pipe_is_read_relative_to_the_current_folder(tmp_path: Path) -> None:
    shutil.copy(CORRIDOR, tmp_path / "corridor.mcap")
    run = _run_fed(
        ["sweep", "@/dev/stdin", *GREEDY, "-o", "out"], tmp_path, iter([b"# fleet\ncorridor.mcap\n"])
    )
    assert run.code == 0, run.stderr
    assert "over 1 log(s)" in run.stderr
    # as bash's process substitution gives one: @<(find . -name '*.mcap')
    run = _run_fed(
        ["sweep", "@/dev/fd/{fd}", *GREEDY, "-o", "sub"], tmp_path, iter([b"./corridor.mcap\n"]), as_fd=True
    )
    assert run.code == 0, run.stderr
    logs = json.loads((tmp_path / "sub" / "sweep-logs.json").read_text())["logs"]
    assert [entry["log"] for entry in logs] == ["corridor.mcap"]


# --- FIFOs where a file belongs ---------------------------------------------------------------


def test_a_fifo_as_a_list_is_refused_at_once(tmp_path: Path) -> None:
    _fifo(tmp_path / "fleet.txt")
    run = run_cli(["sweep", "@fleet.txt", "-o", "out"], tmp_path, timeout=30)
    _one_error(run, 2, "fleet.txt: a pipe with nothing to read (no program writes to it)")
    _bounded(run, 5)


def test_a_fifo_as_a_log_is_refused_at_once(tmp_path: Path) -> None:
    _fifo(tmp_path / "log.mcap")
    run = run_cli(["replay", "log.mcap"], tmp_path, timeout=30)
    _one_error(run, 1, "log.mcap: a named pipe (FIFO), not a regular file (a log is an MCAP file,")
    _bounded(run, 5)
    run = run_cli(["sweep", "log.mcap", str(CORRIDOR), *GREEDY, "-o", "out"], tmp_path, timeout=60)
    assert run.code == 3, run.stderr
    assert _lines(run.stderr, "warning: log.mcap: a named pipe (FIFO), not a regular file")
    _bounded(run)


@pytest.mark.parametrize("which", ["image", "map", "worlds", "grid"])
def test_a_fifo_as_a_map_image_worlds_or_grid_file_is_refused_at_once(tmp_path: Path, which: str) -> None:
    (tmp_path / "map.yaml").write_text("image: map.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    named = {"image": "map.pgm", "map": "room.yaml", "worlds": "worlds.json", "grid": "grid.yaml"}[which]
    _fifo(tmp_path / named)
    args = {
        "image": ["simulate", "map.yaml", "--start", "1,1,0", "--goal", "2,2", "-o", "out"],
        "map": ["simulate", "room.yaml", "--start", "1,1,0", "--goal", "2,2", "-o", "out"],
        "worlds": ["simulate", "worlds.json", "-o", "out"],
        "grid": ["sweep", str(CORRIDOR), "--grid", "grid.yaml", "-o", "out"],
    }[which]
    run = run_cli(args, tmp_path, timeout=30)
    _one_error(run, 2 if which == "grid" else 1, named, "not a regular file")
    _bounded(run, 5)
    assert not (tmp_path / "out").exists()


# --- lists that fan out, nest, or name too much -------------------------------------------------


def _fan_out(folder: Path, spelled: bool) -> Path:
    """8 lists of 10 lines: each line of list k names list k+1 (ten times, or ten spellings of
    it), the last names the log ten times: 10^8 entries read naively."""
    folder.mkdir()
    shutil.copy(CORRIDOR, folder / "a.mcap")
    for k in range(8):
        target = "a.mcap" if k == 7 else f"@l{k + 1}.txt"
        at, name = ("@", target[1:]) if target.startswith("@") else ("", target)
        lines = [at + ("./" * i if spelled else "") + name for i in range(10)]
        (folder / f"l{k}.txt").write_text("\n".join(lines) + "\n")
    return folder / "l0.txt"


@pytest.mark.parametrize("spelled", [False, True], ids=["same-names", "ten-spellings"])
def test_lists_that_fan_out_are_read_once_each(tmp_path: Path, spelled: bool) -> None:
    first = _fan_out(tmp_path / "lists", spelled)
    assert sum(p.stat().st_size for p in first.parent.glob("*.txt")) < 1500
    t = time.perf_counter()
    assert find_logs([f"@{first}"]) == [first.parent / "a.mcap"]
    assert time.perf_counter() - t < 1
    run = run_cli(["sweep", f"@{first}", *GREEDY, "-o", "out"], tmp_path, timeout=60)
    assert run.code == 0, run.stderr
    assert "over 1 log(s)" in run.stderr
    _bounded(run)


def test_lists_that_name_each_other_or_nest_too_deep(tmp_path: Path) -> None:
    shutil.copy(CORRIDOR, tmp_path / "a.mcap")
    (tmp_path / "x.txt").write_text("@y.txt\na.mcap\n")
    (tmp_path / "y.txt").write_text("@x.txt\n@./x.txt\n")
    assert find_logs([f"@{tmp_path / 'x.txt'}", f"@{tmp_path / 'y.txt'}"]) == [tmp_path / "a.mcap"]
    for k in range(10):
        (tmp_path / f"n{k}.txt").write_text(f"@n{k + 1}.txt\n")
    with pytest.raises(ConfigError, match="lists of logs nest more than 8 deep"):
        find_logs([f"@{tmp_path / 'n0.txt'}"])


def test_a_log_named_like_a_glob_is_itself(tmp_path: Path) -> None:
    for name in ("log[1].mcap", "log1.mcap"):
        shutil.copy(CORRIDOR, tmp_path / name)
    assert find_logs([str(tmp_path / "log[1].mcap")]) == [tmp_path / "log[1].mcap"]
    assert find_logs([str(tmp_path / "log[1-9].mcap")]) == [tmp_path / "log1.mcap"]
    again = find_logs([str(p) for p in find_logs([str(tmp_path)])])  # the CLI hands its logs on
    assert again == [tmp_path / "log1.mcap", tmp_path / "log[1].mcap"]


def test_a_list_line_of_50_mb_is_refused_in_one_short_line(tmp_path: Path) -> None:
    with (tmp_path / "long.txt").open("w") as f:
        f.write("a.mcap\n" + "a" * 50_000_000 + "\n")
    run = run_cli(["sweep", "@long.txt", "-o", "out"], tmp_path, timeout=30)
    line = _one_error(run, 2, "long.txt: a line longer than 4,096 bytes ('aaaa", "not a path")
    assert len(line) < 250
    _bounded(run, 5)


def test_warnings_on_paths_of_4_kb_keep_their_reason(tmp_path: Path) -> None:
    (tmp_path / "paths.txt").write_text("a" * 3000 + "\n" + "/".join(["b" * 300] * 3) + f"\n{CORRIDOR}\n")
    run = run_cli(["sweep", "@paths.txt", *GREEDY, "-o", "out"], tmp_path, timeout=60)
    assert run.code == 3, run.stderr
    warned = _lines(run.stderr, "warning:")
    assert len(warned) == 2
    assert all(len(w) < 300 and w.endswith("...: File name too long; skipped") for w in warned), warned
    logs = json.loads((tmp_path / "out" / "sweep-logs.json").read_text())["logs"]
    assert len(logs[0]["log"]) == 3000  # the file has the whole path


def test_a_million_missing_logs_are_refused_before_the_work(tmp_path: Path) -> None:
    with (tmp_path / "fleet.txt").open("w") as f:
        f.writelines(f"missing/log{i:07d}.mcap\n" for i in range(1_000_000))
    run = run_cli(["sweep", "@fleet.txt", "-o", "out"], tmp_path, timeout=60)
    _one_error(
        run,
        2,
        f"@fleet.txt: the lists name more than {DEFAULT_MAX_LOGS:,} distinct entries",
        f"--max-logs {DEFAULT_MAX_LOGS}); pass --max-logs N",
    )
    _bounded(run, 10)
    assert not (tmp_path / "out").exists()


def test_too_many_logs_in_a_folder_or_glob_are_refused(tmp_path: Path) -> None:
    (tmp_path / "logs").mkdir()
    for i in range(30):
        (tmp_path / "logs" / f"{i:02d}.mcap").touch()
    for given in (str(tmp_path / "logs"), str(tmp_path / "logs" / "*.mcap")):
        with pytest.raises(
            ConfigError, match=re.escape("more than 20 logs to sweep, the limit (--max-logs 20)")
        ):
            find_logs([given], max_logs=20)
    assert len(find_logs([str(tmp_path / "logs")], max_logs=30)) == 30


# --- many bad logs --------------------------------------------------------------------------------


def test_a_hundred_thousand_missing_logs_print_twenty_warnings_and_a_count(tmp_path: Path) -> None:
    missing = DEFAULT_MAX_LOGS - 1  # with the good log: the default limit
    with (tmp_path / "fleet.txt").open("w") as f:
        f.writelines(f"missing/log{i:06d}.mcap\n" for i in range(missing))
        f.write(f"{CORRIDOR}\n")
    run = run_cli(["sweep", "@fleet.txt", *GREEDY, "-o", "out"], tmp_path, timeout=120)
    assert run.code == 3, run.stderr[-2000:]
    warned = _lines(run.stderr, "warning:")
    assert len(warned) == 21, run.stderr[-3000:]
    assert warned[0] == "warning: missing/log000000.mcap: no such file or folder; skipped"
    assert (
        warned[-1]
        == f"warning: {missing - 20:,} more warnings like these; out/sweep-logs.json lists every one"
    )
    assert len(run.stderr) < 5000
    logs = json.loads((tmp_path / "out" / "sweep-logs.json").read_text())["logs"]
    assert len(logs) == missing + 1 and sum(not entry["ok"] for entry in logs) == missing
    _bounded(run, 30)


def test_a_folder_of_a_hundred_thousand_empty_files_is_bounded(tmp_path: Path) -> None:
    folder = tmp_path / "empty"
    folder.mkdir()
    for i in range(100_000):
        (folder / f"e{i:06d}.mcap").touch()
    run = run_cli(["sweep", "empty", *GREEDY, "-o", "out"], tmp_path, timeout=120)
    line = _one_error(run, 1, "Error: no log could be swept: empty/e000000.mcap: the file is empty;")
    assert line.endswith("; and 99,997 more logs failed")
    assert len(_lines(run.stderr, "warning:")) == 20
    assert len(run.stderr.splitlines()) < 25 and len(run.stderr) < 3000
    _bounded(run, 30)


# --- workers ------------------------------------------------------------------------------------


def test_jobs_beyond_the_logs_are_lowered_with_a_note(tmp_path: Path) -> None:
    run = run_cli(
        ["sweep", str(CORRIDOR), str(SAMPLES / "paper_profile.mcap"), *GREEDY, "--jobs", "1000", "-o", "out"],
        tmp_path,
        timeout=60,
    )
    assert run.code == 0, run.stderr
    assert _lines(run.stderr, "note: --jobs") == ["note: --jobs 1000 lowered to 2 (2 logs)"]
    _bounded(run)


def test_no_more_worker_processes_start_than_useful(monkeypatch: pytest.MonkeyPatch) -> None:
    from concurrent.futures import ProcessPoolExecutor

    from pcavoid.runs import processes as workers

    started: list[int] = []

    class Counted(ProcessPoolExecutor):
        def __init__(self, max_workers: int, initializer: Callable[[], object]) -> None:
            started.append(max_workers)
            super().__init__(max_workers=max_workers, initializer=initializer)

    monkeypatch.setattr(workers, "ProcessPoolExecutor", Counted)
    assert workers.run_parallel(abs, [-1, -2], 1000) == [1, 2]
    assert list(workers.iter_parallel(abs, [(0, -3), (1, -4)], 1000)) in ([(0, 3), (1, 4)], [(1, 4), (0, 3)])
    assert started == [2, 2]
    cap = workers.max_useful_workers()
    assert workers.useful_workers(1000, 10**6) == cap == 4 * workers.cpu_count()
    assert workers.lowered(1000, 10**6, "logs") == (cap, f"at most 4 workers per CPU: {cap} on this machine")
    assert workers.lowered(3, 10, "logs") == (3, None)


def test_local_n_beyond_use_is_lowered_without_allocating(capsys: pytest.CaptureFixture[str]) -> None:
    from pcavoid_cli.messages import useful_execution

    from pcavoid.runs.dask_pool import parse_address
    from pcavoid.runs.processes import max_useful_workers
    from pcavoid.runs.tasks import Execution

    t = time.perf_counter()
    huge = parse_address("local:99999999999999999999")
    assert not isinstance(huge, str)
    assert huge.workers == max_useful_workers() and huge.requested == 10**18
    digits = parse_address("local:" + "9" * 5000)  # past Python's 4,300-digit int() limit
    assert not isinstance(digits, str) and digits.workers == max_useful_workers()
    with pytest.raises(ConfigError, match="N must be a positive integer"):
        parse_address("local:\u00b2")  # a digit to str.isdigit, not to int()
    lowered = useful_execution(Execution(scheduler="local:30"), 2, "logs")
    assert lowered.scheduler == "local:2"
    assert capsys.readouterr().err == "note: --scheduler local:30 lowered to local:2 (2 logs)\n"
    assert useful_execution(Execution(jobs=1000), 3, "worlds").jobs == 3  # simulate: a world a task
    assert capsys.readouterr().err == "note: --jobs 1000 lowered to 3 (3 worlds)\n"
    assert useful_execution(Execution(jobs=2), 3, "worlds") == Execution(jobs=2)
    assert capsys.readouterr().err == ""
    assert time.perf_counter() - t < 1


def test_a_local_cluster_of_ten_to_the_twenty_workers_is_lowered(tmp_path: Path) -> None:
    pytest.importorskip("distributed", reason="the dask extra: pip install '.[dask]'")
    run = run_cli(
        ["sweep", str(CORRIDOR), *GREEDY, "--scheduler", "local:99999999999999999999", "-o", "out"],
        tmp_path,
        timeout=120,
    )
    assert run.code == 0, run.stderr
    assert _lines(run.stderr, "note: --scheduler") == [
        "note: --scheduler local:99999999999999999999 lowered to local:1 (1 log)"
    ]
    _bounded(run)


# --- every message bounded ------------------------------------------------------------------------


def test_click_errors_quoting_a_huge_value_are_clipped(tmp_path: Path) -> None:
    for args in (["sweep", "x", "--bogus" + "y" * 100_000], ["sweep", "x", "--rank-by", "z" * 100_000]):
        run = run_cli(args, tmp_path, timeout=30)
        assert run.code == 2, run.stderr[-500:]
        assert max(map(len, run.stderr.splitlines())) <= MAX_LINE
        assert _lines(run.stderr, "Error:")
