"""Sweep grid files (YAML): a documented schema, every key checked, errors that name the key.

Schema (every key optional; see docs/metrics.md, "Grid files"):

    kernels:            # list of kernel specs, or mappings whose list values expand
      - greedy
      - gaussian:w=1.5
      - {name: rational, a: [0.5, 1], k: 2, radius: 6}
    alpha: [0.5, 1, 2]  # a number or a list of numbers (>= 0)
    beta: [0, 1, 2]
    sector_width: [5, 10]   # degrees; each must divide fov
    fov: 180                # degrees
    alignment: forward      # abs | forward (eq. 1's |cos| or max(0, cos)); default: by fov
    horizon: 8              # metres; omit for each scan's range_max
    edge: truncate          # truncate | renormalize | wrap
    reduction: min          # min | mean | median | corridor
    unknown: blocked        # blocked | free
    no_return: [nan]        # nan and/or zero
    safety_distance: 0      # metres
    robot_width: 0.33       # metres, for the clearance metrics and the corridor reduction
                            # (omit: as wide as the footprint)
    footprint: 0.42x0.33    # the robot's outline: LENGTHxWIDTH or a radius, or
                            # {length: 0.42, width: 0.33} or {radius: 0.3} (metres)
    v_max: 2                # m/s, the robot's top speed
    w_max: 3.1416           # rad/s, its top turn rate
    k_w: 2                  # 1/s, the controller's turn gain (w = k_w * heading)
    d_stop: 0.3             # metres: it stops when the chosen sector is this near
    d_slow: 2               # metres over which it slows down to a stop
    seed: 0                 # spike injection seed
    rank_by: path_contact_rate   # a metric name
    topic: /scan
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

from pcavoid.core.clearance import Alignment
from pcavoid.core.engine import DEFAULT_MAX_CONFIGS
from pcavoid.core.kernels import Kernel, format_number, parse_kernel
from pcavoid.core.metrics import METRICS
from pcavoid.core.robot import Footprint
from pcavoid.core.sectors import MAX_HORIZON_M, NoReturn, Reduction, Unknown
from pcavoid.core.smoothing import Edge
from pcavoid.errors import ConfigError
from pcavoid.frames.spec import GridOptions, RobotOptions
from pcavoid.io.yamlfile import read_yaml
from pcavoid.io.yamlparse import brief

#: The robot's keys (:class:`pcavoid.frames.spec.RobotOptions`), as ``--footprint``, ``--v-max`` ...
ROBOT_KEYS = ("footprint", "v_max", "w_max", "k_w", "d_stop", "d_slow")
KEYS = {
    "kernels",
    "alpha",
    "beta",
    "sector_width",
    "fov",
    "alignment",
    "horizon",
    "edge",
    "reduction",
    "unknown",
    "no_return",
    "safety_distance",
    "robot_width",
    *ROBOT_KEYS,
    "seed",
    "rank_by",
    "topic",
}
CHOICES = {
    "alignment": ("abs", "forward"),
    "edge": ("truncate", "renormalize", "wrap"),
    "reduction": ("min", "mean", "median", "corridor"),
    "unknown": ("blocked", "free"),
}
#: A kernel spec string longer than this is refused (the longest real one is a few dozen characters).
MAX_SPEC = 200
#: Text values (a topic, a metric) longer than this are refused.
MAX_TEXT = 1000


def _number(
    path: Path, key: str, value: Any, *, minimum: float | None = None, infinite: bool = False
) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{path}: {key}: expected a number, got {brief(value)}")
    if math.isnan(value) or (math.isinf(value) and not infinite):
        raise ConfigError(f"{path}: {key}: expected a finite number, got {brief(value)}")
    if minimum is not None and value < minimum:
        raise ConfigError(f"{path}: {key}: must be >= {minimum:g}, got {brief(value)}")
    return float(value)


def _numbers(path: Path, key: str, value: Any) -> list[float]:
    items = value if isinstance(value, list) else [value]
    if not items:
        raise ConfigError(f"{path}: {key}: the list is empty")
    numbers = [
        _number(path, f"{key}[{i}]" if isinstance(value, list) else key, v, minimum=0)
        for i, v in enumerate(items)
    ]
    return list(dict.fromkeys(numbers))  # a value given twice is one configuration, as on the command line


def _kernels(path: Path, value: Any, max_configs: int) -> list[Kernel]:
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{path}: kernels: expected a list of kernel specs")
    out: list[Kernel] = []
    for i, item in enumerate(value):
        where = f"{path}: kernels[{i}]"
        try:
            if isinstance(item, str):
                if len(item) > MAX_SPEC:
                    raise ConfigError(f"a kernel spec of {len(item):,} characters: {brief(item)}")
                out.append(parse_kernel(item))
            elif isinstance(item, dict):
                if "name" not in item:
                    raise ConfigError("a kernel mapping needs a 'name'")
                if not isinstance(item["name"], str) or len(item["name"]) > MAX_SPEC:
                    raise ConfigError(f"name: expected a kernel name (text), got {brief(item['name'])}")
                params = {str(k): v for k, v in item.items() if k != "name"}
                names = list(params)
                values = [v if isinstance(v, list) else [v] for v in params.values()]
                count = math.prod(len(v) for v in values)
                if len(out) + count > max_configs:  # count before making any
                    raise ConfigError(
                        f"expands to {count:,} kernels, more than the limit of {max_configs:,}"
                        f" configurations: narrow it, or pass --max-configs {len(out) + count}"
                    )
                for combo in itertools.product(*values):
                    for k, v in zip(names, combo, strict=True):
                        _number(path, f"kernels[{i}].{k}", v, infinite=True)
                    spec = ",".join(
                        f"{k}={format_number(float(v))}" for k, v in zip(names, combo, strict=True)
                    )
                    out.append(parse_kernel(f"{item['name']}:{spec}" if spec else item["name"]))
            else:
                raise ConfigError(f"expected a spec string or a mapping, got {brief(item)}")
        except ConfigError as err:
            raise ConfigError(f"{where}: {str(err).removeprefix(str(path) + ': ')}") from None
    return list(dict.fromkeys(out))


def load_grid(path: str | Path, *, max_configs: int = DEFAULT_MAX_CONFIGS) -> GridOptions:
    """Read and check a grid file; raises :class:`ConfigError` naming the file and the key.

    The file is read bounded (:func:`pcavoid.io.yamlfile.read_yaml`); a kernel mapping that
    expands to more than ``max_configs`` kernels is refused before any is made.
    """
    p = Path(path)
    data = read_yaml(p)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected a mapping of keys (kernels, alpha, beta, ...) at the top")
    unknown = sorted(set(map(str, data)) - KEYS)
    if unknown:
        raise ConfigError(f"{p}: unknown key {brief(unknown[0])} (known keys: {', '.join(sorted(KEYS))})")
    return GridOptions(
        kernels=tuple(_kernels(p, data["kernels"], max_configs)) if "kernels" in data else None,
        alpha=_list(p, data, "alpha"),
        beta=_list(p, data, "beta"),
        sector_width=_list(p, data, "sector_width"),
        fov=_scalar(p, data, "fov"),
        alignment=Alignment(_choice(p, data, "alignment")) if "alignment" in data else None,
        horizon=_horizon(p, data),
        edge=Edge(_choice(p, data, "edge")) if "edge" in data else None,
        reduction=Reduction(_choice(p, data, "reduction")) if "reduction" in data else None,
        unknown=Unknown(_choice(p, data, "unknown")) if "unknown" in data else None,
        no_return=_no_return(p, data["no_return"]) if "no_return" in data else None,
        safety_distance=_scalar(p, data, "safety_distance"),
        robot_width=_scalar(p, data, "robot_width"),
        robot=_robot(p, data),
        seed=_seed(p, data["seed"]) if "seed" in data else None,
        rank_by=_text(p, data, "rank_by"),
        topic=_text(p, data, "topic"),
    )


def _list(p: Path, data: dict[Any, Any], key: str) -> tuple[float, ...] | None:
    return tuple(_numbers(p, key, data[key])) if key in data else None


def _scalar(p: Path, data: dict[Any, Any], key: str) -> float | None:
    """A number >= 0; ``None`` (or null in the file) is "not given"."""
    return _number(p, key, data[key], minimum=0) if data.get(key) is not None else None


def _horizon(p: Path, data: dict[Any, Any]) -> float | None:
    """``horizon``: metres, > 0 and at most :data:`~pcavoid.core.sectors.MAX_HORIZON_M`."""
    value = _scalar(p, data, "horizon")
    if value is not None and not 0 < value <= MAX_HORIZON_M:
        raise ConfigError(f"{p}: horizon: must be > 0 and at most {MAX_HORIZON_M:g} metres, got {value:g}")
    return value


def _robot(p: Path, data: dict[Any, Any]) -> RobotOptions | None:
    """The robot's keys (``footprint`` in any form of :func:`pcavoid.core.robot.outline_sizes`)."""
    if not any(data.get(k) is not None for k in ROBOT_KEYS):
        return None
    fp = data.get("footprint")
    limits = {k: _scalar(p, data, k) for k in ROBOT_KEYS[1:]}
    try:
        return RobotOptions(footprint=Footprint.parse(fp, "footprint") if fp is not None else None, **limits)
    except ConfigError as err:
        raise ConfigError(f"{p}: {err}") from None


def _choice(p: Path, data: dict[Any, Any], key: str) -> str:
    options = CHOICES[key]
    if not isinstance(data[key], str) or data[key] not in options:
        raise ConfigError(f"{p}: {key}: expected one of {', '.join(options)}, got {brief(data[key])}")
    return str(data[key])


def _no_return(p: Path, value: Any) -> frozenset[NoReturn]:
    items = value if isinstance(value, list) else [value]
    for v in items:
        if not isinstance(v, str) or v not in ("nan", "zero"):
            raise ConfigError(f"{p}: no_return: expected nan and/or zero, got {brief(v)}")
    return frozenset(NoReturn(v) for v in items)


def _seed(p: Path, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{p}: seed: expected a whole number, got {brief(value)}")
    return value


def _text(p: Path, data: dict[Any, Any], key: str) -> str | None:
    if key not in data:
        return None
    value = data[key]
    if not isinstance(value, str) or len(value) > MAX_TEXT:
        raise ConfigError(f"{p}: {key}: expected text, got {brief(value)}")
    if key == "rank_by" and value not in METRICS:
        raise ConfigError(f"{p}: rank_by: {brief(value)} is not a metric; metrics: {', '.join(METRICS)}")
    return value
