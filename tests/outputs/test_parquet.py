"""Parquet output (issue 15): ``replay -o d.parquet`` and the sweep and simulate folders' tables hold
the same rows and values as their CSVs, read back through pyarrow and compared with the csv module,
and read again through DuckDB, a reader that shares no code with the pyarrow that wrote them (those
tests skip where duckdb is not installed)."""

from __future__ import annotations

import csv
import json
import os
import resource
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner
from pcavoid_cli.main import main

from pcavoid.core.kernels import format_number
from pcavoid.io.writers import write_mcap
from pcavoid.sim.scenes import corridor_run
from tests.conftest import SAMPLES, run_python

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

CORRIDOR = SAMPLES / "corridor.mcap"
WORLDS = str(SAMPLES / "worlds.json")
KERNELS = ("--kernel", "greedy", "--kernel", "gaussian", "--kernel", "box")

DECISION_SCHEMA = {
    "time_ns": "int64",
    "stamp_ns": "int64",
    "frame": "int64",
    "topic": "dictionary<values=string, indices=int32, ordered=0>",
    "config": "int32",
    "kernel": "dictionary<values=string, indices=int32, ordered=0>",
    "alpha": "double",
    "beta": "double",
    "sector_width_deg": "double",
    "sector": "int32",
    "heading_deg": "double",
    "q_max": "double",
    "margin": "double",
    "range_m": "double",
    "status": "dictionary<values=string, indices=int32, ordered=0>",
}


def cli(*args: str | Path) -> tuple[int, str]:
    result = CliRunner().invoke(main, [str(a) for a in args])
    if result.exception and not isinstance(result.exception, SystemExit):
        raise result.exception
    return result.exit_code, result.stderr


def read_csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with path.open(newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames or []), list(reader)


def decision_cell(column: str, value: Any) -> str:
    """A Parquet decision value as the CSV decision table writes it (null: an empty cell)."""
    if value is None:
        return ""
    if column in ("alpha", "beta", "sector_width_deg"):
        return format_number(value)
    if column == "heading_deg":
        return f"{value:.3f}"
    if column in ("q_max", "margin", "range_m"):
        return f"{value:.6g}"
    return str(value)


def assert_decisions_equal(csv_path: Path, parquet_path: Path) -> int:
    columns, rows = read_csv(csv_path)
    table = pq.read_table(parquet_path)
    assert table.column_names == columns
    assert {f.name: str(f.type) for f in table.schema} == DECISION_SCHEMA
    got = table.to_pylist()
    assert len(got) == len(rows) > 0
    for i, (want, have) in enumerate(zip(rows, got, strict=True)):
        cells = {c: decision_cell(c, have[c]) for c in columns}
        assert cells == want, (i, want, have)
    return len(rows)


def test_a_replay_to_parquet_holds_the_csv_rows_typed(tmp_path: Path) -> None:
    code, err = cli("replay", CORRIDOR, *KERNELS, "-o", tmp_path / "d.csv")
    assert code == 0, err
    code, err = cli("replay", CORRIDOR, *KERNELS, "-o", tmp_path / "d.parquet")
    assert code == 0, err
    assert "wrote 600 rows to" in err
    assert assert_decisions_equal(tmp_path / "d.csv", tmp_path / "d.parquet") == 600
    meta = pq.ParquetFile(tmp_path / "d.parquet").metadata
    names = [meta.schema.column(i).name for i in range(meta.num_columns)]
    for i, name in enumerate(names):
        chunk = meta.row_group(0).column(i)
        assert chunk.compression == "ZSTD"
        if name in ("topic", "kernel", "status"):
            assert chunk.has_dictionary_page, name
    table = pq.read_table(tmp_path / "d.parquet")
    assert table.column("kernel").chunk(0).dictionary.to_pylist() == [
        "greedy",
        "gaussian:w=1,radius=4",
        "box:radius=4",
    ]
    assert sorted(os.listdir(tmp_path)) == ["d.csv", "d.parquet"]  # no temporary file left


# a 180 deg sector covers the field of view: one sector, no runner-up, NaN margin
HOLES_ARGS = ("--kernel", "greedy", "--kernel", "box", "--sector-width", "180,5", "--safety-distance", "3")


