"""The helpers of bench/bench_map.py (bench/map_stats.py): intervals, trajectories, the split of
run logs, the returns in the map frame, held-out agreement, and a written map read back."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))

from map_stats import (
    grid_from_image,
    half,
    held_out_agreement,
    into_frame,
    max_step,
    mean_interval,
    path_length,
    world_hits,
    write_tum,
)

from pcavoid.mapping import align_se2, beams_from_points, build_grid, map_fidelity, occupancy_image


def test_mean_interval_brackets_the_mean_and_skips_nan() -> None:
    mean, lo, hi = mean_interval([1.0, 2.0, 3.0, 4.0, math.nan], draws=500, seed=1)
    assert mean == 2.5
    assert 1.0 <= lo < mean < hi <= 4.0
    assert mean_interval([0.7]) == (0.7, 0.7, 0.7)
    assert all(math.isnan(v) for v in mean_interval([math.nan]))


def test_path_length_and_max_step() -> None:
    poses = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 1.0], [3.0, 5.0, 2.0]])
    assert path_length(poses) == pytest.approx(6.0)
    assert max_step(poses) == pytest.approx(5.0)
    assert path_length(poses[:1]) == 0.0 == max_step(poses[:1])


def test_halves_follow_the_world_index() -> None:
    assert half("run_world_12_c0_s0.mcap") == "design"
    assert half("run_world_7_c0_s3.mcap") == "check"
    with pytest.raises(ValueError, match="not a simulate run log"):
        half("map.mcap")


def test_world_hits_turn_and_move_the_returns() -> None:
    beams = beams_from_points([np.array([[1.0, 0.0], [np.nan, np.nan]])])
    hits = world_hits(beams, np.array([[2.0, 3.0, math.pi / 2]]))
    assert hits == pytest.approx(np.array([[2.0, 4.0]]))


def test_into_frame_undoes_an_alignment() -> None:
    rng = np.random.default_rng(3)
    est = np.column_stack([rng.uniform(-5, 5, (20, 2)), rng.uniform(-3, 3, 20)])
    c, s = math.cos(0.4), math.sin(0.4)
    x, y = est[:, 0] * c - est[:, 1] * s + 1.0, est[:, 0] * s + est[:, 1] * c - 2.0
    ref = np.column_stack([x, y, est[:, 2]])
    _, angle, shift = align_se2(est, ref)
    assert into_frame(ref[:, :2], angle, shift) == pytest.approx(est[:, :2], abs=1e-9)


def _room_scans(n: int) -> list[np.ndarray]:
    """Returns of a square room (walls at +-2 m) seen from the origin, one scan per pose."""
    a = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    r = 2.0 / np.maximum(np.abs(np.cos(a)), np.abs(np.sin(a)))
    return [np.column_stack([r * np.cos(a), r * np.sin(a)])] * n


def test_held_out_agreement_drops_when_poses_are_wrong() -> None:
    beams = beams_from_points(_room_scans(10))
    still = np.zeros((10, 3))
    assert held_out_agreement(beams, still, 0.05) == pytest.approx(1.0)
    wrong = still.copy()
    wrong[1::2, 0] = 0.3  # the odd scans placed 30 cm off: their walls miss the even scans'
    assert held_out_agreement(beams, wrong, 0.05) < 0.7
    assert math.isnan(held_out_agreement(beams_from_points(_room_scans(1)), still[:1], 0.05))


def test_a_written_image_scores_as_its_grid(tmp_path: Path) -> None:
    beams = beams_from_points(_room_scans(3))
    poses = np.zeros((3, 3))
    grid = build_grid(beams, poses, 0.05)
    back = grid_from_image(occupancy_image(grid), grid.resolution, grid.origin)
    hits = world_hits(beams, poses)
    assert map_fidelity(back, hits) == map_fidelity(grid, hits)
    write_tum(tmp_path / "t.tum", np.array([1_500_000_000]), np.array([[1.0, 2.0, math.pi]]))
    t, x, y, z, qx, qy, qz, qw = (float(v) for v in (tmp_path / "t.tum").read_text().split())
    assert (t, x, y, z, qx, qy) == (1.5, 1.0, 2.0, 0.0, 0.0, 0.0)
    assert (qz, qw) == pytest.approx((1.0, 0.0))
