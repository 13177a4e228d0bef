"""The sweep folder's index.html: the ranking with its metric and closed-loop validation, every
metric column, the plots, the settings and the logs; names from the logs escaped, links relative."""

from __future__ import annotations

import csv
import html
import json
import re
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote

import pytest
from click.testing import CliRunner
from pcavoid_cli.main import main

from pcavoid.core import metrics
from pcavoid.io.writers import write_mcap
from pcavoid.jobs.sweep import ID_COLUMNS
from pcavoid.reports import sweep_page
from pcavoid.sim.scenes import corridor_run
from tests.conftest import SAMPLES

HOSTILE_TOPIC = "/scan<script>alert(1)</script>"
HOSTILE_LOG = "<img src=x onerror=alert(1)>&.mcap"


class _Refs(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.refs: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        for key, value in attrs:
            if key in ("href", "src") and value and not value.startswith("data:"):
                self.refs.append(value)


def _sweep(tmp_path: Path, *args: str) -> tuple[Path, str, str]:
    """``pcavoid sweep`` of a log with a hostile topic and name, and a log that fails: the
    folder, its page and stderr."""
    log = tmp_path / HOSTILE_LOG
    write_mcap(log, [s._replace(topic=HOSTILE_TOPIC) for s in corridor_run(30)])
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(b"not a log at all")
    out = tmp_path / "sw"
    kernels = ["--kernel", "greedy", "--kernel", "gaussian", "--alpha", "1,2"]
    result = CliRunner().invoke(main, ["sweep", str(log), str(broken), *kernels, *args, "-o", str(out)])
    assert result.exit_code == 3, result.output  # the broken log is skipped
    return out, (out / "index.html").read_text(encoding="utf-8"), result.stderr


def test_the_page_ranks_names_the_metric_and_escapes_the_logs_names(tmp_path: Path) -> None:
    out, page, err = _sweep(tmp_path, "--rank-by", "spike_rate")
    assert err.splitlines()[-1] == f"wrote 8 files to {out}; open {out / 'index.html'}"
    assert "<script" not in page.lower() and "<img src=x" not in page
    assert "/scan&lt;script&gt;alert(1)&lt;/script&gt;" in page
    assert "&lt;img src=x onerror=alert(1)&gt;&amp;.mcap" in page
    assert page.count("<title>pcavoid sweep: 4 configurations over 2 log(s)</title>") == 1
    assert "Ranked by <code>spike_rate</code> (lower is better)" in page
    assert metrics.RANK_VALIDATION.get("spike_rate") is None
    assert "ranking by spike_rate is not validated against the closed loop." in page
    # the ranking: rank, configuration, the ranking metric first, then every other metric
    header = re.search(r'<table class="ranked"><thead><tr>(.*?)</tr>', page)
    assert header is not None
    others = [m for m in metrics.METRICS if m != "spike_rate"]
    expected = ["rank", "#", "kernel", "alpha", "beta", "width", "spike_rate", *others]
    assert re.findall(r"<th>(.*?)</th>", header.group(1)) == expected
    ranked = list(csv.DictReader((out / "results.csv").open(encoding="utf-8")))
    pooled = sorted((r for r in ranked if r["log"] == "(pooled)"), key=lambda r: int(r["rank"]))
    body = page[header.end() : page.index("</table>", header.end())]
    assert re.findall(r"<tr><td>(\d+)</td><td>(\d+)</td>", body) == [(r["rank"], r["config"]) for r in pooled]
    # every metric column of results.csv, side by side per configuration: each log and pooled
    columns = next(csv.reader((out / "results.csv").open(encoding="utf-8")))
    per_config = re.findall(r'<table class="bylog"><thead><tr>(.*?)</tr>', page)
    assert len(per_config) == 4 + 1  # one per configuration, then the logs
    for head in per_config[:4]:
        shown = re.findall(r"<th>(.*?)</th>", head)
        assert shown[:2] == ["log", "topic"]
        assert shown[2:] == [c for c in columns if c not in ID_COLUMNS]  # frames, every metric
    assert list(metrics.METRICS) == [c for c in columns if c in metrics.METRICS]
    assert page.count("<td>(pooled)</td>") == 4
    # the plots, the settings, the logs (the failed one with its error), the data files
    for name in ("heatmap_0.png", "heatmap_1.png", "tradeoff.png"):
        assert f'<img src="{name}"' in page
    for item in (
        "<dt>kernels</dt><dd>greedy, gaussian:w=1,radius=4</dd>",
        "<dt>alpha</dt><dd>1, 2</dd>",
        "<dt>field of view</dt><dd>180 deg, edge mode truncate</dd>",
        "<dt>logs</dt><dd>2: 1 swept, 1 failed</dd>",
    ):
        assert item in page
    assert re.search(r"<td>[^<]*broken\.mcap</td><td>-</td><td>failed: [^<]*not a log pcavoid can read", page)
    refs = _refs(page)
    assert {"results.csv", "results.jsonl", "results.parquet", "sweep-logs.json", "tradeoff.png"} <= set(refs)
    for ref in refs:
        assert "://" not in ref and not ref.startswith("/")
        assert (out / ref).is_file(), ref
    assert "index.html" in json.loads((out / "pcavoid-sweep.json").read_text())["files"]


def test_the_validation_text_is_shown_escaped(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    said = "Ranking by path_contact_rate agreed with closed-loop success on 3 of 4 <b>studies</b> & more."
    monkeypatch.setitem(metrics.RANK_VALIDATION, "path_contact_rate", said)
    _, page, _ = _sweep(tmp_path)
    assert "Ranked by <code>path_contact_rate</code> (lower is better)" in page
    assert "on 3 of 4 &lt;b&gt;studies&lt;/b&gt; &amp; more." in page
    assert "not validated against the closed loop" not in page


def test_many_logs_leave_the_per_log_figures_to_results_csv(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(sweep_page, "MAX_LOGS_PER_CONFIG", 0)
    monkeypatch.setattr(sweep_page, "MAX_RANKED", 3)
    out, page, _ = _sweep(tmp_path)
    assert page.count('<table class="bylog">') == 1  # the logs only
    assert 'Each configuration\'s figures on each of the 1 logs are in <a href="results.csv">' in page
    assert "The first 3 of 4 are shown; results.csv has all." in page
    assert all((out / unquote(ref)).is_file() for ref in _refs(page))


def test_a_sweep_of_the_sample_logs_shows_them_all(tmp_path: Path) -> None:
    out = tmp_path / "sw"
    logs = [str(SAMPLES / "corridor.mcap"), str(SAMPLES / "paper_profile.mcap")]
    result = CliRunner().invoke(
        main, ["sweep", *logs, "--kernel", "box", "--sector-width", "5,10", "-o", str(out)]
    )
    assert result.exit_code == 0, result.output
    page = (out / "index.html").read_text(encoding="utf-8")
    assert "<dt>sector widths</dt><dd>5, 10</dd>" in page
    assert "<dt>logs</dt><dd>2: 2 swept, 0 failed</dd>" in page
    for log in logs:
        assert page.count(f"<td>{log}</td>") == 2 + 1  # both configurations and the logs table
    # the default ranking says how far it was validated (docs/metrics.md)
    assert html.escape(metrics.RANK_VALIDATION["path_contact_rate"]) in page
    assert "not validated against the closed loop" not in page


def _refs(page: str) -> list[str]:
    parser = _Refs()
    parser.feed(page)
    return parser.refs
