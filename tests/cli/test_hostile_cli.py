"""Hostile input through the CLI: option values that used to be accepted, names that attack
the terminal or a spreadsheet, and messages that must stay bounded.

Every log is written in ``tmp_path`` with the real writers; every case runs the real command
line (click's CliRunner) and checks the exit code, the text, and what is (not) written.
docs/bad-inputs.md, "Hostile input", has the same cases.
"""

from __future__ import annotations

import csv
import json
import os
import re
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner, Result
from pcavoid_cli.main import main

from pcavoid.io.writers import write_mcap
from pcavoid.sim.scenes import profile_scan
from pcavoid.text import listing, printable, spreadsheet_safe
from tests.conftest import SAMPLES

T0 = 1_700_000_000_000_000_000

#: What a terminal acts on (written here independently of pcavoid.text.UNSAFE).
RAW = re.compile("[\x00-\x08\x0b-\x1f\x7f-\x9f\u2028\u2029\u202a-\u202e\u2066-\u2069\u061c\u200e\u200f]")

#: Topic and frame names that attack a terminal: a title-setting and screen-clearing escape
#: sequence, a newline that forges a warning line, a carriage return that overwrites the line,
#: a Unicode line separator and a bidi override.
HOSTILE_TOPICS = [
    "/scan\x1b]0;pwned\x07\x1b[2J",
    "/front\nwarning: forged from a topic name",
    "/rear\rOVERWRITTEN",
    "/left\u2028separated",
    "/right\u202edesrever",
]
HOSTILE_FRAME = "laser\x1b[31m\nwarning: forged from a frame id\u2028\u202e"


def invoke(*args: str | Path) -> Result:
    result = CliRunner().invoke(main, [str(a) for a in args])
    if result.exception and not isinstance(result.exception, SystemExit):
        raise result.exception
    assert "Traceback" not in result.stderr
    return result


def scans(topic: str = "/scan", n: int = 10, *, frame_id: str = "laser", backwards: bool = False) -> list:  # type: ignore[type-arg]
    r = np.linspace(1.0, 6.0, 36)
    out = []
    for k in range(n):
        s = profile_scan(np.roll(r, k), time_ns=T0 + k * 100_000_000, topic=topic)
        stamp = T0 - k * 100_000_000 if backwards else s.stamp_ns  # a warning that names the topic
        out.append(s._replace(frame_id=frame_id, stamp_ns=stamp))
    return out


@pytest.fixture
def log(tmp_path: Path) -> Path:
    (tmp_path / "in").mkdir()
    path = tmp_path / "in" / "ok.mcap"
    write_mcap(path, scans())
    return path


def written(tmp_path: Path) -> list[str]:
    return sorted(p.name for p in tmp_path.iterdir() if p.name != "in")


# --- option values that were accepted -------------------------------------------------------

REFUSED = [
    (["--fov", "1e-300"], "Invalid value for '--fov': 1e-300: the field of view must be from 0.01"),
    (["--fov", "1e-300", "--sector-width", "1e-300"], "Invalid value for '--fov': 1e-300"),
    (["--fov", "0.001", "--sector-width", "0.001"], "Invalid value for '--fov': 0.001"),
    (["--fov", "0"], "Invalid value for '--fov': 0:"),
    (["--fov", "nan"], "Invalid value for '--fov': nan:"),
    (["--fov", "400"], "Invalid value for '--fov': 400: the field of view must be from 0.01"),
    (["--sector-width", "0.001"], "Invalid value for '--sector-width': '0.001': sector width must be"),
    (["--z-min", "nan"], "Invalid value for '--z-min': nan: a height must be a number of metres"),
    (["--z-max", "nan"], "Invalid value for '--z-max': nan"),
    (["--z-min", "1", "--z-max", "0"], "--z-min 1 is above --z-max 0: the height band would keep no point"),
    (["--horizon", "nan"], "Invalid value for '--horizon': nan: the horizon must be a finite number"),
    (["--horizon", "inf"], "Invalid value for '--horizon': inf"),
    (
        ["--horizon", "0"],
        "Invalid value for '--horizon': 0: the horizon must be a finite number of metres > 0",
    ),
    (["--horizon", "-1"], "Invalid value for '--horizon': -1"),
    (
        ["--horizon", "1e300"],
        "Invalid value for '--horizon': 1e+300: the horizon must be at most 10000 metres",
    ),
    (["--safety-distance", "nan"], "Invalid value for '--safety-distance': nan"),
    (["--safety-distance", "inf"], "Invalid value for '--safety-distance': inf"),
    (["--safety-distance", "-0.5"], "the safety distance must be a finite number of metres >= 0"),
]


