"""The command line, through click's CliRunner: output, exit codes and error text."""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

import pytest
from click.testing import CliRunner
from pcavoid_cli.common import EXIT_CODES
from pcavoid_cli.main import main

from pcavoid.io.writers import write_mcap
from pcavoid.outputs.decision_table import COLUMNS
from pcavoid.sim.scenes import corridor_run, paper_profile, profile_scan
from tests.conftest import REAL_SCAN_LOGS, SAMPLE_CORRIDOR_LOGS, SAMPLES, real_log

GOLDEN = Path(__file__).parents[1] / "golden" / "corridor_decisions.csv"
GOLDEN_ARGS = [
    "--kernel",
    "greedy",
    "--kernel",
    "gaussian",
    "--kernel",
    "rational:radius=6",
    "--alpha",
    "1,2",
]


def run(*args: str | Path) -> tuple[int, str, str]:
    result = CliRunner().invoke(main, [str(a) for a in args])
    if result.exception and not isinstance(result.exception, SystemExit):
        raise result.exception
    return result.exit_code, result.stdout, result.stderr


def rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_help_lists_commands_and_exit_codes() -> None:
    code, out, _ = run("--help")
    assert code == 0
    for word in ("info", "replay", "Exit codes"):
        assert word in out
    for command in ("", "info", "replay", "figures", "report", "sweep"):
        code, out, _ = run(*([command] if command else []), "--help")
        assert code == 0
        for number, text in EXIT_CODES:
            assert f"  {number:<3}  {text}" in out, (command, number)


def test_the_readme_and_bad_inputs_doc_give_the_exit_codes_of_help() -> None:
    repo = Path(__file__).resolve().parents[2]
    readme = (repo / "README.md").read_text()
    table = readme[readme.index("### Exit codes") :]
    table = table[: table.index("\n\n", table.index("| code |"))]
    found = {
        int(cells[1]): cells[2]
        for line in table.splitlines()
        if line.startswith("| ") and (cells := [c.strip() for c in line.split("|")])[1].isdigit()
    }
    assert found == dict(EXIT_CODES)
    bad_inputs = (repo / "docs" / "bad-inputs.md").read_text()
    for number, _ in EXIT_CODES[:4]:
        assert f"**Exit {number}**" in bad_inputs
    assert "NaN" in bad_inputs[: bad_inputs.index("**Exit 3**")]  # invalid readings: exit 0


def test_info_on_the_sample_log() -> None:
    code, out, err = run("info", SAMPLES / "corridor.mcap")
    assert code == 0, err
    assert not err
    assert "format:  mcap (indexed; cdr)" in out
    line = next(x for x in out.splitlines() if x.startswith("/scan"))
    cells = line.split()
    assert cells[:5] == ["/scan", "200", "10.0", "360", "-135.0..134.3"]
    assert cells[5] == "0.05-12"


def test_replay_writes_one_row_per_frame_per_configuration(tmp_path: Path) -> None:
    out = tmp_path / "d.csv"
    code, stdout, err = run(
        "replay", SAMPLES / "corridor.mcap", "--alpha", "1,2", "--sector-width", "5,10", "-o", out
    )
    assert code == 0, err  # the sample lidar's few NaN readings are data: counted, not a loss
    assert "readings: 48000 in the field of view, 89 invalid (0.2%) dropped: 89 NaN" in stdout
    notes = [line for line in err.splitlines() if line.startswith("note:")]
    assert len(notes) == 1 and "89 of 48000 readings" in notes[0] and "--no-return nan" in notes[0]
    assert "warning" not in err
    table = rows(out)
    assert list(table[0]) == list(COLUMNS)
    assert len(table) == 200 * 2 * 2 * 2
    assert {r["kernel"] for r in table} == {"greedy", "gaussian:w=1,radius=4"}
    assert {r["status"] for r in table} <= {"ok", "blocked"}
    assert "gaussian:w=1,radius=4" in stdout and "agree%" in stdout
    assert f"wrote {len(table)} rows to {out}" in err
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".partial")]


def test_jsonl_output_has_the_same_decisions_as_csv(tmp_path: Path) -> None:
    run("replay", SAMPLES / "corridor.mcap", "--no-return", "nan", "-o", tmp_path / "d.csv")
    code, _, _ = run("replay", SAMPLES / "corridor.mcap", "--no-return", "nan", "-o", tmp_path / "d.jsonl")
    assert code == 0  # NaN read as "no return": nothing skipped
    js = [json.loads(x) for x in (tmp_path / "d.jsonl").read_text().splitlines()]
    cs = rows(tmp_path / "d.csv")
    assert len(js) == len(cs) == 400
    assert [j["sector"] for j in js] == [int(c["sector"]) for c in cs]
    assert [j["heading_deg"] for j in js] == [float(c["heading_deg"]) for c in cs]


