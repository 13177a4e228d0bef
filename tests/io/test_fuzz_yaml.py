"""Fuzzing the YAML inputs: grid files, layouts and a ROS 2 bag's metadata.yaml.

Each target damages a valid seed document (tokens spliced in, values replaced by hostile ones,
lines cut, duplicated or re-indented, raw bytes, an alias bomb) and reads the result the way
the commands do, then replays a small log with it. Anything but a one-line
:class:`PcavoidError` is a crash; every example is bounded in time. Like tests/io/test_fuzz.py:
``PCAVOID_FUZZ_EXAMPLES=5000 python -m pytest tests/io/test_fuzz_yaml.py`` runs longer.
"""

from __future__ import annotations

import faulthandler
import os
import tempfile
import time
from collections.abc import Callable
from functools import cache
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pcavoid.core import config_grid, parse_kernel
from pcavoid.errors import PcavoidError
from pcavoid.frames.spec import RunSpec, Source
from pcavoid.io.writers import write_mcap, write_ros2_bag
from pcavoid.jobs.info import describe
from pcavoid.jobs.replay import replay
from pcavoid.sim.scenes import corridor_run

EXAMPLES = int(os.environ.get("PCAVOID_FUZZ_EXAMPLES", "60"))
CONFIGS = RunSpec(config_grid([parse_kernel("greedy"), parse_kernel("gaussian")]))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))
SECONDS = 20.0  # per example; a refusal takes milliseconds, a replay of the small log well under a second

GRID_SEED = """\
kernels:
  - greedy
  - gaussian:w=1.5
  - {name: rational, a: [0.5, 1], k: 2, radius: 6}
alpha: [0.5, 1, 2]
beta: [0, 1]
sector_width: [5, 10]
fov: 180
horizon: 8
edge: truncate
reduction: min
unknown: blocked
no_return: [nan]
safety_distance: 0
robot_width: 0.5
seed: 0
rank_by: clearance_p5
topic: /scan
"""

LAYOUT_SEED = """\
base_frame: base_link
sensors:
  base_laser: {yaw_deg: 180, roll_deg: 0, x: 0.1, y: 0.0}
  front_laser:
    yaw_deg: 0
    roll_deg: 180
"""

BOMB = "".join(
    f"{c}: &{c} [{', '.join([f'*{p}'] * 9)}]\n" for p, c in zip("abcdefgh", "bcdefghi", strict=True)
)
BOMB = "a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]\n" + BOMB

#: Values and fragments that have broken YAML readers, pcavoid's included.
HOSTILE = [
    "*i",
    "&x [*x]",
    "*undefined",
    "1" + "0" * 400,
    "9" * 5000,
    "1" + "0" * 400 + ".0",
    "1e9",
    "1E-3",
    ".5",
    "+2",
    "1_000",
    "0x1f",
    "0o17",
    "0b101",
    "010",
    ".inf",
    "-.inf",
    "inf",
    ".nan",
    "nan",
    "1e400",
    "1e-400",
    "-1",
    "-0.0",
    "0",
    "3600.5",
    "1e-300",
    "[]",
    "{}",
    "~",
    "null",
    "true",
    "no",
    "2024-01-01",
    "12:30:45",
    "[1, [2, [3]]]",
    "[greedy, greedy, greedy]",
    "{name: gaussian, w: [1, 2, 3], radius: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]}",
    "{name: box, radius: [inf, 0, -1]}",
    "!!int x",
    "!!float y",
    "!!bool maybe",
    "!!null x",
    "!!str 5",
    "!!binary aGk=",
    "!!set {a, b}",
    "!!python/object/apply:os.system [true]",
    "!foo bar",
    "'" + "x" * 2000 + "'",
    '"\\x00\\xff"',
    "[" * 200,
    "{a: 1, a: 2}",
    "{<<: {a: 1}}",
    "|\n  text\n  more",
    "? [1]\n: 2",
    "sensor_msgs/msg/LaserScan",
    "/scan",
    "cdr",
    "ros1",
    "sqlite3",
    "mcap",
    "zstd",
    "file",
    "message",
    "gaussian:w=inf",
    "gaussian:radius=1e9",
    "triangular:l=1e300",
]
TOKENS = [
    "&a ",
    "*a",
    "*i",
    "[",
    "]",
    "{",
    "}",
    ": ",
    "- ",
    "\n",
    "  ",
    "\t",
    "'",
    '"',
    "<<: ",
    "!!int ",
    "---\n",
    "...",
]
OPS = ["value"] * 6 + ["insert", "insert", "dup", "indent", "drop", "cut", "bomb"]
PRINTABLE = st.characters(blacklist_categories=("Cs", "Cc"))
RAW = [b"\xff", b"\x00", b"\xfe\xff", b"\xef\xbb\xbf", b"\xc3", b"\x1b", b"\r", b"\x85", b"\xe2\x80\xa8"]


