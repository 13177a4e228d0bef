"""A simulated run's MCAP log: read back with mcap's reader, and by the real ``pcavoid`` command."""

from __future__ import annotations

import csv
import functools
import itertools
import json
import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from pcavoid.core import Config, Settings, parse_kernel
from pcavoid.errors import ConfigError
from pcavoid.outputs.files import sim_log_name
from pcavoid.sim.loop import RunResult, SimSettings, simulate_world
from pcavoid.sim.sensors import Laser, Noise, Sensor, SonarRing
from pcavoid.sim.world import World, generate_world
from pcavoid.studies.run_log import DECISION_SCHEMA, START_NS, RunLog, record_runs
from tests.hostile import run_cli

WORLD = generate_world(3, fill=0.08)
CONFIGS = [
    Config(parse_kernel("greedy"), alpha=1.0, beta=0.0),
    Config(parse_kernel("gaussian"), alpha=1.0, beta=1.0),
    Config(parse_kernel("triangular"), alpha=2.0, beta=1.0),
]
SEEDS = [3, 4]
SETTINGS = Settings()
SENSORS: dict[str, tuple[Sensor, Noise]] = {
    "laser": (Laser(), Noise(sigma=0.01, dropout=0.02)),
    "sonar": (SonarRing(16), Noise(sigma=0.01, specular=0.3, crosstalk=0.05)),
}
PERIOD_NS = 100_000_000
PER_STEP = ("/tf", "/cmd_vel", "/pcavoid/decision")


@dataclass
class Logged:
    sim: SimSettings
    batch: list[RunResult]  # every config x seed, stepped together
    wanted: list[tuple[int, int]]  # (config, seed) of the logged runs
    paths: list[Path]

    def result(self, config: int, seed: int) -> RunResult:
        return next(r for r in self.batch if r.config == config and r.seed == seed)


