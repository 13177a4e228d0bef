"""The decision table: one row per frame per configuration, as CSV or JSON Lines.

:class:`DecisionWriter` is a replay sink; give it a stream from
:func:`pcavoid.outputs.files.atomic_output` so that a replay that stops leaves no half table.
"""

from __future__ import annotations

import csv
import io
import itertools
import math
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Final

import numpy as np

from pcavoid.core.engine import BatchResult, Config
from pcavoid.core.kernels import format_number
from pcavoid.core.records import Batch
from pcavoid.errors import ConfigError
from pcavoid.outputs.cells import FLOAT_FORMAT, json_value
from pcavoid.text import json_lines_safe, spreadsheet_safe

COLUMNS: Final = (
    "time_ns",
    "stamp_ns",
    "frame",
    "topic",
    "config",
    "kernel",
    "alpha",
    "beta",
    "sector_width_deg",
    "sector",
    "heading_deg",
    "q_max",
    "margin",
    "range_m",
    "status",
)
#: A row with a sector: q_max, margin and range to :data:`pcavoid.outputs.cells.FLOAT_FORMAT`.
ROW: Final = f"%s%s,%s,%{FLOAT_FORMAT},%{FLOAT_FORMAT},%{FLOAT_FORMAT},%s\n"
FORMATS: Final = {".csv": "csv", ".jsonl": "jsonl", ".ndjson": "jsonl"}


def format_for(path: Path) -> str:
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise ConfigError(f"{path}: output format is chosen by suffix; use .csv or .jsonl")
    return fmt


def _csv_quote(value: str) -> str:
    """A text cell: quoted as CSV needs, and with a formula start neutralised
    (:func:`pcavoid.text.spreadsheet_safe`: a topic named ``=HYPERLINK(...)`` stays text)."""
    buf = io.StringIO()
    # the csv module quotes a field holding a character of the line terminator: with "\r\n"
    # a topic named with a newline or a carriage return is quoted (it cannot forge a row)
    csv.writer(buf, lineterminator="\r\n").writerow([spreadsheet_safe(value)])
    return buf.getvalue()[:-2]


