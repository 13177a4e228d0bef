"""``pcavoid replay LOG -o decisions.mcap``, read by a real client: the TypeScript ``@mcap/core``
reader and ``protobufjs``, as Foxglove and Lichtblick read MCAP (tests/node/read_mcap.js).

The Node check runs ``npm ci`` into a temporary copy of tests/node (or uses its node_modules
when present) and skips with the reason where Node or npm is missing or the registry cannot be
reached. The rest (atomic output, sonar rings, start-up) needs only Python.
"""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from pcavoid_cli.main import main

from tests.conftest import REPO, npm_ci, run_python

NODE_DIR = REPO / "tests" / "node"
NPM_TIMEOUT_S = 120
NODE_MODULES = ("@mcap/core", "protobufjs", "@foxglove/wasm-zstd")


def _replay(log: Path, out: Path, *args: str) -> None:
    result = CliRunner().invoke(main, ["replay", str(log), "-o", str(out), *args])
    assert result.exit_code == 0, result.output
    assert f"to {out}" in result.output


@pytest.fixture(scope="module")
def node_reader(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The folder of read_mcap.js with its node_modules installed from the lock file."""
    return npm_ci(NODE_DIR, ("read_mcap.js",), NODE_MODULES, tmp_path_factory.mktemp("node"), NPM_TIMEOUT_S)


@pytest.fixture(scope="module")
def replayed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """corridor.mcap replayed under two configurations, as MCAP and as the CSV table."""
    out = tmp_path_factory.mktemp("fox")
    log = REPO / "sample_logs" / "corridor.mcap"
    args = ("--kernel", "greedy", "--kernel", "gaussian", "--safety-distance", "11.9")  # a few frames blocked
    _replay(log, out / "decisions.mcap", *args)
    _replay(log, out / "decisions.csv", *args)
    return out / "decisions.mcap", out / "decisions.csv"


def _read_with_node(reader_dir: Path, mcap: Path) -> dict[str, Any]:
    node = shutil.which("node")
    assert node is not None
    done = subprocess.run(
        [node, str(reader_dir / "read_mcap.js"), str(mcap)], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    summary: dict[str, Any] = json.loads(done.stdout)
    return summary


def test_foxglove_and_lichtblick_read_a_kept_run_log(node_reader: Path, tmp_path: Path) -> None:
    """A simulated run's log comes from the same chunk writer (pcavoid.outputs.foxglove.chunks):
    @mcap/core reads every message of every topic, its world decodes as protobuf, its JSON too."""
    from pcavoid.core import Config, Settings, parse_kernel
    from pcavoid.sim.loop import SimSettings
    from pcavoid.sim.world import generate_world
    from pcavoid.studies.run_log import record_runs

    configs = [Config(parse_kernel("gaussian"))]
    world = generate_world(3, fill=0.08)
    (path,) = record_runs(world, configs, [(0, 1)], Settings(), SimSettings(), tmp_path)
    summary = _read_with_node(node_reader, path)
    assert (summary["library"], summary["profile"]) == ("pcavoid", "ros2")
    with path.open("rb") as f:
        counts: dict[str, int] = {}
        for _, channel, _ in make_reader(f).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    topics = summary["topics"]
    assert {t: v["count"] for t, v in topics.items()} == counts
    assert {"/scan", "/tf", "/world", "/pcavoid/decision", "/pcavoid/run"} <= set(counts)
    (entity,) = topics["/world"]["sample"]["entities"]
    assert (entity["frame_id"], entity["id"]) == ("odom", "world")
    assert [r["step"] for r in topics["/pcavoid/decision"]["records"]] == list(range(counts["/scan"]))


def _validate(record: dict[str, Any], schema: dict[str, Any]) -> None:
    """``record`` against its JSON schema: with jsonschema where installed, else by hand."""
    try:
        import jsonschema  # type: ignore[import-untyped]
    except ImportError:
        types: dict[str, type | tuple[type, ...]] = {
            "integer": int,
            "number": (int, float),
            "string": str,
            "array": list,
            "null": type(None),
        }
        assert set(record) <= set(schema["properties"])
        for name in schema["required"]:
            assert name in record, name
            prop = schema["properties"][name]
            if "enum" in prop:
                assert record[name] in prop["enum"]
                continue
            allowed = prop["type"] if isinstance(prop["type"], list) else [prop["type"]]
            assert isinstance(record[name], tuple(types[t] for t in allowed)), (name, record[name])
        return
    jsonschema.validate(record, schema)


def test_foxglove_and_lichtblick_read_every_message(node_reader: Path, replayed: tuple[Path, Path]) -> None:
    mcap, table = replayed
    summary = _read_with_node(node_reader, mcap)
    topics = summary["topics"]
    with (REPO / "sample_logs" / "corridor.mcap").open("rb") as f:
        source_times = [str(m.log_time) for _, _, m in make_reader(f).iter_messages(topics=["/scan"])]
    with table.open(newline="") as f:
        rows = list(csv.DictReader(f))
    configs = sorted({int(r["config"]) for r in rows})
    assert configs == [0, 1]
    assert {r["status"] for r in rows} == {"ok", "blocked"}
    frames = len(source_times)
    assert frames == 200
    assert len(rows) == frames * len(configs)
    stamps = [r["stamp_ns"] for r in rows if r["config"] == "0"]

    expected = {"/scan", "/tf_static"} | {
        f"/pcavoid/c{c}/{k}" for c in configs for k in ("scene", "decision")
    }
    assert set(topics) == expected
    scan = topics["/scan"]
    assert (scan["schema"], scan["schemaEncoding"], scan["messageEncoding"]) == (
        "foxglove.LaserScan",
        "protobuf",
        "protobuf",
    )
    assert {"timestamp", "frame_id", "pose", "start_angle", "end_angle", "ranges"} <= set(scan["fields"])
    assert scan["sample"]["frame_id"] == "base_laser"
    assert len(scan["sample"]["ranges"]) == 360
    assert scan["logTimes"] == source_times  # log times are the original log's
    assert scan["stamps"] == stamps  # the scan's timestamp is its header stamp
    tf = topics["/tf_static"]
    assert (tf["schema"], tf["count"]) == ("foxglove.FrameTransforms", 1)
    transform = tf["sample"]["transforms"][0]
    assert (transform["parent_frame_id"], transform["child_frame_id"]) == ("base_link", "base_laser")

    for c in configs:
        mine = [r for r in rows if r["config"] == str(c)]
        scene = topics[f"/pcavoid/c{c}/scene"]
        assert (scene["schema"], scene["count"]) == ("foxglove.SceneUpdate", frames)
        assert scene["logTimes"] == source_times
        assert scene["stamps"] == stamps
        entity = scene["sample"]["entities"][0]
        assert {"timestamp", "frame_id", "id", "arrows", "spheres"} <= set(entity)
        assert entity["frame_id"] == "base_link"
        assert {"pose", "shaft_length", "head_length", "color"} <= set(entity["arrows"][0])

        decision = topics[f"/pcavoid/c{c}/decision"]
        assert (decision["schema"], decision["schemaEncoding"], decision["messageEncoding"]) == (
            "pcavoid.Decision",
            "jsonschema",
            "json",
        )
        assert decision["count"] == frames
        assert decision["logTimes"] == source_times
        for record, row in zip(decision["records"], mine, strict=True):
            _validate(record, decision["schemaData"])
            assert record["sector"] == int(row["sector"])
            assert record["heading_deg"] == pytest.approx(float(row["heading_deg"]), abs=1e-3)
            assert record["status"] == row["status"]
            assert len(record["r"]) == len(record["p"]) == len(record["q"]) == 36  # 180 deg / 5 deg
        assert summary["messageStartTime"] == source_times[0]
        assert summary["messageEndTime"] == source_times[-1]


def _channels(path: Path) -> dict[str, tuple[str, int]]:
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    counts = summary.statistics.channel_message_counts
    return {ch.topic: (summary.schemas[ch.schema_id].name, counts[i]) for i, ch in summary.channels.items()}


def test_blocked_frames_carry_a_marker(replayed: tuple[Path, Path]) -> None:
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    mcap, table = replayed
    with table.open(newline="") as f:
        blocked = [r["status"] == "blocked" for r in csv.DictReader(f) if r["config"] == "0"]
    spheres = []
    with mcap.open("rb") as f:
        for _, _, message in make_reader(f).iter_messages(topics=["/pcavoid/c0/scene"]):
            update = SceneUpdate.FromString(message.data)
            entity = update.entities[0]
            spheres.append(len(entity.spheres) == 1)
            assert len(entity.arrows) == 1  # a blocked frame still shows its chosen heading
    assert spheres == blocked
    assert any(blocked)


def test_a_sonar_ring_has_no_scan_to_relog(tmp_path: Path) -> None:
    out = tmp_path / "sonar.mcap"
    _replay(REPO / "sample_logs" / "sonar_ring.bag", out)
    channels = _channels(out)
    assert not any(schema == "foxglove.LaserScan" for schema, _ in channels.values())
    assert "/tf_static" not in channels
    frames = channels["/pcavoid/c0/decision"][1]
    assert frames > 0
    assert channels["/pcavoid/c0/scene"] == ("foxglove.SceneUpdate", frames)


def test_a_failed_replay_leaves_no_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 64)
    out = tmp_path / "out.mcap"
    out.write_bytes(b"earlier")
    result = CliRunner().invoke(main, ["replay", str(bad), "-o", str(out)])
    assert result.exit_code != 0
    assert out.read_bytes() == b"earlier"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.mcap", "out.mcap"]


def test_csv_replay_start_up_loads_no_protobuf() -> None:
    done = run_python(
        "import sys, pcavoid.outputs.registry\n"
        "assert '.mcap' in pcavoid.outputs.registry.SINKS\n"
        "print(sorted(m for m in sys.modules if m.startswith(('google.protobuf', 'foxglove'))))"
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def _decisions(path: Path, topic: str) -> list[dict[str, Any]]:
    with path.open("rb") as f:
        return [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=[topic])]


def test_decision_records_carry_the_evaluators_p_and_q(replayed: tuple[Path, Path]) -> None:
    from pcavoid.core import config_grid, parse_kernel
    from pcavoid.core.engine import Evaluator, GroupWork, Settings
    from pcavoid.frames.pipeline import open_frames
    from pcavoid.frames.spec import DEFAULT_SOURCE
    from pcavoid.outputs.foxglove.schema import DECISION_SCHEMA

    mcap, _ = replayed
    configs = config_grid([parse_kernel("greedy"), parse_kernel("gaussian")])
    evaluator = Evaluator(configs, Settings(safety_distance=11.9))
    expected: dict[int, list[tuple[list[float], list[float]]]] = {0: [], 1: []}
    works: list[GroupWork] = []
    log = REPO / "sample_logs" / "corridor.mcap"
    with open_frames(log, DEFAULT_SOURCE, batch_frames=64) as frames:
        for batch in frames:
            works.clear()
            evaluator.evaluate(batch, observe=works.append)
            for c, (g, a, k) in enumerate(evaluator.slots):
                work = works[g]
                expected[c] += zip(work.p[a].tolist(), work.q[k, a].tolist(), strict=True)
    for c in (0, 1):
        records = _decisions(mcap, f"/pcavoid/c{c}/decision")
        assert len(records) == len(expected[c]) == 200
        for record, (p, q) in zip(records, expected[c], strict=True):
            _validate(record, DECISION_SCHEMA)
            # P and Q to 9 decimals (PQ_DECIMALS); q_max and margin too, so q[sector] is q_max
            assert record["p"] == pytest.approx(p, rel=0, abs=5.01e-10)
            assert record["q"] == pytest.approx(q, rel=0, abs=5.01e-10)
            assert sum(record["q"]) == pytest.approx(1.0)
            assert sum(record["p"]) == pytest.approx(1.0)
            if record["status"] == "ok":
                assert record["q"][record["sector"]] == max(record["q"])  # the chosen sector's Q is the top
                assert record["q"][record["sector"]] == record["q_max"]


def test_numbers_decode_to_the_same_doubles() -> None:
    import numpy as np

    from pcavoid.outputs.foxglove.json_fields import array_rows, as_text, number_fields

    rng = np.random.default_rng(7)
    values = np.concatenate(
        [
            rng.random(2000),
            rng.random(1000) * 10.0 ** rng.integers(-320, 300, 1000),
            -rng.random(100) * 1e5,
            [
                0.0,
                1.0,
                0.1,
                9.999999999999999e22,
                1e-310,
                5e-324,
                1.7976931348623157e308,
                np.nan,
                np.inf,
                -np.inf,
            ],
            10.0 ** np.arange(-300, 300),
            np.nextafter(10.0 ** np.arange(-300, 300), 0),
        ]
    )
    expected = [v if np.isfinite(v) else None for v in values.tolist()]
    assert json.loads("[" + ",".join(as_text(number_fields(values))) + "]") == expected
    rows = as_text(array_rows(number_fields(values[: 50 * 64].reshape(50, 64))))
    assert [x for row in rows for x in json.loads(row)] == expected[: 50 * 64]


def test_fixed_point_numbers() -> None:
    import numpy as np

    from pcavoid.outputs.foxglove.json_fields import as_text, fixed_fields

    rng = np.random.default_rng(3)
    values = np.concatenate(
        [
            rng.random(3000),
            -rng.random(100) * 50,
            rng.random(100) * 1e6,
            [0.0, 1.0, -0.0, np.nan, np.inf, -np.inf],
        ]
    )
    for decimals in (0, 3, 4, 9):
        fields = fixed_fields(values, decimals)
        assert fields.shape[:-1] == values.shape
        texts = as_text(fields)
        assert len({len(t) for t in texts}) == 1  # one width, right-aligned
        got = json.loads("[" + ",".join(texts) + "]")
        for text, x, y in zip(texts, values.tolist(), got, strict=True):
            if not np.isfinite(x):
                assert y is None and text.strip() == "null"
            else:
                assert abs(y - x) <= 0.5001 * 10.0**-decimals + 1e-15 * abs(x)
                assert y == float(text) and ("." in text) == (decimals > 0)
    huge = np.array([1e300, -2.5e19, 0.5])  # beyond 64-bit fixed point: exact (17 digits) instead
    assert json.loads("[" + ",".join(as_text(fixed_fields(huge, 9))) + "]") == huge.tolist()


def test_the_schemas_are_mcap_protobufs_and_the_writer_loads_no_mcap_writer() -> None:
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.LaserScan_pb2 import LaserScan
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from mcap_protobuf.schema import build_file_descriptor_set

    from pcavoid.outputs.foxglove.protobuf import file_descriptor_set

    for cls in (LaserScan, FrameTransforms, SceneUpdate):
        assert file_descriptor_set(cls) == build_file_descriptor_set(cls).SerializeToString()
    code = "import sys, pcavoid.outputs.foxglove.writer; print('mcap.writer' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"  # 30 ms of every -o d.mcap
