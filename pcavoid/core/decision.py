"""The decision: argmax Q with the tie rule and the blocked status (ALGORITHM.md section 4)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
BoolArray = NDArray[np.bool_]

#: Q values within ``max(TIE_ULPS, 4 n)`` machine epsilons of the largest Q (for ``n``
#: sectors) below it tie with it: 1.4e-14 relative up to 16 sectors, 3.2e-12 at 3600. Mirror-
#: symmetric profiles tie exactly (pcavoid.core.smoothing); this covers what is equal in exact
#: arithmetic but summed along different paths, such as a uniform P under ``renormalize``,
#: whose Q differ by an ulp per summed term (a wide kernel sums up to ``n`` terms). Real
#: differences are far larger: a Gaussian tail weight G(4) = 1.1e-7 times a 2.5 cm change of
#: clearance moves Q by 4.9e-10 (relative), and must decide.
TIE_ULPS: Final = 64

#: ``sector`` of a frame with no clearance anywhere.
NO_SECTOR: Final = -1


@dataclass(frozen=True)
class DecisionBatch:
    """Decisions for frames along the trailing axis; every field has the same shape.

    ``sector`` is -1 and ``heading``/``q_max``/``margin`` NaN where no sector has any clearance.
    A frame whose chosen sector is closer than the safety distance keeps its sector and heading
    but has ``blocked`` True.
    """

    sector: IntArray
    heading: FloatArray  # radians, robot frame, positive = left
    q_max: FloatArray
    margin: FloatArray  # q_max minus the best other sector's Q
    blocked: BoolArray


def tie_rank(centers: FloatArray) -> IntArray:
    """Rank of each sector under the tie rule: closest to the reference first, then lower index."""
    order = np.lexsort((np.arange(centers.size), np.round(np.abs(centers), 12)))
    rank = np.empty(centers.size, dtype=np.intp)
    rank[order] = np.arange(centers.size)
    return rank


def decide(
    q: FloatArray,
    centers: FloatArray,
    reference: float = 0.0,
    ranges: FloatArray | None = None,
    safety_distance: float = 0.0,
    *,
    with_margin: bool = True,
    tie_key: FloatArray | None = None,
) -> DecisionBatch:
    """Choose a sector per row of ``q`` (shape (..., n)): argmax Q, exact ties by :func:`tie_rank`.

    Sectors tie when their Q differs by no more than round-off can make: ``max(TIE_ULPS, 4 n)``
    machine epsilons of the largest Q (mirror-symmetric profiles give exactly equal Q). The
    margin of a tie is exactly 0.

    Args:
        q: smoothed clearance, shape (..., n); a row of zeros means no clearance (blocked).
        centers: sector centres relative to the reference direction, radians, shape (n,).
        reference: the reference direction in the robot frame (added to the heading), radians.
        ranges: sector ranges R broadcastable to ``q``, metres; needed for ``safety_distance``.
        with_margin: compute the margin (skip it when only the sectors are needed).
        safety_distance: a chosen sector whose R is below this is ``blocked``, metres. A chosen
            sector with ``R = 0`` (blocked or unknown, picked because its neighbours are clear)
            is always ``blocked``: the avoider would drive into it.
        tie_key: per-row tie preferences broadcastable to ``q`` (the largest wins, then the
            lower index), instead of :func:`tie_rank` of ``centers`` (the closed loop prefers
            the sector nearest the goal).
    """
    q = np.asarray(q, dtype=np.float64)
    n = q.shape[-1]
    first = q.argmax(axis=-1)
    q_max = np.take_along_axis(q, first[..., None], axis=-1)[..., 0]  # faster than max
    # A tie is only what round-off can make (TIE_ULPS); any larger difference is real.
    tol = (max(TIE_ULPS, 4 * n) * np.finfo(np.float64).eps) * np.abs(q_max)
    tied = q >= (q_max - tol)[..., None]
    # Of the tied sectors, the best under the tie rule: the largest of (n - rank), the first max
    # (uint16 while it fits: less memory to scan).
    pref_type = np.uint16 if n < 2**16 else np.intp
    sector = np.asarray(first).astype(np.intp)  # a row's only tied sector is its first max
    ties = np.count_nonzero(tied, axis=-1) > 1
    if ties.any() and tie_key is None:
        preference = (n - tie_rank(np.asarray(centers, dtype=np.float64))).astype(pref_type)
        sector[ties] = (tied[ties] * preference).argmax(axis=-1)
    elif ties.any():
        key = np.broadcast_to(np.asarray(tie_key, dtype=np.float64), q.shape)[ties]
        sector[ties] = np.where(tied[ties], key, -np.inf).argmax(axis=-1)
    if not with_margin:
        margin = np.full(q_max.shape, np.nan)
    elif n > 1:
        top2 = np.partition(q, n - 2, axis=-1)[..., n - 2 :]
        gap = top2[..., 1] - top2[..., 0]
        margin = np.where(gap <= tol, 0.0, gap)  # a tie has a margin of exactly 0
    else:
        margin = np.full(q_max.shape, np.nan)  # no runner-up
    none = q_max <= 0
    heading = np.asarray(centers, dtype=np.float64)[sector] + reference
    blocked = none.copy()
    if ranges is not None:
        r = np.broadcast_to(ranges, q.shape)
        chosen_r = np.take_along_axis(r, sector[..., None], axis=-1)[..., 0]
        blocked |= (chosen_r < safety_distance) | (chosen_r <= 0)
    sector = np.where(none, NO_SECTOR, sector)
    heading = np.where(none, np.nan, heading)
    q_max = np.where(none, np.nan, q_max)
    margin = np.where(none, np.nan, margin)
    return DecisionBatch(sector=sector, heading=heading, q_max=q_max, margin=margin, blocked=blocked)
