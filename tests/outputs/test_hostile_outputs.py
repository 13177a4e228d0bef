"""Output folders, interrupted runs and write errors, through the real command line.

docs/bad-inputs.md, "Interrupted runs and output folders": pcavoid replaces only what its
manifest says it wrote, keeps everything else byte for byte, refuses a file in its way before
touching anything, ends on SIGINT, SIGTERM and SIGHUP within seconds (workers too) with
128 + the signal number, leaves no hidden partial file or folder, and names the output file in
a write error. Signals are sent to a real ``pcavoid`` process.
"""

from __future__ import annotations

import contextlib
import errno
import fnmatch
import json
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner
from pcavoid_cli.main import main

from pcavoid.io.writers import write_mcap
from pcavoid.outputs.files import WORK_FOLDER
from pcavoid.sim.scenes import corridor_run
from tests.conftest import SAMPLES

SMALL = SAMPLES / "paper_profile.mcap"  # 10 frames: a report of it takes a second
CORRIDOR = SAMPLES / "corridor.mcap"
WORLDS = str(SAMPLES / "worlds.json")  # the sample worlds of `pcavoid simulate`


def cli(*args: str | Path) -> tuple[int, str]:
    result = CliRunner().invoke(main, [str(a) for a in args])
    if result.exception and not isinstance(result.exception, SystemExit):
        raise result.exception
    return result.exit_code, result.stderr


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (hidden ones too), by relative path, with its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def hidden(folder: Path) -> list[str]:
    """Hidden entries (temporary files and folders: .partial, .old) anywhere under ``folder``."""
    return [str(p.relative_to(folder)) for p in folder.rglob(".*")]


def manifest(folder: Path, marker: str = "pcavoid-report.json") -> dict[str, Any]:
    data: dict[str, Any] = json.loads((folder / marker).read_text())
    return data


def user_files(folder: Path) -> dict[str, bytes]:
    """Put a user's files into ``folder``: notes, the log itself, a subfolder."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "notes.txt").write_text("my notes\n")
    shutil.copy(CORRIDOR, folder / "corridor.mcap")
    (folder / "mine").mkdir()
    (folder / "mine" / "plot.png").write_bytes(b"\x89PNG not really")
    return {k: v for k, v in snapshot(folder).items() if k in ("notes.txt", "corridor.mcap", "mine/plot.png")}


@pytest.fixture(scope="module")
def earlier(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Earlier outputs, made once: ``rep`` (a report with frame 3) and ``sw`` (a sweep)."""
    base = tmp_path_factory.mktemp("earlier")
    assert cli("report", SMALL, "--beta", "0", "--frame", "3", "-o", base / "rep")[0] == 0
    assert cli("sweep", CORRIDOR, "--kernel", "greedy", "-o", base / "sw")[0] == 0
    return base


def copy_earlier(earlier: Path, name: str, dst: Path) -> None:
    shutil.copytree(earlier / name, dst, copy_function=shutil.copy)


# -- output folders -------------------------------------------------------------------------------


def test_a_second_report_keeps_the_users_files_and_replaces_only_its_own(
    tmp_path: Path, earlier: Path
) -> None:
    rep = tmp_path / "rep"
    copy_earlier(earlier, "rep", rep)
    first = set(manifest(rep)["files"])
    assert first == {p.name for p in rep.iterdir()} - {"pcavoid-report.json"}
    assert {"frame_0_scan_3_pq.png", "index.html"} <= first
    mine = user_files(rep)
    code, err = cli("report", rep / "corridor.mcap", "--kernel", "greedy", "--no-return", "nan", "-o", rep)
    assert code == 0, err
    assert {k: v for k, v in snapshot(rep).items() if k in mine} == mine  # byte for byte
    second = manifest(rep)
    assert second["complete"] is True
    written = {p.name for p in rep.iterdir()} - {"pcavoid-report.json", "notes.txt", "corridor.mcap", "mine"}
    assert set(second["files"]) == written  # the earlier report's own files are gone
    assert "frame_0_scan_3_pq.png" not in written and "corridor.mcap" in (rep / "index.html").read_text()
    assert hidden(tmp_path) == []


