"""``pcavoid map`` on logs it cannot map well: a featureless corridor (registration cannot see
the motion along it), too few points, empty logs and windows, poses that are NaN or jump 100
km, a robot that travels 50 km, absurd options. Each is a one-line error with its exit code and
nothing written, or a map whose quality is stated; never a silently shortened map. The logs
are written with the real writers (scans cast in a world of wall segments); the CLI cases run
as whole processes, with their peak memory. docs/bad-inputs.md ("Maps") has the same table.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from pcavoid.core.records import Scan
from pcavoid.io.writers import LASERSCAN, LaserScanSerializer, MessageSerializer, write_mcap, write_sonar_bag
from pcavoid.jobs.map import build_map, render_map
from pcavoid.mapping.registration import MAX_WEAK_SHARE, WARN_WEAK_SHARE, RegistrationQuality
from pcavoid.sim.geometry import cast_rays
from pcavoid.sim.obstacles import Obstacles
from tests.hostile import PEAK_BUDGET_MB, run_cli

T0 = 1_700_000_000_000_000_000
BEAMS = 720
RANGE_MAX = 30.0
FloatArray = NDArray[np.float64]


def _scans(walls: list[list[list[float]]], poses: FloatArray, hz: float = 10.0) -> list[Scan]:
    """A 720-beam 30 m LaserScan at each pose (x, y, yaw) in a world of wall segments."""
    inc = 2 * math.pi / BEAMS
    ranges, _ = cast_rays(Obstacles(segments=np.array(walls, float)), poses, -math.pi, inc, BEAMS, RANGE_MAX)
    step = int(1e9 / hz)
    return [
        Scan(
            "/scan",
            T0 + i * step,
            T0 + i * step,
            "base_link",
            -math.pi,
            inc,
            0.05,
            RANGE_MAX,
            r.astype(np.float32),
        )
        for i, r in enumerate(ranges)
    ]


def write_log(path: Path, scans: list[Scan], poses: FloatArray | None = None) -> Path:
    """An MCAP of ``scans`` on /scan and, with ``poses``, TF ``odom -> base_link`` at each scan."""
    from mcap.writer import CompressionType, Writer

    ser = LaserScanSerializer("cdr")
    tf = MessageSerializer("tf2_msgs/msg/TFMessage", ser.store)
    t = ser.store.types
    with path.open("wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="pcavoid-tests")
        scan_channel = w.register_channel(
            "/scan", "cdr", w.register_schema(LASERSCAN, "ros2msg", ser.msgdef.encode())
        )
        tf_channel = w.register_channel(
            "/tf", "cdr", w.register_schema(tf.msgtype, "ros2msg", tf.msgdef.encode())
        )
        for i, s in enumerate(scans):
            if poses is not None:
                x, y, yaw = (float(v) for v in poses[i])
                sec, ns = divmod(s.time_ns, 10**9)
                msg = t["tf2_msgs/msg/TFMessage"](
                    transforms=[
                        t["geometry_msgs/msg/TransformStamped"](
                            header=t["std_msgs/msg/Header"](
                                stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=ns), frame_id="odom"
                            ),
                            child_frame_id="base_link",
                            transform=t["geometry_msgs/msg/Transform"](
                                translation=t["geometry_msgs/msg/Vector3"](x=x, y=y, z=0.0),
                                rotation=t["geometry_msgs/msg/Quaternion"](
                                    x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
                                ),
                            ),
                        )
                    ]
                )
                w.add_message(tf_channel, s.time_ns, tf(msg), s.time_ns)
            w.add_message(scan_channel, s.time_ns, ser(s), s.time_ns)
        w.finish()  # type: ignore[no-untyped-call]
    return path


def _line(n: int, speed: float, hz: float = 10.0) -> FloatArray:
    return np.column_stack([speed * np.arange(n) / hz, np.zeros(n), np.zeros(n)])


#: Two parallel walls 3 m apart and 1 km long: nothing within 30 m says where along them.
CORRIDOR = [[[-500.0, -1.5], [500.0, -1.5]], [[-500.0, 1.5], [500.0, 1.5]]]
#: A 10 m square room: every direction constrained.
ROOM = [
    [[-5.0, -5.0], [5.0, -5.0]],
    [[5.0, -5.0], [5.0, 5.0]],
    [[5.0, 5.0], [-5.0, 5.0]],
    [[-5.0, 5.0], [-5.0, -5.0]],
]


def corridor(tmp: Path, odometry: bool = False) -> Path:
    """20 s at 1 m/s along the corridor (19.9 m), with or without its (true) odometry on /tf."""
    poses = _line(200, 1.0)
    return write_log(tmp / "corridor.mcap", _scans(CORRIDOR, poses), poses if odometry else None)


def room(tmp: Path) -> Path:
    poses = np.column_stack([np.linspace(-3, 3, 100), np.linspace(-2, 2, 100), np.zeros(100)])
    return write_log(tmp / "room.mcap", _scans(ROOM, poses))


# --- the featureless corridor ---------------------------------------------------------------


def test_a_corridor_without_odometry_is_refused_not_shortened(tmp_path: Path) -> None:
    # before: exit 0 and a map 0.00 m long for a 19.9 m drive (every scan registered onto the first)
    run = run_cli(["map", str(corridor(tmp_path)), "-o", "out"], tmp_path)
    assert run.code == 1, run.stderr
    (line,) = run.stderr.strip().splitlines()
    assert (
        line.startswith("Error: ") and "corridor.mcap: cannot register the scans: 200 of 200 (100 %)" in line
    )
    assert "weakly constrained" in line and "featureless corridor" in line
    assert not (tmp_path / "out").exists()


def test_a_corridor_with_odometry_keeps_its_length(tmp_path: Path) -> None:
    # before: refinement dragged every scan back onto the map, 19.9 m of true odometry became 0 m
    r = build_map(corridor(tmp_path, odometry=True))
    assert r.pose_source == "tf" and r.refined and r.quality is not None
    assert r.quality.weak == 200 and r.untrusted == ""  # odometry holds the pose along the walls
    assert abs(r.path_length - 19.9) < 0.05 and abs(r.poses[-1, 0] - 19.9) < 0.05
    assert np.abs(r.poses[:, 1]).max() < 0.01
    run = run_cli(["map", str(tmp_path / "corridor.mcap"), "-o", "out"], tmp_path)
    assert run.code == 0, run.stderr
    info = json.loads((tmp_path / "out" / "pcavoid-map.json").read_text())
    assert info["registration"]["weak_share"] == 1.0 and info["trustworthy"] is True


def test_a_room_by_registration_is_trusted(tmp_path: Path) -> None:
    r = build_map(room(tmp_path))
    assert r.pose_source == "registration" and r.quality is not None and r.quality.weak == 0
    assert abs(r.path_length - math.hypot(6, 4)) < 0.1
    assert r.untrusted == "" and "trust:" not in render_map(r)


@pytest.mark.parametrize("weak", [0, 9, 10, 49])
def test_the_warning_band_below_the_refusal(tmp_path: Path, weak: int) -> None:
    """From WARN_WEAK_SHARE to MAX_WEAK_SHARE, the map is written and its quality says why it
    is not to be trusted (in the summary, a warning and pcavoid-map.json)."""
    from dataclasses import replace

    from pcavoid.reports.map_png import write_map_folder

    r = build_map(room(tmp_path))
    assert r.quality is not None
    r = replace(r, quality=replace(r.quality, weak=weak))
    flagged = weak / 100 >= WARN_WEAK_SHARE
    assert weak / 100 < MAX_WEAK_SHARE
    assert bool(r.untrusted) == flagged
    write_map_folder(tmp_path / "out", r)
    info = json.loads((tmp_path / "out" / "pcavoid-map.json").read_text())
    assert info["trustworthy"] is not flagged and info["registration"]["weakly_constrained"] == weak
    if flagged:
        note = f"registration: {weak} % of the scans weakly constrained (a featureless corridor)"
        assert note in r.untrusted and "not trustworthy" in r.untrusted
        assert f"trust:   {r.untrusted}" in render_map(r)
        assert any(note in w for w in r.warnings())
        assert info["untrusted"] == r.untrusted


def _quality(weak: int, registered: int) -> RegistrationQuality:
    return RegistrationQuality(registered, registered, 0.1, 0.1, 0.0, 0.0, weak, 0.1)


def test_weak_share_counts_registered_scans() -> None:
    assert _quality(5, 10).weak_share == 0.5 and _quality(0, 0).weak_share == 0.0


# --- one-line errors, nothing written, memory bounded ---------------------------------------


def _sparse(tmp: Path) -> Path:
    """Scans that are mostly NaN and inf: 5 returns of 720."""
    ss = _scans(ROOM, _line(20, 0.1))
    out = []
    for s in ss:
        r = np.full(BEAMS, np.nan, np.float32)
        r[1::2] = np.inf
        r[:5] = s.ranges[:5]
        out.append(s._replace(ranges=r))
    return write_log(tmp / "sparse.mcap", out)


def _sonars(tmp: Path) -> Path:
    readings = [(T0 + k * 10**8, i, 2.0) for k in range(20) for i in range(8)]
    path = tmp / "sonars.bag"
    write_sonar_bag(path, readings, sensors=8, fov=0.5, max_range=5.0)
    return path


def _empty(tmp: Path) -> Path:
    path = tmp / "empty.mcap"
    path.write_bytes(b"")
    return path


def _no_messages(tmp: Path) -> Path:
    path = tmp / "nothing.mcap"
    write_mcap(path, [])
    return path


def _nan_poses(tmp: Path) -> Path:
    poses = _line(30, 0.5)
    return write_log(tmp / "nanposes.mcap", _scans(ROOM, poses), np.full_like(poses, np.nan))


def _jump(tmp: Path) -> Path:
    poses = _line(30, 0.5)
    scans = _scans(ROOM, poses)
    poses[15, 0] = 1e5  # one pose 100 km away
    return write_log(tmp / "jump.mcap", scans, poses)


def _far(tmp: Path) -> Path:
    """1,000 scans 50 m apart along a line: 50 km."""
    poses = _line(1000, 500.0)
    scans = _scans(ROOM, np.zeros((1000, 3)))
    return write_log(tmp / "far.mcap", scans, poses)


Case = tuple[Callable[[Path], Path], list[str], int, str]

#: name -> (log builder, options, exit code, what the one error line says)
HOSTILE: dict[str, Case] = {
    "a featureless corridor without odometry": (corridor, [], 1, "are weakly constrained"),
    "scans mostly NaN and inf (5 returns of 720)": (
        _sparse,
        [],
        1,
        "cannot register the scans: only 0 of 20 have at least 10 points",
    ),
    "a ring of 8 sonars": (_sonars, [], 2, "sonars.bag: /sonar/0* (8 topics) is a ring of Range sensors"),
    "an empty file": (_empty, [], 1, "the file is empty"),
    "a log with no messages": (_no_messages, [], 1, "no sensor_msgs/LaserScan topic in the log"),
    "a time window with no scans": (room, ["--start", "+100"], 1, "room.mcap: no scans to map in the window"),
    "poses all NaN (--pose-source tf)": (
        _nan_poses,
        ["--pose-source", "tf"],
        1,
        "nanposes.mcap: pose source tf odom -> base_link: no transforms",
    ),
    "a pose 100 km away": (_jump, [], 2, "jump.mcap: the map would need"),
    "a robot that travels 50 km": (_far, [], 2, "far.mcap: the map would need"),
    "--resolution 0": (room, ["--resolution", "0"], 2, "--resolution"),
    "--resolution -1": (room, ["--resolution", "-1"], 2, "--resolution"),
    "--resolution 1e-9": (room, ["--resolution", "1e-9"], 2, "--resolution"),
    "--resolution 1e9": (room, ["--resolution", "1e9"], 2, "--resolution"),
    "--resolution nan": (room, ["--resolution", "nan"], 2, "resolution"),
    "--max-range inf": (room, ["--max-range", "inf"], 2, "--max-range"),
    "--max-range 0": (room, ["--max-range", "0"], 2, "--max-range"),
    "--max-cells 0": (room, ["--max-cells", "0"], 2, "--max-cells"),
}


@pytest.mark.parametrize("name", list(HOSTILE))
def test_hostile_maps(tmp_path: Path, name: str) -> None:
    build, options, code, says = HOSTILE[name]
    log = build(tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    run = run_cli(["map", str(log), "-o", "out", *options], tmp_path, timeout=120)
    assert run.code == code, (run.code, run.stderr)
    lines = [line for line in run.stderr.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("Error")]
    assert len(errors) == 1 and says in errors[0], run.stderr
    assert "Traceback" not in run.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([*before, "stdout.txt", "stderr.txt"])
    assert run.peak_mb < PEAK_BUDGET_MB, run.peak_mb


def test_the_table_in_the_docs_lists_every_case() -> None:
    doc = (Path(__file__).resolve().parents[2] / "docs" / "bad-inputs.md").read_text()
    for name in HOSTILE:
        assert f"| {name} |" in doc, name
