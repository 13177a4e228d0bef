"""Equation 1: the probabilistic clearance P (ALGORITHM.md section 2)."""

from __future__ import annotations

from enum import Enum

import numpy as np
from numpy.typing import NDArray

from pcavoid.errors import ConfigError

FloatArray = NDArray[np.float64]


class Alignment(str, Enum):
    """Eq. 1's alignment term (ALGORITHM.md section 2).

    ``abs`` is the paper's ``|cos theta|^beta``; ``forward`` is ``max(0, cos theta)^beta``. Within
    a field of view of 180 deg or less every centre has ``cos theta >= 0`` and the two are the
    same numbers; over a wider view ``abs`` weighs a sector behind the robot as much as the one
    ahead, ``forward`` gives it nothing (beta > 0).
    """

    ABS = "abs"
    FORWARD = "forward"


def parse_alignment(value: object) -> Alignment | None:
    """``value`` as an :class:`Alignment` (``None`` stays: "the default"); :class:`ConfigError`
    if it is neither ``abs`` nor ``forward``."""
    if value is None:
        return None
    if value not in tuple(Alignment):
        raise ConfigError(f"alignment must be abs or forward, got {value!r}")
    return Alignment(value)


def default_alignment(fov_deg: float) -> Alignment:
    """The alignment a run uses unless told: the paper's ``abs`` up to 180 deg (where the two
    agree), ``forward`` over a wider view (docs/decisions.md, "Eq. 1 over a full view")."""
    return Alignment.FORWARD if fov_deg > 180 else Alignment.ABS


def peak_isolation(p: FloatArray, *, circular: bool = False) -> FloatArray:
    """How far P's most isolated sector rises above both its neighbours, per row of ``p``.

    For sector ``i`` the rise is ``P_i - max(P_{i-1}, P_{i+1})`` (a missing neighbour at the edge
    of a partial view counts as 0; with ``circular`` the view is a ring). Returns the largest
    rise of each row, shape ``p.shape[:-1]``: the paper's point A stands out as a large value.
    """
    x = np.asarray(p, dtype=np.float64)
    if circular:
        left, right = np.roll(x, 1, axis=-1), np.roll(x, -1, axis=-1)
    else:
        pad = np.zeros((*x.shape[:-1], 1))
        left = np.concatenate([pad, x[..., :-1]], axis=-1)
        right = np.concatenate([x[..., 1:], pad], axis=-1)
    rise: FloatArray = (x - np.maximum(left, right)).max(axis=-1)
    return rise


def abs_cos(centers: FloatArray) -> FloatArray:
    """``|cos theta_i|`` as eq. 1 has it, shape (n,): mirrored sectors get equal values, and
    ``cos(+-90 deg)`` (6e-17 in floating point) is 0."""
    return alignment_cos(centers, Alignment.ABS)


def alignment_cos(centers: FloatArray, alignment: Alignment = Alignment.ABS) -> FloatArray:
    """Eq. 1's cosine, shape (n,), before the power ``beta``: ``|cos theta_i|`` (``abs``) or
    ``max(0, cos theta_i)`` (``forward``). Mirrored sectors get equal values; a cosine below
    1e-12 in magnitude (``cos(+-90 deg)`` is 6e-17 in floating point) is 0. Where
    ``cos theta_i >= 0`` (a view of 180 deg or less) both give the very same numbers."""
    cos = np.cos(np.abs(np.asarray(centers, dtype=np.float64)))  # |theta| first: mirrors
    return aligned(cos, alignment)


def aligned(cos: FloatArray, alignment: Alignment) -> FloatArray:
    """Eq. 1's rule for a cosine (any shape; changed in place): ``|cos|`` for ``abs``, and a
    cosine below 1e-12 is 0 (at right angles there is no alignment). Also the goal's
    (:func:`pcavoid.core.goal.goal_alignment`)."""
    if Alignment(alignment) is Alignment.ABS:
        cos = np.abs(cos)
    cos[cos < 1e-12] = 0.0
    return cos


def scaled_ranges(r: FloatArray) -> FloatArray:
    """``R`` over each row's largest ``R`` (0 for a row of zeros), shape of ``r``.

    P does not change when R is scaled, so eq. 1 scales by the largest R first: ``R^alpha``
    cannot overflow for any alpha, and a frame is blocked only when no sector has clearance.
    """
    scale = r.max(axis=-1, keepdims=True) if r.size else r
    rel: FloatArray = np.divide(r, scale, out=np.zeros_like(r), where=scale > 0)
    return rel


def normalised(weight: FloatArray) -> FloatArray:
    """Each row of ``weight`` over its sum (in place where every row has one); a row summing to
    0 (every sector blocked) stays all zero."""
    total = weight.sum(axis=-1, keepdims=True)
    if (total > 0).all():
        p: FloatArray = np.divide(weight, total, out=weight)
    else:
        p = np.divide(weight, total, out=np.zeros_like(weight), where=total > 0)
    return p


def clearance(
    ranges: FloatArray,
    centers: FloatArray,
    alpha: FloatArray | float = 1.0,
    beta: FloatArray | float = 1.0,
    *,
    alignment: Alignment = Alignment.ABS,
) -> FloatArray:
    """``P_i = R_i^alpha |cos theta_i|^beta / sum_j R_j^alpha |cos theta_j|^beta``.

    Args:
        ranges: sector ranges R, metres, shape (..., n).
        centers: sector centres theta, radians, shape (n,).
        alpha, beta: scalars, or arrays of shape (A,) to evaluate A parameter pairs at once; the
            result then gets a leading axis of length A.
        alignment: the paper's ``|cos theta|`` (``abs``) or ``max(0, cos theta)`` (``forward``):
            :func:`alignment_cos`.

    Returns:
        P with shape (n,)-suffixed as above. Each row sums to 1, or is all zero when every sector
        is blocked (a frame with no clearance at all: the caller marks it ``blocked``). A sector
        with ``R_i = 0`` has ``P_i = 0`` even for ``alpha = 0`` (0^0 is read as 0: no clearance).
    """
    r = np.asarray(ranges, dtype=np.float64)
    a = np.asarray(alpha, dtype=np.float64)
    b = np.asarray(beta, dtype=np.float64)
    if a.shape != b.shape or a.ndim > 1:
        raise ValueError(
            f"alpha and beta must be scalars or arrays of one shape (A,), got {a.shape} and {b.shape}"
        )
    cos = alignment_cos(centers, alignment)
    rel = scaled_ranges(r)
    if a.ndim == 1:
        a = a.reshape((-1,) + (1,) * r.ndim)
        b = b.reshape((-1,) + (1,) * r.ndim)
    # (One power per pair, though a grid repeats exponents: numpy's power takes faster paths
    # for some exponents, such as sqrt for 0.5, depending on the shapes of the call, and the
    # last bit of P, hence a decision at a tie, would depend on the grid.)
    # (The products and the zeroing in place: each element is the same, with fewer arrays.)
    with np.errstate(divide="ignore", invalid="ignore", under="ignore"):
        weight: FloatArray = np.power(rel, a)
        np.multiply(weight, np.power(cos, b), out=weight)
    blocked = ~(rel > 0)
    if blocked.any():  # (when every sector has clearance there is nothing to clear)
        np.copyto(weight, 0.0, where=blocked)
    return normalised(weight)