def test_a_second_sweep_keeps_the_users_files(tmp_path: Path) -> None:
    out = tmp_path / "sw"
    code, err = cli("sweep", CORRIDOR, "--kernel", "greedy", "--kernel", "box", "-o", out)
    assert code == 0, err
    assert "heatmap_1.png" in manifest(out, "pcavoid-sweep.json")["files"]
    mine = user_files(out)
    code, err = cli("sweep", out / "corridor.mcap", "--kernel", "greedy", "-o", out)
    assert code == 0, err
    assert {k: v for k, v in snapshot(out).items() if k in mine} == mine
    files = manifest(out, "pcavoid-sweep.json")["files"]
    assert "heatmap_1.png" not in files and not (out / "heatmap_1.png").exists()
    assert set(files) == {
        "heatmap_0.png",
        "index.html",
        "results.csv",
        "results.jsonl",
        "results.parquet",
        "sweep-logs.json",
        "tradeoff.png",
    }
    assert hidden(tmp_path) == []


@pytest.mark.parametrize("target", [".", "../rep"])
def test_a_report_from_inside_its_folder(
    tmp_path: Path, earlier: Path, monkeypatch: pytest.MonkeyPatch, target: str
) -> None:
    rep = tmp_path / "rep"
    copy_earlier(earlier, "rep", rep)
    mine = user_files(rep)
    inode = rep.stat().st_ino
    monkeypatch.chdir(rep)
    code, err = cli("report", "corridor.mcap", "--kernel", "greedy", "--no-return", "nan", "-o", target)
    assert code == 0, err
    assert rep.stat().st_ino == inode  # the very folder the user is in: never renamed away
    assert {k: v for k, v in snapshot(rep).items() if k in mine} == mine
    assert manifest(rep)["complete"] is True and "corridor.mcap" in (rep / "index.html").read_text()
    assert hidden(tmp_path) == [] and sorted(p.name for p in tmp_path.iterdir()) == ["rep"]


def test_a_sweep_and_figures_from_inside_their_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "out"
    mine = user_files(out)
    monkeypatch.chdir(out)
    code, err = cli("figures", "-o", ".")
    assert code == 0, err
    code, err = cli("figures", "-o", ".", "--kernel", "box")  # again: its own figures replaced
    assert code == 0, err
    assert manifest(out, "pcavoid-figures.json")["files"] == ["figure1.png", "figure2.png", "figure3.png"]
    assert {k: v for k, v in snapshot(out).items() if k in mine} == mine
    assert hidden(tmp_path) == []
    sw = out / "sw"
    code, _ = cli("sweep", "corridor.mcap", "--kernel", "greedy", "-o", "sw")
    assert code == 0
    (sw / "keep.txt").write_text("x")
    monkeypatch.chdir(sw)
    code, err = cli("sweep", "../corridor.mcap", "--kernel", "box", "-o", ".")
    assert code == 0, err
    assert (sw / "keep.txt").read_text() == "x" and "box" in (sw / "results.csv").read_text()
    assert hidden(tmp_path) == []


def test_figures_refuse_to_overwrite_a_users_figure(tmp_path: Path) -> None:
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "figure1.png").write_bytes(b"my own figure")
    before = snapshot(docs)
    code, err = cli("figures", "-o", docs)
    assert code == 2
    assert f"Error: {docs / 'figure1.png'}: pcavoid would write this file, but it is not one it wrote" in err
    assert "Traceback" not in err
    assert snapshot(docs) == before and hidden(tmp_path) == []  # nothing written, not even figure2


def test_a_users_file_in_the_way_of_a_report_refuses_before_anything(tmp_path: Path, earlier: Path) -> None:
    rep = tmp_path / "rep"
    copy_earlier(earlier, "rep", rep)
    (rep / "kernels.svg").write_text("<svg>mine</svg>")  # a name an svg report writes
    before = snapshot(rep)
    code, err = cli("report", SMALL, "--beta", "0", "--format", "svg", "-o", rep)
    assert code == 2
    assert f"{rep / 'kernels.svg'}: pcavoid would write this file" in err and "pcavoid-report.json" in err
    assert snapshot(rep) == before and hidden(tmp_path) == []


