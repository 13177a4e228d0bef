"""foxglove.LaserScan in MCAP, JSON and protobuf encoded as Foxglove defines them, with the real writers."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from pcavoid_cli.main import main

from pcavoid.core import BatchResult, Settings, config_grid, parse_kernel
from pcavoid.frames.spec import RunSpec
from pcavoid.jobs.replay import replay

T0 = 1_700_000_000_000_000_000
N = 181


def _ranges() -> list[float]:
    r = np.full(N, 1.0)
    r[150:160] = 8.0  # open at about +60..+70 deg
    return [float(x) for x in r]


def _json_log(path: Path, yaw: float = 0.0) -> None:
    from mcap.writer import Writer

    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        sid = w.register_schema("foxglove.LaserScan", "jsonschema", json.dumps({"type": "object"}).encode())
        cid = w.register_channel("/scan", "json", sid)
        for k in range(4):
            msg = {
                "timestamp": {"sec": 1700000000, "nsec": k},
                "frame_id": "laser",
                "pose": {
                    "position": {"x": 0, "y": 0, "z": 0},
                    "orientation": {"x": 0, "y": 0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)},
                },
                "start_angle": -math.pi / 2,
                "end_angle": math.pi / 2,
                "ranges": _ranges(),
                "intensities": [],
            }
            w.add_message(cid, log_time=T0 + k, data=json.dumps(msg).encode(), publish_time=T0 + k)
        w.finish()  # type: ignore[no-untyped-call]


def _protobuf_log(path: Path) -> None:
    from foxglove_schemas_protobuf.LaserScan_pb2 import LaserScan
    from mcap_protobuf.writer import Writer

    with path.open("wb") as f, Writer(f) as w:
        for k in range(4):
            msg = LaserScan(
                frame_id="laser", start_angle=-math.pi / 2, end_angle=math.pi / 2, ranges=_ranges()
            )
            msg.timestamp.seconds, msg.timestamp.nanos = 1700000000, k
            msg.pose.orientation.w = 1.0
            w.write_message("/scan", msg, log_time=T0 + k, publish_time=T0 + k)


def _headings(path: Path) -> list[float]:
    results: list[BatchResult] = []
    replay(
        path, RunSpec(config_grid([parse_kernel("greedy")], betas=[0.0]), Settings()), sinks=[results.append]
    )
    return [round(math.degrees(float(h)), 1) for r in results for h in r.heading[0]]


@pytest.mark.parametrize("write", [_json_log, _protobuf_log])
def test_foxglove_laserscan_round_trip(tmp_path: Path, write: object) -> None:
    p = tmp_path / "fox.mcap"
    write(p)  # type: ignore[operator]
    assert _headings(p) == [62.5] * 4
    result = CliRunner().invoke(main, ["info", str(p)])
    assert result.exit_code == 0 and "/scan" in result.stdout and "181" in result.stdout


def test_the_pose_turns_the_foxglove_scan(tmp_path: Path) -> None:
    p = tmp_path / "fox.mcap"
    _json_log(p, yaw=-math.radians(60))
    assert _headings(p) == [2.5] * 4


def test_an_unknown_encoding_names_itself(tmp_path: Path) -> None:
    from mcap.writer import Writer

    p = tmp_path / "flat.mcap"
    with p.open("wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        sid = w.register_schema("foxglove.LaserScan", "flatbuffer", b"\x00")
        cid = w.register_channel("/scan", "flatbuffer", sid)
        w.add_message(cid, log_time=T0, data=b"\x00" * 8, publish_time=T0)
        w.finish()  # type: ignore[no-untyped-call]
    result = CliRunner().invoke(main, ["replay", str(p)])
    assert result.exit_code == 1
    assert "message encoding 'flatbuffer' of foxglove.LaserScan is not supported" in result.stderr
