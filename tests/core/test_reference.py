"""The vectorised core against a plain, loop-by-loop reading of ALGORITHM.md sections 1-4."""

from __future__ import annotations

import math
import sys

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from pcavoid.core import BinningPolicy, Config, Edge, Evaluator, Settings, Unknown, parse_kernel
from pcavoid.core.clearance import Alignment
from pcavoid.core.records import Scan, ScanBatch

RMIN, RMAX = 0.05, 12.0


def reference(
    ranges: list[float],
    angle_min: float,
    inc: float,
    fov_deg: float,
    width_deg: float,
    spec: str,
    alpha: float,
    beta: float,
    edge: str,
    horizon: float | None,
    unknown_free: bool,
    alignment: str = "abs",
) -> tuple[int, list[float]]:
    """(chosen sector or -1, Q), computed the slow way straight from the text of the spec
    (``alignment``: eq. 1's ``|cos theta|`` or its forward reading ``max(0, cos theta)``)."""
    fov, width = math.radians(fov_deg), math.radians(width_deg)
    n = round(fov_deg / width_deg)
    hz = RMAX if horizon is None else horizon
    buckets: list[list[float]] = [[] for _ in range(n)]
    for k, r in enumerate(ranges):
        a = angle_min + k * inc
        rel = (a + math.pi) % (2 * math.pi) - math.pi
        i = math.floor((rel + fov / 2 + 1e-5) / width)  # docs/decisions.md: 1e-5 rad boundary tolerance
        if fov_deg == 360:
            i %= n
        if not 0 <= i < n:
            continue
        r32 = float(np.float32(r))
        if r32 == math.inf:
            v = RMAX
        elif r32 == -math.inf:
            v = 0.0
        elif math.isnan(r32) or not (np.float32(RMIN) <= r32 <= np.float32(RMAX)):
            continue
        else:
            v = r32
        buckets[i].append(min(v, hz))
    big_r = [min(b) if b else (hz if unknown_free else 0.0) for b in buckets]
    theta = [-fov / 2 + (i + 0.5) * width for i in range(n)]
    cos = [math.cos(t) if alignment == "forward" else abs(math.cos(t)) for t in theta]
    cos = [c if c > 1e-12 else 0.0 for c in cos]  # cos(90 deg) is 6e-17 in floating point: 0
    w = [big_r[i] ** alpha * cos[i] ** beta if big_r[i] > 0 else 0.0 for i in range(n)]
    total = sum(w)
    if total == 0:
        return -1, [0.0] * n
    p = [x / total for x in w]
    kernel = parse_kernel(spec)

    def g(d: int) -> float:
        return float(kernel(np.array([float(d)]))[0])

    q = []
    for i in range(n):
        acc = norm = 0.0
        for x in range(n):
            d = abs(x - i)
            if edge == "wrap":
                d = min(d, n - d)
            acc += p[x] * g(d)
            norm += g(d)
        q.append(acc / norm if edge == "renormalize" else acc)
    qt = sum(q)
    q = [x / qt for x in q]
    best = max(q)
    tied = [i for i in range(n) if q[i] >= best * (1 - max(64, 4 * n) * sys.float_info.epsilon)]
    return min(tied, key=lambda i: (round(abs(theta[i]), 12), i)), q


ranges_st = st.lists(
    st.one_of(
        st.floats(0.0, 15.0).map(lambda x: round(x, 2)),
        st.sampled_from([math.inf, -math.inf, math.nan, 0.0, RMAX]),
    ),
    min_size=1,
    max_size=240,
)


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    ranges=ranges_st,
    angle_min=st.floats(-math.pi, math.pi),
    inc_deg=st.floats(0.2, 4.0),
    negative=st.booleans(),
    view=st.sampled_from([(180, 5), (180, 15), (90, 10), (360, 10), (360, 30), (120, 120)]),
    spec=st.sampled_from(
        [
            "greedy",
            "gaussian",
            "gaussian:w=2",
            "rational:radius=inf",
            "inverse-power",
            "inverse-shifted:k=1",
            "triangular:l=2",
            "box:radius=1",
        ]
    ),
    alpha=st.sampled_from([0.0, 0.5, 1.0, 2.0]),
    beta=st.sampled_from([0.0, 1.0, 2.0]),
    edge=st.sampled_from(["truncate", "renormalize", "wrap"]),
    horizon=st.sampled_from([None, 3.0]),
    unknown_free=st.booleans(),
    alignment=st.sampled_from(["abs", "forward"]),
)
def test_evaluator_matches_the_reference(
    ranges: list[float],
    angle_min: float,
    inc_deg: float,
    negative: bool,
    view: tuple[int, int],
    spec: str,
    alpha: float,
    beta: float,
    edge: str,
    horizon: float | None,
    unknown_free: bool,
    alignment: str,
) -> None:
    fov_deg, width_deg = view
    if edge == "wrap" and fov_deg != 360:
        edge = "truncate"
    inc = math.radians(inc_deg) * (-1 if negative else 1)
    amin = float(np.float32(angle_min))
    inc = float(np.float32(inc))
    expected, q_ref = reference(
        ranges, amin, inc, fov_deg, width_deg, spec, alpha, beta, edge, horizon, unknown_free, alignment
    )
    if expected >= 0:  # a near-tie that round-off may resolve either way is not a disagreement
        top = sorted(q_ref)
        assume(len(top) < 2 or top[-1] - top[-2] > 1e-7 or top[-1] == top[-2])
    policy = BinningPolicy(horizon=horizon, unknown=Unknown.FREE if unknown_free else Unknown.BLOCKED)
    ev = Evaluator(
        [Config(parse_kernel(spec), alpha, beta, float(width_deg))],
        Settings(fov_deg=float(fov_deg), edge=Edge(edge), binning=policy, alignment=Alignment(alignment)),
    )
    scan = Scan("/s", 0, 0, "laser", amin, inc, RMIN, RMAX, np.array(ranges, dtype=np.float32))
    (result,) = ev.run([scan])
    assert int(result.sector[0, 0]) == expected
    if expected >= 0:
        batch = result.batch
        assert isinstance(batch, ScanBatch)
        detail = ev.detail(batch, 0, 0)
        assert np.allclose(detail.q, q_ref, rtol=1e-6, atol=1e-12)
