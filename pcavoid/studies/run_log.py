"""A simulated run as a real log: MCAP, ros2msg/CDR, read by ``pcavoid info``/``replay``/``report``.

One :class:`RunLog` records one run of :func:`pcavoid.sim.loop.simulate_world` (it is the
loop's recorder). Per step, at log time ``start_ns + step time``:

- the sensor: ``sensor_msgs/msg/LaserScan`` on ``/scan`` (frame ``laser``), or for a sonar
  ring one ``sensor_msgs/msg/Range`` per sensor on ``/sonar/<i>`` (frame ``sonar_<i>``);
- ``/tf``: ``odom -> base_link``, the ground-truth pose the step sensed from;
- ``/cmd_vel`` (``geometry_msgs/msg/Twist``): the velocities the step commanded (after the limits);
- ``/pcavoid/decision`` (JSON, with a JSON schema): the sector, heading and blocked flag chosen.

Once at the start: ``/tf_static`` (``base_link -> laser``, identity; or ``base_link -> sonar_<i>``
at each sensor's yaw), ``/world`` (``foxglove.SceneUpdate`` in ``odom``, protobuf: the
obstacles as grey cylinders and lines, the goal's tolerance disc in green, the start pose as
an arrow; Foxglove and Lichtblick's 3D panel draw it under the scan), and ``/goal_pose``
(``geometry_msgs/msg/PoseStamped`` in ``odom``), repeated once a second. :meth:`RunLog.close`
with the run's result adds ``/pcavoid/run`` (JSON): the outcome, time, path length and contact
point. The file is written under a
temporary name and renamed on close: a run cut off leaves no log
(:class:`pcavoid.outputs.files.PartialFile`), by pcavoid's one MCAP writer
(:mod:`pcavoid.outputs.foxglove.chunks`, as ``decisions.mcap``: zstd chunks of about 4 MiB).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Final

import numpy as np

from pcavoid.core.engine import Config, Settings
from pcavoid.core.records import Scan
from pcavoid.errors import ConfigError
from pcavoid.io.writers import LaserScanSerializer, MessageSerializer, transform_stamped, yaw_quaternion
from pcavoid.outputs.files import PartialFile, sim_log_name
from pcavoid.outputs.foxglove.chunks import ChunkedMcap, MessageChunks
from pcavoid.outputs.foxglove.protobuf import file_descriptor_set
from pcavoid.outputs.foxglove.schema import ODOM_FRAME, WORLD_TOPIC
from pcavoid.outputs.foxglove.world_scene import world_scene
from pcavoid.sim.loop import RunResult, SimSettings, StepRecord, simulate_world
from pcavoid.sim.sensors import Laser, Sensor, SonarRing
from pcavoid.sim.world import World

#: 2024-01-01T00:00:00Z: every simulated log starts here (logs are byte-for-byte deterministic).
START_NS: Final = 1_704_067_200_000_000_000
ODOM: Final = ODOM_FRAME
BASE: Final = "base_link"
LASER_FRAME: Final = "laser"
SCAN_TOPIC: Final = "/scan"
DECISION_TOPIC: Final = "/pcavoid/decision"
RUN_TOPIC: Final = "/pcavoid/run"
ULTRASOUND: Final = 0

_NUMBER: Final[dict[str, Any]] = {"type": ["number", "null"]}  # null: not a finite number
_DECISION_PROPERTIES: Final[dict[str, Any]] = {
    "step": {"type": "integer"},
    "time_s": {"type": "number"},
    "config": {"type": "string", "description": "the configuration's label"},
    "sector": {"type": "integer", "description": "index of the chosen sector"},
    "heading_deg": {**_NUMBER, "description": "chosen heading in the robot frame"},
    "blocked": {"type": "boolean"},
    "v": {**_NUMBER, "description": "linear velocity, m/s"},
    "w": {**_NUMBER, "description": "angular velocity, rad/s"},
    "goal_bearing_deg": {**_NUMBER, "description": "the goal's bearing in the robot frame"},
}
DECISION_SCHEMA: Final[dict[str, Any]] = {
    "title": "pcavoid decision",
    "description": "One closed-loop step: the sector the avoider chose and the command it gave.",
    "type": "object",
    "properties": _DECISION_PROPERTIES,
    "required": list(_DECISION_PROPERTIES),
}
RUN_SCHEMA: Final[dict[str, Any]] = {
    "title": "pcavoid run",
    "description": "How a closed-loop run ended.",
    "type": "object",
    "properties": {
        "world": {"type": "string"},
        "config": {"type": "string"},
        "seed": {"type": "integer"},
        "outcome": {"enum": ["success", "collision", "timeout"]},
        "time_s": {"type": "number"},
        "path_m": {"type": "number"},
        "score": {"type": "number"},
        "steps": {"type": "integer"},
        "contact": {"type": ["array", "null"], "items": {"type": "number"}},
        "final_pose": {"type": "array", "items": {"type": "number"}},
    },
    "required": ["world", "config", "seed", "outcome", "time_s", "path_m", "steps"],
}


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


class RunLog:
    """The MCAP log of one run: pass it as ``simulate_world(..., recorder=log)``.

    Args:
        path: the log to write (made on :meth:`close`; until then a hidden ``.partial`` file
            beside it holds the messages).
        world: the world driven through (its goal is logged).
        sensor: the simulated sensor (its geometry is logged with every reading).
        config: the run's configuration (its label goes with every decision).
        run: which run of the steps to record: the index into the world's runs, as
            :attr:`StepRecord.runs` holds them (0 when ``simulate_world`` runs one).
        start_ns: log time of step 0, integer ns since the epoch.
        goal_period_s: ``/goal_pose`` is repeated this often (simulated seconds).
        metadata: written as the MCAP metadata record ``pcavoid.run`` (strings).

    Use it as a context manager: leaving the block by an exception removes the partial file;
    leaving it normally closes the log (unless :meth:`close` did already).
    """

    def __init__(
        self,
        path: str | Path,
        world: World,
        sensor: Sensor,
        config: Config,
        *,
        run: int = 0,
        start_ns: int = START_NS,
        goal_period_s: float = 1.0,
        metadata: dict[str, str] | None = None,
    ) -> None:
        if not (goal_period_s > 0 and math.isfinite(goal_period_s)):
            raise ConfigError(f"the goal's repeat period must be a positive time, got {goal_period_s}")
        self.path = Path(path)
        self.world = world
        self.sensor = sensor
        self.config = config
        self.run = run
        self.start_ns = int(start_ns)
        self.goal_period_ns = round(goal_period_s * 1e9)
        self.steps = 0
        self._next_goal_ns = self.start_ns
        self._last_ns: int | None = None
        self._closed = False
        self._file = PartialFile(self.path)
        try:
            self._mcap = ChunkedMcap(self._file.stream, "pcavoid", profile="ros2")
            self._writer = MessageChunks(self._mcap)
            self._sequence: dict[int, int] = {}
            self._ser: dict[str, MessageSerializer] = {}
            self._schemas: dict[str, int] = {}
            self._scan_ser = LaserScanSerializer("cdr")
            tf = self._serializer("tf2_msgs/msg/TFMessage")
            self._t = tf.types
            self._ch_tf_static = self._ros_channel("/tf_static", "tf2_msgs/msg/TFMessage")
            self._ch_tf = self._ros_channel("/tf", "tf2_msgs/msg/TFMessage")
            self._ch_goal = self._ros_channel("/goal_pose", "geometry_msgs/msg/PoseStamped")
            self._ch_cmd = self._ros_channel("/cmd_vel", "geometry_msgs/msg/Twist")
            self._ch_decision = self._json_channel(DECISION_TOPIC, "pcavoid.Decision", DECISION_SCHEMA)
            self._ch_run = self._json_channel(RUN_TOPIC, "pcavoid.Run", RUN_SCHEMA)
            if isinstance(sensor, SonarRing):
                self._ch_sensor = [
                    self._ros_channel(f"/sonar/{i}", "sensor_msgs/msg/Range") for i in range(sensor.count)
                ]
            else:
                schema = self._writer.register_schema(
                    name="sensor_msgs/msg/LaserScan", encoding="ros2msg", data=self._scan_ser.msgdef.encode()
                )
                self._ch_sensor = [self._writer.register_channel(SCAN_TOPIC, "cdr", schema)]
            if metadata:
                self._mcap.metadata("pcavoid.run", metadata)
            self._write_static()
            self._write_world()
        except BaseException:
            self.abort()
            raise

    # -- channels and messages --------------------------------------------------------------

    def _serializer(self, msgtype: str) -> MessageSerializer:
        ser = self._ser.get(msgtype)
        if ser is None:
            ser = self._ser[msgtype] = MessageSerializer(msgtype, self._scan_ser.store)  # one typestore
        return ser

    def _ros_channel(self, topic: str, msgtype: str) -> int:
        ser = self._serializer(msgtype)
        schema = self._schemas.get(msgtype)
        if schema is None:
            schema = self._schemas[msgtype] = self._writer.register_schema(
                name=msgtype, encoding="ros2msg", data=ser.msgdef.encode()
            )
        return self._writer.register_channel(topic, "cdr", schema)

    def _json_channel(self, topic: str, name: str, schema: dict[str, Any]) -> int:
        sid = self._writer.register_schema(
            name=name, encoding="jsonschema", data=json.dumps(schema, sort_keys=True).encode()
        )
        return self._writer.register_channel(topic, "json", sid)

    def _add(self, channel: int, time_ns: int, data: bytes) -> None:
        seq = self._sequence.get(channel, 0)
        self._sequence[channel] = seq + 1
        self._writer.add_message(channel, log_time=time_ns, data=data, publish_time=time_ns, sequence=seq)

    def _ros(self, channel: int, msgtype: str, time_ns: int, msg: Any) -> None:
        self._add(channel, time_ns, self._ser[msgtype](msg))

    def _json(self, channel: int, time_ns: int, fields: dict[str, Any]) -> None:
        self._add(channel, time_ns, json.dumps(fields, allow_nan=False, separators=(",", ":")).encode())

    def _header(self, time_ns: int, frame_id: str) -> Any:
        sec, nanosec = divmod(time_ns, 1_000_000_000)
        return self._t["std_msgs/msg/Header"](
            stamp=self._t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame_id
        )

    def _transform(self, time_ns: int, parent: str, child: str, x: float, y: float, yaw: float) -> Any:
        return transform_stamped(self._t, time_ns, parent, child, (x, y, 0.0), yaw_quaternion(yaw))

    def _write_static(self) -> None:
        t0 = self.start_ns
        if isinstance(self.sensor, SonarRing):
            mounts = [(f"sonar_{i}", float(yaw)) for i, yaw in enumerate(self.sensor.axes.tolist())]
        else:
            mounts = [(LASER_FRAME, 0.0)]
        transforms = [self._transform(t0, BASE, child, 0.0, 0.0, yaw) for child, yaw in mounts]
        msg = self._t["tf2_msgs/msg/TFMessage"](transforms=transforms)
        self._ros(self._ch_tf_static, "tf2_msgs/msg/TFMessage", t0, msg)

    def _write_world(self) -> None:
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

        data = file_descriptor_set(SceneUpdate)
        sid = self._writer.register_schema(name="foxglove.SceneUpdate", encoding="protobuf", data=data)
        channel = self._writer.register_channel(WORLD_TOPIC, "protobuf", sid)
        self._add(channel, self.start_ns, world_scene(self.world, self.start_ns))

    def _write_goal(self, time_ns: int) -> None:
        t = self._t
        gx, gy = self.world.goal
        msg = t["geometry_msgs/msg/PoseStamped"](
            header=self._header(time_ns, ODOM),
            pose=t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=float(gx), y=float(gy), z=0.0),
                orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            ),
        )
        self._ros(self._ch_goal, "geometry_msgs/msg/PoseStamped", time_ns, msg)

    # -- the recorder ---------------------------------------------------------------------------

    def __call__(self, record: StepRecord) -> None:
        """Log this run's part of one step (nothing when the run is not among ``record.runs``)."""
        if self._closed:
            raise RuntimeError(f"{self.path}: the log is closed")
        rows = np.flatnonzero(np.asarray(record.runs) == self.run)
        if rows.size == 0:
            return
        i = int(rows[0])
        time_ns = self.start_ns + round(record.time_s * 1e9)
        if self._last_ns is not None and time_ns <= self._last_ns:
            raise ValueError(f"{self.path}: step {record.step} is not later than the step before")
        self._last_ns = time_ns
        x, y, yaw = (float(c) for c in record.poses[i])
        if time_ns >= self._next_goal_ns:
            self._write_goal(time_ns)
            self._next_goal_ns = time_ns + self.goal_period_ns
        tf = self._t["tf2_msgs/msg/TFMessage"](transforms=[self._transform(time_ns, ODOM, BASE, x, y, yaw)])
        self._ros(self._ch_tf, "tf2_msgs/msg/TFMessage", time_ns, tf)
        self._write_sensor(time_ns, np.asarray(record.readings[i], dtype=np.float32))
        v, w = float(record.v[i]), float(record.w[i])
        t = self._t
        twist = t["geometry_msgs/msg/Twist"](
            linear=t["geometry_msgs/msg/Vector3"](x=v, y=0.0, z=0.0),
            angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=w),
        )
        self._ros(self._ch_cmd, "geometry_msgs/msg/Twist", time_ns, twist)
        self._json(
            self._ch_decision,
            time_ns,
            {
                "step": int(record.step),
                "time_s": float(record.time_s),
                "config": self.config.label,
                "sector": int(record.sector[i]),
                "heading_deg": _finite(math.degrees(float(record.heading[i]))),
                "blocked": bool(record.blocked[i]),
                "v": _finite(v),
                "w": _finite(w),
                "goal_bearing_deg": _finite(math.degrees(float(record.goal_bearing[i]))),
            },
        )
        self.steps += 1

    def _write_sensor(self, time_ns: int, readings: np.ndarray[Any, np.dtype[np.float32]]) -> None:
        sensor = self.sensor
        if isinstance(sensor, SonarRing):
            t = self._t
            fov = math.radians(sensor.cone_deg)
            for k, value in enumerate(readings.tolist()):
                msg = t["sensor_msgs/msg/Range"](
                    header=self._header(time_ns, f"sonar_{k}"),
                    radiation_type=ULTRASOUND,
                    field_of_view=fov,
                    min_range=sensor.range_min,
                    max_range=sensor.range_max,
                    range=value,
                )
                self._ros(self._ch_sensor[k], "sensor_msgs/msg/Range", time_ns, msg)
            return
        assert isinstance(sensor, Laser)
        scan = Scan(
            topic=SCAN_TOPIC,
            time_ns=time_ns,
            stamp_ns=time_ns,
            frame_id=LASER_FRAME,
            angle_min=sensor.angle_min,
            angle_increment=sensor.increment,
            range_min=sensor.range_min,
            range_max=sensor.range_max,
            ranges=readings,
        )
        self._add(self._ch_sensor[0], time_ns, self._scan_ser(scan))

    # -- closing ----------------------------------------------------------------------------------

    def close(self, result: RunResult | None = None) -> Path:
        """Finish the log and move it to :attr:`path`; with ``result``, log how the run ended."""
        if self._closed:
            return self.path
        try:
            if result is not None:
                end_ns = self.start_ns + round(result.time_s * 1e9)
                if self._last_ns is not None:
                    end_ns = max(end_ns, self._last_ns)
                self._json(
                    self._ch_run,
                    end_ns,
                    {
                        "world": result.world,
                        "config": self.config.label,
                        "seed": result.seed,
                        "outcome": result.outcome.value,
                        "time_s": result.time_s,
                        "path_m": result.path_m,
                        "score": result.score,
                        "steps": result.steps,
                        "contact": None if result.contact is None else list(result.contact),
                        "final_pose": [float(c) for c in result.trace[-1]],
                    },
                )
            self._writer.flush()
            self._mcap.finish()
            self._file.commit()
        except OSError as err:
            self.abort()
            raise OSError(err.errno, err.strerror or str(err), str(self.path)) from err
        except BaseException:
            self.abort()
            raise
        self._closed = True
        return self.path

    def abort(self) -> None:
        """Drop the log: the partial file is removed, and :attr:`path` is left as it was."""
        self._closed = True
        if hasattr(self, "_mcap"):
            self._mcap.abort()
        self._file.discard()

    def __enter__(self) -> RunLog:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, err: BaseException | None, tb: TracebackType | None
    ) -> None:
        if kind is None:
            self.close()
        else:
            self.abort()