def write_holes_log(path: Path) -> Path:
    """40 corridor frames, every other one with no valid reading (no sector: nulls in the table)."""
    scans = list(corridor_run(40))

    def every_other_frame_all_zero() -> Iterator[Any]:
        for k, s in enumerate(scans):
            r = np.asarray(s.ranges, dtype=np.float32).copy()
            if k % 2:
                r[:] = 0.0  # below range_min: no valid reading, every sector blocked, no sector
            yield s._replace(ranges=r)

    write_mcap(path, every_other_frame_all_zero())
    return path


def test_blocked_frames_and_a_single_sector_are_nulls_where_the_csv_is_empty(tmp_path: Path) -> None:
    log = write_holes_log(tmp_path / "holes.mcap")
    for suffix in ("csv", "parquet"):
        code, err = cli("replay", log, *HOLES_ARGS, "-o", tmp_path / f"d.{suffix}")
        assert code == 0, err
    assert assert_decisions_equal(tmp_path / "d.csv", tmp_path / "d.parquet") == 160
    table = pq.read_table(tmp_path / "d.parquet")
    rows = table.to_pylist()
    no_sector = [r for r in rows if r["sector"] is None]
    assert len(no_sector) == 80
    assert all(r["status"] == "blocked" and r["heading_deg"] is None for r in no_sector)
    assert all(r["q_max"] is None and r["range_m"] is None for r in no_sector)
    one_sector = [r for r in rows if r["sector_width_deg"] == 180 and r["sector"] is not None]
    assert one_sector and all(r["margin"] is None and r["q_max"] is not None for r in one_sector)
    assert table.column("margin").null_count == 80 + len(one_sector)


@pytest.fixture(scope="module")
def long_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """25,000 corridor frames: with three kernels, 75,000 rows, more than one row group."""
    path = tmp_path_factory.mktemp("long") / "long.mcap"
    scans = list(corridor_run(200))
    t0 = scans[0].time_ns

    def many() -> Iterator[Any]:
        for k in range(25_000):
            t = t0 + k * 100_000_000
            yield scans[k % 200]._replace(time_ns=t, stamp_ns=t - 5_000_000)

    write_mcap(path, many())
    return path


def test_a_long_replay_is_streamed_in_row_groups(tmp_path: Path, long_log: Path) -> None:
    from pcavoid.outputs.parquet import ROW_GROUP_ROWS

    out = tmp_path / "d.parquet"
    code, err = cli("replay", long_log, *KERNELS, "-o", out)
    assert code == 0, err
    meta = pq.ParquetFile(out).metadata
    assert meta.num_rows == 75_000
    assert meta.num_row_groups == 2
    assert ROW_GROUP_ROWS <= meta.row_group(0).num_rows < ROW_GROUP_ROWS + 512 * 3  # batches joined
    frames = pq.read_table(out, columns=["frame", "config"])
    assert frames.column("frame").to_pylist()[::3] == list(range(25_000))
    assert frames.column("config").to_pylist()[:6] == [0, 1, 2, 0, 1, 2]


def test_a_failing_replay_leaves_no_parquet_and_keeps_an_earlier_one(tmp_path: Path) -> None:
    out = tmp_path / "d.parquet"
    code, err = cli("replay", CORRIDOR, "-o", out)
    assert code == 0, err
    earlier = out.read_bytes()
    damaged = tmp_path / "damaged.mcap"
    data = CORRIDOR.read_bytes()
    damaged.write_bytes(data[: len(data) // 2])
    code, err = cli("replay", damaged, *KERNELS, "--strict", "-o", out)
    assert code == 1, err
    assert out.read_bytes() == earlier
    code, err = cli("replay", damaged, "--strict", "-o", tmp_path / "new.parquet")
    assert code == 1, err
    assert sorted(os.listdir(tmp_path)) == ["d.parquet", "damaged.mcap"]


def test_a_full_disk_names_the_parquet_and_leaves_none(tmp_path: Path, long_log: Path) -> None:
    script = Path(sys.executable).with_name("pcavoid")
    if not script.exists():
        pytest.skip("the pcavoid command is not installed")
    out = tmp_path / "d.parquet"

    def limited() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))

    proc = subprocess.run(
        [str(script), "replay", str(long_log), *KERNELS, "-o", str(out)],
        capture_output=True,
        text=True,
        preexec_fn=limited,
        check=False,
        timeout=120,
    )
    assert proc.returncode != 0
    assert str(out) in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert os.listdir(tmp_path) == []


