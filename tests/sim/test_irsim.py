"""pcavoid's simulator geometry cross-checked against IR-SIM (``ir-sim``, pinned in the test extra).

IR-SIM runs in a child process (this file run as a script): importing it switches matplotlib's
backend, which must not leak into the other tests. The parent never imports ``irsim``.

IR-SIM draws a circle as a shapely buffer, a regular N-gon whose vertices lie on the circle, so
each of its discs lies between the exact disc of radius r and the inscribed disc of radius
``r cos(pi / N)``. Rays and contacts computed by pcavoid with the exact and with the inscribed
radii therefore bound IR-SIM's answer from both sides, beam by beam and step by step: that is
the tolerance asserted here, nothing looser. A beam meeting a circle at incidence angle ``a``
(``cos a = c``) meets the polygon at most ``r (1 - cos^2(pi / N)) / c`` further on, about 0.18 mm
at normal incidence for BARN's 0.075 m cylinders and N = 64; near grazing, a beam that clips the
circle may miss the polygon altogether, which the two-sided bound allows and a scalar one does not.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pcavoid.core.robot import Footprint
from pcavoid.sim.geometry import FloatArray, cast_rays, first_contact, touches
from pcavoid.sim.obstacles import Obstacles
from pcavoid.sim.sensors import Laser

RADIUS = 0.075  # BARN's cylinders
#: 30 cylinders of BARN world_1 (the 30 nearest (-2.25, 6.0)), so the test needs no shared/ data.
CYLINDERS = [
    (-3.525, 5.625), (-3.525, 5.775), (-3.375, 5.625), (-3.375, 5.775), (-3.225, 5.475),
    (-3.225, 5.625), (-3.225, 5.775), (-3.225, 5.925), (-3.225, 6.225), (-3.075, 5.625),
    (-3.075, 5.775), (-3.075, 5.925), (-3.075, 6.075), (-3.075, 6.225), (-3.075, 6.375),
    (-2.925, 5.775), (-2.925, 5.925), (-2.925, 6.075), (-2.925, 6.225), (-2.775, 6.075),
    (-2.775, 7.125), (-2.775, 7.275), (-2.775, 7.425), (-2.625, 7.125), (-2.625, 7.275),
    (-2.625, 7.425), (-2.325, 6.225), (-2.175, 6.225), (-2.175, 6.375), (-0.975, 6.825),
]  # fmt: skip
WORLDS_JSON = Path(__file__).resolve().parents[2].parent / "shared" / "barn" / "worlds.json"

#: Sensor poses (x, y, yaw) in free space: BARN's start, and poses among and beside the cylinders.
SCAN_POSES = [
    (-2.25, 3.0, math.pi / 2),
    (-2.0, 5.6, 1.9),
    (-2.5, 6.6, 0.3),
    (-1.6, 7.0, 2.8),
    (-2.6, 5.5, 2.2),
    (-0.6, 6.9, -3.0),
]
LASER = Laser()  # BARN's Hokuyo UST-10: 720 beams over 270 deg, 0.1-30 m
SCAN_FOOTPRINT = 0.2  # the robot IR-SIM carries the lidar on (it does not see itself)

#: Straight drives: start poses, driven at SPEED for STEPS steps of DT; IR-SIM checks contact
#: after each step, pcavoid's first_contact over the same poses.
DRIVE_STARTS = [
    (-2.25, 4.5, math.pi / 2),  # head-on into the cluster's south face
    (-2.0, 4.3, 1.2),
    (-1.0, 5.0, 3.0),
    (-1.5, 6.6, -2.0),  # these two meet nothing
    (-3.3, 4.4, 0.7),
    (0.02, 6.825, math.pi),  # at the lone cylinder (-0.975, 6.825): head-on ...
    (0.02, 6.925, math.pi),  # ... 0.1 m off its centre line
    (0.02, 7.025, math.pi),  # ... 0.2 m off
    (0.02, 7.055, math.pi),  # ... 0.23 m: a graze for both
    (0.02, 7.085, math.pi),  # ... 0.26 m: a graze for the circle; the rectangle passes ...
    (0.02, 7.125, math.pi),  # ... 0.3 m: both pass, into the cylinders at (-2.7, 7.125)
]
SPEED, DT, STEPS = 0.5, 0.1, 60
FOOTPRINTS = {
    "circle": ({"name": "circle", "radius": 0.2}, Footprint(radius=0.2)),
    "jackal": ({"name": "rectangle", "length": 0.42, "width": 0.33}, Footprint(length=0.42, width=0.33)),
}


def _irsim_side(spec: dict[str, Any]) -> dict[str, Any]:
    """IR-SIM's scans and first contact steps for ``spec`` (runs in the child process)."""
    import yaml

    irsim = importlib.import_module("irsim")
    work = Path(spec["dir"])
    laser = spec["laser"]
    obstacles = [
        {"shape": {"name": "circle", "radius": spec["radius"]}, "state": [x, y, 0.0]}
        for x, y in spec["cylinders"]
    ]

    def make(name: str, shape: dict[str, Any], sensors: list[dict[str, Any]]) -> Any:
        world = {
            "world": {
                "height": 20,
                "width": 20,
                "offset": [-10, -5],
                "step_time": spec["dt"],
                "collision_mode": "unobstructed",  # keep driving: the first contact is read
            },
            "robot": [
                {
                    "kinematics": {"name": "diff"},
                    "shape": shape,
                    "state": [0.0, 0.0, 0.0],
                    "vel_min": [-1.0, -1.0],
                    "vel_max": [1.0, 1.0],
                    "sensors": sensors,
                }
            ],
            "obstacle": obstacles,
        }
        path = work / f"{name}.yaml"
        path.write_text(yaml.safe_dump(world))
        return irsim.make(str(path), headless=True, log_level="ERROR")

    lidar = {
        "type": "lidar2d",
        "range_min": laser["range_min"],
        "range_max": laser["range_max"],
        "angle_range": laser["fov"],
        "number": laser["beams"],
        "noise": False,
    }
    env = make("scan", {"name": "circle", "radius": spec["scan_footprint"]}, [lidar])
    robot = env.robot_list[0]
    ring = np.asarray(env.obstacle_list[0].geometry.exterior.coords)[:-1]
    centre = np.asarray(spec["cylinders"][0])
    scans = []
    for pose in spec["scan_poses"]:
        robot.set_state(list(pose))
        env.step([0.0, 0.0])
        scan = env.get_lidar_scan()
        scans.append(
            {
                "ranges": np.asarray(scan["ranges"], dtype=float).tolist(),
                "valid": np.asarray(scan["valid"], dtype=bool).tolist(),
                "angle_min": float(scan["angle_min"]),
                "angle_increment": float(scan["angle_increment"]),
                "state": np.asarray(robot.state, dtype=float).ravel()[:3].tolist(),
            }
        )
    env.end()

    drives: dict[str, list[int]] = {}
    for name, shape in spec["footprints"].items():
        env = make(name, shape, [])
        robot = env.robot_list[0]
        firsts = []
        for start in spec["drive_starts"]:
            robot.set_state(list(start))
            first = -1
            for step in range(spec["steps"]):
                env.step([spec["speed"], 0.0])
                if robot.collision_flag:
                    first = step
                    break
            firsts.append(first)
        drives[name] = firsts
        env.end()
    import matplotlib

    return {
        "polygon_vertices": len(ring),
        "vertex_radius_error": float(np.abs(np.hypot(*(ring - centre).T) - spec["radius"]).max()),
        "scans": scans,
        "drives": drives,
        "backend_after_import": matplotlib.get_backend(),
    }


