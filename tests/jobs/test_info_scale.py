"""``pcavoid info`` on 65,000 LaserScan topics, in a fresh process, within a generous bound.

docs/bad-inputs.md gives the measured figures (bench/bench_info_topics.py: 6.5-9.2 s CPU, 303
MiB, on 2 shared cores); the bounds here are more than twice those, for a busier or slower machine.
"""

from __future__ import annotations

import sys
from pathlib import Path

from tests.conftest import REPO
from tests.hostile import run_cli

sys.path.insert(0, str(REPO / "bench"))

from bench_info_topics import many_topics_mcap

TOPICS = 65_000


def test_info_on_65000_topics(tmp_path: Path) -> None:
    log = many_topics_mcap(tmp_path / "topics.mcap", TOPICS)
    run = run_cli(["info", str(log)], tmp_path, timeout=120)
    assert run.code == 0, run.stderr[-2000:]
    assert f"topics:  {TOPICS} ({TOPICS} LaserScan)" in run.stdout
    rows = [line for line in run.stdout.splitlines() if line.startswith("/scan")]
    assert len(rows) == 2 * TOPICS  # the scan table, and the fusion plan
    assert run.cpu_seconds < 22, run.cpu_seconds
    assert run.seconds < 90, run.seconds
    assert run.peak_mb < 900, run.peak_mb
