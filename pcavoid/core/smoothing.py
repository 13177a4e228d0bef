"""Equation 2: Q, the correlation of P with a weighing kernel (ALGORITHM.md section 3).

``Q(x_i) = sum_x P(x) G(|x - x_i|)`` is computed by sector distance, not as a matrix product:

    Q_i = G(0) P_i + G(1) (P_{i-1} + P_{i+1}) + G(2) (P_{i-2} + P_{i+2}) + ...

Every sector is summed in the same order, and the two neighbours at one distance are added
first (floating-point addition is commutative), so a profile that is mirror-symmetric about the
heading gives *exactly* equal Q in mirrored sectors. A matrix product sums in an order that
depends on the position, and breaks such ties by round-off (about 1e-17), which then decides
the heading. With exact ties the decision can use exact comparison: see
:func:`pcavoid.core.decision.decide`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.kernels import Kernel
from pcavoid.errors import ConfigError

FloatArray = NDArray[np.float64]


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
    the same Q up to round-off, with exact mirror ties.
    """
    idx = np.arange(n)
    d = np.abs(idx[:, None] - idx[None, :]).astype(np.float64)
    if edge is Edge.WRAP:
        if not full_circle:
            raise ConfigError("edge mode 'wrap' needs a full 360 degree field of view")
        d = np.minimum(d, n - d)
    m = kernel(d)
    if edge is Edge.RENORMALIZE:
        m = m / m.sum(axis=0, keepdims=True)
    return m


def _neighbour_sums(p: FloatArray, d: int, wrap: bool) -> FloatArray:
    """``P_{i-d} + P_{i+d}`` for every sector ``i`` (a missing neighbour is 0; one, not two, at
    ``d = n/2`` on a circle)."""
    n = p.shape[-1]
    if wrap:
        left = np.roll(p, d, axis=-1)  # left[i] = p[i - d]
        return left if 2 * d == n else left + np.roll(p, -d, axis=-1)
    out = np.zeros_like(p)
    out[..., d:] += p[..., : n - d]
    out[..., : n - d] += p[..., d:]
    return out


@dataclass(frozen=True)
class KernelBank:
    """K kernels ready to smooth P of ``n`` sectors: weights by sector distance.

    Attributes:
        weights: ``G_k(d)`` for ``d = 0..D``, shape (K, D + 1); ``D`` is the largest distance
            any kernel weighs (its radius, at most what the view has).
        n: sectors.
        edge: edge mode.
        divisor: under ``renormalize``, each sector's kernel weight inside the view, shape
            (K, n); ``None`` otherwise.
    """

    weights: FloatArray
    n: int
    edge: Edge
    divisor: FloatArray | None = None

    def __len__(self) -> int:
        return int(self.weights.shape[0])

    def smooth(self, p: FloatArray, *, normalize: bool = True) -> FloatArray:
        """Q of every kernel for P of shape (..., n): shape (K, ..., n).

        ``normalize`` divides each row of Q by its sum (all zero stays zero); skipping it does
        not move argmax Q (for callers that need only the decision).
        """
        p = np.asarray(p, dtype=np.float64)
        if p.shape[-1] != self.n:
            raise ValueError(f"P has {p.shape[-1]} sectors, the kernels were built for {self.n}")
        k = len(self)
        extra = (1,) * p.ndim
        q = self.weights[:, 0].reshape((k, *extra)) * p[None]
        wrap = self.edge is Edge.WRAP
        for d in range(1, self.weights.shape[1]):
            q += self.weights[:, d].reshape((k, *extra)) * _neighbour_sums(p, d, wrap)[None]
        if self.divisor is not None:
            q /= self.divisor.reshape((k, *(1,) * (p.ndim - 1), self.n))
        if not normalize:
            return q
        total = q.sum(axis=-1, keepdims=True)
        out: FloatArray = np.divide(q, total, out=np.zeros_like(q), where=total > 0)
        return out

    def matrices(self) -> FloatArray:
        """The (K, n, n) matrices ``M`` with ``Q = P @ M`` (before normalising), for inspection."""
        m: FloatArray = self.smooth(np.eye(self.n), normalize=False)  # row x: Q of P = e_x
        return m


def kernel_bank(
    kernels: Sequence[Kernel], n: int, edge: Edge = Edge.TRUNCATE, *, full_circle: bool = False
) -> KernelBank:
    """The kernels' weights for a view of ``n`` sectors (``full_circle``: the view is 360 deg)."""
    if not kernels:
        raise ConfigError("no kernel to smooth with")
    edge = Edge(edge)
    if edge is Edge.WRAP and not full_circle:
        raise ConfigError("edge mode 'wrap' needs a full 360 degree field of view")
    reach = n // 2 if edge is Edge.WRAP else n - 1  # the farthest neighbour a sector has
    weights = np.stack([k.weights(reach + 1) for k in kernels])
    used = np.flatnonzero(weights.any(axis=0))
    weights = weights[:, : int(used[-1]) + 1] if used.size else weights[:, :1]
    bank = KernelBank(weights, n, edge)
    if edge is Edge.RENORMALIZE:
        divisor = KernelBank(weights, n, Edge.TRUNCATE).smooth(np.ones(n), normalize=False)
        bank = KernelBank(weights, n, edge, divisor)
    return bank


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