def record_runs(
    world: World,
    configs: Sequence[Config],
    seeds_by_config: Sequence[tuple[int, int]],
    settings: Settings,
    sim: SimSettings,
    folder: Path,
) -> list[Path]:
    """Run again, alone and with a :class:`RunLog` each, the runs ``(config index, seed)`` of
    ``world``; their logs ``<folder>/run_<world>_c<config>_s<seed>.mcap``
    (:func:`pcavoid.outputs.files.sim_log_name`; the folder must exist).

    A run is deterministic per seed and independent of the runs stepped with it, so each log
    holds the very run a lockstep batch made.
    """
    folder = Path(folder)
    paths = []
    for c, seed in seeds_by_config:
        if not 0 <= c < len(configs):
            raise ConfigError(f"configuration {c} is not one of the {len(configs)} given")
        cfg = configs[c]
        path = folder / sim_log_name(world.name, c, seed)
        meta = {
            "world": world.name,
            "world_index": str(world.index),
            "config": cfg.label,
            "config_index": str(c),
            "seed": str(seed),
            "sensor": type(sim.sensor).__name__,
            "alignment": settings.eq1_alignment(goal=True).value,  # eq. 1's, about the goal
        }
        with RunLog(path, world, sim.sensor, cfg, metadata=meta) as log:
            (result,) = simulate_world(world, [cfg], [seed], settings, sim, recorder=log)
            log.close(result)
        paths.append(path)
    return paths
