"""Hostile YAML: grid files, layouts and a ROS 2 bag's metadata.yaml, through the CLI.

Each entry copies a sample input into ``tmp_path``, damages the copy, runs the real command
(``pcavoid replay LOG --layout F -o out.csv``, ``pcavoid sweep LOG --grid F -o DIR``,
``pcavoid replay BAG -o out.csv``) and checks the exit code, the one ``Error:`` line, that
the command finished within seconds, and that nothing was written. docs/bad-inputs.md,
"Hostile YAML", has the same table.
"""

from __future__ import annotations

import codecs
import csv
import itertools
import json
import math
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from click.testing import CliRunner, Result
from pcavoid_cli.main import main
from pcavoid_cli.options import MAX_CONFIGS

from pcavoid.core import DEFAULT_MAX_CONFIGS
from pcavoid.errors import ConfigError
from pcavoid.io.yamlparse import brief, parse_yaml
from pcavoid.jobs.grid_file import load_grid
from tests.conftest import SAMPLES

LOG = SAMPLES / "corridor.mcap"
SECONDS = 5.0  # every refusal here takes well under a second; the bomb took minutes before


def alias_bomb(levels: int = 9, width: int = 9) -> str:
    """A billion-laughs document (9 ** 9 = 387,420,489 strings in about 350 bytes): anchors a..i."""
    names = [chr(ord("a") + i) for i in range(levels)]
    lines = [f"  {names[0]}: &{names[0]} [{', '.join(['lol'] * width)}]"]
    for prev, name in itertools.pairwise(names):
        lines.append(f"  {name}: &{name} [{', '.join([f'*{prev}'] * width)}]")
    return "\n".join(lines) + "\n"


def run(args: list[str]) -> tuple[Result, float]:
    t = time.monotonic()
    result = CliRunner().invoke(main, args)
    return result, time.monotonic() - t


def error_line(result: Result) -> str:
    """The one ``Error:`` line of a refusal (no traceback, nothing else said about it)."""
    assert isinstance(result.exception, SystemExit), result.exception  # not a crash
    assert "Traceback" not in result.output
    lines = [x for x in result.stderr.splitlines() if x.startswith("Error: ")]
    assert len(lines) == 1, result.stderr
    assert len(lines[0]) < 400, lines[0]
    return lines[0]


# --- layouts: pcavoid replay LOG --layout F -o out.csv ---------------------------------------

LAYOUT_OK = "base_frame: base_link\nsensors:\n  base_laser: {yaw_deg: 180}\n"

#: (name, file bytes, exit code, what the Error line says after the file name)
LAYOUT_CASES: list[tuple[str, bytes, str]] = [
    (
        "alias bomb",
        ("base_frame:\n" + alias_bomb() + "sensors:\n  base_laser: {yaw_deg: *i}\n").encode(),
        "line 7: more than 100,000 values (an alias counts as every value it repeats: an alias bomb?)",
    ),
    (
        "integer of 10^400",
        b"sensors:\n  base_laser: {yaw_deg: 1" + b"0" * 400 + b"}\n",
        "line 2: a number of 401 digits (at most 100)",
    ),
    (
        "integer of 5,000 digits",
        b"sensors:\n  base_laser: {yaw_deg: " + b"7" * 5000 + b"}\n",
        "line 2: a number of 5,000 digits (at most 100)",
    ),
    (
        "Latin-1 text",
        "sensors:\n  base_laser: {yaw_deg: 180}  # gedreht um 180\xb0\n".encode("latin-1"),
        "not UTF-8 text (byte 0xb0 at offset 55 does not decode); save it as UTF-8",
    ),
    (
        "UTF-16 without a byte-order mark",
        LAYOUT_OK.encode("utf-16-le"),
        "holds a NUL byte at offset 1 (UTF-16 or UTF-32 without a byte-order mark, or not text at all);"
        " save it as UTF-8",
    ),
    (
        "laser and /laser",
        b"sensors:\n  base_laser: {yaw_deg: 180}\n  /base_laser: {yaw_deg: 0}\n",
        "line 3: sensors: '/base_laser' names the same frame as 'base_laser' (line 2)",
    ),
    (
        "a key given twice",
        b"sensors:\n  base_laser:\n    yaw_deg: 180\n    yaw_deg: 0\n",
        "line 4: key 'yaw_deg' is given twice (first on line 3)",
    ),
    (
        "a sensor given twice",
        b"sensors:\n  base_laser: {yaw_deg: 180}\n  base_laser: {yaw_deg: 0}\n",
        "line 3: key 'base_laser' is given twice (first on line 2)",
    ),
    (
        "larger than 1 MiB",
        LAYOUT_OK.encode() + b"#" * (1 << 20) + b"\n",
        "larger than 1 MiB, too large for a grid or layout file",
    ),
    (
        "nested 10,000 deep",
        b"sensors: " + b"[" * 10_000 + b"]" * 10_000 + b"\n",
        "line 1: nested more than 64 levels deep",
    ),
    (
        "recursive alias",
        b"sensors: &s\n  base_laser: *s\n",
        "line 2: alias *s is inside the value it names",
    ),
    (
        "a python tag",
        b"sensors:\n  base_laser: !!python/object/apply:os.system [echo hi]\n",
        "line 2: unsupported tag !!python/object/apply:os.system (only the core tags are read)",
    ),
    (
        "a 500 kB value",
        b"sensors:\n  base_laser: {yaw_deg: '" + b"x" * 500_000 + b"'}\n",
        "sensors.base_laser.yaw_deg: expected a number, got '" + "x" * 56 + "...",
    ),
    (
        "infinite yaw",
        b"sensors:\n  base_laser: {yaw_deg: .inf}\n",
        "sensors.base_laser.yaw_deg: expected a finite number, got inf",
    ),
    (
        "a bad !!int",
        b"sensors:\n  base_laser: {yaw_deg: !!int 1e9}\n",
        "line 2: '1e9' is not a whole number",
    ),
    (
        "two documents",
        LAYOUT_OK.encode() + b"---\n" + LAYOUT_OK.encode(),
        "line 4: not valid YAML: expected a single document in the stream, but found another document",
    ),
]


