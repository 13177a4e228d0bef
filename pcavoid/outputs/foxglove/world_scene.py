"""A simulated world drawn for Foxglove's and Lichtblick's 3D panel: one ``foxglove.SceneUpdate``.

A kept run's log (:mod:`pcavoid.studies.run_log`) holds it on ``/world``, in ``odom``: the
obstacles as grey cylinders (circles) and one line list (segments), the goal's tolerance disc
in green and the start pose as an arrow. A replay of that log with ``--with-source`` copies it,
and the layout then shows it under the scan.
"""

from __future__ import annotations

import math
from typing import Any, Final

from pcavoid.outputs.foxglove.schema import ODOM_FRAME
from pcavoid.sim.world import World

#: Obstacles are drawn this high (m), and grey; the goal's disc green.
OBSTACLE_HEIGHT: Final = 0.5
OBSTACLE_RGBA: Final = (0.55, 0.55, 0.6, 1.0)
GOAL_RGBA: Final = (0.1, 0.75, 0.3, 0.35)


def world_scene(world: World, time_ns: int) -> bytes:
    """``world`` as one serialized ``foxglove.SceneUpdate`` in ``odom``: a cylinder per circle,
    one line list of the segments, the goal's tolerance disc and an arrow at the start pose."""
    from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    def colour(target: Any, rgba: tuple[float, float, float, float]) -> None:
        target.r, target.g, target.b, target.a = rgba

    update = SceneUpdate()
    entity = update.entities.add()
    entity.timestamp.seconds, entity.timestamp.nanos = divmod(int(time_ns), 1_000_000_000)
    entity.frame_id = ODOM_FRAME
    entity.id = "world"
    entity.lifetime.SetInParent()  # zero: for ever
    meta = entity.metadata.add()
    meta.key, meta.value = "world", world.name
    ob = world.obstacles
    for (cx, cy), r in zip(ob.centers.tolist(), ob.radii.tolist(), strict=True):
        c = entity.cylinders.add()
        c.pose.position.x, c.pose.position.y, c.pose.position.z = cx, cy, OBSTACLE_HEIGHT / 2
        c.pose.orientation.w = 1.0
        c.size.x = c.size.y = 2 * r
        c.size.z = OBSTACLE_HEIGHT
        c.bottom_scale = c.top_scale = 1.0
        colour(c.color, OBSTACLE_RGBA)
    if len(ob.segments):
        line = entity.lines.add()
        line.type = LinePrimitive.LINE_LIST
        line.pose.orientation.w = 1.0
        line.thickness = 0.05
        for (x0, y0), (x1, y1) in ob.segments.tolist():
            for x, y in ((x0, y0), (x1, y1)):
                point = line.points.add()
                point.x, point.y, point.z = x, y, 0.0
        colour(line.color, OBSTACLE_RGBA)
    gx, gy = world.goal
    disc = entity.cylinders.add()
    disc.pose.position.x, disc.pose.position.y = float(gx), float(gy)
    disc.pose.orientation.w = 1.0
    disc.size.x = disc.size.y = 2 * world.goal_tolerance
    disc.size.z = 0.02
    disc.bottom_scale = disc.top_scale = 1.0
    colour(disc.color, GOAL_RGBA)
    sx, sy, syaw = world.start
    arrow = entity.arrows.add()
    arrow.pose.position.x, arrow.pose.position.y = float(sx), float(sy)
    arrow.pose.orientation.z, arrow.pose.orientation.w = math.sin(syaw / 2), math.cos(syaw / 2)
    arrow.shaft_length, arrow.shaft_diameter, arrow.head_length, arrow.head_diameter = 0.5, 0.05, 0.2, 0.15
    colour(arrow.color, (*GOAL_RGBA[:3], 1.0))
    data: bytes = update.SerializeToString()
    return data
