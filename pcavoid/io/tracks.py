"""A recorded trajectory to take routes along: ``trajectory.csv`` (as ``pcavoid map`` writes it),
a TUM file (as evo reads it), or a log's own poses.

A route study (``pcavoid simulate MAP.yaml --routes TRACK``) needs only where the robot went:
planar positions and headings in the map's frame, in time order. :func:`read_track` reads them
from whichever of these it is given:

- ``*.csv``: a header naming at least ``time_ns``, ``x``, ``y`` and ``yaw`` (in any order; other
  columns are ignored), then one row per pose (nanoseconds, metres, metres, radians);
- ``*.tum``: evo's TUM form, ``timestamp tx ty tz qx qy qz qw`` per line (seconds, metres, a
  unit quaternion; ``#`` comments), of which the planar part is kept;
- a log (an MCAP file, a ROS 1 bag, a ROS 2 bag folder): its pose track
  (:func:`pcavoid.io.poses.read_pose_track`: a recorded map's localisation, TF or odometry).

Bounds (docs/bad-inputs.md): a text trajectory is at most :data:`MAX_TRACK_BYTES` (about 5 million
rows) and is parsed at once (about 10 times its size in memory); a log's poses cost 32 bytes each.
Bad files raise :class:`~pcavoid.errors.LogError`, one line naming the file and what is wrong.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
from numpy.typing import NDArray

from pcavoid.errors import LogError
from pcavoid.io.yamlfile import read_bounded

#: The largest text trajectory read: 256 MiB (a day at 50 Hz is about 200 MB of CSV).
MAX_TRACK_BYTES: Final = 256 << 20
#: The columns a trajectory CSV must have.
CSV_COLUMNS: Final = ("time_ns", "x", "y", "yaw")


@dataclass(frozen=True)
class Track:
    """A planar trajectory: ``time_ns`` (N,) int64, ``xy`` (N, 2) metres and ``yaw`` (N,)
    radians, in time order, read from ``source`` (a file, or a log's pose source)."""

    source: str
    time_ns: NDArray[np.int64]
    xy: NDArray[np.float64]
    yaw: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.time_ns.size)


def read_track(path: str | Path) -> Track:
    """The trajectory of ``path`` (see the module's docstring): a CSV or TUM file by its
    suffix, anything else a log."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".csv":
        return _checked(_read_csv(p), p)
    if suffix == ".tum":
        return _checked(_read_tum(p), p)
    return _checked(_read_log(p), p)


def _text(path: Path) -> str:
    data = read_bounded(path, MAX_TRACK_BYTES, LogError, "a trajectory")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise LogError(f"{path}: not a trajectory: not UTF-8 text (byte {err.start})") from None


def _table(text: str, path: Path, columns: int, delimiter: str | None) -> NDArray[np.float64]:
    """The rows of ``text`` as an (N, columns) float array; LogError naming the bad line."""
    lines = [
        (n, line)
        for n, line in enumerate(text.splitlines(), 1)
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not lines:
        return np.zeros((0, columns))
    try:
        table = np.loadtxt(
            io.StringIO("\n".join(line for _, line in lines)), delimiter=delimiter, ndmin=2, dtype=np.float64
        )
    except ValueError:
        for n, line in lines:  # find the line that is wrong, to name it
            parts = line.split(delimiter)
            try:
                [float(v) for v in parts]
            except ValueError:
                parts = []
            if len(parts) != columns:
                raise LogError(f"{path}: line {n} is not {columns} numbers: {line.strip()[:60]!r}") from None
        raise LogError(f"{path}: not a trajectory: its rows are not all {columns} numbers") from None
    if table.shape[1] != columns:
        raise LogError(f"{path}: expected {columns} numbers per row, got {table.shape[1]}")
    bad = np.flatnonzero(~np.isfinite(table).all(axis=1))
    if bad.size:
        raise LogError(f"{path}: line {lines[int(bad[0])][0]} holds a number that is not finite")
    out: NDArray[np.float64] = table
    return out


def _read_csv(path: Path) -> Track:
    text = _text(path)
    header, _, body = text.partition("\n")
    names = [h.strip() for h in header.split(",")]
    missing = [c for c in CSV_COLUMNS if c not in names]
    if missing:
        raise LogError(
            f"{path}: not a trajectory CSV: its header lacks {', '.join(missing)}"
            f" (expected the columns {', '.join(CSV_COLUMNS)})"
        )
    table = _table("#\n" + body, path, len(names), ",")  # '#': line numbers count the header
    col = {c: names.index(c) for c in CSV_COLUMNS}
    time_ns = table[:, col["time_ns"]]
    if np.abs(time_ns).max(initial=0.0) >= 2.0**63:
        raise LogError(f"{path}: a time_ns is beyond int64")
    return Track(
        str(path),
        time_ns.astype(np.int64),
        np.ascontiguousarray(table[:, [col["x"], col["y"]]]),
        np.ascontiguousarray(table[:, col["yaw"]]),
    )


def _read_tum(path: Path) -> Track:
    table = _table(_text(path), path, 8, None)
    if np.abs(table[:, 0]).max(initial=0.0) >= 9.2e9:
        raise LogError(f"{path}: a timestamp is beyond int64 nanoseconds")
    qx, qy, qz, qw = table[:, 4], table[:, 5], table[:, 6], table[:, 7]
    yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return Track(
        str(path), np.round(table[:, 0] * 1e9).astype(np.int64), np.ascontiguousarray(table[:, 1:3]), yaw
    )


def _read_log(path: Path) -> Track:
    from pcavoid.io.poses import read_pose_track
    from pcavoid.io.sources import open_log

    with open_log(path) as reader:
        track = read_pose_track(reader)
    if track is None:
        raise LogError(
            f"{path}: the log has no poses (no recorded map with localisation, no TF, no odometry):"
            f" `pcavoid map {path} -o DIR` registers its scans; give --routes DIR/trajectory.csv"
        )
    return Track(
        f"{path} ({track.source})",
        np.asarray(track.time_ns, dtype=np.int64),
        np.column_stack([np.asarray(track.x, dtype=np.float64), np.asarray(track.y, dtype=np.float64)]),
        np.asarray(track.yaw, dtype=np.float64),
    )


def _checked(track: Track, path: Path) -> Track:
    """``track`` in time order (a stable sort), refused when empty."""
    if len(track) == 0:
        raise LogError(f"{path}: the trajectory holds no poses")
    if not np.all(np.diff(track.time_ns) >= 0):
        order = np.argsort(track.time_ns, kind="stable")
        track = Track(track.source, track.time_ns[order], track.xy[order], track.yaw[order])
    return track