@pytest.mark.parametrize(("name", "data", "message"), LAYOUT_CASES, ids=[c[0] for c in LAYOUT_CASES])
def test_hostile_layout_is_refused_quickly(tmp_path: Path, name: str, data: bytes, message: str) -> None:
    layout = tmp_path / "layout.yaml"
    layout.write_bytes(data)
    out = tmp_path / "out.csv"
    result, seconds = run(["replay", str(LOG), "--layout", str(layout), "-o", str(out)])
    assert result.exit_code == 2, result.output
    assert error_line(result) == f"Error: {layout}: {message}"
    assert seconds < SECONDS
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["layout.yaml"]


def replay_rows(tmp_path: Path, layout_bytes: bytes | None, name: str) -> list[dict[str, str]]:
    out = tmp_path / f"{name}.csv"
    args = ["replay", str(LOG), "--kernel", "greedy", "--end", "+2", "-o", str(out)]
    if layout_bytes is not None:
        layout = tmp_path / f"{name}.yaml"
        layout.write_bytes(layout_bytes)
        args += ["--layout", str(layout)]
    result, _ = run(args)
    assert result.exit_code == 0, result.output
    assert "no mount in TF or the layout" not in result.stderr
    with out.open() as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize(
    ("name", "data"),
    [
        ("exponent", b"sensors:\n  base_laser: {yaw_deg: 1.8e2}\n"),
        ("exponent without a dot", b"sensors:\n  base_laser: {yaw_deg: 18E1}\n"),
        ("plus sign and underscore", b"sensors:\n  base_laser: {yaw_deg: +1_80}\n"),
        ("leading zero is decimal", b"sensors:\n  base_laser: {yaw_deg: 0180}\n"),
        ("UTF-8 with a byte-order mark", codecs.BOM_UTF8 + LAYOUT_OK.encode()),
        ("UTF-16 with a byte-order mark", LAYOUT_OK.encode("utf-16")),  # PowerShell's default
        ("an anchor used once", b"sensors:\n  base_laser: &m {yaw_deg: 180}\nbase_frame: base_link\n"),
    ],
)
def test_numbers_and_encodings_users_write_are_read(tmp_path: Path, name: str, data: bytes) -> None:
    """Each layout says 'facing backwards' in another way; all give the very rows of yaw_deg: 180."""
    plain = replay_rows(tmp_path, LAYOUT_OK.encode(), "plain")
    unmounted = replay_rows(tmp_path, None, "none")
    assert [r["sector"] for r in plain] != [r["sector"] for r in unmounted]  # the layout matters
    assert replay_rows(tmp_path, data, "other") == plain