@pytest.mark.parametrize(("args", "message"), REFUSED, ids=[" ".join(a) for a, _ in REFUSED])
def test_a_bad_option_value_is_a_usage_error_and_nothing_is_written(
    tmp_path: Path, log: Path, args: list[str], message: str
) -> None:
    result = invoke("replay", log, "-o", tmp_path / "out.csv", *args)
    assert result.exit_code == 2, result.stderr
    error = [line for line in result.stderr.splitlines() if line.startswith("Error: ")]
    assert len(error) == 1 and message in error[0], result.stderr
    assert written(tmp_path) == []


@pytest.mark.parametrize(
    ("command", "args", "message"),
    [
        ("report", ["--frame", "-1"], "Invalid value for '--frame': -1 is not in the range x>=0"),
        ("report", ["--z-min", "1", "--z-max", "0"], "--z-min 1 is above --z-max 0"),
        ("report", ["--fov", "1e-300"], "Invalid value for '--fov'"),
        ("sweep", ["--z-min", "2", "--z-max", "-2"], "--z-min 2 is above --z-max -2"),
        ("sweep", ["--horizon", "nan"], "Invalid value for '--horizon'"),
        ("sweep", ["--horizon", "1e300"], "the horizon must be at most 10000 metres"),
        ("sweep", ["--robot-width", "nan"], "Invalid value for '--robot-width': nan"),
    ],
)
def test_report_and_sweep_refuse_before_making_any_folder(
    tmp_path: Path, log: Path, command: str, args: list[str], message: str
) -> None:
    result = invoke(command, log, "-o", tmp_path / "new" / "out", *args)
    assert result.exit_code == 2, result.stderr
    assert message in result.stderr
    assert written(tmp_path) == []  # not even the missing parent folder


def test_the_sane_edges_are_accepted(tmp_path: Path, log: Path) -> None:
    # a closed height band of zero thickness keeps the points at exactly that height; infinite
    # heights mean "no limit"; the narrowest field of view is one 0.01 degree sector
    for args in (
        ["--z-min", "0", "--z-max", "0"],
        ["--z-min", "-inf", "--z-max", "inf"],
        ["--fov", "360", "--sector-width", "10"],
        ["--fov", "0.01", "--sector-width", "0.01"],
        ["--safety-distance", "0", "--horizon", "1e-3"],
        ["--horizon", "10000"],
    ):
        result = invoke("replay", log, "-o", tmp_path / "out.csv", *args)
        assert result.exit_code == 0, (args, result.stderr)


def test_a_report_frame_of_zero_is_accepted(tmp_path: Path, log: Path) -> None:
    result = invoke("report", log, "-o", tmp_path / "r", "--frame", "0", "--kernel", "greedy")
    assert result.exit_code == 0, result.stderr
    assert "Frame 0 at" in (tmp_path / "r" / "index.html").read_text()


# --- kernels whose weights overflow ---------------------------------------------------------


def _csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("edge", ["truncate", "renormalize"])
def test_a_huge_triangular_kernel_is_a_box_not_all_blocked(tmp_path: Path, log: Path, edge: str) -> None:
    """``triangular:l=1e308`` weighs every sector l - d + 1 = 1e308: a moving average over the
    view (box:radius=inf) in exact arithmetic. Its sums used to overflow: every frame blocked."""
    out = tmp_path / "out.csv"
    args = ["--kernel", "triangular:l=1e308", "--kernel", "box:radius=inf", "--edge", edge]
    result = invoke("replay", log, "-o", out, *args)
    assert result.exit_code == 0, result.stderr
    assert "overflow" not in result.stderr
    rows = _csv(out)
    assert {r["status"] for r in rows} == {"ok"}
    huge = [r for r in rows if r["config"] == "0"]
    box = [r for r in rows if r["config"] == "1"]
    assert len(huge) == len(box) == 10
    assert [r["sector"] for r in huge] == [r["sector"] for r in box]
    assert [float(r["q_max"]) for r in huge] == pytest.approx([float(r["q_max"]) for r in box], rel=1e-12)


def test_a_huge_kernel_in_a_sweep_is_not_blocked(tmp_path: Path, log: Path) -> None:
    # A sweep decides on Q before normalising (no sum to overflow): it was right, and must stay
    # right with the weights rescaled.
    result = invoke("sweep", log, "-o", tmp_path / "sw", "--kernel", "triangular:l=1e308")
    assert result.exit_code == 0, result.stderr
    (pooled,) = [r for r in _csv(tmp_path / "sw" / "results.csv") if r["log"] == "(pooled)"]
    assert float(pooled["blocked_rate"]) == 0.0


