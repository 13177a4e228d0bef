"""Sensor layout files: where each sensor frame sits on the robot, when the log has no TF.

    base_frame: base_link
    body: {length: 0.7, width: 0.5}               # or {radius: 0.3}, or 0.7x0.5: the robot's body
    sensors:
      base_laser: {yaw_deg: 180}                # mounted facing backwards
      front_laser: {yaw_deg: 0, roll_deg: 180}  # mounted upside down: its angles run the other way
      base_sonar_01_link: {yaw_deg: 180, x: -0.25, y: 0.0}

``yaw_deg`` turns the sensor about the vertical axis (positive = left); ``roll_deg`` is 0 or
180 (a planar sensor rolled by pi sees its scan mirrored). ``x`` and ``y`` (metres) place the
sensor in the base frame: fused frames (``--fuse``) take bearings about the robot's centre;
unfused ones about the sensor. ``body`` is ``--body``'s default: readings inside it are the
robot's own returns (docs/decisions.md, "Self-filter"). ``footprint:`` is read as its old
spelling (it meant the body here); a layout with both is refused.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from pcavoid.core.fused import Body
from pcavoid.core.records import Mount
from pcavoid.errors import ConfigError
from pcavoid.io.names import normalize_frame_id
from pcavoid.io.yamlfile import read_yaml
from pcavoid.io.yamlparse import brief, line_of
from pcavoid.text import clip

SENSOR_KEYS = {"yaw_deg", "roll_deg", "x", "y", "z"}
#: The body's key, and its old spelling (``footprint:``, which meant the body in a layout).
BODY_KEYS = ("body", "footprint")


def load_layout(path: str | Path) -> dict[str, Mount]:
    """Mounts by frame id; :class:`ConfigError` naming the file and the key on any bad entry.

    The file is read bounded (:func:`pcavoid.io.yamlfile.read_yaml`). Frame ids are compared
    without a leading ``/``, so ``laser`` and ``/laser`` name one frame: a layout naming both is
    refused, like any key given twice.
    """
    p = Path(path)
    data = read_yaml(p)
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected a mapping with 'sensors' (and optionally 'base_frame')")
    unknown = sorted(set(map(str, data)) - {"base_frame", "sensors", *BODY_KEYS})
    if unknown:
        raise ConfigError(f"{p}: unknown key {brief(unknown[0])} (known keys: base_frame, body, sensors)")
    sensors = data.get("sensors")
    if not isinstance(sensors, dict) or not sensors:
        raise ConfigError(f"{p}: sensors: expected a mapping of frame ids to mounts")
    mounts: dict[str, Mount] = {}
    named: dict[str, Any] = {}
    for frame, entry in sensors.items():
        if isinstance(frame, bool) or not isinstance(frame, (str, int)) or not str(frame).strip("/"):
            raise ConfigError(f"{p}: sensors: a frame id must be a non-empty name, got {brief(frame)}")
        where = f"{p}: sensors.{clip(str(frame))}"
        key = normalize_frame_id(str(frame))
        if key in named:
            line = line_of(sensors, frame)
            at = f"line {line}: " if line else ""
            first = line_of(sensors, named[key])
            raise ConfigError(
                f"{p}: {at}sensors: {brief(frame)} names the same frame as {brief(named[key])}"
                + (f" (line {first})" if first else "")
            )
        named[key] = frame
        if not isinstance(entry, dict):
            raise ConfigError(f"{where}: expected a mapping like {{yaw_deg: 90}}")
        bad = sorted(set(map(str, entry)) - SENSOR_KEYS)
        if bad:
            raise ConfigError(
                f"{where}: unknown key {brief(bad[0])} (known keys: {', '.join(sorted(SENSOR_KEYS))})"
            )
        values: dict[str, float] = {}
        for name in sorted(SENSOR_KEYS):
            v: Any = entry.get(name, 0.0)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ConfigError(f"{where}.{name}: expected a number, got {brief(v)}")
            if not math.isfinite(v):
                raise ConfigError(f"{where}.{name}: expected a finite number, got {brief(v)}")
            values[name] = float(v)
        roll = values["roll_deg"] % 360
        if roll not in (0.0, 180.0):
            raise ConfigError(f"{where}.roll_deg: a planar sensor can only be rolled by 0 or 180 degrees")
        mounts[key] = Mount(
            yaw=math.radians(values["yaw_deg"]), flipped=roll == 180.0, x=values["x"], y=values["y"]
        )
    return mounts


def load_body(path: str | Path) -> Body | None:
    """The layout's ``body`` (``footprint``, its old spelling): {length, width} or {radius} in
    metres, or ``LENGTHxWIDTH`` or a radius; ``None`` if it has none."""
    p = Path(path)
    data = read_yaml(p)
    if not isinstance(data, dict):
        return None
    given = [k for k in BODY_KEYS if data.get(k) is not None]
    if not given:
        return None
    if len(given) > 1:
        raise ConfigError(f"{p}: body and footprint (its old spelling) are both given: keep body")
    try:
        return Body.parse(data[given[0]], given[0])
    except ConfigError as err:
        raise ConfigError(f"{p}: {err}") from None
