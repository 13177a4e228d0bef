"""Rings of range sensors: cones over sectors, frames from sensor cycles, mounts required."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from pcavoid_cli.main import main

from pcavoid.core import Settings, config_grid, parse_kernel
from pcavoid.core.cones import clean_readings, cone_sector_ranges
from pcavoid.core.sectors import BinningPolicy, SectorGrid
from pcavoid.frames.spec import RunSpec, Source
from pcavoid.jobs.replay import replay
from tests.conftest import real_log

T0 = 1_700_000_000_000_000_000


def test_a_cone_sets_every_sector_it_overlaps() -> None:
    grid = SectorGrid.from_degrees(180, 45)  # centres -67.5, -22.5, 22.5, 67.5
    values = np.array([[2.0, 5.0]])
    r, known = cone_sector_ranges(
        np.radians([0.0, 60.0]), np.radians([10.0, 5.0]), values, grid, BinningPolicy(), horizon=8.0
    )
    # the 20 deg cone at 0 overlaps the two middle sectors; the 10 deg cone at 60 only the last
    assert r.tolist() == [[0.0, 2.0, 2.0, 5.0]]
    assert known.tolist() == [[False, True, True, True]]


def test_range_readings_follow_rep117_and_max_range_means_no_echo() -> None:
    values = np.array([[1.0, 1.0, np.inf, -np.inf, 0.01, np.nan]])
    lo, hi = np.full(6, 0.02), np.full(6, 1.0)
    v, _, out = clean_readings(values, lo, hi, BinningPolicy())
    assert v[0, :4].tolist() == [1.0, 1.0, 1.0, 0.0]
    assert np.isnan(v[0, 4]) and np.isnan(v[0, 5])
    assert out == 1


def _ring_bag(path: Path, cycles: int, skip: tuple[int, int] | None = None) -> None:
    """Four sensors on one topic, told apart by frame_id; sensor 1 (facing left) sees far."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    t = store.types
    with Writer(path) as w:
        conn = w.add_connection("/sonar", "sensor_msgs/msg/Range", typestore=store)
        k = 0
        for c in range(cycles):
            for s in range(4):
                if skip == (c, s):
                    continue
                stamp = t["builtin_interfaces/msg/Time"](sec=1, nanosec=k)
                header = t["std_msgs/msg/Header"](seq=k, stamp=stamp, frame_id=f"sonar_{s}")
                msg = t["sensor_msgs/msg/Range"](
                    header=header,
                    radiation_type=0,
                    field_of_view=0.5,
                    min_range=0.02,
                    max_range=3.0,
                    range=2.5 if s == 1 else 0.4,
                )
                w.write(conn, T0 + k * 10_000_000, store.serialize_ros1(msg, "sensor_msgs/msg/Range"))
                k += 1


def _layout(tmp: Path) -> Path:
    p = tmp / "ring.yaml"
    p.write_text(
        "base_frame: base_link\nsensors:\n  sonar_0: {yaw_deg: 0}\n  sonar_1: {yaw_deg: 90}\n"
        "  sonar_2: {yaw_deg: 180}\n  sonar_3: {yaw_deg: -90}\n"
    )
    return p


def test_a_frame_closes_when_a_sensor_reports_again(tmp_path: Path) -> None:
    from pcavoid.io.layout import load_layout

    bag = tmp_path / "ring.bag"
    _ring_bag(bag, cycles=10, skip=(4, 2))
    results: list = []  # type: ignore[type-arg]
    from pcavoid.core import Edge

    outcome = replay(
        bag,
        RunSpec(
            config_grid([parse_kernel("greedy")], widths_deg=[10.0]), Settings(fov_deg=360, edge=Edge.WRAP)
        ),
        Source(mounts=load_layout(_layout(tmp_path))),
        sinks=[results.append],
    )
    assert outcome.frames == 10
    values = np.concatenate([r.batch.values for r in results])
    assert np.isnan(values).sum() == 1  # the reading that cycle 4 missed
    headings = np.degrees(np.concatenate([r.heading[0] for r in results]))
    assert np.all(np.abs(headings - 90) <= 15)  # towards the far sonar, on the left


