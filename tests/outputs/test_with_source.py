"""``pcavoid replay LOG -o d.mcap --with-source``: one file with the replay's topics and every
other topic of the log, copied unchanged; and the layout written beside it."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from pcavoid_cli.main import main

from pcavoid.outputs.foxglove.layout import layout_path
from tests.conftest import REPO

SAMPLES = REPO / "sample_logs"


def _run(*args: str) -> str:
    result = CliRunner().invoke(main, list(args))
    assert result.exit_code == 0, result.output
    return result.output


def _topics(path: Path) -> tuple[dict[str, tuple[str | None, str]], Counter[str]]:
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        kinds = {
            c.topic: (summary.schemas[c.schema_id].name if c.schema_id else None, c.message_encoding)
            for c in summary.channels.values()
        }
        counts = Counter(c.topic for _, c, _ in reader.iter_messages())
    return kinds, counts


def test_the_other_topics_are_copied_unchanged(tmp_path: Path) -> None:
    log = SAMPLES / "amr.mcap"
    out = tmp_path / "d.mcap"
    said = _run("replay", str(log), "--topic", "/scan_front_left", "-o", str(out), "--with-source")
    kinds, counts = _topics(out)
    source_kinds, source_counts = _topics(log)
    # the replayed scan is re-logged as foxglove.LaserScan; every other topic is the log's own
    assert kinds["/scan_front_left"] == ("foxglove.LaserScan", "protobuf")
    for topic, kind in source_kinds.items():
        if topic != "/scan_front_left":
            assert kinds[topic] == kind, topic
            assert counts[topic] == source_counts[topic], topic
    copied = sum(n for t, n in source_counts.items() if t != "/scan_front_left")
    assert f"{copied} messages of the log copied" in said
    assert (
        "/pcavoid/c1/decision" in kinds
        and counts["/pcavoid/c1/decision"] == source_counts["/scan_front_left"]
    )
    # the log's own TF tree is kept, and no second /tf_static is written over it
    assert kinds["/tf_static"] == ("tf2_msgs/msg/TFMessage", "cdr")
    with out.open("rb") as f, log.open("rb") as g:
        mine = [
            (c.topic, m.log_time, m.publish_time, m.sequence, bytes(m.data))
            for _, c, m in make_reader(f).iter_messages(topics=["/tf", "/sonar/3"])
        ]
        theirs = [
            (c.topic, m.log_time, m.publish_time, m.sequence, bytes(m.data))
            for _, c, m in make_reader(g).iter_messages(topics=["/tf", "/sonar/3"])
        ]
    assert mine == theirs and len(mine) > 100


def test_a_ros1_bag_is_copied_as_ros1_and_decodes(tmp_path: Path) -> None:
    pytest.importorskip("mcap_ros1")
    from mcap_ros1.decoder import DecoderFactory

    out = tmp_path / "d.mcap"
    bag = SAMPLES / "sonar_ring.bag"
    _run("replay", str(bag), "-o", str(out), "--with-source")
    kinds, counts = _topics(out)
    ranges = [t for t, (schema, _) in kinds.items() if schema == "sensor_msgs/Range"]
    assert ranges and all(kinds[t][1] == "ros1" for t in ranges)  # a ring has no scan to re-log: all copied
    with out.open("rb") as f:
        decoded = [
            m.range
            for _, _, _, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=ranges[:1]
            )
        ]
    assert len(decoded) == counts[ranges[0]] > 0


def test_a_kept_simulated_run_brings_its_world_and_the_layout_shows_it(tmp_path: Path) -> None:
    sim = tmp_path / "sim"
    _run(
        "simulate",
        f"{SAMPLES / 'worlds.json'}:1",
        "-o",
        str(sim),
        "--keep-logs",
        "all",
        "--kernel",
        "gaussian",
    )
    log = sorted(sim.glob("run_*.mcap"))[0]
    out = tmp_path / "run.mcap"
    _run("replay", str(log), "--goal-topic", "/goal_pose", "-o", str(out), "--with-source")
    kinds, counts = _topics(out)
    assert kinds["/world"] == ("foxglove.SceneUpdate", "protobuf") and counts["/world"] == 1
    assert kinds["/scan"] == ("foxglove.LaserScan", "protobuf")
    assert counts["/pcavoid/decision"] == counts["/scan"]  # the run's own decisions, copied
    layout = json.loads(layout_path(out).read_text())
    (three_d,) = [v for k, v in layout["configById"].items() if k.startswith("3D!")]
    assert {"/world", "/scan", "/pcavoid/c0/scene"} <= set(three_d["topics"])


def test_with_source_needs_an_mcap_output(tmp_path: Path) -> None:
    log = str(SAMPLES / "corridor.mcap")
    for extra in ([], ["-o", str(tmp_path / "d.csv")], ["-o", "-"]):
        result = CliRunner().invoke(main, ["replay", log, "--with-source", *extra])
        assert result.exit_code == 2, result.output
        assert "--with-source" in result.output and "Traceback" not in result.output
    assert list(tmp_path.iterdir()) == []
