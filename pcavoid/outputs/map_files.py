"""The files of ``pcavoid map``: the map_server map (``map.yaml`` + ``map.pgm``) and the
trajectory as CSV, TUM and MCAP.

Each writer writes one file where it is told; the command writes them into the temporary folder
of :func:`pcavoid.outputs.files.atomic_folder`, so that a run leaves all of them or none.

- ``map.pgm``: binary P5, 8 bits, rows top-down, map_server's trinary values (occupied 0, free
  254, never observed or uncertain 205: :func:`pcavoid.mapping.grid.occupancy_image`);
  ``map.yaml``: ``image``, ``mode``, ``resolution``, ``origin`` [x, y, yaw], ``negate`` 0,
  ``occupied_thresh`` 0.65, ``free_thresh`` 0.196 (:class:`~pcavoid.mapping.grid.MapMetadata`).
  ROS's map_server and nav2's map server read it, and so does ``pcavoid simulate MAP.yaml``.
- ``trajectory.csv``: ``time_ns,x,y,yaw`` (ns; metres, radians in the map frame).
- ``trajectory.tum``: evo's TUM format, ``timestamp tx ty tz qx qy qz qw`` per line, the
  timestamp in seconds with 9 decimals (exact: from the integer nanoseconds), z 0.
- ``trajectory.mcap``: a ``foxglove.PoseInFrame`` (protobuf) per pose on ``/pcavoid/pose`` in
  frame ``map``, through pcavoid's one MCAP writer (:mod:`pcavoid.outputs.foxglove.chunks`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Final

import numpy as np
from numpy.typing import NDArray

from pcavoid._version import __version__
from pcavoid.mapping.grid import MapMetadata

#: The MCAP topic of the poses and the frame they are in.
POSE_TOPIC: Final = "/pcavoid/pose"
MAP_FRAME: Final = "map"

FloatArray = NDArray[np.float64]


def write_pgm(path: Path, image: NDArray[np.uint8]) -> None:
    """``image`` (H, W) uint8, row 0 the top, as a binary (P5) PGM of maxval 255."""
    h, w = image.shape
    with path.open("wb") as f:
        f.write(f"P5\n{w} {h}\n255\n".encode("ascii"))
        f.write(np.ascontiguousarray(image, dtype=np.uint8).tobytes())


def _yaml_value(value: object) -> str:
    if isinstance(value, list):
        return "[" + ", ".join(_yaml_value(v) for v in value) + "]"
    if isinstance(value, float):
        return repr(value + 0.0)  # shortest round trip; -0.0 as 0.0
    return str(value)


def write_map_yaml(path: Path, metadata: MapMetadata, image: str) -> None:
    """The map_server YAML of ``metadata`` naming the image file ``image`` (beside it)."""
    lines = [f"{key}: {_yaml_value(value)}" for key, value in metadata.as_dict(image).items()]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def write_trajectory_csv(path: Path, time_ns: NDArray[np.int64], poses: FloatArray) -> None:
    """``time_ns,x,y,yaw``, a row per pose (metres to the micrometre, radians to 1e-9)."""
    with path.open("w", encoding="utf-8", newline="") as f:
        f.write("time_ns,x,y,yaw\n")
        rows = zip(
            time_ns.tolist(), poses[:, 0].tolist(), poses[:, 1].tolist(), poses[:, 2].tolist(), strict=True
        )
        f.writelines(f"{t},{x:.6f},{y:.6f},{yaw:.9f}\n" for t, x, y, yaw in rows)


def tum_stamp(time_ns: int) -> str:
    """Nanoseconds as TUM's seconds with 9 decimals, exactly (no float rounding)."""
    sign = "-" if time_ns < 0 else ""
    sec, ns = divmod(abs(int(time_ns)), 1_000_000_000)
    return f"{sign}{sec}.{ns:09d}"


def write_trajectory_tum(path: Path, time_ns: NDArray[np.int64], poses: FloatArray) -> None:
    """evo's TUM format: ``timestamp tx ty tz qx qy qz qw``, a line per pose (planar: z 0, the
    quaternion a rotation about z)."""
    half = poses[:, 2] / 2
    qz, qw = np.sin(half).tolist(), np.cos(half).tolist()
    with path.open("w", encoding="utf-8", newline="") as f:
        for i, t in enumerate(time_ns.tolist()):
            x, y = float(poses[i, 0]), float(poses[i, 1])
            f.write(
                f"{tum_stamp(t)} {x:.6f} {y:.6f} 0.000000 0.000000000 0.000000000 {qz[i]:.9f} {qw[i]:.9f}\n"
            )


def write_trajectory_mcap(
    path: Path,
    time_ns: NDArray[np.int64],
    poses: FloatArray,
    *,
    frame: str = MAP_FRAME,
    topic: str = POSE_TOPIC,
) -> None:
    """A ``foxglove.PoseInFrame`` per pose on ``topic``, logged and stamped at its time."""
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

    from pcavoid.outputs.foxglove.chunks import ChunkedMcap, MessageChunks
    from pcavoid.outputs.foxglove.protobuf import file_descriptor_set, set_timestamp, set_yaw

    with path.open("wb") as stream:
        mcap = ChunkedMcap(stream, f"pcavoid {__version__}")
        try:
            writer = MessageChunks(mcap)
            schema = writer.register_schema(
                "foxglove.PoseInFrame", "protobuf", file_descriptor_set(PoseInFrame)
            )
            channel = writer.register_channel(topic, "protobuf", schema)
            msg = PoseInFrame(frame_id=frame)
            for i, t in enumerate(time_ns.tolist()):
                set_timestamp(msg.timestamp, t)
                msg.pose.position.x, msg.pose.position.y = float(poses[i, 0]), float(poses[i, 1])
                msg.pose.position.z = 0.0
                yaw = float(poses[i, 2])
                set_yaw(msg.pose.orientation, yaw if math.isfinite(yaw) else 0.0)
                writer.add_message(channel, max(int(t), 0), msg.SerializeToString(), max(int(t), 0), i)
            writer.flush()
            mcap.finish()
        except BaseException:
            mcap.abort()
            raise
