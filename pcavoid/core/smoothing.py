"""Equation 2: Q, the correlation of P with a weighing kernel (ALGORITHM.md section 3).

``Q(x_i) = sum_x P(x) G(|x - x_i|)``, i.e. ``Q = P @ M`` with ``M[x, i] = G(|x - i|)``.

Mirror ties are exact. ``M`` is mirror-symmetric (``M[n-1-x, n-1-i] = M[x, i]`` under every
edge mode), so the right half of Q is the left half of the mirrored P's Q:
``Q[n-1-i] = (P[::-1] @ M)[i]``. Both halves are computed as the same matrix product, of the
same shape, with the same left-half columns of ``M``: a profile that is mirror-symmetric about
the heading (``P == P[::-1]``) gets bit-for-bit equal Q in mirrored sectors. One full matrix
product would sum each column in its own order and break such ties by round-off (about 1e-17),
which then decides the heading. See :func:`pcavoid.core.decision.decide` for the tie rule.

Robust filters (``erosion``, ``median``, ``trimmed``: :func:`pcavoid.core.kernels.register_filter`)
are not weighted sums and have no matrix: :func:`apply_filter` computes their statistic over a
sliding window of P, and :class:`KernelBank` applies them in their slots of the bank. Their
mirror ties are exact too: a statistic of the window's values as a set is computed from the
sorted window, which mirrored sectors share.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Final

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.kernels import Kernel
from pcavoid.errors import ConfigError

FloatArray = NDArray[np.float64]

#: A filter's sliding windows are made for this many values (float64) at a time, at most.
FILTER_CHUNK_VALUES: Final = 1 << 22


class Edge(str, Enum):
    """How the kernel treats the edges of the field of view."""

    TRUNCATE = "truncate"  # the paper: an edge sector simply has fewer neighbours
    RENORMALIZE = "renormalize"  # divide by the kernel weight inside the view
    WRAP = "wrap"  # a full 360 deg view is a circle


def kernel_matrix(
    kernel: Kernel, n: int, edge: Edge = Edge.TRUNCATE, *, full_circle: bool = False
) -> FloatArray:
    """The (n, n) matrix ``M`` with ``Q = P @ M`` (before normalising Q to sum 1).

    ``M[x, i] = G(|x - i|)`` with distance in sectors (circular under ``wrap``), so that
    ``Q(x_i) = sum_x P(x) G(|x - x_i|)``. For inspection and reference: :func:`smooth` gives
    the same Q, with exact mirror ties. A filter has no matrix (:class:`ConfigError`).
    """
    if kernel.is_filter:
        raise ConfigError(f"{kernel.label!r} is a filter, not a weighted sum: it has no kernel matrix")
    idx = np.arange(n)
    d = np.abs(idx[:, None] - idx[None, :]).astype(np.float64)
    if edge is Edge.WRAP:
        if not full_circle:
            raise ConfigError("edge mode 'wrap' needs a full 360 degree field of view")
        d = np.minimum(d, n - d)
    m = kernel(d)
    if edge is Edge.RENORMALIZE:
        m = unit_scaled(m)  # the column sums of huge weights (triangular:l=1e308) must not overflow
        m = m / m.sum(axis=0, keepdims=True)
    return m


#: Weights whose largest lies outside ``[2^-SAFE_EXPONENT, 2^SAFE_EXPONENT]`` are rescaled.
SAFE_EXPONENT: Final = 64


def unit_scaled(m: FloatArray) -> FloatArray:
    """``m`` times the power of two that brings its largest value into ``[1, 2)``, when that
    value lies outside ``[2^-64, 2^64]``; otherwise ``m`` itself.

    Q is normalised (and argmax Q is unchanged by any positive factor), so the scale of a
    kernel's weights means nothing; but ``triangular:l=1e308`` has weights near 1e308, whose
    sums overflow to inf and make every frame blocked. A power of two is exact in binary, and
    every kernel of the registry, whose largest weight ``G(0)`` is 1 (``l + 1`` for
    ``triangular``), is left bit for bit as it is.
    """
    top = float(np.max(m)) if m.size else 0.0
    if not (math.isfinite(top) and top > 0):
        return m
    exponent = math.frexp(top)[1] - 1  # top = f * 2^exponent, 1 <= f < 2
    if abs(exponent) <= SAFE_EXPONENT:
        return m
    scaled: FloatArray = np.ldexp(m, -exponent)
    return scaled


def _windows(rows: FloatArray, k: int, edge: Edge) -> FloatArray:
    """The windows ``rows[:, i-k .. i+k]`` of every sector ``i``: shape (R, n, w), a view.

    ``wrap`` continues round the circle (a window of more than ``n`` sectors is the whole circle,
    each sector once: shape (R, n, n)); ``truncate`` and ``renormalize`` pad with NaN, "no
    sector here" (a window wider than the view is cut to it).
    """
    n = rows.shape[-1]
    if edge is Edge.WRAP:
        if 2 * k + 1 > n:
            whole: FloatArray = np.broadcast_to(rows[:, None, :], (rows.shape[0], n, n))
            return whole
        padded = np.concatenate([rows[:, n - k :], rows, rows[:, :k]], axis=1) if k else rows
    else:
        k = min(k, n - 1)
        padded = np.pad(rows, ((0, 0), (k, k)), constant_values=np.nan) if k else rows
    view: FloatArray = np.lib.stride_tricks.sliding_window_view(padded, 2 * k + 1, axis=-1)
    return view


def apply_filter(
    p: FloatArray, kernel: Kernel, edge: Edge = Edge.TRUNCATE, *, full_circle: bool = False
) -> FloatArray:
    """A robust filter's Q for P of shape (..., n), before normalising: shape (..., n).

    ``Q_i`` is the filter's statistic of P over sectors ``i-k .. i+k``. Edges: ``truncate``
    takes only the sectors of the view; ``renormalize`` is the same (a filter is no weighted
    sum: there is no weight to divide by); ``wrap`` (a full circle only) continues round it.
    The windows are made for a few million values at a time (a loop over blocks of rows, not
    over frames).
    """
    kt = kernel.type
    if kt.filter is None:
        raise ConfigError(f"{kernel.label!r} is a weighing kernel, not a filter")
    edge = Edge(edge)
    if edge is Edge.WRAP and not full_circle:
        raise ConfigError("edge mode 'wrap' needs a full 360 degree field of view")
    p = np.asarray(p, dtype=np.float64)
    n = p.shape[-1]
    rows = p.reshape(-1, n)
    k = int(kernel.radius_value)
    params = dict(kernel.params)
    width = min(2 * min(k, n) + 1, n if edge is Edge.WRAP else 2 * n - 1)
    step = max(1, FILTER_CHUNK_VALUES // max(1, n * width))
    out = np.empty(rows.shape, dtype=np.float64)
    for lo in range(0, rows.shape[0], step):
        out[lo : lo + step] = kt.filter(_windows(rows[lo : lo + step], k, edge), **params)
    q: FloatArray = out.reshape(p.shape)
    return q


@dataclass(frozen=True)
class KernelBank:
    """K kernels (and filters) ready to smooth P of ``n`` sectors.

    Attributes:
        half: the left ``h = ceil(n / 2)`` columns of each kernel's matrix ``M``, shape (K, n, h),
            rescaled by a power of two when its weights are huge or tiny (:func:`unit_scaled`);
            the right half of Q comes from the mirrored P (see the module docstring). A filter's
            slot is zero (it has no matrix).
        edge: edge mode.
        filters: per slot, the filter applied there, or None for a weighing kernel; empty means
            every slot is a kernel.
    """

    half: FloatArray
    edge: Edge
    filters: tuple[Kernel | None, ...] = ()

    def __post_init__(self) -> None:
        if self.filters and len(self.filters) != self.half.shape[0]:
            raise ValueError(f"{len(self.filters)} filter slots for {self.half.shape[0]} kernels")
        if not any(f is not None for f in self.filters):
            object.__setattr__(self, "filters", ())

    @property
    def n(self) -> int:
        return int(self.half.shape[1])

    def __len__(self) -> int:
        return int(self.half.shape[0])

    @property
    def linear(self) -> NDArray[np.bool_]:
        """Which slots are weighing kernels (Q = P @ M), shape (K,); the others are filters."""
        if not self.filters:
            return np.ones(len(self), dtype=bool)
        return np.array([f is None for f in self.filters], dtype=bool)

    def select(self, slots: Sequence[int]) -> KernelBank:
        """The bank of some slots (in that order)."""
        index = list(slots)
        filters = tuple(self.filters[i] for i in index) if self.filters else ()
        return KernelBank(self.half[index], self.edge, filters)

    def smooth(self, p: FloatArray, *, normalize: bool = True) -> FloatArray:
        """Q of every kernel for P of shape (..., n): shape (K, ..., n).

        ``normalize`` divides each row of Q by its sum (all zero stays zero); skipping it does
        not move argmax Q (for callers that need only the decision), and gives ``P @ M`` up to
        the power of two of :func:`unit_scaled` (a filter's slot: :func:`apply_filter`).
        """
        p = np.asarray(p, dtype=np.float64)
        n, k = self.n, len(self)
        if p.shape[-1] != n:
            raise ValueError(f"P has {p.shape[-1]} sectors, the kernels were built for {n}")
        lead = p.shape[:-1]
        rows = np.ascontiguousarray(p.reshape(-1, n))
        if not self.filters:
            q = self._products(rows, self.half).reshape((k, *lead, n))
        else:
            q = np.empty((k, *lead, n))
            linear = np.flatnonzero(self.linear)
            if linear.size:
                q[linear] = self._products(rows, self.half[linear]).reshape((linear.size, *lead, n))
            full_circle = self.edge is Edge.WRAP  # (kernel_bank admits wrap on a full circle only)
            for slot, f in enumerate(self.filters):
                if f is not None:
                    q[slot] = apply_filter(rows, f, self.edge, full_circle=full_circle).reshape((*lead, n))
        if not normalize:
            return q
        total = q.sum(axis=-1, keepdims=True)
        out: FloatArray = np.divide(q, total, out=np.zeros_like(q), where=total > 0)
        return out

    @staticmethod
    def _products(rows: FloatArray, half: FloatArray) -> FloatArray:
        """``rows @ M`` for each half matrix (K, n, h): shape (K, R, n), with exact mirror ties."""
        n = rows.shape[-1]
        mirrored = np.ascontiguousarray(rows[:, ::-1])
        # Two products of one shape (K, rows, h): the same code path sums both in the same order.
        left = np.matmul(rows[None], half)
        right = np.matmul(mirrored[None], half)
        q: FloatArray = np.concatenate([left, right[:, :, : n - half.shape[2]][:, :, ::-1]], axis=-1)
        return q

    def matrices(self) -> FloatArray:
        """The (K, n, n) matrices ``M`` with ``Q = P @ M`` (before normalising), for inspection.

        A filter has none: its slot is NaN (see :attr:`linear`).
        """
        m: FloatArray = self.smooth(np.eye(self.n), normalize=False)  # row x: Q of P = e_x
        m[~self.linear] = np.nan
        return m


def kernel_bank(
    kernels: Sequence[Kernel], n: int, edge: Edge = Edge.TRUNCATE, *, full_circle: bool = False
) -> KernelBank:
    """The kernels' matrices for a view of ``n`` sectors (``full_circle``: the view is 360 deg);
    a filter gets a zero slot and is applied by :meth:`KernelBank.smooth`."""
    if not kernels:
        raise ConfigError("no kernel to smooth with")
    edge = Edge(edge)
    h = (n + 1) // 2
    halves = []
    for k in kernels:
        if k.is_filter:
            if edge is Edge.WRAP and not full_circle:
                raise ConfigError("edge mode 'wrap' needs a full 360 degree field of view")
            halves.append(np.zeros((n, h)))
            continue
        m = kernel_matrix(k, n, edge, full_circle=full_circle)
        if not np.isfinite(m).all():  # Kernel() checks G(0..64); a registered fn may go wrong beyond
            d = int(np.flatnonzero(~np.isfinite(m[0]))[0]) if not np.isfinite(m[0]).all() else -1
            where = f" at sector distance {d}" if d >= 0 else ""
            raise ConfigError(f"kernel {k.label!r}: its weights are not finite{where} ({n} sectors)")
        halves.append(unit_scaled(m)[:, :h])
    filters = tuple(k if k.is_filter else None for k in kernels)
    return KernelBank(np.ascontiguousarray(np.stack(halves)), edge, filters)


def smooth(
    p: FloatArray,
    kernel: Kernel,
    edge: Edge = Edge.TRUNCATE,
    *,
    full_circle: bool = False,
    normalize: bool = True,
) -> FloatArray:
    """Q for P of shape (..., n) under one kernel, normalised to sum 1 (all zero stays zero).

    Mirror-symmetric P gives exactly mirror-symmetric Q. ``full_circle`` says the ``n`` sectors
    make a 360 deg view (needed for ``wrap``).
    """
    p = np.asarray(p, dtype=np.float64)
    bank = kernel_bank([kernel], p.shape[-1], edge, full_circle=full_circle)
    q: FloatArray = bank.smooth(p, normalize=normalize)[0]
    return q
