"""A Foxglove/Lichtblick layout for a replay's MCAP (``<stem>.layout.json`` beside it).

Import it with "Import layout from file" (Lichtblick: Layouts, "Import from file..."; Foxglove:
the layout menu, "Import from file..."). It shows:

- left, a 3D panel following ``base_link``: the scan topic(s) as points, ``/tf_static``, and every
  configuration's ``/pcavoid/c<c>/scene`` (the chosen-heading arrow, the blocked marker);
- right, above: a Plot panel with one series per configuration, ``/pcavoid/c<c>/decision.heading_deg``
  against log time ("receiveTime": an MCAP message's log time);
- right, below: a Raw Messages panel of one configuration's decision record.

The format is the layout data both apps save and import: ``configById`` (panel id -> panel
config; a panel id is ``<panel type>!<suffix>``), ``layout`` (a react-mosaic tree: a panel id,
or ``{"first", "second", "direction": "row" | "column", "splitPercentage"}``),
``globalVariables``, ``userNodes`` and ``playbackConfig``. No ``version`` field is written:
it is optional, and Lichtblick refuses only a version above the one it supports (1). Based on
these files of lichtblick-suite/lichtblick (the open-source continuation of Foxglove Studio,
whose layout format Foxglove keeps):

- ``packages/suite-base/src/context/CurrentLayoutContext/actions.ts``: ``LayoutData``;
- ``packages/suite-base/src/providers/CurrentLayoutProvider/defaultLayout.ts``: a complete
  layout (3D panel id ``3D!...``, the mosaic tree) and ``reducers.ts``: ``defaultPlaybackConfig``;
- ``packages/suite-base/src/providers/CurrentLayoutProvider/constants.ts``:
  ``MAX_SUPPORTED_LAYOUT_VERSION = 1``;
- ``packages/suite-base/src/hooks/useLayoutTransfer.tsx``: import takes any JSON object as
  ``LayoutData`` (the layout's name is the file's name without ``.json``);
- ``packages/suite-base/src/panels/index.ts``: the panel types ``3D``, ``Plot``, ``RawMessages``;
- ``packages/suite-base/src/panels/Plot/utils/config.ts``: ``PlotConfig`` and ``PlotPath``
  (``value``, ``enabled``, ``timestampMethod``, ``label``, ``color``);
- the 3D panel's ``RendererConfig`` (``cameraState``, ``followMode``, ``followTf``, ``scene``,
  ``transforms``, ``topics``, ``layers``, ``publish``, ``imageMode``) as the ThreeDeeRender
  tests build it, with ``DEFAULT_CAMERA_STATE``'s fields (``publish`` and ``imageMode`` are left
  to the panel's defaults);
- ``packages/suite-base/src/util/layout.ts``: the panel title key (``lichtblickPanelTitle``;
  Foxglove's is ``foxglovePanelTitle``, so both are written).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Final

from pcavoid.outputs.files import atomic_output
from pcavoid.outputs.foxglove.schema import BASE_FRAME, PALETTE, TF_TOPIC, decision_topic, scene_topic

PANEL_3D: Final = "3D!pcavoid"
PANEL_PLOT: Final = "Plot!pcavoid"
PANEL_RAW: Final = "RawMessages!pcavoid"
SCAN_RGBA_HEX: Final = "#7f7f7fff"
LAYOUT_SUFFIX: Final = ".layout.json"
_TITLE_KEYS: Final = ("lichtblickPanelTitle", "foxglovePanelTitle")


def _hex(rgb: tuple[float, float, float]) -> str:
    return "#" + "".join(f"{round(v * 255):02x}" for v in rgb)


def config_color(config: int) -> str:
    """The configuration's colour as ``#rrggbb``, as its arrows are drawn (schema.PALETTE)."""
    return _hex(PALETTE[config % len(PALETTE)])


def _titled(config: dict[str, Any], title: str) -> dict[str, Any]:
    return {**config, **dict.fromkeys(_TITLE_KEYS, title)}