@pytest.fixture(scope="module")
def irsim_result() -> dict[str, Any]:
    if importlib.util.find_spec("irsim") is None:
        pytest.skip("IR-SIM is not installed (pip install '.[test]' pins ir-sim)")
    with tempfile.TemporaryDirectory() as tmp:
        spec = {
            "dir": tmp,
            "radius": RADIUS,
            "cylinders": CYLINDERS,
            "laser": {
                "beams": LASER.beams,
                "fov": math.radians(LASER.fov_deg),
                "range_min": LASER.range_min,
                "range_max": LASER.range_max,
            },
            "scan_poses": SCAN_POSES,
            "scan_footprint": SCAN_FOOTPRINT,
            "footprints": {name: shape for name, (shape, _) in FOOTPRINTS.items()},
            "drive_starts": DRIVE_STARTS,
            "speed": SPEED,
            "dt": DT,
            "steps": STEPS,
        }
        (Path(tmp) / "spec.json").write_text(json.dumps(spec))
        subprocess.run(
            [sys.executable, __file__, tmp], cwd=tmp, capture_output=True, text=True, check=True, timeout=120
        )
        result: dict[str, Any] = json.loads((Path(tmp) / "result.json").read_text())
    return result


def _obstacles(shrink: float = 1.0) -> Obstacles:
    return Obstacles(np.array(CYLINDERS), np.full(len(CYLINDERS), RADIUS * shrink))


def _inscribed(result: dict[str, Any]) -> float:
    """cos(pi / N): IR-SIM's N-gon contains the disc of this share of the radius."""
    return math.cos(math.pi / int(result["polygon_vertices"]))


def test_cylinders_are_barn_world_1() -> None:
    if not WORLDS_JSON.exists():
        pytest.skip(f"{WORLDS_JSON} is absent: the fixed list stands alone")
    world = json.loads(WORLDS_JSON.read_text())["world_1"]
    assert world["radius"] == RADIUS
    have = {(round(x, 3), round(y, 3)) for x, y in world["cylinders"]}
    assert set(CYLINDERS) <= have


