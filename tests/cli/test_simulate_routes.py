"""``pcavoid simulate`` on the routes a robot drove: ``MAP.yaml --routes TRACK`` end to end, on a
simulated run log (true poses on /tf) in a map of the BARN world it was driven in."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from pcavoid.io.goal import read_goal_track
from pcavoid.io.sources import open_log
from pcavoid.io.worlds import load_worlds
from pcavoid.sim.world import World
from tests.hostile import run_cli

ROUTES = ["--route-min", "2", "--route-max", "4", "--route-spacing", "1.5"]
FAST = ["--trials", "2", "--time-limit", "20"]


def write_barn_map(world: World, folder: Path, resolution: float = 0.05) -> Path:
    """A map_server map of a BARN world: its cylinders occupied, the field free, a band of
    unknown cells (205) around it, as a map built from a log has."""
    xmin, xmax, ymin, ymax = world.bounds(margin=1.0)
    w, h = int(np.ceil((xmax - xmin) / resolution)), int(np.ceil((ymax - ymin) / resolution))
    gx, gy = np.meshgrid(xmin + (np.arange(w) + 0.5) * resolution, ymin + (np.arange(h) + 0.5) * resolution)
    occupied = np.zeros((h, w), dtype=bool)
    ob = world.obstacles
    for (x, y), r in zip(ob.centers, ob.radii, strict=True):
        occupied |= (gx - x) ** 2 + (gy - y) ** 2 <= (r + resolution / 2) ** 2
    image = np.where(occupied, 0, 254).astype(np.uint8)
    image[:4], image[-4:], image[:, :4], image[:, -4:] = 205, 205, 205, 205
    (folder / "barn.pgm").write_bytes(f"P5\n{w} {h}\n255\n".encode() + image[::-1].tobytes())
    (folder / "barn.yaml").write_text(
        f"image: barn.pgm\nresolution: {resolution}\norigin: [{xmin}, {ymin}, 0.0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    return folder / "barn.yaml"


def _poses(log: Path) -> tuple[np.ndarray, np.ndarray]:
    """The robot's poses on /tf (N, 3) and the goals (G, 2) of a simulated run's log."""
    with open_log(log) as reader:
        track = read_goal_track(reader, "/goal_pose")
    return track.pose, track.goal


def _distance_to_path(point: np.ndarray, xy: np.ndarray) -> float:
    a, e = xy[:-1], np.diff(xy, axis=0)
    u = np.clip(((point - a) * e).sum(1) / np.maximum((e**2).sum(1), 1e-300), 0, 1)
    return float(np.hypot(*(a + u[:, None] * e - point).T).min())


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A run log of BARN world 1 (``--keep-logs all``) and a map of that world."""
    tmp = tmp_path_factory.mktemp("recorded")
    run = run_cli(
        ["simulate", "barn:1", "--kernel", "gaussian", "--trials", "1", "--keep-logs", "all", "-o", "run"],
        tmp,
    )
    assert run.code == 0, run.stderr
    (log,) = (tmp / "run").glob("run_*.mcap")
    return log, write_barn_map(load_worlds("barn:1")[0], tmp)


def _rows(folder: Path) -> list[dict[str, str]]:
    with (folder / "runs.csv").open(newline="") as f:
        return list(csv.DictReader(f))


def test_the_routes_of_a_log_are_driven_in_its_map_as_a_study(
    recorded: tuple[Path, Path], tmp_path: Path
) -> None:
    log, barn_map = recorded
    out = tmp_path / "routes"
    args = [
        "simulate",
        str(barn_map),
        "--routes",
        str(log),
        *ROUTES,
        "--kernel",
        "gaussian",
        "--kernel",
        "greedy",
    ]
    run = run_cli([*args, *FAST, "--keep-logs", "all", "-o", str(out)], tmp_path, timeout=180)
    assert run.code == 0, run.stderr
    assert "route(s) of" in run.stderr
    rows = _rows(out)
    names = sorted({r["world"] for r in rows})
    assert len(names) >= 3 and all(n.startswith("route-") for n in names)
    assert len(rows) == len(names) * 2 * 2  # routes x configurations x seeds
    # each route starts and ends on the recorded path, heading along it
    recorded_poses, _ = _poses(log)
    path = recorded_poses[:, :2]
    for name in names:
        started, goals = _poses(out / f"run_{name.replace('-', '_')}_c0_s0.mcap")
        assert _distance_to_path(started[0, :2], path) < 1e-3
        assert _distance_to_path(goals[0], path) < 1e-3
        assert np.hypot(*(goals[0] - started[0, :2])) > 1.5  # ahead, not at the start
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["configurations"]) == 2
    for c in summary["configurations"]:
        assert 0.0 <= c["success_low"] <= c["success_rate"] <= c["success_high"] <= 1.0
        assert c["worlds"] == len(names)
    for name in [
        "comparisons.csv",
        "index.html",
        "rates.png",
        f"trajectories_{names[0].replace('-', '_')}.png",
    ]:
        assert (out / name).is_file(), name
    # the same trajectory as a CSV (as `pcavoid map` writes it) gives the same routes and runs
    table = tmp_path / "trajectory.csv"
    with open_log(log) as reader:
        ns = read_goal_track(reader, "/goal_pose").pose_ns
    lines = [
        f"{t},{float(x)!r},{float(y)!r},{float(a)!r}\n"
        for t, (x, y, a) in zip(ns, recorded_poses, strict=True)
    ]
    table.write_text("time_ns,x,y,yaw\n" + "".join(lines))
    again = run_cli(
        [*args[:3], str(table), *args[4:], *FAST, "--keep-logs", "none", "-o", "csv"], tmp_path, timeout=180
    )
    assert again.code == 0, again.stderr
    assert [(r["world"], r["outcome"]) for r in _rows(tmp_path / "csv")] == [
        (r["world"], r["outcome"]) for r in rows
    ]


