"""The one cell rule (pcavoid.outputs.cells): CSV cells, JSON values, and a table in three files."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pyarrow.parquet as pq

from pcavoid.outputs.cells import FLOAT_FORMAT, cell, json_value, write_table
from pcavoid.outputs.decision_table import ROW


def test_a_cell_is_a_number_a_text_or_empty() -> None:
    assert cell(0.1234567891) == "0.123457"  # six significant digits
    assert cell(12.25) == "12.25" and cell(3) == 3 and cell(float("inf")) == "inf"
    assert cell(math.nan) == "" and cell(None) == ""
    assert cell(True) == "true" and cell(False) == "false"  # as in JSON, not Python's True
    assert cell("=1+2") == "'=1+2" and cell("plain") == "plain"


def test_json_has_no_nan_or_infinity() -> None:
    assert json_value(math.nan) is None and json_value(-math.inf) is None
    assert json_value(0.5) == 0.5 and json_value("x") == "x" and json_value(None) is None


def test_the_decision_table_uses_the_same_float_format() -> None:
    assert f"%{FLOAT_FORMAT}" in ROW and ROW.count("%" + FLOAT_FORMAT) == 3


def test_a_table_in_three_files(tmp_path: Path) -> None:
    types = (("name", "string"), ("x", "float64"), ("ok", "bool"))
    rows = [{"name": "+a\u2028b", "x": 1 / 3, "ok": True}, {"name": "b", "x": math.nan, "ok": False}]
    paths = write_table(tmp_path, "t", types, rows)
    assert [p.name for p in paths] == ["t.csv", "t.jsonl", "t.parquet"]
    with paths[0].open(newline="", encoding="utf-8") as f:
        assert list(csv.reader(f)) == [
            ["name", "x", "ok"],
            ["'+a\u2028b", "0.333333", "true"],
            ["b", "", "false"],
        ]
    lines = paths[1].read_text(encoding="utf-8").splitlines()
    assert len(lines) == 2 and "\u2028" not in lines[0]
    assert [json.loads(x) for x in lines] == [
        {"name": "+a\u2028b", "x": 1 / 3, "ok": True},
        {"name": "b", "x": None, "ok": False},
    ]
    assert pq.read_table(paths[2]).to_pylist() == [
        {"name": "+a\u2028b", "x": 1 / 3, "ok": True},
        {"name": "b", "x": None, "ok": False},
    ]
