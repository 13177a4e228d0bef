"""The cells of pcavoid's tables, and the one writer of a table as CSV, JSON Lines and Parquet.

Every CSV and JSON file pcavoid writes follows the same two rules, kept here once:

- :func:`cell`: a CSV cell. A number is written as a number, a float to :data:`FLOAT_FORMAT`
  (six significant digits: what a float32 reading holds, and the decision table's precision;
  the JSON Lines and Parquet files beside a CSV keep every digit); NaN and ``None`` are empty;
  a bool is ``true``/``false`` as in JSON; text gets a formula start neutralised
  (:func:`pcavoid.text.spreadsheet_safe`).
- :func:`json_value`: a value for JSON. A float that is not finite becomes ``null`` (JSON has
  no NaN or infinity: ``json.dumps`` would write ``NaN``, which no strict reader takes).

The decision table (:mod:`pcavoid.outputs.decision_table`) formats its rows in bulk for speed,
with the same :data:`FLOAT_FORMAT` and :func:`json_value`.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Final

from pcavoid.text import json_lines_safe, spreadsheet_safe

#: The format of a float in a CSV cell (the decision table's ``%.6g`` too; docs/decisions.md).
FLOAT_FORMAT: Final = ".6g"

#: A table's rows: one mapping per row, keyed by column name.
Rows = Sequence[Mapping[str, object]]


def cell(value: object) -> object:
    """``value`` as a CSV cell (the rules in the module's docstring)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "" if math.isnan(value) else format(value, FLOAT_FORMAT)
    if isinstance(value, str):
        return spreadsheet_safe(value)
    return "" if value is None else value


def json_value(value: object) -> object:
    """``value`` as JSON holds it: a float that is not finite is ``None`` (``null``)."""
    return None if isinstance(value, float) and not math.isfinite(value) else value


def write_csv(path: Path, columns: Sequence[str], rows: Rows) -> Path:
    """``path``: a header of ``columns``, then a line per row of its :func:`cell` values."""
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(columns)
        for row in rows:
            writer.writerow([cell(row[c]) for c in columns])
    return path


def write_jsonl(path: Path, columns: Sequence[str], rows: Rows) -> Path:
    """``path``: a JSON object per row and line, of ``columns`` (:func:`json_value`; text kept
    as it is, with U+2028 and its kin escaped: :func:`pcavoid.text.json_lines_safe`)."""
    import json  # here: a decision table written as CSV needs no json (start-up)

    with path.open("w", encoding="utf-8") as f:
        for row in rows:
            clean = {c: json_value(row[c]) for c in columns}
            f.write(json_lines_safe(json.dumps(clean, ensure_ascii=False)) + "\n")
    return path


def write_table(folder: Path, name: str, types: Sequence[tuple[str, str]], rows: Rows) -> list[Path]:
    """``name.csv``, ``name.jsonl`` and ``name.parquet`` in ``folder``, of the columns ``types``
    names (``(column, kind)``, kinds of :func:`pcavoid.outputs.parquet.schema`). NaN and ``None``
    are an empty CSV cell and null in JSON and Parquet."""
    from pcavoid.outputs.parquet import write_rows

    columns = [c for c, _ in types]
    return [
        write_csv(folder / f"{name}.csv", columns, rows),
        write_jsonl(folder / f"{name}.jsonl", columns, rows),
        write_rows(folder / f"{name}.parquet", types, rows),
    ]