def test_poses_are_in_free_space() -> None:
    obstacles = _obstacles()
    assert not touches(obstacles, np.array(SCAN_POSES), Footprint(radius=SCAN_FOOTPRINT)).any()
    for _, footprint in FOOTPRINTS.values():
        assert not touches(obstacles, np.array(DRIVE_STARTS), footprint).any()


def test_irsim_runs_apart_and_models_circles_as_inscribed_polygons(irsim_result: dict[str, Any]) -> None:
    assert "irsim" not in sys.modules  # its backend switch stayed in the child
    assert irsim_result["polygon_vertices"] >= 16
    assert irsim_result["vertex_radius_error"] < 1e-12  # the vertices lie on the circle
    for scan, pose in zip(irsim_result["scans"], SCAN_POSES, strict=True):
        assert scan["state"] == pytest.approx(list(pose), abs=1e-12)  # the zero-velocity step kept it
        assert scan["angle_min"] == pytest.approx(LASER.angle_min, abs=1e-15)
        assert scan["angle_increment"] == pytest.approx(LASER.increment, abs=1e-15)


def _casts(shrink: float) -> tuple[FloatArray, FloatArray]:
    ranges, cosine = cast_rays(
        _obstacles(shrink),
        np.array(SCAN_POSES),
        LASER.angle_min,
        LASER.increment,
        LASER.beams,
        LASER.range_max,
        incidence=True,
    )
    assert cosine is not None
    return ranges, cosine


def test_scans_agree_beam_by_beam_within_the_polygon_bound(irsim_result: dict[str, Any]) -> None:
    c = _inscribed(irsim_result)
    exact, cosine = _casts(1.0)  # the disc: no polygon inside it is hit sooner
    inner, _ = _casts(c)  # the inscribed disc: every polygon is hit by then
    theirs = np.array([s["ranges"] for s in irsim_result["scans"]])
    valid = np.array([s["valid"] for s in irsim_result["scans"]])
    eps = 1e-9
    assert valid.sum() > 400  # the scans see plenty of cylinders
    # a miss reads range_max and is invalid; no hit falls in the 0.1 m blind zone here
    assert np.all(theirs[~valid] == LASER.range_max)
    assert not np.any(valid & np.isinf(exact))  # nothing seen where the discs leave the beam free
    assert np.all(valid[np.isfinite(inner)])  # and every beam that meets an inscribed disc hits
    assert np.all(theirs[valid] >= exact[valid] - eps)
    assert np.all(theirs[valid] <= inner[valid] + eps)
    # away from grazing, the scalar bound r (1 - c^2) / cos(incidence)
    steep = valid & np.isfinite(exact) & (cosine >= 0.5)
    assert steep.sum() > 200
    diff = theirs[steep] - exact[steep]
    assert np.all(diff <= RADIUS * (1 - c * c) / cosine[steep] + eps)
    assert diff.max() < 1e-3  # the "within 1 mm" of the issue, at these incidences


def _first_steps(starts: list[tuple[float, float, float]], footprint: Footprint, shrink: float) -> list[int]:
    """pcavoid's first contact step (0-based; -1 none) of each straight drive."""
    s = np.array(starts)
    k = np.arange(1, STEPS + 1) * SPEED * DT
    along = np.stack(
        [
            s[:, :1] + k * np.cos(s[:, 2:3]),
            s[:, 1:2] + k * np.sin(s[:, 2:3]),
            np.broadcast_to(s[:, 2:3], (s.shape[0], STEPS)),
        ],
        axis=-1,
    )
    first, _ = first_contact(_obstacles(shrink), s, along, footprint)
    return [int(f) for f in first]


@pytest.mark.parametrize("name", list(FOOTPRINTS))
def test_collision_steps_agree(irsim_result: dict[str, Any], name: str) -> None:
    _, footprint = FOOTPRINTS[name]
    c = _inscribed(irsim_result)
    exact = _first_steps(DRIVE_STARTS, footprint, 1.0)
    # the inscribed polygons: obstacles, and a circular robot, shrink; a rectangle is exact in IR-SIM
    inner_fp = Footprint(radius=footprint.radius * c) if footprint.radius is not None else footprint
    inner = _first_steps(DRIVE_STARTS, inner_fp, c)
    assert exact == inner  # each drive is decided at IR-SIM's resolution ...
    assert irsim_result["drives"][name] == exact  # ... and IR-SIM decides it the same
    assert sum(f >= 0 for f in exact) >= 6
    assert any(f < 0 for f in exact)


def _main(work: str) -> None:
    spec = json.loads((Path(work) / "spec.json").read_text())
    (Path(work) / "result.json").write_text(json.dumps(_irsim_side(spec)))


if __name__ == "__main__":
    _main(sys.argv[1])