# --- grid files: pcavoid sweep LOG --grid F -o DIR -------------------------------------------

VALUES = ", ".join(f"{i / 10:g}" for i in range(1, 101))

GRID_CASES: list[tuple[str, str, str]] = [
    (
        "alias bomb",
        "topic:\n" + alias_bomb() + "seed: *i\n",
        "line 7: more than 100,000 values (an alias counts as every value it repeats: an alias bomb?)",
    ),
    (
        "1,000,000 configurations in 1.1 kB",
        "kernels:\n  - {name: gaussian, w: [0.5, 1, 1.5, 2, 2.5, 3, 3.5, 4, 4.5, 5]}\n"
        f"alpha: [{VALUES}]\nbeta: [{VALUES}]\nsector_width: [1, 2, 3, 4, 5, 6, 9, 10, 12, 15]\n",
        "the grid makes 1,000,000 configurations (10 kernels x 100 alpha x 100 beta x 10 sector widths),"
        " more than the limit of 1,000: narrow the grid, or pass --max-configs 1000000 to run them all"
        " (docs/metrics.md says what each costs)",
    ),
    (
        "a kernel mapping of 10,000 kernels",
        f"kernels:\n  - {{name: gaussian, w: [{VALUES}], radius: [{', '.join(map(str, range(1, 101)))}]}}\n",
        "kernels[0]: expands to 10,000 kernels, more than the limit of 1,000 configurations:"
        " narrow it, or pass --max-configs 10000",
    ),
    ("integer of 10^400", "alpha: [1, 1" + "0" * 400 + "]\n", "line 1: a number of 401 digits (at most 100)"),
    (
        "a key given twice",
        "alpha: [1, 2]\nbeta: 0\nalpha: 3\n",
        "line 3: key 'alpha' is given twice (first on line 1)",
    ),
    ("NaN", "alpha: [1, .nan]\n", "alpha[1]: expected a finite number, got nan"),
    ("a list where text belongs", "rank_by: [spike_rate]\n", "rank_by: expected text, got ['spike_rate']"),
    ("an unknown metric", "rank_by: speed\n", "rank_by: 'speed' is not a metric; metrics: clearance_mean,"),
    ("a timestamp is text", "seed: 2024-01-01\n", "seed: expected a whole number, got '2024-01-01'"),
]


@pytest.mark.parametrize(("name", "text", "message"), GRID_CASES, ids=[c[0] for c in GRID_CASES])
def test_hostile_grid_is_refused_before_any_work(tmp_path: Path, name: str, text: str, message: str) -> None:
    grid = tmp_path / "grid.yaml"
    grid.write_text(text)
    out = tmp_path / "sweep"
    result, seconds = run(["sweep", str(LOG), "--grid", str(grid), "-o", str(out)])
    assert result.exit_code == 2, result.output
    assert error_line(result).startswith(f"Error: {grid}: {message}")
    assert "sweeping" not in result.stderr  # refused before any log was opened
    assert seconds < SECONDS
    assert sorted(p.name for p in tmp_path.iterdir()) == ["grid.yaml"]