def _three_d(scan_topics: Sequence[str], n_configs: int, base_frame: str) -> dict[str, Any]:
    topics: dict[str, dict[str, Any]] = {
        t: {"visible": True, "colorMode": "flat", "flatColor": SCAN_RGBA_HEX, "pointSize": 3}
        for t in scan_topics
    }
    topics[TF_TOPIC] = {"visible": True}
    for c in range(n_configs):
        topics[scene_topic(c)] = {"visible": True}
    return _titled(
        {
            "cameraState": {
                "distance": 12,
                "perspective": True,
                "phi": 30,
                "target": [0, 0, 0],
                "targetOffset": [0, 0, 0],
                "targetOrientation": [0, 0, 0, 1],
                "thetaOffset": -90,
                "fovy": 45,
                "near": 0.5,
                "far": 5000,
            },
            "followMode": "follow-pose",
            "followTf": base_frame,
            "scene": {},
            "transforms": {},
            "topics": topics,
            "layers": {
                "grid": {
                    "visible": True,
                    "frameLocked": True,
                    "label": "Grid",
                    "instanceId": "grid",
                    "layerId": "foxglove.Grid",
                    "frameId": base_frame,
                    "size": 20,
                    "divisions": 20,
                    "lineWidth": 1,
                    "color": "#248eff",
                    "position": [0, 0, 0],
                    "rotation": [0, 0, 0],
                    "order": 1,
                }
            },
        },
        "pcavoid: scan and chosen headings",
    )


def _plot(configs: Sequence[str]) -> dict[str, Any]:
    paths = [
        {
            "value": f"{decision_topic(c)}.heading_deg",
            "enabled": True,
            "timestampMethod": "receiveTime",
            "label": f"c{c} {label}" if label else f"c{c}",
            "color": config_color(c),
        }
        for c, label in enumerate(configs)
    ]
    return _titled(
        {
            "paths": paths,
            "showLegend": True,
            "legendDisplay": "top",
            "showPlotValuesInLegend": True,
            "showXAxisLabels": True,
            "showYAxisLabels": True,
            "isSynced": True,
            "xAxisVal": "timestamp",
            "sidebarDimension": 240,
        },
        "pcavoid: chosen heading (deg)",
    )


def _raw(config: int) -> dict[str, Any]:
    return _titled(
        {
            "topicPath": decision_topic(config),
            "diffEnabled": False,
            "diffMethod": "custom",
            "diffTopicPath": "",
            "showFullMessageForDiff": False,
        },
        f"pcavoid: c{config} decision",
    )


def layout(
    scan_topics: Sequence[str],
    configs: Sequence[str],
    *,
    base_frame: str = BASE_FRAME,
    raw_config: int | None = 0,
) -> dict[str, Any]:
    """The layout of a replay's MCAP: ``scan_topics`` the re-logged scan topics (none for sonar
    or fused replays), ``configs`` one label per configuration (``Config.label``, in order;
    configuration ``c`` is ``/pcavoid/c<c>/...``). ``raw_config`` is the configuration whose
    decision record the Raw Messages panel shows (``None``: no such panel)."""
    if raw_config is not None and not 0 <= raw_config < max(len(configs), 1):
        raise ValueError(f"raw_config {raw_config} is not one of the {len(configs)} configurations")
    config_by_id: dict[str, Any] = {
        PANEL_3D: _three_d(scan_topics, len(configs), base_frame),
        PANEL_PLOT: _plot(configs),
    }
    right: Any = PANEL_PLOT
    if raw_config is not None and configs:
        config_by_id[PANEL_RAW] = _raw(raw_config)
        right = {"first": PANEL_PLOT, "second": PANEL_RAW, "direction": "column", "splitPercentage": 60}
    return {
        "configById": config_by_id,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": {"first": PANEL_3D, "second": right, "direction": "row", "splitPercentage": 60},
    }


def layout_path(mcap_path: Path) -> Path:
    """``<stem>.layout.json`` beside the MCAP (``d.mcap`` -> ``d.layout.json``)."""
    return mcap_path.with_name(mcap_path.stem + LAYOUT_SUFFIX)


def write_layout(
    mcap_path: Path,
    scan_topics: Sequence[str],
    configs: Sequence[str],
    *,
    base_frame: str = BASE_FRAME,
    raw_config: int | None = 0,
) -> Path:
    """Write :func:`layout` atomically as ``<stem>.layout.json`` beside ``mcap_path``; return its path."""
    out = layout_path(mcap_path)
    data = layout(scan_topics, configs, base_frame=base_frame, raw_config=raw_config)
    with atomic_output(out) as f:
        json.dump(data, f, indent=2)
        f.write("\n")
    return out
