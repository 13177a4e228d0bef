"""Lidar odometry by kiss-icp on simulated scans of a known room along a known path; a log
that cannot be registered gets a clear error; importing the stage stays light and pure."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pcavoid.errors import LogError
from pcavoid.mapping import register_scans, trajectory_error
from tests.conftest import run_python
from tests.mapping.rooms import loop_path, scan


def _points(ranges: np.ndarray, angles: np.ndarray) -> list[np.ndarray]:
    out = []
    for r in ranges:
        keep = np.isfinite(r)
        out.append(np.column_stack([r[keep] * np.cos(angles[keep]), r[keep] * np.sin(angles[keep])]))
    return out


def test_registration_recovers_a_known_path_within_one_percent() -> None:
    truth = loop_path(300)  # 300 scans round a 17 m loop: 5.7 cm and 1.2 deg a scan
    ranges, angles = scan(truth, n_beams=360)
    rng = np.random.default_rng(3)
    ranges = ranges + rng.normal(0.0, 0.01, ranges.shape)
    reg = register_scans(_points(ranges, angles), max_range=12.0)
    assert reg.ok.all()
    assert reg.quality.registered_share == 1.0
    err = trajectory_error(reg.poses, truth)
    assert err.ape_share < 0.01, err
    assert err.rpe_trans < 0.02
    assert "300 of 300 scans registered" in reg.quality.summary()


def test_sparse_scans_are_predicted_and_kept_out() -> None:
    truth = loop_path(100)
    ranges, angles = scan(truth, n_beams=360)
    points = _points(ranges, angles)
    points[40] = points[40][:3]
    reg = register_scans(points, max_range=12.0)
    assert not reg.ok[40] and reg.ok.sum() == 99
    assert trajectory_error(reg.poses, truth).ape_share < 0.02


def test_a_log_of_too_few_points_gets_a_clear_error() -> None:
    scans = [np.array([[1.0, 0.0], [1.0, 0.1]])] * 20
    with pytest.raises(LogError, match=r"only 0 of 20 have at least 10 points"):
        register_scans(scans, max_range=10.0)


def test_importing_the_stage_loads_no_io_library_and_not_kiss_icp() -> None:
    code = (
        "import json, sys, pcavoid.mapping; "
        "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in "
        "('kiss_icp', 'mcap', 'rosbags', 'yaml', 'matplotlib', 'click', 'pydantic'))))"
    )
    assert json.loads(run_python(code).stdout.strip().splitlines()[-1]) == []