def test_ctrl_c_during_a_parquet_replay_keeps_the_earlier_file(tmp_path: Path, long_log: Path) -> None:
    script = Path(sys.executable).with_name("pcavoid")
    if not script.exists():
        pytest.skip("the pcavoid command is not installed")
    out = tmp_path / "d.parquet"
    out.write_bytes(b"earlier decisions")
    proc = subprocess.Popen(
        [str(script), "replay", str(long_log), *KERNELS, "--alpha", "0.5,1,2", "-o", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 30
    while not any(p.name.endswith(".partial") for p in tmp_path.glob(".*")):
        assert proc.poll() is None and time.monotonic() < deadline, "the replay ended before it wrote"
        time.sleep(0.002)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=20)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert out.read_bytes() == b"earlier decisions"
    assert os.listdir(tmp_path) == ["d.parquet"]


def test_a_csv_replay_does_not_load_pyarrow(tmp_path: Path) -> None:
    code = (
        "import sys\n"
        "from click.testing import CliRunner\n"
        "from pcavoid_cli.main import main\n"
        f"r = CliRunner().invoke(main, ['replay', {str(CORRIDOR)!r}, '-o', {str(tmp_path / 'd.csv')!r}])\n"
        "print(r.exit_code, 'pyarrow' in sys.modules)\n"
    )
    assert run_python(code).stdout.split() == ["0", "False"]


def table_cell(value: Any, digits: int) -> str:
    """A Parquet results value as the folder's CSV writes it (null: an empty cell)."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def assert_table_equal(csv_path: Path, parquet_path: Path, digits: int) -> list[dict[str, Any]]:
    columns, rows = read_csv(csv_path)
    table = pq.read_table(parquet_path)
    assert table.column_names == columns
    got: list[dict[str, Any]] = table.to_pylist()
    assert len(got) == len(rows) > 0
    for want, have in zip(rows, got, strict=True):
        assert {c: table_cell(have[c], digits) for c in columns} == want
    return got


@pytest.fixture(scope="module")
def sweep_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sweep") / "sweep"
    code, err = cli("sweep", CORRIDOR, "--kernel", "greedy", "--kernel", "box", "--alpha", "1,2", "-o", out)
    assert code == 0, err
    return out


@pytest.fixture(scope="module")
def simulate_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "sim"
    args = ("--kernel", "greedy", "--kernel", "box", "--trials", "1", "--time-limit", "3")
    code, err = cli("simulate", WORLDS + ":1-3", *args, "-o", out)
    assert code == 0, err
    return out


def test_a_sweep_folder_holds_its_results_as_parquet(sweep_folder: Path) -> None:
    out = sweep_folder
    got = assert_table_equal(out / "results.csv", out / "results.parquet", 6)
    assert len(got) == 8  # 4 configurations, the log and the pooled rows
    schema = pq.read_schema(out / "results.parquet")
    assert str(schema.field("config").type) == "int32"
    assert str(schema.field("frames").type) == "int64"
    assert str(schema.field("clearance_mean").type) == "double"
    assert pa.types.is_dictionary(schema.field("kernel").type)
    manifest = json.loads((out / "pcavoid-sweep.json").read_text())
    assert "results.parquet" in manifest["files"]


def test_a_simulate_folder_holds_its_runs_as_parquet(simulate_folder: Path) -> None:
    out = simulate_folder
    got = assert_table_equal(out / "runs.csv", out / "runs.parquet", 6)
    assert len(got) == 6  # 3 worlds x 2 configurations x 1 seed
    schema = pq.read_schema(out / "runs.parquet")
    assert str(schema.field("steps").type) == "int64"
    assert str(schema.field("time_s").type) == "double"
    assert pa.types.is_dictionary(schema.field("outcome").type)
    assert all(r["outcome"] in ("success", "collision", "timeout") for r in got)
    assert str(schema.field("contact_x").type) == "double"  # no contact: null (an empty CSV cell)
    assert all((r["contact_x"] is None) == (r["contact_y"] is None) for r in got)
    manifest = json.loads((out / "pcavoid-simulate.json").read_text())
    assert "runs.parquet" in manifest["files"]
    assert 'href="runs.parquet"' in (out / "index.html").read_text()


# -- read by DuckDB, another Parquet reader than the pyarrow that wrote the files ----------------

DUCKDB_DECISION_TYPES = {
    "time_ns": "BIGINT",
    "stamp_ns": "BIGINT",
    "frame": "BIGINT",
    "topic": "VARCHAR",
    "config": "INTEGER",
    "kernel": "VARCHAR",
    "alpha": "DOUBLE",
    "beta": "DOUBLE",
    "sector_width_deg": "DOUBLE",
    "sector": "INTEGER",
    "heading_deg": "DOUBLE",
    "q_max": "DOUBLE",
    "margin": "DOUBLE",
    "range_m": "DOUBLE",
    "status": "VARCHAR",
}


def duckdb_rows(path: Path) -> tuple[list[str], list[str], list[tuple[Any, ...]]]:
    """``select *`` of a Parquet file through DuckDB: column names, DuckDB types, rows."""
    duckdb = pytest.importorskip("duckdb")
    with duckdb.connect() as con:
        rel = con.sql("select * from read_parquet(?)", params=[str(path)])
        return list(rel.columns), [str(t) for t in rel.types], rel.fetchall()


@pytest.mark.parametrize("log", ["corridor", "holes"])
def test_duckdb_reads_a_replay_parquet_as_its_csv(tmp_path: Path, log: str) -> None:
    duckdb = pytest.importorskip("duckdb")
    source, args = (
        (CORRIDOR, KERNELS) if log == "corridor" else (write_holes_log(tmp_path / "holes.mcap"), HOLES_ARGS)
    )
    for suffix in ("csv", "parquet"):
        code, err = cli("replay", source, *args, "-o", tmp_path / f"d.{suffix}")
        assert code == 0, err
    columns, rows = read_csv(tmp_path / "d.csv")
    names, types, got = duckdb_rows(tmp_path / "d.parquet")
    assert names == columns
    assert dict(zip(names, types, strict=True)) == DUCKDB_DECISION_TYPES
    assert len(got) == len(rows) == (600 if log == "corridor" else 160)
    for i, (want, have) in enumerate(zip(rows, got, strict=True)):
        cells = {c: decision_cell(c, v) for c, v in zip(names, have, strict=True)}
        assert cells == want, (i, want, have)
    # the kernel column, and NULLs exactly where the CSV is empty, asked of DuckDB in SQL
    with duckdb.connect() as con:
        rel = con.read_parquet(str(tmp_path / "d.parquet"))
        by_kernel = "select kernel, count(*) from d group by kernel order by min(config)"
        kernels = rel.query("d", by_kernel).fetchall()
        count_nulls = f"select {', '.join(f'count(*) - count({c})' for c in names)} from d"
        (nulls,) = rel.query("d", count_nulls).fetchall()
    per_kernel = {k: sum(r["kernel"] == k for r in rows) for k in dict.fromkeys(r["kernel"] for r in rows)}
    assert kernels == list(per_kernel.items())
    if log == "corridor":
        assert list(per_kernel) == ["greedy", "gaussian:w=1,radius=4", "box:radius=4"]
    empty = {c: sum(r[c] == "" for r in rows) for c in names}
    assert dict(zip(names, nulls, strict=True)) == empty
    if log == "holes":
        assert empty["sector"] == 80 and empty["margin"] > 80 and empty["time_ns"] == 0


@pytest.mark.parametrize(("folder", "table", "digits"), [("sweep", "results", 6), ("simulate", "runs", 6)])
def test_duckdb_reads_a_folder_table_as_its_csv(
    request: pytest.FixtureRequest, folder: str, table: str, digits: int
) -> None:
    pytest.importorskip("duckdb")
    out: Path = request.getfixturevalue(f"{folder}_folder")
    columns, rows = read_csv(out / f"{table}.csv")
    names, _, got = duckdb_rows(out / f"{table}.parquet")
    assert names == columns
    assert len(got) == len(rows) > 0
    for want, have in zip(rows, got, strict=True):
        assert {c: table_cell(v, digits) for c, v in zip(names, have, strict=True)} == want
