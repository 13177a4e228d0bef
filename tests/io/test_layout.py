"""Sensor mounts from a layout file: a scan turned or mounted upside down is read in the robot frame."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from pcavoid_cli.main import main

from pcavoid.core import BatchResult, Settings, config_grid, parse_kernel
from pcavoid.core.records import Mount
from pcavoid.errors import ConfigError
from pcavoid.frames.spec import RunSpec, Source
from pcavoid.io.layout import load_layout
from pcavoid.io.writers import write_mcap, write_ros1_bag
from pcavoid.jobs.replay import replay
from pcavoid.sim.scenes import profile_scan

T0 = 1_700_000_000_000_000_000


def _open_at(sector: int, n: int = 36, fov_deg: float = 180.0) -> list:  # type: ignore[type-arg]
    r = np.full(n, 1.0)
    r[sector] = 9.0
    return [profile_scan(r, time_ns=T0 + k, fov_deg=fov_deg)._replace(frame_id="laser") for k in range(3)]


def _heading(path: Path, mounts: dict[str, Mount] | None, fov: float = 180.0, width: float = 5.0) -> float:
    results: list[BatchResult] = []
    replay(
        path,
        RunSpec(
            config_grid([parse_kernel("greedy")], betas=[0.0], widths_deg=[width]), Settings(fov_deg=fov)
        ),
        Source(mounts=mounts or {}),
        sinks=[results.append],
    )
    return round(math.degrees(float(results[0].heading[0, 0])), 3)


@pytest.mark.parametrize("writer", [write_mcap, write_ros1_bag])
def test_a_scan_mounted_upside_down_reverses_its_angles(tmp_path: Path, writer: object) -> None:
    p = tmp_path / ("s.mcap" if writer is write_mcap else "s.bag")
    writer(p, _open_at(30))  # type: ignore[operator]
    assert _heading(p, None) == 62.5  # open to the left
    assert _heading(p, {"laser": Mount(flipped=True)}) == -62.5  # rolled by pi: to the right


def test_a_scan_turned_backwards_is_read_in_the_robot_frame(tmp_path: Path) -> None:
    p = tmp_path / "s.mcap"
    write_mcap(p, _open_at(9, fov_deg=360.0))  # 10 deg sectors of the sensor: open at -85 deg
    assert _heading(p, None, fov=360.0, width=10.0) == -85.0
    assert _heading(p, {"laser": Mount(yaw=math.pi)}, fov=360.0, width=10.0) == 95.0  # turned by 180


def test_layout_file_through_the_cli(tmp_path: Path) -> None:
    p = tmp_path / "s.mcap"
    write_mcap(p, _open_at(30))
    layout = tmp_path / "layout.yaml"
    layout.write_text("base_frame: base_link\nsensors:\n  laser: {yaw_deg: 0, roll_deg: 180, x: 0.1}\n")
    out = tmp_path / "d.csv"
    result = CliRunner().invoke(
        main, ["replay", str(p), "--beta", "0", "--kernel", "greedy", "--layout", str(layout), "-o", str(out)]
    )
    assert result.exit_code == 0, result.stderr
    assert out.read_text().splitlines()[1].split(",")[10] == "-62.500"
    other = tmp_path / "other.yaml"
    other.write_text("sensors:\n  front: {yaw_deg: 90}\n")
    result = CliRunner().invoke(main, ["replay", str(p), "--layout", str(other)])
    assert "in frame 'laser', with no mount in TF or the layout" in result.stderr


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("sensors:\n  laser: {yaw_deg: x}\n", "sensors.laser.yaw_deg: expected a number"),
        ("sensors:\n  laser: {pitch: 3}\n", "sensors.laser: unknown key 'pitch'"),
        ("sensors:\n  laser: {roll_deg: 90}\n", "can only be rolled by 0 or 180"),
        ("sensor:\n  laser: {}\n", "unknown key 'sensor'"),
        ("base_frame: base_link\n", "sensors: expected a mapping"),
    ],
)
def test_bad_layout_files_name_the_key(tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "layout.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=message) as info:
        load_layout(p)
    assert str(p) in str(info.value)