def test_a_registered_kernel_whose_weights_go_infinite_is_refused(tmp_path: Path, log: Path) -> None:
    from pcavoid.core.kernels import KERNELS, register_kernel

    # finite for the first 65 distances that Kernel() probes, infinite from distance 100 on
    register_kernel("test-blowup", lambda d: np.where(d < 100, 1.0, np.inf), replace=True)
    try:
        out = tmp_path / "out.csv"
        args = ["--kernel", "test-blowup:radius=inf", "--sector-width", "1"]
        result = invoke("replay", log, "-o", out, *args)
        assert result.exit_code == 2
        assert "kernel 'test-blowup:radius=inf': its weights are not finite at sector distance 100" in (
            result.stderr
        )
        assert written(tmp_path) == []
    finally:
        del KERNELS["test-blowup"]


# --- names that attack the terminal ---------------------------------------------------------


@pytest.fixture
def hostile(tmp_path: Path) -> Path:
    (tmp_path / "in").mkdir()
    path = tmp_path / "in" / "hostile.mcap"
    everything = [s for t in HOSTILE_TOPICS for s in scans(t, 5, frame_id=HOSTILE_FRAME, backwards=True)]
    write_mcap(path, sorted(everything, key=lambda s: s.time_ns))
    return path


@pytest.fixture
def layout(tmp_path: Path) -> Path:
    path = tmp_path / "in" / "layout.yaml"  # names another frame: each scan gets a warning naming its frame
    path.write_text("sensors:\n  other_laser: {yaw_deg: 0}\n")
    return path


def assert_inert(text: str) -> None:
    assert not RAW.search(text), repr(RAW.findall(text))
    assert "forged" not in "".join(line[:20] for line in text.splitlines())  # no forged line starts


def test_info_prints_hostile_names_escaped(hostile: Path, layout: Path) -> None:
    result = invoke("info", hostile, "--layout", layout)
    assert result.exit_code == 0, result.stderr
    assert_inert(result.stdout)
    assert_inert(result.stderr)
    table = result.stdout.split("\n\n")[1].splitlines()
    assert len(table) == 2 + len(HOSTILE_TOPICS)  # header, rule, one line per topic
    assert table[2].startswith("/scan\\x1b]0;pwned\\x07\\x1b[2J ")
    assert any(line.startswith("/front\\nwarning: forged from a topic name ") for line in table)
    assert any(line.startswith("/left\\u2028separated ") for line in table)
    assert any(line.startswith("/right\\u202edesrever ") for line in table)
    warnings = result.stderr.splitlines()
    assert warnings and all(line.startswith(f"warning: {hostile}: ") for line in warnings)
    # the stamp warning of every topic and the layout warning of every topic's frame
    assert len(warnings) == 2 * len(HOSTILE_TOPICS)
    assert f"warning: {hostile}: 4 scans on /rear\\rOVERWRITTEN whose header stamp goes backwards" in warnings
    assert any("in frame 'laser\\x1b[31m\\nwarning: forged from a frame id" in w for w in warnings)


def test_replay_prints_hostile_names_escaped(hostile: Path, layout: Path, tmp_path: Path) -> None:
    result = invoke("replay", hostile, "-o", tmp_path / "out.csv")
    assert result.exit_code == 2
    assert_inert(result.stderr)
    (error,) = [line for line in result.stderr.splitlines() if line.startswith("Error: ")]
    assert "choose one with --topic: /scan\\x1b]0;pwned\\x07\\x1b[2J, /front\\nwarning: forged" in error
    assert written(tmp_path) == []
    for topic in HOSTILE_TOPICS:
        out = tmp_path / "out.jsonl"
        result = invoke("replay", hostile, "--topic", topic, "--layout", layout, "-o", out)
        assert result.exit_code == 0, result.stderr
        assert_inert(result.stdout)
        assert_inert(result.stderr)
        assert result.stdout.startswith(f"{hostile}  topic {printable(topic)}  fov 180 deg")
        assert f"warning: {hostile}: 4 scans on {printable(topic)} whose header stamp goes backwards" in (
            result.stderr.splitlines()
        )
        # the data stay as recorded, one record a line for any line splitter (U+2028 is escaped)
        lines = out.read_text().splitlines()
        assert len(lines) == 10 and {json.loads(line)["topic"] for line in lines} == {topic}