def test_grid_numbers_users_write(tmp_path: Path) -> None:
    grid = tmp_path / "grid.yaml"
    grid.write_text(
        "kernels:\n  - {name: gaussian, w: [.5, 1e0], radius: [4, inf]}\n"
        "alpha: [1e0, 2E0, .5, +2, 1_0, 0.5]\nbeta: 1e-3\nsector_width: 5\nhorizon: 1.2e1\n"
    )
    loaded = load_grid(grid)
    assert [k.label for k in loaded.kernels or []] == [
        "gaussian:w=0.5,radius=4",
        "gaussian:w=0.5,radius=inf",
        "gaussian:w=1,radius=4",
        "gaussian:w=1,radius=inf",
    ]
    assert (loaded.alpha, loaded.beta, loaded.sector_width) == ((1.0, 2.0, 0.5, 10.0), (0.001,), (5.0,))
    assert loaded.horizon == 12.0
    out = tmp_path / "sweep"
    result, _ = run(["sweep", str(LOG), "--grid", str(grid), "--end", "+1", "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert "sweeping 16 configurations over 1 log(s)" in result.stderr
    with (out / "results.csv").open() as f:
        assert len(list(csv.DictReader(f))) == 2 * 16


def test_max_configs_refuses_and_raises_the_limit(tmp_path: Path) -> None:
    alphas = ",".join(str(a) for a in range(1, 601))  # 2 kernels x 600 alpha
    out = tmp_path / "out.csv"
    args = ["replay", str(LOG), "--alpha", alphas, "--end", "+0.5", "-o", str(out)]
    result, seconds = run(args)
    assert result.exit_code == 2
    assert error_line(result) == (
        "Error: the grid makes 1,200 configurations (2 kernels x 600 alpha x 1 beta x 1 sector width),"
        " more than the limit of 1,000: narrow the grid, or pass --max-configs 1200 to run them all"
        " (docs/metrics.md says what each costs)"
    )
    assert seconds < SECONDS and not out.exists()
    result, _ = run([*args, "--max-configs", "1200"])
    assert result.exit_code == 0, result.output
    with out.open() as f:
        assert len({r["config"] for r in csv.DictReader(f)}) == 1200
    result, _ = run(["report", str(LOG), "--alpha", alphas, "-o", str(tmp_path / "rep")])
    assert result.exit_code == 2 and "pass --max-configs 1200" in result.stderr
    assert not (tmp_path / "rep").exists()
    assert MAX_CONFIGS == DEFAULT_MAX_CONFIGS  # the CLI's default is the library's


def test_kernel_matrices_are_bounded() -> None:
    """3600 sectors and 1,000 kernels would be 52 GB of kernel matrices: refused before any is made."""
    from pcavoid.core import Evaluator, Settings, config_grid, parse_kernel

    kernels = [parse_kernel(f"gaussian:w={1 + i / 1000:g}") for i in range(1000)]
    t = time.monotonic()
    with pytest.raises(
        ConfigError, match=r"the kernel matrices would take 48\.3 GiB .* 1000 kernels at 3600"
    ):
        Evaluator(config_grid(kernels, widths_deg=[0.05]), Settings())
    assert time.monotonic() - t < SECONDS


def test_large_grids_get_smaller_batches() -> None:
    from pcavoid.core import Evaluator, Settings, config_grid, parse_kernel

    small = Evaluator(config_grid([parse_kernel("greedy"), parse_kernel("gaussian")]), Settings())
    assert small.batch_frames() == 512
    big = Evaluator(
        config_grid([parse_kernel("gaussian")], alphas=[a / 10 for a in range(1, 1001)]), Settings()
    )
    frames = big.batch_frames()
    assert 4 <= frames < 512
    assert frames * 2 * 1000 * 36 * 40 <= 256 << 20  # per batch: configs (+ greedy) x sectors x 40 bytes


# --- ROS 2 bag folders: pcavoid replay BAG -o out.csv ----------------------------------------


def damaged_bag(tmp: Path, change: Callable[[str], str | bytes]) -> Path:
    bag = tmp / "bag"
    shutil.copytree(SAMPLES / "corridor_ros2", bag)
    meta = bag / "metadata.yaml"
    new = change(meta.read_text())
    if isinstance(new, str):
        meta.write_text(new)
    else:
        meta.write_bytes(new)
    return bag


def _bomb_in(field: str) -> Callable[[str], str]:
    def change(text: str) -> str:
        text = text.replace(f"  {field}: ''\n", f"  {field}: *i\n")
        return "laughs:\n" + alias_bomb() + text

    return change


META_CASES: list[tuple[str, Callable[[str], str | bytes], str]] = [
    (
        "alias bomb",
        _bomb_in("compression_format"),
        "line 8: more than 1,000,000 values (an alias counts as every value it repeats: an alias bomb?)",
    ),
    (
        "topic type is a list",
        lambda t: t.replace("type: sensor_msgs/msg/LaserScan", "type: [sensor_msgs, LaserScan]"),
        "topics_with_message_count[0].topic_metadata.type: expected text, got ['sensor_msgs', 'LaserScan']",
    ),
    (
        "topic name is a number",
        lambda t: t.replace("name: /scan", "name: 42"),
        "topics_with_message_count[0].topic_metadata.name: expected text, got 42",
    ),
    (
        "topic name rosbags reads as a date",
        lambda t: t.replace("name: /scan", "name: 2024-01-01"),
        "topic_metadata.name: expected text, got <date>",
    ),
    (
        "message count is text",
        lambda t: t.replace("- message_count: 200", "- message_count: many"),
        "topics_with_message_count[0].message_count: expected a whole number, got 'many'",
    ),
    (
        "start time of 10^400",
        lambda t: t.replace("1700000000000000000\n  storage", "1" + "0" * 400 + "\n  storage"),
        "line 19: a number of 401 digits (at most 100)",
    ),
    (
        "files is not a list",
        lambda t: t.replace("  files:\n", "  files: 3\n  old_files:\n"),
        "files: expected a list, got 3",
    ),
    (
        "no topics",
        lambda t: t.replace("topics_with_message_count:", "topics:"),
        "topics_with_message_count: missing",
    ),
    (
        "Latin-1 text",
        lambda t: t.replace("ros_distro: rosbags", "ros_distro: rosbags # caf\xe9").encode("latin-1"),
        "not UTF-8 text (byte 0xe9 at offset 406 does not decode); save it as UTF-8",
    ),
    ("UTF-16 text", lambda t: t.encode("utf-16"), "UTF-16 text (rosbag2 writes metadata.yaml in UTF-8)"),
    (
        "larger than 4 MiB",
        lambda t: t + "#" * (4 << 20) + "\n",
        "larger than 4 MiB, too large for bag metadata",
    ),
    (
        "QoS text with an alias bomb",
        lambda t: t.replace(
            "offered_qos_profiles: []",
            "offered_qos_profiles: " + json.dumps("x:\n" + alias_bomb() + "y: *i\n"),
        ),
        "topics_with_message_count[0].topic_metadata.offered_qos_profiles: in its YAML text, line 8:"
        " more than 1,000,000 values",
    ),
    (
        "a key given twice",
        lambda t: t.replace(
            "  storage_identifier: sqlite3\n", "  storage_identifier: sqlite3\n  storage_identifier: mcap\n"
        ),
        "line 21: key 'storage_identifier' is given twice (first on line 20)",
    ),
]


@pytest.mark.parametrize(("name", "change", "message"), META_CASES, ids=[c[0] for c in META_CASES])
def test_hostile_ros2_metadata_is_refused(
    tmp_path: Path, name: str, change: Callable[[str], str | bytes], message: str
) -> None:
    bag = damaged_bag(tmp_path, change)
    out = tmp_path / "out.csv"
    result, seconds = run(["replay", str(bag), "-o", str(out)])
    assert result.exit_code == 1, result.output
    assert error_line(result).startswith(f"Error: {bag / 'metadata.yaml'}: {message}")
    assert seconds < SECONDS
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["bag"]
    info, seconds = run(["info", str(bag)])
    assert info.exit_code == 1 and error_line(info) == error_line(result) and seconds < SECONDS


def test_a_sweep_skips_a_bag_with_hostile_metadata(tmp_path: Path) -> None:
    bag = damaged_bag(tmp_path, _bomb_in("compression_format"))
    out = tmp_path / "sweep"
    result, seconds = run(["sweep", str(LOG), str(bag), "--kernel", "greedy", "--end", "+1", "-o", str(out)])
    assert result.exit_code == 3, result.output
    assert f"warning: {bag / 'metadata.yaml'}: line 8: more than 1,000,000 values" in result.stderr
    assert seconds < 3 * SECONDS


def test_the_sample_bags_metadata_still_reads(tmp_path: Path) -> None:
    for name in ("corridor_ros2", "corridor_ros2_mcap"):
        result, _ = run(
            ["replay", str(SAMPLES / name), "--kernel", "greedy", "-o", str(tmp_path / f"{name}.csv")]
        )
        assert result.exit_code == 0, result.output


# --- the reader itself -----------------------------------------------------------------------


def test_brief_never_formats_what_it_does_not_show() -> None:
    """repr of the bomb's value would be 2 GB; brief stops after 60 characters."""
    value = parse_yaml(
        "x: &x [1, 2, 3]\n"
        + "".join(
            f"{c}: &{c} [*{p}, *{p}, *{p}]\n"
            for p, c in zip("xabcdefghijklmnopqrs", "abcdefghijklmnopqrst", strict=True)
        ),
        max_nodes=10**12,
    )
    t = time.monotonic()
    text = brief(value["t"])
    assert time.monotonic() - t < 0.1
    assert len(text) <= 60 and text.startswith("[[[[")
    assert brief(10**400) == "<a number of about 400 digits>"
    assert brief(math.inf) == "inf" and brief("x" * 100) == "'" + "x" * 56 + "..."