def test_a_ring_without_mounts_is_refused_naming_the_frame(tmp_path: Path) -> None:
    bag = tmp_path / "ring.bag"
    _ring_bag(bag, cycles=3)
    result = CliRunner().invoke(main, ["replay", str(bag), "-o", str(tmp_path / "d.csv")])
    assert result.exit_code == 1
    assert "frames 'sonar_0', 'sonar_1', 'sonar_2', 'sonar_3'" in result.stderr
    assert "--layout" in result.stderr
    assert not (tmp_path / "d.csv").exists()
    result = CliRunner().invoke(
        main, ["replay", str(bag), "--layout", str(_layout(tmp_path)), "--fov", "360"]
    )
    assert result.exit_code == 0, result.stderr
    assert " 3 " in result.stdout


@pytest.mark.real_logs
def test_tiago_sonar_replays_with_a_layout(tmp_path: Path) -> None:
    bag = real_log("ros1/tiago_sonar.bag")
    layout = tmp_path / "tiago.yaml"
    layout.write_text(
        "base_frame: base_link\nsensors:\n  base_sonar_01_link: {yaw_deg: 160}\n"
        "  base_sonar_02_link: {yaw_deg: 180}\n  base_sonar_03_link: {yaw_deg: -160}\n"
    )
    out = tmp_path / "d.csv"
    result = CliRunner().invoke(
        main, ["replay", str(bag), "--layout", str(layout), "--fov", "360", "--edge", "wrap", "-o", str(out)]
    )
    assert result.exit_code in (0, 3), result.stderr
    frames = {line.split(",")[2] for line in out.read_text().splitlines()[1:]}
    assert 190 <= len(frames) <= 210  # 609 readings of three sensors
    assert math.isclose(len(frames), 609 / 3, rel_tol=0.05)


def test_info_lists_the_ring_and_says_why_it_cannot_be_used_without_mounts(tmp_path: Path) -> None:
    bag = tmp_path / "ring.bag"
    _ring_bag(bag, cycles=5)
    result = CliRunner().invoke(main, ["info", str(bag)])
    assert result.exit_code == 0
    assert "Range ring" in result.stdout and "cannot be used: no mounting pose" in result.stdout
    result = CliRunner().invoke(main, ["info", str(bag), "--layout", str(_layout(tmp_path))])
    line = next(x for x in result.stdout.splitlines() if x.startswith("/sonar"))
    assert line.split()[3:6] == ["5", "25.0", "layout"]
    assert "sensors: sonar_0, sonar_1, sonar_2, sonar_3" in line


def test_the_sample_ring_reads_its_mounts_from_tf_static() -> None:
    from tests.conftest import SAMPLES

    bag = SAMPLES / "sonar_ring.bag"
    args = ["replay", str(bag), "--fov", "360", "--edge", "wrap", "--sector-width", "10"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code in (0, 3), result.stderr
    assert "topic /sonar/* (16 topics)" in result.stdout
    assert " 100 " in result.stdout  # 100 cycles of 16 sonars
    info = CliRunner().invoke(main, ["info", str(bag)])
    assert "Range ring  100" in info.stdout and "  TF  " in info.stdout


def test_report_and_sweep_of_the_sample_ring(tmp_path: Path) -> None:
    from tests.conftest import SAMPLES

    bag = SAMPLES / "sonar_ring.bag"
    view = ["--fov", "360", "--edge", "wrap", "--sector-width", "10"]
    result = CliRunner().invoke(main, ["report", str(bag), *view, "-o", str(tmp_path / "r")])
    assert result.exit_code in (0, 3), result.stderr
    page = (tmp_path / "r" / "index.html").read_text()
    assert "16 range sensors" in page and list((tmp_path / "r").glob("frame_*_top.png"))
    result = CliRunner().invoke(main, ["sweep", str(bag), *view, "-o", str(tmp_path / "s")])
    assert result.exit_code in (0, 3), result.stderr
    rows = (tmp_path / "s" / "results.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 2  # greedy and gaussian: one log and the pooled rows


def test_a_reported_nan_range_is_counted_or_free_and_a_missing_one_is_silent() -> None:
    from pcavoid.core.cones import clean_readings
    from pcavoid.core.sectors import BinningPolicy, NoReturn

    values = np.array([[np.nan, np.nan, 1.0]])
    reported = np.array([[True, False, True]])
    lo, hi = np.full(3, 0.02), np.full(3, 3.0)
    v, nan, _ = clean_readings(values, lo, hi, BinningPolicy(), reported)
    assert nan == 1 and np.isnan(v[0, :2]).all()
    v, nan, _ = clean_readings(values, lo, hi, BinningPolicy(no_return=frozenset({NoReturn.NAN})), reported)
    assert nan == 0 and v[0].tolist()[0] == 3.0 and np.isnan(v[0, 1])