def test_csv_keeps_hostile_names_as_recorded(hostile: Path, tmp_path: Path) -> None:
    """A newline or carriage return in a topic is quoted: it cannot forge a row of the CSV."""
    for topic in HOSTILE_TOPICS:
        out = tmp_path / "out.csv"
        assert invoke("replay", hostile, "--topic", topic, "-o", out).exit_code == 0
        rows = _csv(out)
        assert len(rows) == 10 and {r["topic"] for r in rows} == {topic}
        assert {r["status"] for r in rows} == {"ok"}


def test_sweep_prints_hostile_names_escaped(hostile: Path, tmp_path: Path) -> None:
    result = invoke("sweep", hostile, "-o", tmp_path / "sw")
    assert result.exit_code == 1  # the one log has several topics: skipped, and nothing to rank
    assert_inert(result.stderr)
    assert f"warning: {hostile}: the log has 5 scan topics; choose one with --topic" in result.stderr
    assert written(tmp_path) == []


def test_a_file_name_with_an_escape_sequence_and_one_not_in_utf8(tmp_path: Path) -> None:
    (tmp_path / "in").mkdir()
    for name in ("a\x1b[2J\nb.mcap", os.fsdecode(b"\xff.mcap")):
        path = tmp_path / "in" / name
        path.write_bytes(b"")
        result = invoke("replay", path, "-o", tmp_path / "out.csv")
        assert result.exit_code == 1
        assert_inert(result.stderr)
        assert result.stderr == f"Error: {printable(path)}: the file is empty\n"
        assert written(tmp_path) == []


def test_printable_escapes_only_what_a_terminal_acts_on() -> None:
    assert printable("/scan") == "/scan"
    assert printable("/caméra/日本/🚗/\ufffd") == "/caméra/日本/🚗/\ufffd"
    assert printable("a\x1b[2Jb\x07\x00\x7f\x9b") == "a\\x1b[2Jb\\x07\\x00\\x7f\\x9b"
    assert printable("a\nb\rc\td") == "a\\nb\\rc\\td"
    assert printable("\u2028\u2029\u202a\u202e\u2066\u2069\u200e\u200f\u061c") == (
        "\\u2028\\u2029\\u202a\\u202e\\u2066\\u2069\\u200e\\u200f\\u061c"
    )
    assert printable(os.fsdecode(b"\xff")) == "\\udcff"
    assert printable(Path("/logs/run.mcap")) == "/logs/run.mcap"


# --- names that attack a spreadsheet --------------------------------------------------------

FORMULAS = ['=HYPERLINK("http://evil.example","open me")', "+1+2", "-2+3", "@SUM(A1)", "\tx", "\rx"]


def test_csv_text_cells_cannot_start_a_formula(tmp_path: Path) -> None:
    (tmp_path / "in").mkdir()
    log = tmp_path / "in" / "formula.mcap"
    right = np.linspace(6.0, 1.0, 36)  # open to the right: negative headings
    everything = [profile_scan(right, time_ns=T0 + i, topic=t) for i, t in enumerate(FORMULAS)]
    write_mcap(log, everything)
    for topic in FORMULAS:
        out, js = tmp_path / "out.csv", tmp_path / "out.jsonl"
        assert invoke("replay", log, "--topic", topic, "-o", out).exit_code == 0
        assert invoke("replay", log, "--topic", topic, "-o", js).exit_code == 0
        rows = _csv(out)
        assert {r["topic"] for r in rows} == {"'" + topic}
        assert {json.loads(line)["topic"] for line in js.read_text().splitlines()} == {topic}
        # numbers are not text: a negative heading stays a number
        assert rows and all(float(r["heading_deg"]) < 0 and r["heading_deg"][0] == "-" for r in rows)


def test_a_slash_topic_and_the_kernels_are_left_as_they_are(tmp_path: Path, log: Path) -> None:
    out = tmp_path / "out.csv"
    assert invoke("replay", log, "-o", out).exit_code == 0
    assert {(r["topic"], r["kernel"]) for r in _csv(out)} == {
        ("/scan", "greedy"),
        ("/scan", "gaussian:w=1,radius=4"),
    }


def test_a_registered_kernel_named_like_a_formula_is_neutralised(tmp_path: Path, log: Path) -> None:
    from pcavoid.core.kernels import KERNELS, register_kernel

    register_kernel("=cmd", lambda d: np.where(d == 0, 1.0, 0.5), replace=True)
    try:
        out = tmp_path / "out.csv"
        assert invoke("replay", log, "--kernel", "=cmd", "-o", out).exit_code == 0
        assert {r["kernel"] for r in _csv(out)} == {"'=cmd:radius=4"}
    finally:
        del KERNELS["=cmd"]


