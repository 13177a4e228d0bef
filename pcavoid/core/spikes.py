"""The spike injection of the sweep's spike rate (ALGORITHM.md section 6): a spurious
max-range reading in one hashed sector per frame, and whether the decision moves to it. Pure numpy.
"""

from __future__ import annotations

from typing import Final

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.clearance import alignment_cos
from pcavoid.core.engine import Evaluator, GroupWork
from pcavoid.core.records import Batch

FloatArray = NDArray[np.float64]


def spike_sectors(seed: int, frames: NDArray[np.int64], n: int) -> NDArray[np.intp]:
    """A sector per frame for the spike injection: a stateless hash of (seed, frame) mod n.

    The same frame gets the same sector however the log is batched (splitmix64).
    """
    with np.errstate(over="ignore"):  # uint64 arithmetic wraps, as the hash means it to
        z = frames.astype(np.uint64) + np.uint64(seed % 2**64) * np.uint64(0x9E3779B97F4A7C15)
        z = z + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    sectors: NDArray[np.intp] = (z % np.uint64(n)).astype(np.intp)
    return sectors


#: A spiked decision is taken as certain when the spiked sector's Q wins, or loses, by more than
#: this share of the largest Q: a thousand times what round-off can make (about 2e-12 at 3,600
#: sectors, the tie tolerance included). A closer call is computed in full.
SPIKE_BAND: Final = 1e-9


class SpikeInjection:
    """The spike injection of one batch (ALGORITHM.md section 6), width group by width group as
    :meth:`Evaluator.evaluate` goes (pass :meth:`observe` as its ``observe``).

    Frame ``f`` of width group ``g`` gets ``R[at] = min(range_max, horizon)`` in the sector
    ``at`` hashed from ``(seed + 7919 g, frame)`` (:func:`spike_sectors`); it is *eligible* for
    a configuration when that raises ``R[at]``, the frame has a heading and ``at`` was not
    chosen anyway; it *jumps* when the decision on the spiked R is ``at``.

    Raising one ``R[at]`` raises P in that sector alone, up to a positive factor (the
    normalisation; eq. 1's alignment is the evaluation's, ``abs`` or ``forward``, so a sector
    that it gives no alignment keeps P = 0), so the spiked Q of each configuration is its
    evaluated Q plus a multiple of row ``at`` of the kernel matrix, up to that factor, which no
    argmax sees. Where that sum says by more than :data:`SPIKE_BAND` whether ``at`` wins, it is
    the answer that evaluating the spiked R in full gives (every term is positive, so round-off
    is relative); where it does not, or a kernel has negative weights, the configurations of
    those kernels and (alpha, beta) pairs are evaluated in full on the spiked R (all frames: the
    same arithmetic as before).
    A robust filter (``erosion``, ``median``, ``trimmed``) is no sum of rows: its configurations
    are always evaluated in full.
    """

    def __init__(self, evaluator: Evaluator, batch: Batch, seed: int, goal: FloatArray | None = None) -> None:
        self.ev = evaluator
        self.goal = goal  # (F,): decided about a goal; then every spiked decision is evaluated in full
        self.value = min(batch.max_range, batch.horizon(evaluator.settings.binning))
        grids = evaluator.grids()
        self.at = [spike_sectors(seed + 7919 * gi, batch.frame, g.n) for gi, g in enumerate(grids)]
        self.eligible: dict[int, NDArray[np.bool_]] = {}  # (K, A, F) per width group
        self.jumps: dict[int, NDArray[np.bool_]] = {}
        self.full_groups = 0  # groups evaluated in full on the spiked R (for tests)

    def observe(self, work: GroupWork) -> None:
        """Eligibility and jumps of one width group's configurations (K, A, F)."""
        at = self.at[work.index]
        rows = np.arange(at.size)
        dec = work.decisions
        eligible = (work.ranges[rows, at] < self.value) & ~dec.blocked & (dec.sector != at)
        if self.goal is None:
            jumps, unsure = self._by_one_row(work, at)
        else:  # eq. 1 about the goal differs per frame: no shortcut
            unsure = np.ones(work.q.shape[:-1], dtype=bool)
            jumps = ~unsure
        unsure &= eligible
        if unsure.any():  # the kernels and (alpha, beta) pairs of the close calls, in full
            kernels = np.flatnonzero(unsure.any(axis=(1, 2)))
            pairs = np.flatnonzero(unsure.any(axis=(0, 2)))
            spiked = work.ranges.copy()
            spiked[rows, at] = self.value
            chosen = self.ev.group_sectors(work.index, spiked, kernels.tolist(), pairs.tolist(), self.goal)
            full = chosen == at
            jumps[np.ix_(kernels, pairs)] = full
            self.full_groups += 1
        self.eligible[work.index] = eligible
        self.jumps[work.index] = jumps

    def per_config(self) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """Eligible and jumped, shape (C, F), for the configurations of the evaluator."""
        slots = self.ev.slots
        eligible = np.stack([self.eligible[g][k, a] for g, a, k in slots])
        jumps = np.stack([self.jumps[g][k, a] for g, a, k in slots])
        return eligible, jumps

    def _by_one_row(
        self, work: GroupWork, at: NDArray[np.intp]
    ) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """(jumps, unsure), (K, A, F), from the evaluated Q plus the spike's row of the kernels."""
        q = work.q
        linear = work.kernels.linear  # (K,): a filter's Q is no P @ M: its slots are unsure
        if work.normalized or work.kernels.half.min() < 0 or not linear.any():  # (not P @ M; negative terms)
            unsure: NDArray[np.bool_] = np.ones(q.shape[:-1], dtype=bool)
            return ~unsure, unsure
        rows = np.arange(at.size)
        p, r = work.p, work.ranges
        cos = alignment_cos(work.grid.centers, self.ev.settings.eq1_alignment())  # as evaluated
        align = np.power(cos, work.betas[:, None])  # (A, n): eq. 1's |cos|^beta or max(0, cos)^beta
        ref = p.argmax(axis=-1)  # (A, F): a sector with P > 0 relates P to the weights of eq. 1
        p_ref = np.take_along_axis(p, ref[..., None], axis=-1)[..., 0]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            # P_at after the spike, in the evaluated P's units: W'_at / W_ref * P_ref
            raised = (self.value / r[rows, ref]) ** work.alphas[:, None] * align[:, at]
            raised = raised / np.take_along_axis(align, ref, axis=1) * p_ref
            rise = raised - p[:, rows, at]  # (A, F)
            sectors, inverse = np.unique(at, return_inverse=True)
            kernel_rows = work.kernels.smooth(np.eye(p.shape[-1])[sectors], normalize=False)  # (K, U, n)
            spiked = rise[None, :, :, None] * kernel_rows[:, None, inverse, :]
            spiked += q  # (the sum of q + rise * row, in place)
            at_q = spiked[:, :, rows, at]
            spiked[:, :, rows, at] = -np.inf
            others = spiked.max(axis=-1)
            top = np.maximum(at_q, others)  # the max with at_q: max is exact, and NaN stays NaN
            lead = at_q - others
        band = SPIKE_BAND * top
        jumps: NDArray[np.bool_] = lead > band
        unsure = ~(jumps | (lead < -band))
        if not linear.all():
            jumps[~linear] = False
            unsure[~linear] = True
        return jumps, unsure
