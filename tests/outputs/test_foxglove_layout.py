"""The Foxglove/Lichtblick layout (pcavoid.outputs.foxglove.layout): its structure as the apps' layout
data (lichtblick-suite/lichtblick ``LayoutData``), and every topic and plot path it names is a
topic and field of an MCAP that ``pcavoid replay -o d.mcap`` wrote.

Lichtblick's import (``useLayoutTransfer.tsx``) checks only that the file is a JSON object, so
what it would accept is checked here: the mosaic tree names only panels of ``configById`` (and
every panel is placed), panel ids are ``<built-in panel type>!<suffix>``, and the configs carry
the fields the panels' config types declare.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from pcavoid_cli.main import main

from pcavoid.outputs.foxglove.layout import PANEL_3D, PANEL_PLOT, PANEL_RAW, layout, layout_path, write_layout
from tests.conftest import SAMPLES

#: Built-in panel types of lichtblick packages/suite-base/src/panels/index.ts used here.
PANEL_TYPES = {"3D", "Plot", "RawMessages"}
#: PlotConfig's required fields (packages/suite-base/src/panels/Plot/utils/config.ts).
PLOT_FIELDS = {
    "paths",
    "showLegend",
    "legendDisplay",
    "showPlotValuesInLegend",
    "showXAxisLabels",
    "showYAxisLabels",
    "isSynced",
    "xAxisVal",
    "sidebarDimension",
}
CAMERA_FIELDS = {
    "distance",
    "perspective",
    "phi",
    "target",
    "targetOffset",
    "targetOrientation",
    "thetaOffset",
}


@pytest.fixture(scope="module")
def replayed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any], dict[str, Any]]:
    """A replay's MCAP: its path, topic -> schema name, and the decision JSON schema."""
    out = tmp_path_factory.mktemp("layout") / "d.mcap"
    result = CliRunner().invoke(main, ["replay", str(SAMPLES / "corridor.mcap"), "-o", str(out)])
    assert result.exit_code == 0, result.output
    with out.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    (decision,) = [s for s in summary.schemas.values() if s.encoding == "jsonschema"]
    return out, topics, json.loads(decision.data)


def _leaves(node: Any) -> Iterator[str]:
    if isinstance(node, str):
        yield node
        return
    assert set(node) <= {"first", "second", "direction", "splitPercentage"}
    assert node["direction"] in {"row", "column"}
    assert 0 < node.get("splitPercentage", 50) < 100
    yield from _leaves(node["first"])
    yield from _leaves(node["second"])


def test_the_layout_is_layout_data_with_every_panel_placed() -> None:
    data = layout(["/scan"], ["greedy", "gaussian"])
    assert set(data) == {"configById", "globalVariables", "userNodes", "playbackConfig", "layout"}
    assert data["playbackConfig"] == {"speed": 1.0}
    placed = list(_leaves(data["layout"]))
    assert sorted(placed) == sorted(data["configById"])  # each panel once, none unplaced
    for panel_id in placed:
        assert re.fullmatch(r"[A-Za-z0-9]+![A-Za-z0-9]+", panel_id)
        assert panel_id.split("!")[0] in PANEL_TYPES
    assert json.loads(json.dumps(data)) == data  # plain JSON
    three_d = data["configById"][PANEL_3D]
    assert three_d["followMode"] == "follow-pose" and three_d["followTf"] == "base_link"
    assert set(three_d["cameraState"]) >= CAMERA_FIELDS
    assert set(data["configById"][PANEL_PLOT]) >= PLOT_FIELDS
    assert data["configById"][PANEL_RAW]["topicPath"] == "/pcavoid/c0/decision"


def test_the_layout_names_the_topics_and_fields_of_a_replayed_mcap(
    replayed: tuple[Path, dict[str, Any], dict[str, Any]],
) -> None:
    out, topics, decision = replayed
    data = layout(["/scan"], ["greedy", "gaussian"])
    shown = data["configById"][PANEL_3D]["topics"]
    assert set(shown) == set(topics) - {"/pcavoid/c0/decision", "/pcavoid/c1/decision"}
    assert all(v["visible"] is True for v in shown.values())
    assert topics["/scan"] == "foxglove.LaserScan"
    paths = data["configById"][PANEL_PLOT]["paths"]
    assert [p["value"] for p in paths] == [
        "/pcavoid/c0/decision.heading_deg",
        "/pcavoid/c1/decision.heading_deg",
    ]
    for p in paths:
        topic, field = p["value"].rsplit(".", 1)
        assert topic in topics
        assert "number" in decision["properties"][field]["type"]
        assert p["enabled"] is True and p["timestampMethod"] in {"receiveTime", "headerStamp"}
        assert re.fullmatch(r"#[0-9a-f]{6}", p["color"])
    assert len({p["color"] for p in paths}) == 2
    assert data["configById"][PANEL_RAW]["topicPath"] in topics
    with out.open("rb") as f:  # the plotted field is a number in the records
        for _s, _c, m in make_reader(f).iter_messages(topics=["/pcavoid/c1/decision"]):
            value = json.loads(m.data)["heading_deg"]
            assert value is None or isinstance(value, float | int)


def test_no_scan_and_no_raw_panel() -> None:
    data = layout([], ["greedy"], raw_config=None)
    assert set(data["configById"]) == {PANEL_3D, PANEL_PLOT}
    assert sorted(_leaves(data["layout"])) == sorted(data["configById"])
    assert set(data["configById"][PANEL_3D]["topics"]) == {"/tf_static", "/pcavoid/c0/scene"}
    with pytest.raises(ValueError, match="raw_config 3"):
        layout(["/scan"], ["greedy"], raw_config=3)


def test_write_layout_writes_stem_layout_json_beside_the_mcap(
    replayed: tuple[Path, dict[str, Any], dict[str, Any]],
) -> None:
    out = replayed[0]
    path = write_layout(out, ["/scan"], ["greedy", "gaussian"])
    assert path == out.parent / "d.layout.json" == layout_path(out)
    assert json.loads(path.read_text()) == layout(["/scan"], ["greedy", "gaussian"])
    assert not list(out.parent.glob(".*partial"))  # written through a temporary file, renamed
    path.write_text("old")
    with pytest.raises(ValueError, match="raw_config"):
        write_layout(out, ["/scan"], ["greedy"], raw_config=5)
    assert path.read_text() == "old"  # a failed write leaves the earlier file