def test_sweep_results_csv_neutralises_text_cells(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    topic = FORMULAS[0]
    write_mcap(tmp_path / "=run.mcap", scans(topic, 10))
    result = invoke("sweep", "=run.mcap", "-o", "sw", "--kernel", "greedy")
    assert result.exit_code == 0, result.stderr
    rows = _csv(tmp_path / "sw" / "results.csv")
    assert {(r["log"], r["topic"]) for r in rows} == {("'=run.mcap", "'" + topic), ("(pooled)", "'" + topic)}
    jsonl = [json.loads(line) for line in (tmp_path / "sw" / "results.jsonl").read_text().splitlines()]
    assert {(r["log"], r["topic"]) for r in jsonl} == {("=run.mcap", topic), ("(pooled)", topic)}


def test_spreadsheet_safe() -> None:
    assert [spreadsheet_safe(t) for t in ("=1", "+1", "-1", "@x", "\tx", "\rx")] == [
        "'=1",
        "'+1",
        "'-1",
        "'@x",
        "'\tx",
        "'\rx",
    ]
    assert [spreadsheet_safe(t) for t in ("/scan", "", "a=b", "greedy")] == ["/scan", "", "a=b", "greedy"]


# --- messages stay bounded ------------------------------------------------------------------


def test_a_log_of_thousands_of_scan_topics_gives_a_short_usage_error(tmp_path: Path) -> None:
    (tmp_path / "in").mkdir()
    log = tmp_path / "in" / "many.mcap"
    one = scans(n=1)[0]
    write_mcap(log, [one._replace(topic=f"/scan_{i:05d}") for i in range(3000)])
    for args in ([], ["--topic", "/nope"]):
        result = invoke("replay", log, "-o", tmp_path / "out.csv", *args)
        assert result.exit_code == 2
        (error,) = [line for line in result.stderr.splitlines() if line.startswith("Error: ")]
        assert "/scan_00000, /scan_00001" in error and "/scan_00009 and 2990 more" in error
        assert "/scan_00010" not in error and len(error) < 400, len(error)
        assert written(tmp_path) == []


def test_listing_cuts_long_names_and_counts_the_rest() -> None:
    assert listing(["a", "b"]) == "a, b"
    assert listing([str(i) for i in range(12)]) == "0, 1, 2, 3, 4, 5, 6, 7, 8, 9 and 2 more"
    long = listing(["x" * 5000])
    assert len(long) == 200 and long.endswith("...")


# --- info and replay warn alike -------------------------------------------------------------


def test_info_warnings_name_the_log_as_replay_warnings_do(tmp_path: Path) -> None:
    (tmp_path / "in").mkdir()
    log = tmp_path / "in" / "back.mcap"
    write_mcap(log, scans(backwards=True))
    expected = f"warning: {log}: 9 scans on /scan whose header stamp goes backwards"
    info = invoke("info", log)
    replay = invoke("replay", log)
    assert info.exit_code == replay.exit_code == 0
    assert info.stderr.splitlines() == [expected]
    assert replay.stderr.splitlines() == [expected]


def test_a_report_frame_past_the_end_of_the_log_is_noted(tmp_path: Path) -> None:
    out = tmp_path / "rep"
    result = CliRunner().invoke(
        main,
        ["report", str(SAMPLES / "corridor.mcap"), "--kernel", "greedy", "--frame", "999999", "-o", str(out)],
    )
    assert result.exit_code == 0, result.stderr
    notes = [x for x in result.stderr.splitlines() if x.startswith("note: --frame")]
    assert notes == ["note: --frame 999999: /scan has 200 frames in the window (0 to 199); not shown"]
    assert (out / "index.html").is_file()


def test_a_grid_kernel_whose_name_is_not_text_says_so(tmp_path: Path) -> None:
    grid = tmp_path / "g.yaml"
    grid.write_text("kernels: [{name: [gaussian]}]\n")
    result = CliRunner().invoke(
        main, ["sweep", str(SAMPLES / "corridor.mcap"), "--grid", str(grid), "-o", str(tmp_path / "s")]
    )
    assert result.exit_code == 2
    assert "kernels[0]: name: expected a kernel name (text), got ['gaussian']" in result.stderr
    assert not (tmp_path / "s").exists()
