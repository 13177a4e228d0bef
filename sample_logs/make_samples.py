"""Regenerate the sample logs in this folder: ``python sample_logs/make_samples.py``.

Deterministic: the same scans every time (fixed seeds, fixed start time). See README.md here.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from pcavoid.io.writers import write_mcap, write_ros1_bag, write_ros2_bag, write_sonar_bag
from pcavoid.synth import SonarRing, corridor_run, paper_profile, profile_scan, sonar_ring_run

HERE = Path(__file__).resolve().parent
FRAMES = 200


def make(out: Path = HERE) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    made = []
    path = out / "corridor.mcap"
    write_mcap(path, corridor_run(FRAMES))
    made.append(path)
    path = out / "corridor_ros1.bag"
    path.unlink(missing_ok=True)
    write_ros1_bag(path, corridor_run(FRAMES))
    made.append(path)
    for name, storage in (("corridor_ros2", "sqlite3"), ("corridor_ros2_mcap", "mcap")):
        path = out / name
        shutil.rmtree(path, ignore_errors=True)
        write_ros2_bag(path, corridor_run(FRAMES), storage=storage)  # type: ignore[arg-type]
        made.append(path)
    path = out / "paper_profile.mcap"
    period = 100_000_000
    start = 1_700_000_000_000_000_000
    write_mcap(path, (profile_scan(paper_profile(), time_ns=start + k * period) for k in range(10)))
    made.append(path)
    path = out / "sonar_ring.bag"
    path.unlink(missing_ok=True)
    ring = SonarRing()
    write_sonar_bag(
        path,
        sonar_ring_run(100, ring=ring),
        sensors=ring.sensors,
        fov=ring.fov,
        max_range=ring.max_range,
        radius=ring.radius,
    )
    made.append(path)
    return made


if __name__ == "__main__":
    for p in make():
        print(p.relative_to(HERE.parent))