def test_a_file_that_appears_during_the_run_is_not_overwritten(
    tmp_path: Path, earlier: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The names a report writes depend on the log: they are checked again before the swap."""
    from pcavoid.reports import report as report_module

    rep = tmp_path / "rep"
    copy_earlier(earlier, "rep", rep)
    real = report_module.build_report

    def meanwhile(*args: Any, **kwargs: Any) -> Any:
        (rep / "frame_0_scan_5_pq.png").write_bytes(b"the user's, saved meanwhile")
        return real(*args, **kwargs)

    monkeypatch.setattr(report_module, "build_report", meanwhile)
    before = snapshot(rep) | {"frame_0_scan_5_pq.png": b"the user's, saved meanwhile"}
    code, err = cli("report", SMALL, "--beta", "0", "--frame", "5", "-o", rep)
    assert code == 2 and "frame_0_scan_5_pq.png: pcavoid would write this file" in err
    assert snapshot(rep) == before and hidden(tmp_path) == []


def test_a_foreign_folder_and_a_foreign_manifest_are_refused(tmp_path: Path) -> None:
    out = tmp_path / "mine"
    mine = user_files(out)
    code, err = cli("sweep", CORRIDOR, "-o", out)
    assert code == 2 and "is not a pcavoid sweep (it holds files but no pcavoid-sweep.json)" in err
    (out / "pcavoid-report.json").write_text('{"complete": true}\n')  # not pcavoid's ("tool")
    code, err = cli("report", SMALL, "-o", out)
    assert code == 2 and f"{out / 'pcavoid-report.json'}: not a pcavoid manifest" in err
    assert {k: v for k, v in snapshot(out).items() if k in mine} == mine
    assert hidden(tmp_path) == []


def test_a_manifest_cannot_make_pcavoid_delete_a_log(tmp_path: Path) -> None:
    rep = tmp_path / "rep"
    mine = user_files(rep)
    (rep / "index.html").write_text("old report page")
    (rep / "pcavoid-report.json").write_text(
        json.dumps(
            {
                "complete": True,
                "tool": "pcavoid",
                "files": [
                    "corridor.mcap",
                    "notes.txt",
                    "mine",
                    "../escape.txt",
                    "/etc/hostname",
                    "index.html",
                ],
            }
        )
    )
    (tmp_path / "escape.txt").write_text("outside")
    code, err = cli("report", rep / "corridor.mcap", "--kernel", "greedy", "--no-return", "nan", "-o", rep)
    assert code == 0, err
    assert {k: v for k, v in snapshot(rep).items() if k in mine} == mine
    assert (tmp_path / "escape.txt").read_text() == "outside"
    assert (rep / "index.html").read_text() != "old report page"  # listed and pcavoid's name: replaced
    assert "corridor.mcap" not in manifest(rep)["files"]


def test_a_report_of_an_older_pcavoid_is_replaced_and_the_users_files_kept(tmp_path: Path) -> None:
    rep = tmp_path / "rep"
    mine = user_files(rep)
    for name in ("index.html", "kernels.png", "timeline_0_scan.png", "frame_0_scan_99_pq.png"):
        (rep / name).write_bytes(b"old")
    (rep / "pcavoid-report.json").write_text('{"complete": true, "tool": "pcavoid"}\n')  # no file list
    code, err = cli("report", SMALL, "--beta", "0", "-o", rep)
    assert code == 0, err
    assert not (rep / "frame_0_scan_99_pq.png").exists() and (rep / "kernels.png").read_bytes() != b"old"
    assert {k: v for k, v in snapshot(rep).items() if k in mine} == mine


def test_a_swap_cut_off_by_a_power_cut_is_finished_by_the_next_run(tmp_path: Path, earlier: Path) -> None:
    rep = tmp_path / "rep"
    copy_earlier(earlier, "rep", rep)
    mine = user_files(rep)
    # what a SIGKILL between two renames of the swap leaves: the manifest says "complete": false
    # and lists the old and new files; the hidden folder still holds the rest.
    stale = rep / ".pcavoid-cut.partial"
    stale.mkdir()
    (stale / "index.html").write_text("never moved in")
    old = manifest(rep)["files"]
    (rep / "pcavoid-report.json").write_text(
        json.dumps({"complete": False, "tool": "pcavoid", "files": old, "partial": stale.name})
    )
    code, err = cli("report", SMALL, "--beta", "0", "-o", rep)
    assert code == 0, err
    assert manifest(rep)["complete"] is True and not stale.exists() and hidden(tmp_path) == []
    assert not list(rep.glob("frame_0_scan_3_*"))
    assert {k: v for k, v in snapshot(rep).items() if k in mine} == mine


def test_a_failed_run_keeps_the_earlier_output_and_leaves_nothing(tmp_path: Path, earlier: Path) -> None:
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    rep, sw = tmp_path / "rep", tmp_path / "sw"
    copy_earlier(earlier, "rep", rep)
    copy_earlier(earlier, "sw", sw)
    user_files(rep)
    before = snapshot(tmp_path)
    code, err = cli("report", empty, "-o", rep)
    assert code == 1 and err.strip() == f"Error: {empty}: the file is empty"
    code, err = cli("sweep", empty, "-o", sw)
    assert code == 1 and "Error: no log could be swept" in err
    code, err = cli("sweep", empty, "-o", tmp_path / "new" / "deeper")
    assert code == 1 and "Error: no log could be swept" in err
    assert snapshot(tmp_path) == before and hidden(tmp_path) == []
    assert not (tmp_path / "new").exists()  # the folders it made for the run are gone again


def test_a_rename_failing_in_the_swap_puts_the_earlier_report_back(
    tmp_path: Path, earlier: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    rep = tmp_path / "rep"
    copy_earlier(earlier, "rep", rep)
    user_files(rep)
    before = snapshot(rep)
    real = os.replace
    moved_in: list[Path] = []

    def flaky(src: Any, dst: Any) -> None:
        if Path(dst).parent == rep and Path(src).name != ".swap":  # a new file moving in
            moved_in.append(Path(dst))
            if len(moved_in) == 2:  # the old files are set aside, one new file is in
                raise OSError(errno.EIO, "Input/output error", str(src))
        real(src, dst)

    monkeypatch.setattr(os, "replace", flaky)
    code, err = cli("report", SMALL, "--beta", "0", "--kernel", "box", "-o", rep)
    assert len(moved_in) > 2  # the failure, then the earlier files moving back
    assert code == 1 and err.strip() == f"Error: {rep}: Input/output error"
    assert snapshot(rep) == before and hidden(tmp_path) == []


def test_a_signal_during_the_swap_waits_for_it(
    tmp_path: Path, earlier: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SIGTERM between two renames of the swap: the new report is moved in whole, then exit 143."""

    rep = tmp_path / "rep"
    copy_earlier(earlier, "rep", rep)
    mine = user_files(rep)
    real = os.replace
    calls = []

    def signalled(src: Any, dst: Any) -> None:
        if rep in Path(dst).parents:
            calls.append(dst)
            if len(calls) == 3:
                os.kill(os.getpid(), signal.SIGTERM)
        real(src, dst)

    monkeypatch.setattr(os, "replace", signalled)
    code, err = cli("report", SMALL, "--beta", "0", "--kernel", "box", "-o", rep)
    assert code == 143 and "interrupted (SIGTERM)" in err
    assert manifest(rep)["complete"] is True and "box:radius=4" in (rep / "index.html").read_text()
    assert set(manifest(rep)["files"]) | {"pcavoid-report.json", *mine, "mine"} == {
        str(p.relative_to(rep)) for p in rep.rglob("*")
    }
    assert hidden(tmp_path) == []


def test_every_file_a_command_writes_is_one_its_manifest_may_own(tmp_path: Path) -> None:
    """The names pcavoid owns (pcavoid.outputs.files.OUTPUT_NAMES) cover what each command writes."""
    from pcavoid.outputs.files import output_patterns

    runs: list[tuple[str, str, list[str | Path]]] = [
        ("pcavoid-report.json", "svg", ["report", SMALL, "--frame", "1"]),
        ("pcavoid-sweep.json", "svg", ["sweep", CORRIDOR, "--kernel", "greedy", "--kernel", "box"]),
        ("pcavoid-figures.json", "pdf", ["figures"]),
        (
            "pcavoid-simulate.json",
            "svg",
            ["simulate", WORLDS + ":1", "--kernel", "greedy", "--trials", "1", "--time-limit", "3"],
        ),
    ]
    for marker, fmt, args in runs:
        out = tmp_path / f"{marker}.{fmt}"
        code, err = cli(*args, "--format", fmt, "-o", out)
        assert code == 0, err
        patterns = output_patterns(marker, [fmt])
        written = [p.name for p in out.iterdir()]
        assert marker in written and len(written) > 2
        for name in written:
            assert any(fnmatch.fnmatchcase(name, pat) for pat in patterns), (marker, name)


# -- write errors ---------------------------------------------------------------------------------


def _installed_pcavoid() -> list[str]:
    script = Path(sys.executable).with_name("pcavoid")
    found = str(script) if script.exists() else shutil.which("pcavoid")
    if found is None:
        pytest.skip("the pcavoid command is not installed")
    return [found]


def _limited(limit: int) -> Callable[[], None]:
    def pre() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))  # writes past it fail: EFBIG

    return pre


