"""Resource limits of the readers: what a log may make pcavoid allocate or spend, whatever it says.

A log is untrusted input. A few hundred kilobytes of zstd can expand to gigabytes, a message
can declare hundreds of millions of beams, and a message definition tens of thousands of
fields. Each limit below is checked *before* the work it bounds (a declared size before
decompressing, a beam count before decoding, a definition before rosbags parses it) and while
decompressing (the decompressors never produce more than the declared size). What exceeds a
limit is skipped and counted (the command exits 3) or, for a definition, refused (exit 1).
docs/decisions.md ("Resource limits") gives the reasons for each number.
"""

from __future__ import annotations

import math
import re
from typing import Final

#: Largest decompressed chunk (MCAP chunk or ROS 1 chunk) pcavoid reads. Recorders write chunks
#: of 768 KiB (rosbag, rosbag2's MCAP storage) to 4 MiB (the mcap CLI); a chunk holds at least
#: one whole message, and the largest messages of real robot logs (uncompressed 4K images,
#: dense point clouds) are tens of MB. A chunk declaring more is skipped as damaged, before
#: anything is allocated for it.
MAX_CHUNK_BYTES: Final = 256 << 20

#: Default cap on the beams of one scan (``--max-beams``). A 2D lidar has at most a few
#: thousand beams (0.1 deg over 360 deg: 3,600); a 3D lidar flattened to a scan tens of
#: thousands. Scans above it are skipped and counted.
DEFAULT_MAX_BEAMS: Final = 100_000

#: Bytes a LaserScan message may hold beyond its beams (header, frame id, field padding).
MESSAGE_OVERHEAD: Final = 64 << 10

#: Largest message definition (all its types, comments included) handed to rosbags. A
#: LaserScan definition is about 2.5 KB with its comments, a TFMessage one about 3 KB.
MAX_DEFINITION_BYTES: Final = 256 << 10

#: Most fields (and constants) a message definition may declare, counted over all its types.
#: LaserScan with Header and Time has 16; rosbags' parser takes seconds for tens of thousands.
MAX_DEFINITION_FIELDS: Final = 1000

#: A scan's first and last beams may be at most a full turn apart, plus this (rad, 0.06 deg):
#: drivers that list both ends of a 360 deg scan put them exactly 2 pi apart.
TURN_TOLERANCE: Final = 1e-3

#: The finest angle_increment a scan of several beams may have: float32 (the type of
#: LaserScan's angles) cannot tell beams apart that are closer than this near 1 rad, and no
#: scanner comes within two orders of magnitude of it (the finest, 0.001 deg, is 1.7e-5 rad).
MIN_ANGLE_INCREMENT: Final = 2.0**-23


def payload_limit(max_beams: int, bytes_per_beam: int = 8) -> int:
    """Bytes a scan message of at most ``max_beams`` beams can need: ranges and intensities
    (``bytes_per_beam`` for both) and the fixed fields. A larger payload is not decoded."""
    return max_beams * bytes_per_beam + MESSAGE_OVERHEAD


#: The narrowest cone a sensor_msgs/Range reading may cover (rad, 0.1 mrad = 0.0057 deg): below
#: the beam of any rangefinder that publishes Range (single-point lidars diverge by 1-40 mrad,
#: sonars and infrared sensors by 0.05-1 rad), and 50 times the cone-to-sector overlap tolerance
#: (``pcavoid.core.cones.EDGE_TOLERANCE``), under which a cone would overlap no sector at all.
MIN_CONE_RAD: Final = 1e-4

#: The widest cone a Range reading may cover (rad): a half-plane. A wider one is not a cone
#: about the sensor's axis (a field of view of 7 rad is more than a turn).
MAX_CONE_RAD: Final = math.pi


def range_limits_problem(range_min: float, range_max: float) -> str | None:
    """Why a LaserScan's ``range_min``/``range_max`` (or a Range's ``min_range``/``max_range``)
    cannot be used, or ``None``: ``range_max`` must be finite and positive, ``range_min`` a
    number (not NaN) and not above ``range_max``. A negative or -inf ``range_min`` drops nothing."""
    if not (math.isfinite(range_max) and range_max > 0):
        return "range_max not a positive number"
    if math.isnan(range_min):
        return "range_min not a number (NaN)"
    if range_min > range_max:
        return "range_min above range_max"
    return None


def cone_problem(field_of_view: float, min_range: float, max_range: float) -> str | None:
    """Why a sensor_msgs/Range reading's cone or limits cannot be used, or ``None``: its limits
    as :func:`range_limits_problem` says (named as the message names them), and its
    ``field_of_view`` within ``[MIN_CONE_RAD, MAX_CONE_RAD]``. The reason names no value: one
    warning line per kind, whatever values a damaged log holds."""
    problem = range_limits_problem(min_range, max_range)
    if problem is not None:
        return problem.replace("range_min", "min_range").replace("range_max", "max_range")
    if not MIN_CONE_RAD <= field_of_view <= MAX_CONE_RAD + 1e-6:  # NaN too; pi in float32 is above pi
        return f"field_of_view outside [{MIN_CONE_RAD:g}, pi] rad: not a cone"
    return None


def geometry_problem(
    beams: int, angle_min: float, angle_increment: float, range_min: float, range_max: float
) -> str | None:
    """Why a scan's geometry cannot be used, or ``None`` when it can (docs/decisions.md).

    - the range limits as :func:`range_limits_problem` says (a negative ``range_min`` drops
      nothing; a NaN one is refused: every reading would be dropped as out of range);
    - with at least one beam, ``angle_min`` must be finite and within a turn of 0 (either way);
    - with two or more, ``angle_increment`` must be finite, at least :data:`MIN_ANGLE_INCREMENT`
      in size, and the beams may span at most a full turn: ``(beams - 1) * |angle_increment|
      <= 2 pi + TURN_TOLERANCE``. A one-beam scan's increment is not used.
    """
    problem = range_limits_problem(range_min, range_max)
    if problem is not None:
        return problem
    if beams >= 2:
        if angle_increment == 0.0 or not math.isfinite(angle_increment):
            return "angle_increment 0 or not finite"
        if abs(angle_increment) < MIN_ANGLE_INCREMENT:
            return f"angle_increment below {MIN_ANGLE_INCREMENT:.2g} rad: the beams cannot be told apart"
        if (beams - 1) * abs(angle_increment) > 2 * math.pi + TURN_TOLERANCE:
            return "the beams span more than a full turn"
    if beams >= 1 and not (math.isfinite(angle_min) and abs(angle_min) <= 2 * math.pi + TURN_TOLERANCE):
        return "angle_min not finite or beyond a full turn"
    return None


_FIELD_LINE = re.compile(r"^\s*[A-Za-z_][\w/]*(?:\[\d*\]|\[<=\d+\])?(?:<=\d+)?\s+[A-Za-z_]\w*", re.M)


def definition_problem(msgdef: str) -> str | None:
    """Why a message definition is refused before it is parsed, or ``None``.

    Counts the lines that look like a field or a constant (``TYPE NAME...``) over every type of
    the definition; comments and separators do not count.
    """
    if len(msgdef) > MAX_DEFINITION_BYTES:
        return f"it is {len(msgdef)} bytes long (more than {MAX_DEFINITION_BYTES}: not a real definition)"
    fields = sum(1 for _ in _FIELD_LINE.finditer(msgdef))
    if fields > MAX_DEFINITION_FIELDS:
        return f"it declares {fields} fields (more than {MAX_DEFINITION_FIELDS}: not a real definition)"
    return None
