"""Shared fixtures: paths to the sample logs and to ../shared/real_logs (skipped when absent)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

# CI runs the property tests on a fixed sequence of examples (a submission must not fail on a
# draw); locally they explore new examples on every run.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "sample_logs"
REAL_LOGS = Path(os.environ.get("PCAVOID_REAL_LOGS", REPO.parent / "shared" / "real_logs"))

#: The real LaserScan logs of ../shared/real_logs: (path relative to it, scan topic, messages).
REAL_SCAN_LOGS = [
    ("ros1/hokuyo_scan_matcher_demo.bag", "/scan", 360),
    ("ros1/sick_lms1xx_radar.bag", "/sick_lms_1xx/scan", 89),
    ("ros1/utm30_tilt_laser.bag", "/scan", 178),
    ("ros1/tiago_laser.bag", "/scan", 274),
    ("ros2/lidar360_nov1", "/scan", 436),
]

SAMPLE_CORRIDOR_LOGS = ["corridor.mcap", "corridor_ros1.bag", "corridor_ros2", "corridor_ros2_mcap"]


def real_log(rel: str) -> Path:
    path = REAL_LOGS / rel
    if not path.exists():
        pytest.skip(f"real log {rel} is not here (../shared/real_logs is absent)")
    return path


@pytest.fixture
def samples() -> Path:
    return SAMPLES