def test_paper_claim_through_the_cli(tmp_path: Path) -> None:
    """ALGORITHM.md section 5 on a log made for it: greedy takes A (sector 4), Gaussian D (24)."""
    log = tmp_path / "paper.mcap"
    write_mcap(log, [profile_scan(paper_profile(), time_ns=1_000_000_000 * (k + 1)) for k in range(3)])
    code, _, err = run(
        "replay", log, "--beta", "0", "--kernel", "greedy", "--kernel", "gaussian", "-o", tmp_path / "d.csv"
    )
    assert code == 0, err
    by_kernel = {(r["kernel"], r["frame"]): r for r in rows(tmp_path / "d.csv")}
    for frame in ("0", "1", "2"):
        assert by_kernel[("greedy", frame)]["sector"] == "4"
        assert by_kernel[("gaussian:w=1,radius=4", frame)]["sector"] == "24"
        assert by_kernel[("gaussian:w=1,radius=4", frame)]["heading_deg"] == "32.500"


@pytest.mark.parametrize("name", SAMPLE_CORRIDOR_LOGS)
def test_golden_decisions_for_every_sample_log(tmp_path: Path, name: str) -> None:
    out = tmp_path / "d.csv"
    code, _, err = run("replay", SAMPLES / name, *GOLDEN_ARGS, "-o", out)
    assert code == 0, err
    if os.environ.get("PCAVOID_UPDATE_GOLDEN") and name == "corridor.mcap":
        GOLDEN.write_text(out.read_text())
    assert out.read_text() == GOLDEN.read_text()


def test_sample_logs_are_what_their_script_makes(tmp_path: Path) -> None:
    from sample_logs.make_samples import make

    make(tmp_path)
    for name in [*SAMPLE_CORRIDOR_LOGS, "paper_profile.mcap", "sonar_ring.bag"]:
        a, b = tmp_path / "a.csv", tmp_path / "b.csv"
        run("replay", SAMPLES / name, "-o", a)
        run("replay", tmp_path / name, "-o", b)
        assert a.read_text() == b.read_text(), name


def test_several_topics_is_a_usage_error_listing_them(tmp_path: Path) -> None:
    log = tmp_path / "two.mcap"
    scans = list(corridor_run(4, topic="/front/scan")) + list(corridor_run(4, topic="/rear/scan"))
    write_mcap(log, sorted(scans, key=lambda s: s.time_ns))
    code, _, err = run("replay", log)
    assert code == 2
    assert "choose one with --topic: /front/scan, /rear/scan" in err
    code, out, _ = run("replay", log, "--topic", "/rear/scan", "--no-return", "nan")
    assert code == 0 and "topic /rear/scan" in out
    code, out, _ = run("replay", log, "--topic", "/rear/scan", "--topic", "/front/scan", "--no-return", "nan")
    assert code == 0 and "topic /rear/scan" in out and "topic /front/scan" in out


def test_window_options(tmp_path: Path) -> None:
    out = tmp_path / "w.csv"
    code, _, _ = run(
        "replay", SAMPLES / "corridor.mcap", "--start", "+1", "--end", "+2.5", "--kernel", "greedy", "-o", out
    )
    assert code in (0, 3)
    times = [int(r["time_ns"]) for r in rows(out)]
    t0 = 1_700_000_000_000_000_000
    assert times == [t0 + k * 100_000_000 for k in range(10, 25)]
    code, _, err = run("replay", SAMPLES / "corridor.mcap", "--start", "yesterday")
    assert code == 2 and "cannot read time 'yesterday'" in err


@pytest.mark.parametrize(
    ("args", "code", "message"),
    [
        (["--kernel", "bogus"], 2, "unknown kernel 'bogus'"),
        (["--kernel", "gaussian:w=-1"], 2, "w must be a finite number > 0"),
        (["--sector-width", "7"], 2, "does not divide the field of view"),
        (["--alpha", "x"], 2, "'x' is not a number"),
        (["--edge", "wrap"], 2, "pass --fov 360"),
        (["--topic", "/nope"], 2, "no topic '/nope'"),
        (["-o", "out.txt"], 2, "use .csv, .jsonl"),
    ],
)
def test_usage_errors_exit_2_and_say_what_is_wrong(
    tmp_path: Path, args: list[str], code: int, message: str
) -> None:
    os.chdir(tmp_path)
    got, _, err = run("replay", SAMPLES / "corridor.mcap", *args)
    assert got == code
    assert message in err
    assert list(tmp_path.iterdir()) == []


def test_errors_are_one_line_naming_the_file_and_leave_nothing_behind(tmp_path: Path) -> None:
    bad = tmp_path / "broken.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"\x01" * 100)
    out = tmp_path / "d.csv"
    code, _, err = run("replay", bad, "-o", out)
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"Error: {bad}")
    assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken.mcap"]


def test_a_failed_run_keeps_an_existing_output(tmp_path: Path) -> None:
    out = tmp_path / "d.csv"
    out.write_text("precious\n")
    bad = tmp_path / "empty.mcap"
    bad.write_bytes(b"")
    code, _, err = run("replay", bad, "-o", out)
    assert code == 1 and "the file is empty" in err
    assert out.read_text() == "precious\n"


