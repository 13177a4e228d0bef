"""Regenerate the sample logs in this folder: ``python sample_logs/make_samples.py``.

Deterministic: the same scans every time (fixed seeds, fixed start time). See README.md here.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from pcavoid.io.writers import write_amr_mcap, write_mcap, write_ros1_bag, write_ros2_bag, write_sonar_bag
from pcavoid.sim.scenes import SonarRingModel, corridor_run, paper_profile, profile_scan, sonar_ring_run
from pcavoid.sim.world import barn_record, generate_world

HERE = Path(__file__).resolve().parent
FRAMES = 200
#: The sample worlds for ``pcavoid simulate``: BARN-like fields of cylinders (index, fill).
SAMPLE_WORLDS = ((1, 0.05), (2, 0.10), (3, 0.15), (4, 0.20))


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
    ring = SonarRingModel()
    write_sonar_bag(
        path,
        sonar_ring_run(100, ring=ring),
        sensors=ring.sensors,
        fov=ring.fov,
        max_range=ring.max_range,
        radius=ring.radius,
    )
    made.append(path)
    path = out / "amr.mcap"
    path.unlink(missing_ok=True)
    write_amr_mcap(path)
    made.append(path)
    path = out / "worlds.json"
    worlds = {f"generated_{i}": barn_record(generate_world(i, fill)) for i, fill in SAMPLE_WORLDS}
    path.write_text(json.dumps(worlds, indent=1) + "\n")
    made.append(path)
    return made


if __name__ == "__main__":
    for p in make():
        print(p.relative_to(HERE.parent))
