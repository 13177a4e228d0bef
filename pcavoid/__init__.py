"""pcavoid: replay recorded range scans through the probabilistic-clearance obstacle avoider.

The Python API (:mod:`pcavoid.api`)::

    import pcavoid

    d = pcavoid.replay("log.mcap", kernels=["greedy", "gaussian"], alpha=[1, 2])
    d.to_pandas()
    s = pcavoid.sweep(["logs/"], kernels=["greedy", "gaussian"])
    t = pcavoid.simulate("barn:1-20", kernels=["greedy", "erosion"], output="study/")

The API's names are loaded on first use, so that ``import pcavoid`` (and the command line's
start-up) costs no more than the errors module.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from pcavoid._version import __version__
from pcavoid.errors import ConfigError, DecodeError, LogError, PcavoidError, TopicError

if TYPE_CHECKING:
    from pcavoid.api import Decisions, FrameArrays, LogArrays, PcavoidWarning, replay, simulate, sweep
    from pcavoid.core.engine import Config, Settings
    from pcavoid.core.kernels import Kernel, parse_kernel
    from pcavoid.frames.spec import GridOptions, RunSpec, Source
    from pcavoid.jobs.sweep import SweepOutcome
    from pcavoid.sim.loop import SimSettings
    from pcavoid.sim.sensors import Laser, Noise, SonarRing
    from pcavoid.studies.study import Study


#: Where each lazily loaded public name lives.
_LAZY = {
    "replay": "pcavoid.api",
    "sweep": "pcavoid.api",
    "simulate": "pcavoid.api",
    "Decisions": "pcavoid.api",
    "FrameArrays": "pcavoid.api",
    "LogArrays": "pcavoid.api",
    "PcavoidWarning": "pcavoid.api",
    "SweepOutcome": "pcavoid.jobs.sweep",
    "Study": "pcavoid.studies.study",
    "SimSettings": "pcavoid.sim.loop",
    "Laser": "pcavoid.sim.sensors",
    "SonarRing": "pcavoid.sim.sensors",
    "Noise": "pcavoid.sim.sensors",
    "GridOptions": "pcavoid.frames.spec",
    "RunSpec": "pcavoid.frames.spec",
    "Source": "pcavoid.frames.spec",
    "Config": "pcavoid.core.engine",
    "Settings": "pcavoid.core.engine",
    "Kernel": "pcavoid.core.kernels",
    "parse_kernel": "pcavoid.core.kernels",
}

__all__ = [
    "Config",
    "ConfigError",
    "Decisions",
    "DecodeError",
    "FrameArrays",
    "GridOptions",
    "Kernel",
    "Laser",
    "LogArrays",
    "LogError",
    "Noise",
    "PcavoidError",
    "PcavoidWarning",
    "RunSpec",
    "Settings",
    "SimSettings",
    "SonarRing",
    "Source",
    "Study",
    "SweepOutcome",
    "TopicError",
    "__version__",
    "parse_kernel",
    "replay",
    "simulate",
    "sweep",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'pcavoid' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # once: later lookups do not come here
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