def test_debug_shows_the_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "empty.mcap"
    bad.write_bytes(b"")
    result = CliRunner().invoke(main, ["replay", str(bad), "--debug"])
    assert result.exit_code == 1
    assert result.exception is not None and "the file is empty" in str(result.exception)


def test_csv_to_stdout_keeps_the_summary_on_stderr() -> None:
    code, out, err = run(
        "replay", SAMPLES / "paper_profile.mcap", "--kernel", "greedy", "--beta", "0", "-o", "-"
    )
    assert code == 0
    table = list(csv.DictReader(io.StringIO(out)))
    assert len(table) == 10 and table[0]["sector"] == "4"
    assert "agree%" in err


@pytest.mark.real_logs
@pytest.mark.parametrize(("rel", "topic", "count"), REAL_SCAN_LOGS)
def test_every_real_log_replays(tmp_path: Path, rel: str, topic: str, count: int) -> None:
    out = tmp_path / "d.csv"
    code, _, err = run("replay", real_log(rel), "--topic", topic, "-o", out)
    assert code in (0, 3), err
    assert "Traceback" not in err
    assert len(rows(out)) == 2 * count


def test_os_errors_name_the_output_and_leave_no_traceback(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    code, _, err = run("replay", SAMPLES / "paper_profile.mcap", "-o", blocker / "d.csv")
    assert code == 1
    assert err.strip() == f"Error: {blocker / 'd.csv'}: Not a directory"


def test_an_inverted_window_is_a_usage_error() -> None:
    code, _, err = run("replay", SAMPLES / "corridor.mcap", "--start", "+2", "--end", "+1")
    assert code == 2 and "the window ends before it starts" in err


def test_output_files_get_the_usual_mode(tmp_path: Path) -> None:
    out = tmp_path / "d.csv"
    mask = os.umask(0o022)
    try:
        run("replay", SAMPLES / "paper_profile.mcap", "-o", out)
    finally:
        os.umask(mask)
    assert out.stat().st_mode & 0o777 == 0o644


def test_every_command_has_help_and_is_in_the_readme() -> None:
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    assert set(main.commands) == {"info", "replay", "figures", "report", "sweep", "simulate", "map"}
    for name in main.commands:
        code, out, _ = run(name, "--help")
        assert code == 0 and "Exit codes" in out
        assert f"### `pcavoid {name}" in readme, name


@pytest.mark.parametrize(
    "args",
    [
        ["info", "sample_logs/corridor.mcap"],
        ["replay", "sample_logs/corridor.mcap", "--kernel", "greedy", "--kernel", "gaussian"],
        [
            "replay",
            "sample_logs/paper_profile.mcap",
            "--beta",
            "0",
            "--kernel",
            "greedy",
            "--kernel",
            "gaussian",
            "--kernel",
            "gaussian:w=1.5,radius=4",
        ],
    ],
)
def test_the_readme_shows_what_the_commands_print(args: list[str], monkeypatch: pytest.MonkeyPatch) -> None:
    repo = Path(__file__).resolve().parents[2]
    monkeypatch.chdir(repo)
    readme = (repo / "README.md").read_text()
    _, out, _ = run(*args)
    for line in out.splitlines():
        if line.strip():
            assert line in readme, line


def test_the_readme_shows_what_sweep_prints(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    repo = Path(__file__).resolve().parents[2]
    monkeypatch.chdir(repo)
    readme = (repo / "README.md").read_text()
    kernels = ["greedy", "gaussian", "rational", "triangular", "box:radius=2"]
    args = ["sweep", "sample_logs/corridor.mcap", *[x for k in kernels for x in ("--kernel", k)]]
    _, out, _ = run(*args, "-o", tmp_path / "s")
    for line in out.splitlines():
        assert line in readme, line


def test_replay_with_robust_filters_and_the_corridor_reduction(tmp_path: Path) -> None:
    log = SAMPLES / "corridor.mcap"
    args: list[str | Path] = ["replay", log, "--kernel", "erosion:k=2", "--kernel", "median"]
    code, _, err = run(*args, "--reduction", "corridor", "-o", tmp_path / "out.csv")
    assert code == 0, err
    table = rows(tmp_path / "out.csv")
    assert {r["kernel"] for r in table} == {"erosion:k=2", "median:k=1"} and len(table) == 400
    assert all(r["status"] == "ok" for r in table)
    code, _, err = run(*args, "--reduction", "corridor", "--robot-width", "3", "-o", tmp_path / "wide.csv")
    assert code == 0, err
    wide = rows(tmp_path / "wide.csv")
    assert sum(float(w["range_m"]) < float(r["range_m"]) for w, r in zip(wide, table, strict=True)) > 100
    code, _, err = run(*args, "--kernel", "median:radius=2")
    assert code == 2 and "takes no radius" in err  # a bad option: a usage error