def test_a_log_is_its_own_routes_in_the_map_built_from_it(
    recorded: tuple[Path, Path], tmp_path: Path
) -> None:
    log, barn_map = recorded
    common = [*ROUTES, "--kernel", "gaussian", "--kernel", "greedy", *FAST, "--keep-logs", "all"]
    built = run_cli(["simulate", str(log), *common, "-o", "built"], tmp_path, timeout=180)
    assert built.code == 0, built.stderr
    true = run_cli(
        ["simulate", str(barn_map), "--routes", str(log), *common, "-o", "true"], tmp_path, timeout=180
    )
    assert true.code == 0, true.stderr
    rows = {(r["world"], r["config"], r["seed"]): r["outcome"] for r in _rows(tmp_path / "built")}
    assert len({w for w, _, _ in rows}) >= 3
    truth = {(r["world"], r["config"], r["seed"]): r["outcome"] for r in _rows(tmp_path / "true")}
    both = sorted(set(rows) & set(truth))
    assert len(both) >= len(rows) - 4  # the map built from the log may drop its first start
    for world in sorted({w for w, _, _ in both}):  # the same routes: the trajectory (refined by registration)
        name = world.replace("-", "_")
        a, _ = _poses(tmp_path / "built" / f"run_{name}_c0_s0.mcap")
        b, _ = _poses(tmp_path / "true" / f"run_{name}_c0_s0.mcap")
        assert np.allclose(a[0, :2], b[0, :2], atol=0.05) and abs(a[0, 2] - b[0, 2]) < 0.05
    summary = json.loads((tmp_path / "built" / "summary.json").read_text())
    for c in summary["configurations"]:
        assert 0.0 <= c["success_low"] <= c["success_rate"] <= c["success_high"] <= 1.0
    refused = run_cli(["simulate", str(log), "--routes", str(log), "-o", "out"], tmp_path)
    assert refused.code == 2 and "drop --routes" in refused.stderr, refused.stderr


@pytest.mark.parametrize(
    ("extra", "code", "words"),
    [
        (["--routes", "LOG", "--route-min", "100", "--route-max", "200"], 2, ["no route", "--route-min 100"]),
        (["--routes", "LOG", "--start", "0,0,0"], 2, ["--start"]),
        (["--routes", "missing.csv"], 1, ["missing.csv"]),
        (["--routes", "bad.csv"], 1, ["bad.csv", "yaw"]),
        (["--route-min", "3"], 2, ["--route-min", "route study"]),
        (["--routes", "LOG", "--route-min", "6", "--route-max", "3"], 2, ["longer than the longest"]),
        (["--routes", "LOG", "--route-spacing", "0"], 2, ["--route-spacing"]),
    ],
)
def test_bad_route_studies_are_refused_in_one_line_and_leave_nothing(
    recorded: tuple[Path, Path], tmp_path: Path, extra: list[str], code: int, words: list[str]
) -> None:
    log, barn_map = recorded
    (tmp_path / "bad.csv").write_text("time_ns,x,y\n0,1,2\n")
    extra = [str(log) if e == "LOG" else e for e in extra]
    run = run_cli(["simulate", str(barn_map), *extra, "--kernel", "greedy", "-o", "out"], tmp_path)
    assert run.code == code, run.stderr
    assert all(w in run.stderr for w in words), run.stderr
    assert "Traceback" not in run.stderr
    assert not (tmp_path / "out").exists()


def test_routes_need_a_map(recorded: tuple[Path, Path], tmp_path: Path) -> None:
    log, barn_map = recorded
    run = run_cli(["simulate", "barn:1", "--routes", str(log), "-o", "out"], tmp_path)
    assert run.code == 2 and "MAP.yaml" in run.stderr, run.stderr
    run = run_cli(["simulate", str(barn_map), "barn:2", "--routes", str(log), "-o", "out"], tmp_path)
    assert run.code == 2 and "one WORLDS" in run.stderr, run.stderr
