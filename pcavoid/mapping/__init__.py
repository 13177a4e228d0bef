"""The map stage: a log-odds occupancy grid from scans with known poses (:mod:`.grid`), lidar
odometry by scan registration when a log has no poses (:mod:`.registration`, on kiss-icp,
imported only when called), and the map-fidelity and trajectory-error figures
(:mod:`.fidelity`).

Pure numpy: this stage reads and writes no file. It sits after :mod:`pcavoid.sim` and before
:mod:`pcavoid.io` in the stage order (bench/import_graph.py), so the readers, the CLI and the
studies may use it, and it may use only the core, the simulator and the base modules.
"""

from __future__ import annotations

from pcavoid.mapping.beams import Beams, beams_from_points, beams_from_ranges
from pcavoid.mapping.fidelity import (
    MapFidelity,
    TrajectoryError,
    align_se2,
    map_fidelity,
    trajectory_error,
)
from pcavoid.mapping.grid import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    LogOddsModel,
    MapMetadata,
    OccupancyGrid,
    build_grid,
    empty_grid,
    integrate,
    map_metadata,
    occupancy_image,
)
from pcavoid.mapping.registration import Registration, RegistrationQuality, register_scans

__all__ = [
    "FREE",
    "OCCUPIED",
    "UNKNOWN",
    "Beams",
    "LogOddsModel",
    "MapFidelity",
    "MapMetadata",
    "OccupancyGrid",
    "Registration",
    "RegistrationQuality",
    "TrajectoryError",
    "align_se2",
    "beams_from_points",
    "beams_from_ranges",
    "build_grid",
    "empty_grid",
    "integrate",
    "map_fidelity",
    "map_metadata",
    "occupancy_image",
    "register_scans",
    "trajectory_error",
]
