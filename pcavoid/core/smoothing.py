"""Equation 2: Q, the correlation of P with a weighing kernel (ALGORITHM.md section 3)."""

from __future__ import annotations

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
    ``Q(x_i) = sum_x P(x) G(|x - x_i|)``.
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


def smooth(p: FloatArray, matrix: FloatArray, *, normalize: bool = True) -> FloatArray:
    """Q for P of shape (..., n): ``P @ matrix``, normalised to sum 1 (all zero stays zero).

    ``normalize=False`` skips the normalisation, which does not move argmax Q (for callers that
    need only the decision).
    """
    q = np.asarray(p, dtype=np.float64) @ matrix
    if not normalize:
        return q
    total = q.sum(axis=-1, keepdims=True)
    out: FloatArray = np.divide(q, total, out=np.zeros_like(q), where=total > 0)
    return out
