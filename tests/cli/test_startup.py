"""Start-up: the console script's thread defaults, and what a command imports (bench/run_all.py times it)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from pcavoid_cli.launch import THREAD_VARIABLES, one_thread_defaults

from tests.conftest import SAMPLES, run_python

#: Modules that neither ``--help`` nor a replay of a plain MCAP of LaserScans needs (``--help``
#: needs neither numpy nor mcap either).
NOT_AT_START = (
    "matplotlib",
    "rosbags",
    "yaml",
    "google.protobuf",
    "pcavoid.jobs.sweep",
    "pcavoid.reports.report",
    "pcavoid.reports.figures",
    "pcavoid.reports.plots",
    "pcavoid.jobs.info",
    "pcavoid.jobs.grid_file",
    "pcavoid.core.metrics",
    "pcavoid.io.yamlfile",
)


def test_the_launcher_sets_one_thread_when_the_user_set_nothing() -> None:
    env: dict[str, str] = {"PATH": "/bin"}
    assert one_thread_defaults(env)
    assert {name: env[name] for name in THREAD_VARIABLES} == dict.fromkeys(THREAD_VARIABLES, "1")
    assert env["PATH"] == "/bin"


@pytest.mark.parametrize("name", ["OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"])
def test_the_launcher_leaves_a_users_thread_setting_alone(name: str) -> None:
    env = {name: "2"}
    assert not one_thread_defaults(env)
    assert env == {name: "2"}  # nothing else is set either: the user's runtime choice stands


def _launch(args: list[str], env: dict[str, str]) -> dict[str, object]:
    """Run the console script's entry point in a fresh interpreter; what it saw and imported."""
    code = (
        "import json, os, sys\n"
        "from pcavoid_cli.launch import main\n"
        f"sys.argv = ['pcavoid', *{args!r}]\n"
        "try:\n"
        "    main()\n"
        "except SystemExit as e:\n"
        "    code = e.code\n"
        f"heavy = [m for m in {(*NOT_AT_START, 'numpy', 'mcap')!r} if m in sys.modules]\n"
        f"threads = {{k: os.environ.get(k) for k in {THREAD_VARIABLES!r}}}\n"
        "print(json.dumps({'code': code, 'heavy': heavy, 'threads': threads}), file=sys.stderr)\n"
    )
    clean = {k: v for k, v in os.environ.items() if k not in THREAD_VARIABLES}
    out = run_python(code, env={**clean, **env})
    result: dict[str, object] = json.loads(out.stderr.strip().splitlines()[-1])
    return result


def test_help_and_a_replay_import_only_what_they_need(tmp_path: Path) -> None:
    log = str(SAMPLES / "paper_profile.mcap")
    for args in (["--help"], ["replay", log, "-o", str(tmp_path / "d.csv")], ["replay", log]):
        seen = _launch(args, {})
        assert seen["code"] in (0, None), args
        assert seen["heavy"] == ([] if args == ["--help"] else ["numpy", "mcap"]), args
        assert seen["threads"] == dict.fromkeys(THREAD_VARIABLES, "1"), args
    assert (tmp_path / "d.csv").stat().st_size > 0


def test_the_console_script_writes_the_golden_decisions_on_one_thread(tmp_path: Path) -> None:
    """One BLAS thread (the console script's default) gives the same bytes as the in-process
    tests, which run on numpy's default thread count."""
    from .test_cli import GOLDEN, GOLDEN_ARGS

    out = tmp_path / "d.csv"
    seen = _launch(["replay", str(SAMPLES / "corridor.mcap"), *GOLDEN_ARGS, "-o", str(out)], {})
    assert seen["code"] in (0, None)
    assert seen["threads"] == dict.fromkeys(THREAD_VARIABLES, "1")
    assert out.read_bytes() == GOLDEN.read_bytes()


def test_the_entry_point_keeps_exit_codes_and_output(tmp_path: Path) -> None:
    """The launcher freezes the collector at exit (docs/decisions.md): output and exit codes are
    what the command made, whether it succeeded, failed or was misused."""
    entry = "import sys\nfrom pcavoid_cli.launch import main\nsys.argv[0] = 'pcavoid'\nmain()\n"
    out = tmp_path / "d.csv"
    cases = [
        (["replay", str(SAMPLES / "paper_profile.mcap"), "-o", str(out)], 0, "wrote 20 rows"),
        (["replay", str(tmp_path / "missing.mcap")], 1, "missing.mcap"),
        (["replay", "--no-such-option"], 2, "No such option"),
    ]
    for args, code, text in cases:
        proc = subprocess.run(
            [sys.executable, "-c", entry, *args], capture_output=True, text=True, cwd=tmp_path
        )
        assert proc.returncode == code, (args, proc.stderr)
        assert text in proc.stdout + proc.stderr, args
    assert len(out.read_text().splitlines()) == 21  # the header and 20 rows, flushed and closed


def test_the_console_script_passes_a_users_thread_setting_through() -> None:
    seen = _launch(["--help"], {"OPENBLAS_NUM_THREADS": "2"})
    threads = dict.fromkeys(THREAD_VARIABLES, None) | {"OPENBLAS_NUM_THREADS": "2"}
    assert seen["threads"] == threads


def test_the_library_sets_no_thread_defaults() -> None:
    code = (
        "import os, pcavoid, pcavoid.core, pcavoid.jobs.replay\n"
        f"print([k for k in {THREAD_VARIABLES!r} if k in os.environ])\n"
    )
    clean = {k: v for k, v in os.environ.items() if k not in THREAD_VARIABLES}
    assert run_python(code, env=clean).stdout.strip() == "[]"


def test_the_installed_console_script_runs_the_launcher() -> None:
    script = Path(sys.executable).with_name("pcavoid")
    if not script.is_file():
        pytest.skip("no console script next to this interpreter")
    assert "pcavoid_cli.launch" in script.read_text(encoding="utf-8", errors="replace")