@pytest.fixture(scope="module")
def big_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """20,000 corridor frames (8 MB): a replay of it takes about a second, a sweep longer."""
    path = tmp_path_factory.mktemp("big") / "big.mcap"
    scans = list(corridor_run(200))
    t0 = scans[0].time_ns

    def many() -> Iterator[Any]:
        for k in range(20_000):
            t = t0 + k * 100_000_000
            yield scans[k % 200]._replace(time_ns=t, stamp_ns=t - 5_000_000)

    write_mcap(path, many())
    return path


def test_a_full_disk_names_the_output_file_and_keeps_the_earlier_one(
    tmp_path: Path, earlier: Path, big_log: Path
) -> None:
    import matplotlib.font_manager  # noqa: F401  (its font cache is made now, not under the limit)

    out = tmp_path / "d.csv"
    out.write_text("earlier decisions\n")
    rep = tmp_path / "rep"
    copy_earlier(earlier, "rep", rep)
    before = snapshot(tmp_path)
    pcavoid = _installed_pcavoid()
    runs = [
        (["replay", big_log, "-o", "d.csv"], r"Error: d\.csv: File too large"),
        (["report", SMALL, "-o", "rep"], r"Error: rep/(timeline|frame)_0_scan\w*\.png: File too large"),
    ]
    for args, says in runs:
        proc = subprocess.run(
            [*pcavoid, *(str(a) for a in args)],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            preexec_fn=_limited(60_000),
            timeout=60,
        )
        assert proc.returncode == 1, proc.stderr
        assert re.fullmatch(says, proc.stderr.splitlines()[-1])  # the file, not a temporary name
        assert "Traceback" not in proc.stderr and ".partial" not in proc.stderr
        assert snapshot(tmp_path) == before and hidden(tmp_path) == []


