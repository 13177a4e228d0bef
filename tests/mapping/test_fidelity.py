"""Trajectory error after SE(2) alignment, and the map-fidelity figures on known cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pcavoid.mapping import align_se2, beams_from_points, build_grid, map_fidelity, trajectory_error


def _circle(radius: float, n: int = 200) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([radius * np.cos(a), radius * np.sin(a), a + np.pi / 2])


def _moved(p: np.ndarray, angle: float, shift: tuple[float, float]) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.column_stack(
        [c * p[:, 0] - s * p[:, 1] + shift[0], s * p[:, 0] + c * p[:, 1] + shift[1], p[:, 2] + angle]
    )


def test_a_rigidly_moved_trajectory_has_no_error_after_alignment() -> None:
    ref = _circle(3.0)
    est = _moved(ref, 0.7, (4.0, -2.0))
    err = trajectory_error(est, ref)
    assert err.ape_rmse == pytest.approx(0.0, abs=1e-9)
    assert err.rpe_trans == pytest.approx(0.0, abs=1e-9) and err.rpe_rot_deg == pytest.approx(0.0, abs=1e-9)
    assert trajectory_error(est, ref, align=False).ape_rmse > 3.0
    aligned, angle, _ = align_se2(est, ref)
    assert angle == pytest.approx(-0.7)
    assert np.allclose(aligned[:, :2], ref[:, :2])


def test_a_known_offset_survives_alignment_as_the_ape() -> None:
    ref = _circle(3.0)
    est = _moved(_circle(3.1), -1.2, (0.5, 0.5))  # 0.1 m outward everywhere: alignment cannot undo it
    err = trajectory_error(est, ref)
    assert err.ape_rmse == pytest.approx(0.1, rel=1e-6)
    assert err.length == pytest.approx(199 * 6.0 * math.sin(math.pi / 200))  # 199 chords of the circle
    assert err.ape_share == pytest.approx(0.1 / err.length, rel=1e-3)
    # the steps are 3.1/3 as long: evo's RPE is the step-length difference, 0.1 * step angle
    assert err.rpe_trans == pytest.approx(0.1 * 2 * math.sin(math.pi / 200), rel=1e-3)
    assert err.rpe_rot_deg == pytest.approx(0.0, abs=1e-9)


def test_map_fidelity_counts_cells_on_the_maps_lattice() -> None:
    # sensor at the origin looking along +x; returns on a wall at x = 1.025 (one cell column)
    pts = np.column_stack([np.full(41, 1.025), np.linspace(-0.5, 0.5, 41)])
    grid = build_grid(beams_from_points([pts, pts]), np.zeros((2, 3)), 0.05)
    world = np.vstack([pts, pts])
    exact = map_fidelity(grid, world)
    assert exact.precision == 1.0 and exact.recall == 1.0 and exact.chamfer == pytest.approx(0.0)
    shifted = map_fidelity(grid, world + np.array([0.15, 0.0]))  # three cells behind the wall
    assert shifted.precision == 0.0 and shifted.recall == 0.0
    assert shifted.chamfer == pytest.approx(0.15)
    near = map_fidelity(grid, world + np.array([0.05, 0.0]))  # one cell: still within one cell
    assert near.precision == 1.0 and near.recall == 1.0 and near.chamfer == pytest.approx(0.05)
