"""The decision MCAP's vocabulary: frames, topics, colours and the decision record's JSON schema.

Shared by the writer and the layout (:mod:`pcavoid.outputs.foxglove.layout`), which must name
the same topics.
"""

from __future__ import annotations

from typing import Any, Final

BASE_FRAME: Final = "base_link"
TF_TOPIC: Final = "/tf_static"
ODOM_FRAME: Final = "odom"  # a simulated run's world frame
WORLD_TOPIC: Final = "/world"  # a simulated run's world (:mod:`pcavoid.outputs.foxglove.world_scene`)
MAX_ARROW_M: Final = 5.0  # an arrow as long as the chosen range, at most this (metres)
#: RGBA per configuration, in turn (a colour-blind-safe palette: Okabe and Ito).
PALETTE: Final = (
    (0.0, 0.447, 0.698),
    (0.902, 0.624, 0.0),
    (0.0, 0.620, 0.451),
    (0.800, 0.475, 0.655),
    (0.337, 0.706, 0.914),
    (0.835, 0.369, 0.0),
    (0.941, 0.894, 0.259),
    (0.6, 0.6, 0.6),
)
BLOCKED_RGBA: Final = (0.9, 0.1, 0.1, 0.9)
DECISION_SCHEMA_NAME: Final = "pcavoid.Decision"
_NUMBER_OR_NULL: Final = {"type": ["number", "null"]}
_SECTOR_ARRAY: Final = {"type": ["array", "null"], "items": _NUMBER_OR_NULL}
_DECISION_PROPERTIES: Final[dict[str, Any]] = {
    "config": {"type": "integer", "minimum": 0, "description": "configuration index"},
    "label": {"type": "string", "description": "kernel, alpha, beta, sector width"},
    "topic": {"type": "string", "description": "the replayed topic"},
    "frame": {"type": "integer", "minimum": 0, "description": "the topic's frame count from 0"},
    "stamp_ns": {"type": "integer", "description": "the frame's header stamp, ns"},
    "sector": {"type": ["integer", "null"], "description": "chosen sector; null: none"},
    "heading_deg": {**_NUMBER_OR_NULL, "description": "chosen heading, degrees, robot frame"},
    "q_max": {**_NUMBER_OR_NULL, "description": "the chosen sector's Q"},
    "margin": {**_NUMBER_OR_NULL, "description": "Q of the chosen sector minus the runner-up's"},
    "r_m": {**_NUMBER_OR_NULL, "description": "the chosen sector's range R, metres"},
    "status": {"enum": ["ok", "blocked"]},
    "r": {"type": "array", "items": _NUMBER_OR_NULL, "description": "range R per sector, metres"},
    "p": {**_SECTOR_ARRAY, "description": "clearance P per sector (sums to 1; null: not given)"},
    "q": {**_SECTOR_ARRAY, "description": "smoothed Q per sector (sums to 1; null: not given)"},
}
#: The JSON schema of ``/pcavoid/c<c>/decision`` (every record has every property).
DECISION_SCHEMA: Final[dict[str, Any]] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": DECISION_SCHEMA_NAME,
    "description": "One configuration's decision on one frame of a pcavoid replay.",
    "type": "object",
    "properties": _DECISION_PROPERTIES,
    "required": list(_DECISION_PROPERTIES),
    "additionalProperties": False,
}


def scene_topic(config: int) -> str:
    return f"/pcavoid/c{config}/scene"


def decision_topic(config: int) -> str:
    return f"/pcavoid/c{config}/decision"
