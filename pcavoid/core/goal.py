"""Eq. 1 with a goal (ALGORITHM.md section 7): the alignment term measured from the goal.

The sectors stay about the robot's heading (what its sensors see); only the alignment is
``max(0, cos(theta_i - g))^beta`` for the goal's bearing ``g`` in the robot frame, so that P
pulls towards the goal and never rewards facing away from it. Ties then go to the sector
closest to the goal, then to the lower index. ``pcavoid simulate --alignment abs`` measures the
paper's ``|cos(theta_i - g)|^beta`` instead (:class:`~pcavoid.core.clearance.Alignment`); a replay
with ``--goal-topic`` always takes ``max(0, cos)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.clearance import Alignment, aligned, normalised, scaled_ranges

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


def goal_alignment(
    centers: FloatArray, goal: FloatArray, beta: FloatArray | float, alignment: Alignment = Alignment.FORWARD
) -> FloatArray:
    """``max(0, cos(theta_i - g))^beta`` (or ``|cos(theta_i - g)|^beta`` with ``abs``), shape
    (F, n), for goal bearings ``goal`` (F,).

    ``cos`` below 1e-12 is 0 (a sector at right angles to the goal has no alignment), and
    ``0^0`` is 1 (``beta = 0`` ignores the goal), as numpy's power has it.
    """
    diff = np.asarray(centers, dtype=np.float64)[None, :] - np.asarray(goal, dtype=np.float64)[:, None]
    cos = aligned(np.cos(diff), alignment)
    b = np.asarray(beta, dtype=np.float64)
    out: FloatArray = np.power(cos, b[:, None] if b.ndim == 1 else b)
    return out


def goal_clearance(
    ranges: FloatArray,
    centers: FloatArray,
    goal: FloatArray,
    alpha: FloatArray | float = 1.0,
    beta: FloatArray | float = 1.0,
    alignment: Alignment = Alignment.FORWARD,
) -> FloatArray:
    """P (F, n) of eq. 1 with the goal's alignment: ``R_i^alpha max(0, cos(theta_i - g))^beta``
    (:func:`goal_alignment`) normalised per row; a row of zeros where no sector has both
    clearance and alignment (``blocked``). ``alpha``/``beta`` are scalars or one value per row (F,)."""
    r = np.asarray(ranges, dtype=np.float64)
    a = np.asarray(alpha, dtype=np.float64)
    rel = scaled_ranges(r)
    with np.errstate(divide="ignore", invalid="ignore", under="ignore"):
        weight: FloatArray = np.power(rel, a[:, None] if a.ndim == 1 else a)
        weight *= goal_alignment(centers, goal, beta, alignment)
    weight[~(rel > 0)] = 0.0
    return normalised(weight)


def goal_tie_key(centers: FloatArray, goal: FloatArray) -> FloatArray:
    """Tie preferences (F, n) for :func:`~pcavoid.core.decision.decide`: the sector closest to
    the goal's bearing wins (the largest key), then the lower index."""
    diff = np.asarray(centers, dtype=np.float64)[None, :] - np.asarray(goal, dtype=np.float64)[:, None]
    off = np.abs(np.mod(diff + np.pi, 2 * np.pi) - np.pi)
    key: FloatArray = -np.round(off, 12).astype(np.float64)
    return key