class DecisionWriter:
    """Writes one row per frame per configuration, frame-major within each batch."""

    def __init__(self, stream: IO[str], fmt: str, configs: Sequence[Config]) -> None:
        self.stream = stream
        self.fmt = fmt
        self.configs = list(configs)
        self.rows = 0
        self._prefix: dict[str, list[str]] = {}
        self._sector_text: dict[int, dict[int, str]] = {}
        if fmt == "csv":
            stream.write(",".join(COLUMNS) + "\n")

    def _prefixes(self, topic: str) -> list[str]:
        pre = self._prefix.get(topic)
        if pre is None:
            t = _csv_quote(topic)
            pre = [
                f"{t},{i},{_csv_quote(c.kernel.label)},{format_number(c.alpha)},{format_number(c.beta)},"
                f"{format_number(c.sector_width_deg)}"
                for i, c in enumerate(self.configs)
            ]
            self._prefix[topic] = pre
        return pre

    def write(self, result: BatchResult) -> None:
        if self.fmt == "csv":
            self._write_csv(result)
        else:
            self._write_jsonl(result)

    def _write_csv(self, result: BatchResult) -> None:
        b = result.batch
        pre = self._prefixes(b.topic)
        n_cfg = len(pre)
        if not (np.isfinite(result.margin) | (result.sector < 0)).all():
            self._write_csv_slow(result, pre)
            return
        # "sector,heading" depends only on the sector (per configuration): format it once
        sh = self._sector_text
        for c in range(n_cfg):
            known = sh.setdefault(c, {})
            uniq, first = np.unique(result.sector[c], return_index=True)
            for s_, i_ in zip(uniq.tolist(), first.tolist(), strict=True):
                if s_ not in known:
                    known[s_] = f"{s_},{math.degrees(float(result.heading[c, i_])):.3f}"
        times = zip(b.time_ns.tolist(), b.stamp_ns.tolist(), b.frame.tolist(), strict=True)
        texts = [sh[c] for c in range(n_cfg)]
        if (result.sector >= 0).all():
            # one %-format over the whole batch (frame-major): the formatting loop runs in C
            heads = [f"{t},{st},{fr}," for t, st, fr in times]
            frames = len(heads)
            sector_txt = np.empty(result.sector.shape, dtype=object)
            for c in range(n_cfg):
                table = np.array(
                    [texts[c].get(i, "") for i in range(int(result.sector[c].max()) + 1)], dtype=object
                )
                sector_txt[c] = table[result.sector[c]]
            status = np.where(result.blocked, "blocked", "ok").astype(object)
            cols = zip(
                np.repeat(np.array(heads, dtype=object), n_cfg).tolist(),
                pre * frames,
                sector_txt.T.ravel().tolist(),
                result.q_max.T.ravel().tolist(),
                result.margin.T.ravel().tolist(),
                result.r_chosen.T.ravel().tolist(),
                status.T.ravel().tolist(),
                strict=True,
            )
            self.stream.write((ROW * (frames * n_cfg)) % tuple(itertools.chain.from_iterable(cols)))
            self.rows += frames * n_cfg
            return
        sector = result.sector.T.tolist()
        q_max = result.q_max.T.tolist()
        margin = result.margin.T.tolist()
        r = result.r_chosen.T.tolist()
        status_l = np.where(result.blocked, "blocked", "ok").T.tolist()
        lines = []
        for f, (t, st, fr) in enumerate(times):
            ss, qs, ms, rs, sts = sector[f], q_max[f], margin[f], r[f], status_l[f]
            head = f"{t},{st},{fr},"
            for c in range(n_cfg):
                if ss[c] < 0:
                    lines.append(f"{head}{pre[c]},,,,,,{sts[c]}\n")
                else:
                    lines.append(ROW % (head, pre[c], texts[c][ss[c]], qs[c], ms[c], rs[c], sts[c]))
        self.stream.write("".join(lines))
        self.rows += len(lines)

    def _write_csv_slow(self, result: BatchResult, pre: list[str]) -> None:
        """Batches with a non-finite margin (a single sector: no runner-up)."""
        b = result.batch
        heading = np.degrees(result.heading).T.tolist()
        sector = result.sector.T.tolist()
        q_max = result.q_max.T.tolist()
        margin: list[list[float | str]] = [
            [m if m == m else "" for m in row] for row in result.margin.T.tolist()
        ]
        r = result.r_chosen.T.tolist()
        status = np.where(result.blocked, "blocked", "ok").T.tolist()
        lines = [_fmt_row_slow(b, f, pre, sector, heading, q_max, margin, r, status) for f in range(len(b))]
        self.stream.write("".join(lines))
        self.rows += len(b) * len(pre)

    def _write_jsonl(self, result: BatchResult) -> None:
        import json  # here: a CSV table needs no json (start-up)

        b = result.batch
        lines = []
        heading = np.degrees(result.heading)
        for f in range(len(b)):
            for c, cfg in enumerate(self.configs):
                none = result.sector[c, f] < 0
                row = {
                    "time_ns": int(b.time_ns[f]),
                    "stamp_ns": int(b.stamp_ns[f]),
                    "frame": int(b.frame[f]),
                    "topic": b.topic,
                    "config": c,
                    "kernel": cfg.kernel.label,
                    "alpha": cfg.alpha,
                    "beta": cfg.beta,
                    "sector_width_deg": cfg.sector_width_deg,
                    "sector": None if none else int(result.sector[c, f]),
                    "heading_deg": None if none else round(float(heading[c, f]), 3),
                    "q_max": None if none else json_value(float(result.q_max[c, f])),
                    "margin": None if none else json_value(float(result.margin[c, f])),
                    "range_m": None if none else json_value(float(result.r_chosen[c, f])),
                    "status": "blocked" if result.blocked[c, f] else "ok",
                }
                lines.append(json.dumps(row, ensure_ascii=False) + "\n")
        self.stream.write(json_lines_safe("".join(lines)))
        self.rows += len(lines)


def _fmt_row_slow(
    b: Batch,
    f: int,
    pre: list[str],
    sector: list[list[int]],
    heading: list[list[float]],
    q_max: list[list[float]],
    margin: list[list[float | str]],
    r: list[list[float]],
    status: list[list[str]],
) -> str:
    head = f"{int(b.time_ns[f])},{int(b.stamp_ns[f])},{int(b.frame[f])},"
    out = []
    for c in range(len(pre)):
        if sector[f][c] < 0:
            out.append(f"{head}{pre[c]},,,,,,{status[f][c]}\n")
        else:
            m = margin[f][c]
            ms = m if isinstance(m, str) else format(m, FLOAT_FORMAT)
            qs, rs = format(q_max[f][c], FLOAT_FORMAT), format(r[f][c], FLOAT_FORMAT)
            out.append(f"{head}{pre[c]},{sector[f][c]},{heading[f][c]:.3f},{qs},{ms},{rs},{status[f][c]}\n")
    return "".join(out)
