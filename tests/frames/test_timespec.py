from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner
from pcavoid_cli.main import main

from pcavoid.errors import ConfigError
from pcavoid.frames.timespec import format_time, parse_time
from pcavoid.io.writers import write_mcap
from pcavoid.sim.scenes import corridor_run

T0 = 1_700_000_000_000_000_000


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("1700000000000000123", T0 + 123),
        ("1700000000.25", T0 + 250_000_000),
        ("2023-11-14T22:13:20Z", T0),
        ("2023-11-14T22:13:20.300000001Z", T0 + 300_000_001),
        ("2023-11-14T23:13:20.5+01:00", T0 + 500_000_000),
        ("2023-11-14T22:13:20", T0),
        ("+1.5", T0 + 1_500_000_000),
        ("+2s", T0 + 2_000_000_000),
    ],
)
def test_time_forms(text: str, expected: int) -> None:
    assert parse_time(text, T0) == expected


def test_format_time_reads_back() -> None:
    t = T0 + 123_456_789
    assert format_time(t) == "2023-11-14T22:13:20.123456789Z"
    assert parse_time(format_time(t), None) == t


def test_relative_time_needs_a_start_and_nonsense_is_refused() -> None:
    with pytest.raises(ConfigError, match="relative to the log's start"):
        parse_time("+1", None)
    with pytest.raises(ConfigError, match="cannot read time 'soon'"):
        parse_time("soon", T0)


def test_relative_times_work_without_mcap_statistics(tmp_path: Path) -> None:
    p = tmp_path / "nostats.mcap"
    write_mcap(p, list(corridor_run(40)), use_statistics=False)
    result = CliRunner().invoke(main, ["replay", str(p), "--start", "+0.5", "--no-return", "nan"])
    assert result.exit_code == 0, result.stderr
    assert " 35 " in result.stdout  # frames 5..39
