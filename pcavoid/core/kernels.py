"""Weighing kernels G(d) of equations 4-7 and their peers, and robust filters, in a registry
users can extend.

A kernel is a function of the sector distance ``d = |x - x_i|`` (a float array, ``d >= 0``) and
named float parameters. :class:`Kernel` binds a registered kernel to parameter values and a
truncation radius; its :meth:`Kernel.weights` give ``G(0..radius)``.

A *filter* (:func:`register_filter`: ``erosion``, ``median``, ``trimmed``) is no weighted sum:
``Q_i`` is a statistic of P over the window of sectors ``i-k .. i+k`` (its parameter ``k``), so
it has no kernel matrix. It is bound, named and parsed like a kernel (``median:k=2``), and
:class:`pcavoid.core.smoothing.KernelBank` applies it wherever a kernel is applied. Its
"weights" are its window (1 within ``k``, 0 beyond), which is what figure 2 draws for it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Final

import numpy as np
from numpy.typing import NDArray

from pcavoid.errors import ConfigError

FloatArray = NDArray[np.float64]
WeightFn = Callable[..., FloatArray]
#: ``stat(window, **params)``: the filter's statistic over the last axis of ``window`` (..., n, w),
#: in which NaN marks a position outside the field of view (never the centre sector).
FilterFn = Callable[..., FloatArray]

#: The paper takes at most 4 neighbours on each side (section II.C).
DEFAULT_RADIUS: Final = 4


@dataclass(frozen=True)
class KernelType:
    """A registered kernel: its formula, default parameters and their admissible values."""

    name: str
    fn: WeightFn
    defaults: Mapping[str, float]
    formula: str
    positive: frozenset[str] = field(default_factory=frozenset)
    """Parameters that must be > 0 (the others must be >= 0)."""
    radius_from: str | None = None
    """A parameter whose value is the default truncation radius (the kernel's own support)."""
    filter: FilterFn | None = None
    """A filter's statistic over its window (None: a weighing kernel)."""
    whole: frozenset[str] = field(default_factory=frozenset)
    """Parameters that must be whole numbers."""
    check: Callable[[Mapping[str, float]], str | None] | None = None
    """A check of the parameters together: the problem, as a phrase, or None."""

    @property
    def is_filter(self) -> bool:
        return self.filter is not None


KERNELS: dict[str, KernelType] = {}


def register_kernel(
    name: str,
    fn: WeightFn,
    defaults: Mapping[str, float] | None = None,
    *,
    formula: str = "",
    positive: frozenset[str] | set[str] = frozenset(),
    radius_from: str | None = None,
    replace: bool = False,
) -> KernelType:
    """Add a kernel to the registry.

    ``fn(d, **params)`` must return the weights at sector distances ``d`` (float array, d >= 0):
    1 at ``d = 0``, non-increasing, non-negative. ``radius`` is reserved for truncation.
    """
    if name in KERNELS and not replace:
        raise ConfigError(f"a kernel named {name!r} is already registered")
    params = dict(defaults or {})
    if "radius" in params:
        raise ConfigError("'radius' is reserved for the truncation radius of every kernel")
    kt = KernelType(name, fn, params, formula, frozenset(positive), radius_from)
    KERNELS[name] = kt
    return kt


def _greedy(d: FloatArray) -> FloatArray:
    return np.where(d == 0, 1.0, 0.0)


def _gaussian(d: FloatArray, w: float) -> FloatArray:
    return np.exp(-((d / w) ** 2))


def _rational(d: FloatArray, a: float, k: float) -> FloatArray:
    return a / (d**k + a)


def _inverse_power(d: FloatArray, k: float) -> FloatArray:
    return 1.0 / (1.0 + d**k)


def _inverse_shifted(d: FloatArray, k: float) -> FloatArray:
    return 1.0 / (1.0 + d) ** k


def _triangular(d: FloatArray, l: float) -> FloatArray:  # noqa: E741 - VFH's own name
    return np.where(d <= l, l - d + 1.0, 0.0)


def _box(d: FloatArray) -> FloatArray:
    return np.ones_like(d)


def register_filter(
    name: str,
    stat: FilterFn,
    defaults: Mapping[str, float] | None = None,
    *,
    formula: str = "",
    whole: frozenset[str] | set[str] = frozenset(),
    check: Callable[[Mapping[str, float]], str | None] | None = None,
    replace: bool = False,
) -> KernelType:
    """Add a robust filter to the registry: ``Q_i = stat(P over sectors i-k .. i+k)``.

    ``defaults`` must hold ``k``, the half-width of the window in sectors (a whole number >= 0).
    ``stat(window, **params)`` reduces the last axis of ``window`` (shape (..., n, 2k+1), or
    (..., n, n) when a wrapped window covers the whole circle) to shape (..., n); NaN marks a
    window position outside the field of view (truncated edges), and the centre is never NaN.
    It must be a statistic of the window's values as a set (their order is not defined), >= 0
    for P >= 0.
    """
    if name in KERNELS and not replace:
        raise ConfigError(f"a kernel named {name!r} is already registered")
    params = dict(defaults or {})
    if "k" not in params:
        raise ConfigError(f"filter {name!r} needs a window half-width parameter 'k'")
    if "radius" in params:
        raise ConfigError("'radius' is reserved for the truncation radius of every kernel")
    kt = KernelType(name, _window, params, formula, frozenset(), "k", stat, frozenset(whole) | {"k"}, check)
    KERNELS[name] = kt
    return kt


def _window(d: FloatArray, **_params: float) -> FloatArray:
    """A filter's window as weights: 1 everywhere (cut at ``k`` by the radius)."""
    return np.ones_like(d)


def _valid_count(window: FloatArray) -> NDArray[np.intp]:
    count: NDArray[np.intp] = np.count_nonzero(~np.isnan(window), axis=-1)
    return count


def _erosion(window: FloatArray, k: float) -> FloatArray:
    out: FloatArray = np.fmin.reduce(window, axis=-1)  # fmin skips the NaN of truncated edges
    return out


def _median(window: FloatArray, k: float) -> FloatArray:
    ordered = np.sort(window, axis=-1)  # NaN last
    m = _valid_count(window)
    lo = np.take_along_axis(ordered, ((m - 1) // 2)[..., None], axis=-1)[..., 0]
    hi = np.take_along_axis(ordered, (m // 2)[..., None], axis=-1)[..., 0]
    out: FloatArray = (lo + hi) / 2  # of an even count (a truncated edge): the mean of the middle two
    return out


def _trimmed(window: FloatArray, k: float, cut: float) -> FloatArray:
    ordered = np.sort(window, axis=-1)  # NaN last
    m = _valid_count(window)
    c = np.minimum(int(cut), (m - 1) // 2)  # a truncated window keeps at least one value
    j = np.arange(window.shape[-1])
    keep = (j >= c[..., None]) & (j < (m - c)[..., None])
    total = np.where(keep, ordered, 0.0).sum(axis=-1)
    out: FloatArray = total / (m - 2 * c)
    return out


def _cut_leaves_values(params: Mapping[str, float]) -> str | None:
    if params["cut"] > params["k"]:
        return f"cut must be at most k (it drops 2 cut of the 2 k + 1 values), got cut={params['cut']:g}"
    return None


register_kernel("greedy", _greedy, formula="1 if d == 0 else 0  (Q = P, ref. [1])")
register_kernel("gaussian", _gaussian, {"w": 1.0}, formula="exp(-(d/w)^2)  (eq. 4)", positive={"w"})
register_kernel(
    "rational", _rational, {"a": 1.0, "k": 2.0}, formula="a / (d^k + a)  (eq. 5)", positive={"a", "k"}
)
register_kernel(
    "inverse-power", _inverse_power, {"k": 2.0}, formula="1 / (1 + d^k)  (eq. 6, read)", positive={"k"}
)
register_kernel(
    "inverse-shifted", _inverse_shifted, {"k": 2.0}, formula="1 / (1 + d)^k  (eq. 7)", positive={"k"}
)
register_kernel("triangular", _triangular, {"l": 4.0}, formula="l - d + 1 for d <= l  (VFH)", radius_from="l")
register_kernel("box", _box, formula="1  (moving average over the radius)")
register_filter("erosion", _erosion, {"k": 1.0}, formula="min of P over i-k..i+k  (filter)")
register_filter("median", _median, {"k": 1.0}, formula="median of P over i-k..i+k  (filter)")
register_filter(
    "trimmed",
    _trimmed,
    {"k": 2.0, "cut": 1.0},
    formula="mean of P over i-k..i+k without its cut lowest and cut highest  (filter)",
    whole={"cut"},
    check=_cut_leaves_values,
)


def format_number(value: float) -> str:
    """Shortest text that reads back to the same float: 1 -> '1', 0.1 -> '0.1', inf -> 'inf'."""
    if math.isinf(value):
        return "inf"
    text = repr(float(value))
    return text[:-2] if text.endswith(".0") else text


@dataclass(frozen=True)
class Kernel:
    """A registered kernel with its parameters bound, truncated at ``radius`` sectors.

    ``radius`` may be ``math.inf`` (no truncation: every sector of the view weighs in); ``None``
    means the kernel's default: 4 (the paper's), or the kernel's own support where it has one
    (``triangular``: ``l``). A filter takes no radius: its window is ``k`` (the radius is set to it).
    """

    name: str
    params: tuple[tuple[str, float], ...] = ()
    radius: float | None = None

    def __post_init__(self) -> None:
        kt = KERNELS.get(self.name)
        if kt is None:
            raise ConfigError(f"unknown kernel {self.name!r}; known kernels: {', '.join(KERNELS)}")
        given = dict(self.params)
        unknown = sorted(set(given) - set(kt.defaults))
        if unknown:
            allowed = ", ".join(["radius", *kt.defaults])
            raise ConfigError(f"kernel {self.name!r} has no parameter {unknown[0]!r} (it takes: {allowed})")
        full = {**kt.defaults, **given}
        for key, value in full.items():
            if not math.isfinite(value) or value < 0 or (key in kt.positive and value == 0):
                need = "> 0" if key in kt.positive else ">= 0"
                raise ConfigError(
                    f"kernel {self.name!r}: {key} must be a finite number {need}, got {value:g}"
                )
            if key in kt.whole and value != int(value):
                raise ConfigError(f"kernel {self.name!r}: {key} must be a whole number >= 0, got {value:g}")
        problem = kt.check(full) if kt.check is not None else None
        if problem:
            raise ConfigError(f"kernel {self.name!r}: {problem}")
        if kt.is_filter and self.radius is not None:
            raise ConfigError(
                f"filter {self.name!r} takes no radius: its window is k sectors on each side "
                f"(e.g. {self.name}:k=2)"
            )
        radius = self.radius
        if radius is None:
            radius = math.floor(full[kt.radius_from]) if kt.radius_from else DEFAULT_RADIUS
        if not (radius >= 0) or (math.isfinite(radius) and radius != int(radius)):
            raise ConfigError(
                f"kernel {self.name!r}: radius must be a whole number >= 0 or inf, got {radius}"
            )
        object.__setattr__(self, "params", tuple(sorted(full.items())))
        object.__setattr__(self, "radius", float(radius))
        probe = self.weights(int(min(radius, 64)) + 1)
        if not (np.isfinite(probe).all() and (probe >= 0).all() and probe[0] > 0):
            raise ConfigError(
                f"kernel {self.label!r}: weights must be finite and >= 0, with G(0) > 0; "
                f"got {', '.join(f'{w:g}' for w in probe[:6])}, ..."
            )

    @property
    def radius_value(self) -> float:
        """The truncation radius in sectors (resolved: never ``None``)."""
        return DEFAULT_RADIUS if self.radius is None else self.radius

    @property
    def type(self) -> KernelType:
        return KERNELS[self.name]

    @property
    def is_filter(self) -> bool:
        """A robust filter (no weighted sum, no kernel matrix): :func:`register_filter`."""
        return self.type.is_filter

    @property
    def label(self) -> str:
        """Canonical spec, e.g. ``gaussian:w=1,radius=4`` or ``median:k=1``; :func:`parse_kernel`
        reads it back."""
        if self.name == "greedy":
            return "greedy"
        parts = [f"{k}={format_number(v)}" for k, v in self.params]
        if not self.is_filter:
            parts.append(f"radius={format_number(self.radius_value)}")
        return f"{self.name}:{','.join(parts)}"

    def __call__(self, d: FloatArray) -> FloatArray:
        """Weights at sector distances ``d`` (any shape, ``d >= 0``), zero beyond the radius."""
        dist = np.abs(np.asarray(d, dtype=np.float64))
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            w = np.asarray(self.type.fn(dist, **dict(self.params)), dtype=np.float64)
        out: FloatArray = np.broadcast_to(w, dist.shape).copy()
        out[dist > self.radius_value] = 0.0
        return out

    def weights(self, n: int) -> FloatArray:
        """``G(0), G(1), ..., G(n - 1)``: the weights a view of ``n`` sectors can use."""
        return self(np.arange(n, dtype=np.float64))


def parse_kernel(spec: str) -> Kernel:
    """Read ``NAME`` or ``NAME:key=value,...`` (e.g. ``gaussian:w=1.5,radius=4``, ``trimmed:k=3``)."""
    name, _, rest = spec.strip().partition(":")
    name = name.strip()
    params: dict[str, float] = {}
    radius: float | None = None
    seen: set[str] = set()
    if rest.strip():
        for item in rest.split(","):
            key, eq, raw = item.partition("=")
            key = key.strip()
            if not eq or not key:
                raise ConfigError(f"kernel spec {spec!r}: expected key=value, got {item.strip()!r}")
            try:
                value = float(raw)
            except ValueError:
                raise ConfigError(
                    f"kernel spec {spec!r}: {key} must be a number, got {raw.strip()!r}"
                ) from None
            if key in seen:
                raise ConfigError(f"kernel spec {spec!r}: {key} is given twice")
            seen.add(key)
            if key == "radius":
                radius = value
            else:
                params[key] = value
    return Kernel(name, tuple(params.items()), radius)