def test_a_full_disk_in_a_sweep_names_its_folder(
    tmp_path: Path, earlier: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from pcavoid.reports import sweep_folder as sweep_module

    out = tmp_path / "sw"
    copy_earlier(earlier, "sw", out)
    before = snapshot(tmp_path)

    def full(folder: Path, rows: Sequence[Any]) -> None:
        (folder / "results.csv").write_text("half")
        raise OSError(errno.ENOSPC, "No space left on device")  # as a write() raises it: no file name

    monkeypatch.setattr(sweep_module, "write_results", full)
    code, err = cli("sweep", CORRIDOR, "--kernel", "greedy", "-o", out)
    assert code == 1 and err.splitlines()[-1] == f"Error: {out}: No space left on device"
    # the earlier results as they were; the finished logs kept, for --resume, in the store alone
    store = f"sw/{WORK_FOLDER}/"
    assert {k: v for k, v in snapshot(tmp_path).items() if not k.startswith(store)} == before
    assert [h for h in hidden(tmp_path) if not h.startswith(store.rstrip("/"))] == []
    assert "--resume completes the run" in err

    monkeypatch.undo()
    code, err = cli("sweep", CORRIDOR, "--kernel", "greedy", "-o", out, "--resume")
    assert code == 0, err
    assert "resuming: 1 of 1 logs were done" in err
    assert hidden(tmp_path) == [] and (out / "results.csv").read_text() != "half"


# -- missing glyphs -------------------------------------------------------------------------------


def test_cjk_and_emoji_names_leave_stderr_clean(tmp_path: Path) -> None:
    log = tmp_path / "走廊🤖.mcap"
    write_mcap(log, [s._replace(topic="/扫描_🛰️_ฮ") for s in corridor_run(20)])
    proc = subprocess.run(
        [*_installed_pcavoid(), "report", log.name, "--no-return", "nan", "-o", "rep"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "PYTHONWARNINGS": "default"},
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.splitlines() == ["wrote 5 files to rep; open rep/index.html"]
    assert "/扫描_🛰️_ฮ" in (tmp_path / "rep" / "index.html").read_text()


# -- signals --------------------------------------------------------------------------------------


def _children(pid: int) -> list[int]:
    kids = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        with contextlib.suppress(OSError):
            kids += [int(x) for x in (task / "children").read_text().split()]
    return kids


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (exited, not yet reaped by init) is not running
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _wait_for(check: Callable[[], bool], proc: subprocess.Popen[str], what: str, timeout: float = 20) -> None:
    end = time.monotonic() + timeout
    while not check():
        if proc.poll() is not None:
            pytest.fail(f"pcavoid ended (exit {proc.returncode}) before {what}: {proc.communicate()[1]}")
        if time.monotonic() > end:
            proc.kill()
            pytest.fail(f"no {what} after {timeout} s")
        time.sleep(0.02)


def _interrupt(
    args: Sequence[str | Path],
    cwd: Path,
    signum: int,
    started: Callable[[subprocess.Popen[str]], bool],
    *,
    group: bool = False,
) -> tuple[int, str, float, list[int]]:
    """Start pcavoid, wait until ``started``, send ``signum``; exit code, stderr, seconds, children."""
    if not Path("/proc/self/task").exists():
        pytest.skip("needs /proc to find the worker processes")
    proc = subprocess.Popen(
        [*_installed_pcavoid(), *(str(a) for a in args)],
        cwd=cwd,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group: Ctrl-C at a terminal reaches the group
    )
    _wait_for(lambda: started(proc), proc, "start")
    kids = _children(proc.pid)
    t0 = time.monotonic()
    if group:
        os.killpg(proc.pid, signum)
    else:
        proc.send_signal(signum)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        pytest.fail(f"pcavoid {args[0]} still running 10 s after {signal.Signals(signum).name}")
    seconds = time.monotonic() - t0
    assert proc.stderr is not None
    err = proc.stderr.read()  # the workers hold no copy of it any more
    proc.stderr.close()
    return proc.returncode, err, seconds, kids


def _partial_in(folder: Path) -> Callable[[subprocess.Popen[str]], bool]:
    return lambda _proc: any(p.name.endswith(".partial") for p in folder.glob(".*"))


SIGNALS = [("SIGINT", 130), ("SIGTERM", 143), ("SIGHUP", 129)]


@pytest.mark.parametrize(("name", "code"), SIGNALS)
def test_a_signal_ends_a_replay_and_keeps_the_earlier_file(
    tmp_path: Path, big_log: Path, name: str, code: int
) -> None:
    out = tmp_path / "d.csv"
    out.write_text("earlier decisions\n")
    before = snapshot(tmp_path)
    args: list[str | Path] = ["replay", big_log, "--alpha", "0.5,1,2", "-o", out]
    exit_code, err, seconds, _ = _interrupt(args, tmp_path, getattr(signal, name), _partial_in(tmp_path))
    assert exit_code == code and seconds < 5, (exit_code, seconds, err)
    assert err.splitlines()[-1] == f"pcavoid: interrupted ({name}); no partial output was left behind"
    assert "Traceback" not in err
    assert snapshot(tmp_path) == before and hidden(tmp_path) == []


@pytest.mark.parametrize(("name", "code"), SIGNALS)
def test_a_signal_ends_a_report_and_keeps_the_earlier_one(
    tmp_path: Path, earlier: Path, big_log: Path, name: str, code: int
) -> None:
    rep = tmp_path / "rep"
    copy_earlier(earlier, "rep", rep)
    user_files(rep)
    before = snapshot(tmp_path)
    args: list[str | Path] = ["report", big_log, "--alpha", "0.5,1", "-o", rep]
    exit_code, err, seconds, _ = _interrupt(args, tmp_path, getattr(signal, name), _partial_in(rep))
    assert exit_code == code and seconds < 5, (exit_code, seconds, err)
    assert f"pcavoid: interrupted ({name})" in err and "Traceback" not in err
    assert snapshot(tmp_path) == before and hidden(tmp_path) == []


@pytest.mark.parametrize(
    ("name", "code", "group"),
    [("SIGTERM", 143, False), ("SIGHUP", 129, False), ("SIGINT", 130, True), ("SIGTERM", 143, True)],
)
def test_a_signal_ends_a_parallel_sweep_and_its_workers(
    tmp_path: Path, earlier: Path, big_log: Path, name: str, code: int, group: bool
) -> None:
    logs = []
    for i in range(3):
        logs.append(tmp_path / f"log{i}.mcap")
        try:
            os.link(big_log, logs[-1])
        except OSError:
            shutil.copy(big_log, logs[-1])
    out = tmp_path / "sw"
    copy_earlier(earlier, "sw", out)
    (out / "notes.txt").write_text("mine")
    before = snapshot(out)

    def working(proc: subprocess.Popen[str]) -> bool:
        return _partial_in(out)(proc) and len(_children(proc.pid)) >= 2

    args: list[str | Path] = ["sweep", *logs, "--alpha", "0.5,1,2", "--jobs", "2", "-o", out]
    exit_code, err, seconds, kids = _interrupt(args, tmp_path, getattr(signal, name), working, group=group)
    assert len(kids) >= 2
    assert exit_code == code and seconds < 5, (exit_code, seconds, err)
    assert err.splitlines()[-1] == f"pcavoid: interrupted ({name}); no partial output was left behind"
    assert "Traceback" not in err
    end = time.monotonic() + 5
    while any(_alive(k) for k in kids) and time.monotonic() < end:
        time.sleep(0.05)
    assert not [k for k in kids if _alive(k)], "worker processes left running"
    assert snapshot(out) == before and hidden(tmp_path) == []


def test_a_hangup_that_nohup_ignores_stays_ignored(tmp_path: Path, big_log: Path) -> None:
    """``nohup pcavoid ...``: SIGHUP is ignored when pcavoid starts, so the run goes on."""
    out = tmp_path / "d.csv"
    proc = subprocess.Popen(
        [*_installed_pcavoid(), "replay", str(big_log), "--no-return", "nan", "-o", str(out)],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGHUP, signal.SIG_IGN),
    )
    _wait_for(lambda: _partial_in(tmp_path)(proc), proc, "output")
    proc.send_signal(signal.SIGHUP)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert out.read_text().count("\n") == 1 + 20_000 * 2 and hidden(tmp_path) == []