@pytest.fixture(scope="module", params=sorted(SENSORS))
def logged(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Logged:
    sensor, noise = SENSORS[request.param]
    sim = SimSettings(sensor=sensor, noise=noise, time_limit=6.0)
    batch = simulate_world(WORLD, CONFIGS, SEEDS, SETTINGS, sim)
    wanted = [(0, 3), (1, 4), (2, 3)]
    folder = tmp_path_factory.mktemp(f"logs_{request.param}")
    return Logged(sim, batch, wanted, record_runs(WORLD, CONFIGS, wanted, SETTINGS, sim, folder))


@dataclass
class Message:
    topic: str
    schema: str
    schema_encoding: str
    encoding: str
    log_time: int
    data: bytes


def read(path: Path) -> list[Message]:
    with path.open("rb") as f:
        return [
            Message(c.topic, s.name, s.encoding, c.message_encoding, m.log_time, m.data)
            for s, c, m in make_reader(f).iter_messages(log_time_order=False)
            if s is not None  # every channel of these logs has a schema
        ]


def by_topic(messages: list[Message]) -> dict[str, list[Message]]:
    out: dict[str, list[Message]] = defaultdict(list)
    for m in messages:
        out[m.topic].append(m)
    return out


@functools.cache
def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def decode(msg: Message) -> Any:
    return _typestore().deserialize_cdr(msg.data, msg.schema)


def test_the_logs_are_named_and_hold_the_runs_of_the_batch(logged: Logged) -> None:
    assert [p.name for p in logged.paths] == [sim_log_name(WORLD.name, c, s) for c, s in logged.wanted]
    assert logged.paths[0].name == "run_generated_3_c0_s3.mcap"
    assert sorted(p.name for p in logged.paths[0].parent.iterdir()) == sorted(p.name for p in logged.paths)
    for (c, seed), path in zip(logged.wanted, logged.paths, strict=True):
        result = logged.result(c, seed)
        assert result.steps >= 10
        (run,) = [json.loads(m.data) for m in read(path) if m.topic == "/pcavoid/run"]
        assert run["outcome"] == result.outcome.value
        assert run["seed"] == seed and run["config"] == CONFIGS[c].label
        assert run["time_s"] == result.time_s and run["path_m"] == result.path_m
        assert run["steps"] == result.steps


def test_topics_counts_schemas_and_log_times(logged: Logged) -> None:
    ring = isinstance(logged.sim.sensor, SonarRing)
    sensor_topics = [f"/sonar/{i}" for i in range(16)] if ring else ["/scan"]
    for (c, seed), path in zip(logged.wanted, logged.paths, strict=True):
        steps = logged.result(c, seed).steps
        topics = by_topic(read(path))
        assert set(topics) == {
            "/tf_static",
            "/goal_pose",
            "/pcavoid/run",
            "/world",
            *PER_STEP,
            *sensor_topics,
        }
        expected = [START_NS + k * PERIOD_NS for k in range(steps)]
        for topic in [*PER_STEP, *sensor_topics]:
            assert [m.log_time for m in topics[topic]] == expected, topic
        assert [m.log_time for m in topics["/tf_static"]] == [START_NS]
        goal_times = [m.log_time for m in topics["/goal_pose"]]
        assert goal_times == expected[::10]  # at the start, then once a second
        schemas = {t: {(m.schema, m.schema_encoding, m.encoding) for m in ms} for t, ms in topics.items()}
        for topic in sensor_topics:
            msgtype = "sensor_msgs/msg/Range" if ring else "sensor_msgs/msg/LaserScan"
            assert schemas[topic] == {(msgtype, "ros2msg", "cdr")}
        assert schemas["/tf"] == schemas["/tf_static"] == {("tf2_msgs/msg/TFMessage", "ros2msg", "cdr")}
        assert schemas["/goal_pose"] == {("geometry_msgs/msg/PoseStamped", "ros2msg", "cdr")}
        assert schemas["/cmd_vel"] == {("geometry_msgs/msg/Twist", "ros2msg", "cdr")}
        assert schemas["/pcavoid/decision"] == {("pcavoid.Decision", "jsonschema", "json")}
        assert schemas["/pcavoid/run"] == {("pcavoid.Run", "jsonschema", "json")}
        assert schemas["/world"] == {("foxglove.SceneUpdate", "protobuf", "protobuf")}
        assert [m.log_time for m in topics["/world"]] == [START_NS]


def test_the_world_scene_draws_the_world(logged: Logged) -> None:
    """``/world`` decodes with its own schema (the FileDescriptorSet, as Foxglove decodes it) to
    the world's circles, segments, goal and start."""
    from google.protobuf import descriptor_pb2, descriptor_pool
    from google.protobuf.message_factory import GetMessageClass

    with logged.paths[0].open("rb") as f:
        ((schema, _, message),) = list(make_reader(f).iter_messages(topics=["/world"]))
    assert schema is not None
    pool = descriptor_pool.DescriptorPool()
    files = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    for fd in files.file:
        pool.Add(fd)
    update = GetMessageClass(pool.FindMessageTypeByName("foxglove.SceneUpdate")).FromString(message.data)
    (entity,) = update.entities
    assert (entity.frame_id, entity.id) == ("odom", "world")
    assert entity.lifetime.seconds == entity.lifetime.nanos == 0  # for ever
    ob = WORLD.obstacles
    *circles, goal = entity.cylinders
    assert len(circles) == len(ob.radii) > 0
    got = np.array([(c.pose.position.x, c.pose.position.y, c.size.x / 2) for c in circles])
    np.testing.assert_array_equal(got, np.column_stack([ob.centers, ob.radii]))
    assert (goal.pose.position.x, goal.pose.position.y) == WORLD.goal
    assert goal.size.x == 2 * WORLD.goal_tolerance
    lines = [(p.x, p.y) for line in entity.lines for p in line.points]
    np.testing.assert_array_equal(np.array(lines).reshape(-1, 2, 2), ob.segments)
    (start,) = entity.arrows
    yaw = 2 * math.atan2(start.pose.orientation.z, start.pose.orientation.w)
    assert (start.pose.position.x, start.pose.position.y) == WORLD.start[:2]
    assert yaw == pytest.approx(WORLD.start[2])


def test_the_tf_poses_are_the_runs_trace_and_the_mounts_are_the_sensors(logged: Logged) -> None:
    sensor = logged.sim.sensor
    for (c, seed), path in zip(logged.wanted, logged.paths, strict=True):
        result = logged.result(c, seed)
        topics = by_topic(read(path))
        poses = []
        for m in topics["/tf"]:
            (tr,) = decode(m).transforms
            assert (tr.header.frame_id, tr.child_frame_id) == ("odom", "base_link")
            assert tr.header.stamp.sec * 10**9 + tr.header.stamp.nanosec == m.log_time
            q, t = tr.transform.rotation, tr.transform.translation
            assert q.x == q.y == 0.0 and t.z == 0.0
            poses.append((t.x, t.y, 2 * math.atan2(q.z, q.w)))
        every = logged.sim.trace_every
        traced = np.array(poses)[::every]
        assert len(traced) == len(result.trace) - 1  # the trace ends with the pose after the last step
        np.testing.assert_allclose(traced[:, :2], result.trace[:-1, :2], atol=1e-5)
        dyaw = np.mod(traced[:, 2] - result.trace[:-1, 2] + math.pi, 2 * math.pi) - math.pi
        np.testing.assert_allclose(dyaw, 0.0, atol=1e-5)
        assert poses[0] == pytest.approx(WORLD.start)
        (static,) = topics["/tf_static"]
        mounts = {tr.child_frame_id: tr for tr in decode(static).transforms}
        if isinstance(sensor, SonarRing):
            assert list(mounts) == [f"sonar_{i}" for i in range(16)]
            for i, axis in enumerate(sensor.axes):
                q = mounts[f"sonar_{i}"].transform.rotation
                yaw = 2 * math.atan2(q.z, q.w)
                assert math.cos(yaw - axis) == pytest.approx(1.0)
        else:
            assert list(mounts) == ["laser"]
            assert mounts["laser"].transform.rotation.w == 1.0
        assert {tr.header.frame_id for tr in mounts.values()} == {"base_link"}
        (goal, *_) = topics["/goal_pose"]
        pose = decode(goal)
        assert pose.header.frame_id == "odom"
        assert (pose.pose.position.x, pose.pose.position.y) == WORLD.goal


def test_the_sensor_messages_hold_the_simulated_readings(logged: Logged) -> None:
    sensor = logged.sim.sensor
    (_c, seed), path = logged.wanted[0], logged.paths[0]
    topics = by_topic(read(path))
    # the first step's readings, sensed again from the start pose
    from pcavoid.sim.sensors import reading_keys, run_key

    keys = np.array([run_key(seed, WORLD.index)], dtype=np.uint64)
    first = sensor.sense(
        WORLD.obstacles, np.array([WORLD.start]), logged.sim.noise, reading_keys(keys, 0, sensor.readings)
    )[0]
    if isinstance(sensor, SonarRing):
        values = []
        for i in range(16):
            msg = decode(topics[f"/sonar/{i}"][0])
            assert msg.header.frame_id == f"sonar_{i}" and msg.radiation_type == 0
            assert msg.field_of_view == pytest.approx(math.radians(sensor.cone_deg))
            assert (msg.min_range, msg.max_range) == pytest.approx((sensor.range_min, sensor.range_max))
            values.append(msg.range)
        got = np.array(values, dtype=np.float32)
    else:
        scan = decode(topics["/scan"][0])
        assert scan.header.frame_id == "laser"
        assert scan.angle_min == pytest.approx(sensor.angle_min)
        assert scan.angle_increment == pytest.approx(sensor.increment)
        assert (scan.range_min, scan.range_max) == pytest.approx((sensor.range_min, sensor.range_max))
        got = np.asarray(scan.ranges)
        assert len(got) == sensor.beams
        assert np.isnan(got).any() and np.isposinf(got).any()  # dropouts and "no return" as recorded
    np.testing.assert_array_equal(got, first)


def test_the_decisions_follow_their_schema(logged: Logged) -> None:
    props = DECISION_SCHEMA["properties"]
    json_types = {"integer": int, "number": float, "string": str, "boolean": bool}
    for (c, seed), path in zip(logged.wanted, logged.paths, strict=True):
        (schema,) = {m.schema for m in read(path) if m.topic == "/pcavoid/decision"}
        with path.open("rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None
        (stored,) = [s for s in summary.schemas.values() if s.name == schema]
        assert json.loads(stored.data) == DECISION_SCHEMA
        decisions = [json.loads(m.data) for m in read(path) if m.topic == "/pcavoid/decision"]
        assert [d["step"] for d in decisions] == list(range(logged.result(c, seed).steps))
        for d in decisions:
            assert set(d) == set(props)
            for key, value in d.items():
                kinds = props[key]["type"]
                kinds = [kinds] if isinstance(kinds, str) else kinds
                assert any(value is None if k == "null" else type(value) is json_types[k] for k in kinds), (
                    key,
                    value,
                )
            assert d["config"] == CONFIGS[c].label
            assert d["time_s"] == pytest.approx(d["step"] * 0.1)
            assert -180 <= d["goal_bearing_deg"] <= 180


def _cli(tmp: Path, *args: str | Path) -> str:
    run = run_cli([str(a) for a in args], tmp)
    assert run.code == 0, run.stderr
    return run.stdout


def test_pcavoid_info_lists_the_sensor_with_its_tf_mount(logged: Logged, tmp_path: Path) -> None:
    for (c, seed), path in zip(logged.wanted[:2], logged.paths[:2], strict=True):
        steps = logged.result(c, seed).steps
        out = _cli(tmp_path, "info", path)
        if isinstance(logged.sim.sensor, SonarRing):
            (line,) = [ln for ln in out.splitlines() if ln.startswith("/sonar/* (16 topics)")]
            assert line.split()[3:8] == ["Range", "ring", str(steps), "10.0", "TF"]
            assert line.endswith("sensors: 16 sensors, sonar_0 .. sonar_15")
        else:
            (line,) = [ln for ln in out.splitlines() if ln.startswith("/scan ")]
            assert line.split()[1:4] == [str(steps), "10.0", "720"]
            assert line.split()[-1] == "TF"


def read_topic(path: Path, topic: str) -> list[Message]:
    return [m for m in read(path) if m.topic == topic]


def test_pcavoid_replay_gives_a_row_per_step_and_configuration(logged: Logged, tmp_path: Path) -> None:
    for (c, seed), path in zip(logged.wanted[1:], logged.paths[1:], strict=True):
        steps = logged.result(c, seed).steps
        out = tmp_path / "d.csv"
        _cli(tmp_path, "replay", path, "--kernel", "greedy", "--kernel", "gaussian", "-o", out)
        with out.open(newline="") as f:
            rows = list(csv.DictReader(f))
        assert len(rows) == 2 * steps
        assert [int(r["time_ns"]) for r in rows[::2]] == [START_NS + k * PERIOD_NS for k in range(steps)]
        assert [r["config"] for r in rows] == ["0", "1"] * steps


def test_pcavoid_replay_with_the_logged_goal_makes_the_runs_decisions(logged: Logged, tmp_path: Path) -> None:
    """``--goal-topic /goal_pose``: eq. 1's alignment and the tie rule from the goal's bearing
    (``/goal_pose`` and ``/tf``), as the run had them: the same sector at every step. (The
    ring's cone edges fall on sector boundaries: the cones' edge tolerance keeps the log's
    rounded mounts, a TF quaternion and a float32 field of view, from changing the binning.)"""
    for (c, _seed), path in zip(logged.wanted, logged.paths, strict=True):
        cfg = CONFIGS[c]
        out = tmp_path / "d.csv"
        args = ["--kernel", cfg.kernel.label, "--alpha", f"{cfg.alpha:g}", "--beta", f"{cfg.beta:g}"]
        _cli(tmp_path, "replay", path, *args, "--goal-topic", "/goal_pose", "-o", out)
        with out.open(newline="") as f:
            replayed = [int(r["sector"]) for r in csv.DictReader(f)]
        made = [json.loads(m.data)["sector"] for m in read_topic(path, "/pcavoid/decision")]
        assert replayed == made, path.name


def test_pcavoid_report_reads_the_log(logged: Logged, tmp_path: Path) -> None:
    _cli(tmp_path, "report", logged.paths[1], "-o", tmp_path / "rep")
    manifest = json.loads((tmp_path / "rep" / "pcavoid-report.json").read_text())
    assert manifest["complete"] is True
    assert "index.html" in manifest["files"] and "kernels.png" in manifest["files"]
    assert any(name.startswith("timeline_") for name in manifest["files"])
    assert all((tmp_path / "rep" / name).stat().st_size > 0 for name in manifest["files"])


def test_a_run_alone_is_the_run_of_the_lockstep_batch(logged: Logged) -> None:
    seen_outcomes = set()
    for r in logged.batch:
        (alone,) = simulate_world(WORLD, [CONFIGS[r.config]], [r.seed], SETTINGS, logged.sim)
        assert (alone.outcome, alone.time_s, alone.path_m, alone.steps, alone.blocked_steps) == (
            r.outcome,
            r.time_s,
            r.path_m,
            r.steps,
            r.blocked_steps,
        )
        np.testing.assert_array_equal(alone.trace, r.trace)
        seen_outcomes.add((r.config, r.time_s))
    assert len(seen_outcomes) > 1  # the runs differ: the check compares different runs


def _world_for(time_limit: float) -> tuple[World, SimSettings]:
    return generate_world(1, fill=0.0), SimSettings(time_limit=time_limit)


def test_a_run_cut_off_leaves_no_log_and_keeps_an_earlier_one(tmp_path: Path) -> None:
    world, sim = _world_for(2.0)
    path = tmp_path / "run.mcap"
    path.write_bytes(b"earlier")
    steps = 0

    class StopError(Exception):
        pass

    def cut(record: Any) -> None:
        nonlocal steps
        log(record)
        steps += 1
        if steps == 5:
            raise StopError

    with pytest.raises(StopError), RunLog(path, world, sim.sensor, CONFIGS[0]) as log:
        simulate_world(world, [CONFIGS[0]], [0], SETTINGS, sim, recorder=cut)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mcap"]
    assert path.read_bytes() == b"earlier"
    with RunLog(path, world, sim.sensor, CONFIGS[0]) as log:
        simulate_world(world, [CONFIGS[0]], [0], SETTINGS, sim, recorder=log)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mcap"]
    assert len(read_topic(path, "/scan")) == log.steps == 20


def test_a_log_of_one_run_of_a_batch_and_byte_identical_logs(tmp_path: Path) -> None:
    world, sim = _world_for(1.0)
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    with RunLog(a, world, sim.sensor, CONFIGS[1], run=3) as log:  # config 1, seed 5
        batch = simulate_world(world, CONFIGS[:2], [5, 7, 11], SETTINGS, sim, recorder=log)
    assert (batch[3].config, batch[3].seed) == (1, 5)
    with RunLog(b, world, sim.sensor, CONFIGS[1]) as log:
        simulate_world(world, [CONFIGS[1]], [5], SETTINGS, sim, recorder=log)
    assert a.read_bytes() == b.read_bytes()


def test_record_runs_refuses_a_configuration_it_was_not_given(tmp_path: Path) -> None:
    world, sim = _world_for(1.0)
    with pytest.raises(ConfigError, match="configuration 3 is not one of the 3 given"):
        record_runs(world, CONFIGS, [(3, 0)], SETTINGS, sim, tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_a_sweep_with_the_logged_goal_measures_the_runs_own_decisions(logged: Logged, tmp_path: Path) -> None:
    """``sweep --goal-topic /goal_pose`` decides about the goal as the run did: its jitter (mean
    |heading change| between consecutive frames with a heading) is that of the decisions the run
    logged. ``--safety-distance`` at the controller's ``d_stop`` blocks what the loop blocks."""
    for (c, _seed), path in zip(logged.wanted, logged.paths, strict=True):
        cfg = CONFIGS[c]
        args = ["--kernel", cfg.kernel.label, "--alpha", f"{cfg.alpha:g}", "--beta", f"{cfg.beta:g}"]
        out = tmp_path / f"sweep{c}"
        _cli(
            tmp_path,
            "sweep",
            path,
            *args,
            "--goal-topic",
            "/goal_pose",
            "--safety-distance",
            "0.3",
            "-o",
            out,
        )
        with (out / "results.csv").open(newline="") as f:
            pooled = [r for r in csv.DictReader(f) if r["log"] == "(pooled)"]
        made = [json.loads(m.data) for m in read_topic(path, "/pcavoid/decision")]
        heading = [None if d["blocked"] else d["heading_deg"] for d in made]
        deltas = [abs(b - a) for a, b in itertools.pairwise(heading) if a is not None and b is not None]
        assert float(pooled[0]["jitter_mean_deg"]) == pytest.approx(sum(deltas) / len(deltas), abs=1e-3)
        assert float(pooled[0]["blocked_rate"]) == pytest.approx(heading.count(None) / len(heading))
        assert pooled[0]["rank_by"] == "path_contact_rate"
        assert 0.0 <= float(pooled[0]["path_contact_rate"]) <= 1.0