@st.composite
def hostile_yaml(draw: st.DrawFn, seed: str) -> bytes:
    text = seed
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(OPS))
        lines = text.splitlines(keepends=True) or [""]
        i = draw(st.integers(0, len(lines) - 1))
        if op == "value":  # the value of a key, or a list item, replaced
            line = lines[i]
            value = draw(st.one_of(st.sampled_from(HOSTILE), st.text(PRINTABLE, max_size=20)))
            if ": " in line:
                lines[i] = f"{line.split(': ', 1)[0]}: {value}\n"
            elif line.lstrip().startswith("- "):
                lines[i] = f"{line.split('- ', 1)[0]}- {value}\n"
            else:
                lines[i] = f"{line.rstrip()}: {value}\n"
        elif op == "insert":
            at = draw(st.integers(0, len(lines[i])))
            lines[i] = lines[i][:at] + draw(st.sampled_from(TOKENS)) + lines[i][at:]
        elif op == "cut":
            lines = [*lines[:i], lines[i][: draw(st.integers(0, len(lines[i])))]]
        elif op == "dup":
            lines.insert(i, lines[i])
        elif op == "indent":
            lines[i] = " " * draw(st.integers(0, 6)) + lines[i].lstrip(" ")
        elif op == "drop":
            del lines[i]
        else:
            lines = [BOMB, *lines]
        text = "".join(lines)
    data = text.encode("utf-8", "surrogatepass")
    if draw(st.integers(0, 9)) == 0:  # now and then, bytes that are not UTF-8 or another encoding
        at = draw(st.integers(0, len(data)))
        data = data[:at] + draw(st.sampled_from(RAW)) + data[at:]
    if draw(st.integers(0, 19)) == 0:
        data = text.encode(draw(st.sampled_from(["utf-16", "utf-16-le", "utf-32", "latin-1"])), "replace")
    return data


@cache
def small_mcap() -> Path:
    path = Path(tempfile.mkdtemp(prefix="pcavoid-fuzz-")) / "small.mcap"
    write_mcap(path, list(corridor_run(24, seed=11)))
    return path


@cache
def small_bag() -> dict[str, bytes]:
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bag"
        write_ros2_bag(bag, list(corridor_run(24, seed=11)))
        return {p.name: p.read_bytes() for p in bag.iterdir()}


def _bounded(runs: list[Callable[[], object]]) -> None:
    """Each run gives a result or a one-line PcavoidError (anything else fails the test), quickly."""
    faulthandler.dump_traceback_later(120, exit=True)  # a hang fails loudly instead of stalling CI
    try:
        t = time.perf_counter()
        for run in runs:
            try:
                run()
            except PcavoidError as err:
                message = str(err).strip()
                assert "\n" not in message, message
                assert len(message) < 600, message
        assert time.perf_counter() - t < SECONDS
    finally:
        faulthandler.cancel_dump_traceback_later()


def _grid_run(path: Path) -> None:
    """What `pcavoid sweep --grid` does with a grid, then a replay of the small log under it."""
    from pcavoid.jobs.grid_file import load_grid
    from pcavoid.jobs.sweep import SweepPlan

    plan = SweepPlan.from_options(load_grid(path), where=path)
    replay(small_mcap(), plan.run, plan.source)


@FUZZ
@given(hostile_yaml(GRID_SEED))
def test_fuzz_grid_file(data: bytes) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "grid.yaml"
        path.write_bytes(data)
        _bounded([lambda: _grid_run(path)])


@FUZZ
@given(hostile_yaml(LAYOUT_SEED))
def test_fuzz_layout_file(data: bytes) -> None:
    from pcavoid.io.layout import load_layout

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "layout.yaml"
        path.write_bytes(data)
        _bounded(
            [
                lambda: replay(small_mcap(), CONFIGS, Source(mounts=load_layout(path))),
                lambda: describe(small_mcap(), Source(mounts=load_layout(path))),
            ]
        )


@FUZZ
@given(st.data())
def test_fuzz_ros2_metadata(data: st.DataObject) -> None:
    files = small_bag()
    meta = data.draw(hostile_yaml(files["metadata.yaml"].decode()))
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bag"
        bag.mkdir()
        for name, content in files.items():
            (bag / name).write_bytes(meta if name == "metadata.yaml" else content)
        _bounded([lambda: replay(bag, CONFIGS), lambda: describe(bag)])
