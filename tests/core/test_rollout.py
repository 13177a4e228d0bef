"""The rollout metrics (core/rollout.py): the section-7 controller in the frozen scan, on
hand-made points with analytic answers, and against the contact test the simulator uses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pcavoid.core import Settings, parse_kernel
from pcavoid.core.engine import Config, Evaluator
from pcavoid.core.metrics import MetricAccumulator, MetricOptions
from pcavoid.core.records import Scan, batch_scans
from pcavoid.core.robot import Controller, Footprint, Robot, arc, circle_contact
from pcavoid.core.rollout import TTC_MAX_S, arc_contact_time, commands, rollout, stop_time

JACKAL = Footprint()  # 0.42 x 0.33
DISC = Footprint(radius=0.25)


def _t(px: float, py: float, v: float, w: float, fp: Footprint) -> float:
    return float(arc_contact_time(np.array([px]), np.array([py]), np.array([v]), np.array([w]), fp)[0])


def test_straight_drive_reaches_a_point_ahead_when_its_front_does() -> None:
    assert _t(2.0, 0.0, 1.0, 0.0, JACKAL) == pytest.approx(2.0 - 0.21)
    assert _t(2.0, 0.1, 2.0, 0.0, JACKAL) == pytest.approx((2.0 - 0.21) / 2)
    # a disc meets a point off its centre line where the chord is: sqrt(r^2 - y^2) ahead of the centre
    assert _t(1.0, 0.15, 1.0, 0.0, DISC) == pytest.approx(1.0 - math.sqrt(0.25**2 - 0.15**2))
    assert _t(-2.0, 0.0, -0.5, 0.0, JACKAL) == pytest.approx((2.0 - 0.21) / 0.5)  # backwards


def test_points_beside_behind_or_inside() -> None:
    assert math.isinf(_t(2.0, 0.17, 1.0, 0.0, JACKAL))  # just outside the 0.33 m width
    assert math.isinf(_t(-1.0, 0.0, 1.0, 0.0, JACKAL))  # behind a forward drive
    assert _t(0.1, 0.1, 1.0, 0.0, JACKAL) == 0.0  # inside already
    assert math.isinf(_t(1.0, 0.0, 0.0, 0.0, JACKAL))  # no motion


def test_turning_in_place_sweeps_the_corners() -> None:
    # a point 0.2 m to the left: between the half width (0.165) and the corner (0.2702); the
    # rectangle turning left (CCW) reaches it where its long edge y = 0.165 is 0.2 m out
    b = 0.165
    entry = math.atan2(b, math.sqrt(0.2**2 - b**2))
    assert _t(0.0, 0.2, 0.0, 1.0, JACKAL) == pytest.approx(math.pi / 2 - entry)
    assert _t(0.0, 0.2, 0.0, -2.0, JACKAL) == pytest.approx((math.pi / 2 - entry) / 2)  # symmetric
    assert math.isinf(_t(0.0, 0.3, 0.0, 1.0, JACKAL))  # beyond the corners' circle
    assert math.isinf(_t(0.0, 0.2, 0.0, 1.0, DISC)) is False  # inside the disc: 0
    assert _t(0.0, 0.2, 0.0, 1.0, DISC) == 0.0


def test_an_arc_reaches_a_point_on_its_circle() -> None:
    # v = w = 1: the centre runs on the unit circle about (0, 1); a point at (0, 2) is half a
    # turn away, less the disc's radius: 2 sin((pi - theta) / 2) = r
    r = DISC.radius
    assert r is not None
    theta = math.pi - 2 * math.asin(r / 2)
    assert _t(0.0, 2.0, 1.0, 1.0, DISC) == pytest.approx(theta)
    assert _t(0.0, -2.0, 1.0, -1.0, DISC) == pytest.approx(theta)  # the mirror image
    assert math.isinf(_t(0.0, -2.0, 1.0, 1.0, DISC))  # the other side: the disc never gets there


@pytest.mark.parametrize("fp", [JACKAL, DISC], ids=["rectangle", "disc"])
def test_exact_times_match_the_simulators_contact_test_sampled_densely(fp: Footprint) -> None:
    rng = np.random.default_rng(7)
    n = 400
    px, py = rng.uniform(-1.5, 2.5, n), rng.uniform(-1.0, 1.0, n)
    v = rng.choice([0.0, 0.4, 2.0, -1.0], n)
    w = rng.choice([0.0, 1.0, -3.0, 0.3], n)
    t = arc_contact_time(px, py, v, w, fp)
    ts = np.linspace(0.0, 4.0, 40_001)  # 0.1 ms
    finite = 0
    for i in range(n):
        poses = arc(np.zeros(3), v[i], w[i], ts)
        hit, _ = circle_contact(np.tile([px[i], py[i]], (ts.size, 1)), np.zeros(ts.size), poses, fp)
        sampled = ts[int(np.argmax(hit))] if hit.any() else math.inf
        exact = t[i] if t[i] <= 4.0 else math.inf
        if math.isinf(sampled):
            assert exact > 3.9999 or math.isinf(exact), (px[i], py[i], v[i], w[i])
        else:
            finite += 1
            assert exact == pytest.approx(sampled, abs=2e-4), (px[i], py[i], v[i], w[i])
    assert finite >= 25  # the test sees real contacts, not only misses


def test_rollout_stops_in_time_or_not() -> None:
    robot, ctl = Robot(), Controller()
    # at 2 m/s straight: one period, then 1 s of braking at 2 m/s^2: 0.6 s at full speed, 1.2 m
    assert stop_time(np.array([2.0]), np.array([0.0]), robot, ctl)[0] == pytest.approx(0.6)
    front = 0.21 + 1.2
    x = np.array([[front - 0.01, 5.0], [front + 0.01, 5.0]])
    y = np.zeros_like(x)
    obstacle = np.array([[True, False], [True, False]])
    v = np.full((3, 2), 2.0)
    w = np.zeros((3, 2))
    done = rollout(x, y, obstacle, v, w, robot, ctl)
    assert done.contact.tolist() == [[True, False]] * 3
    assert done.ttc[0].tolist() == pytest.approx([(front - 0.01 - 0.21) / 2, (front + 0.01 - 0.21) / 2])
    # a frame without obstacles: the cap
    empty = rollout(x, y, np.zeros_like(obstacle), v, w, robot, ctl)
    assert (empty.ttc == TTC_MAX_S).all() and not empty.contact.any()


def test_commands_follow_section_7() -> None:
    robot, ctl = Robot(), Controller()
    h = np.array([0.0, 0.5, 0.2, 0.2])
    r = np.array([5.0, 1.3, 0.2, 3.0])  # the third is nearer than d_stop: turns in place
    blocked = np.array([False, False, False, True])
    left = np.array([True, True, False, True])
    v, w = commands(h, r, blocked, left, robot, ctl)
    assert v.tolist() == pytest.approx([2.0, 2.0 * 0.5 * math.cos(0.5), 0.0, 0.0])
    assert w.tolist() == pytest.approx([0.0, 1.0, -math.pi, math.pi])


def _wall_scan(distance: float, k: int) -> Scan:
    """A wall across the robot's path ``distance`` m ahead (x = distance), 181 beams over 180 deg."""
    ang = np.radians(np.linspace(-90, 90, 181))
    with np.errstate(divide="ignore"):
        ranges = np.where(np.cos(ang) > 1e-6, distance / np.maximum(np.cos(ang), 1e-6), np.inf)
    ranges = np.minimum(ranges, 30.0).astype(np.float32)
    ranges[ranges >= 30.0] = np.inf
    return Scan("/scan", k, k, "laser", -math.pi / 2, math.pi / 180, 0.05, 30.0, ranges)


def test_the_sweep_counts_contacts_and_times_to_contact() -> None:
    # a wall 1.0 m ahead: every heading reaches it; the command's speed is set by R_h, so the
    # contact and the time follow from section 7 alone
    scans = [_wall_scan(1.0, k) for k in range(5)]
    (batch,) = batch_scans(scans, max_frames=5)
    configs = [Config(parse_kernel("greedy"), beta=b) for b in (1.0, 8.0)]
    acc = MetricAccumulator(Evaluator(configs, Settings()), MetricOptions())
    acc.add(batch)
    res = Evaluator(configs, Settings()).evaluate(batch, decisions_only=True, greedy=False)
    v, w = commands(
        res.heading, res.r_chosen, res.blocked, np.ones(res.blocked.shape, bool), Robot(), Controller()
    )
    for c in range(2):
        vals = acc.sums.values(c)
        assert vals["frames"] == 5
        # by hand: the arc of (v, w) to the wall's points
        ang = np.radians(np.linspace(-90, 90, 181))
        pts = 1.0 / np.maximum(np.cos(ang), 1e-6)
        keep = pts < 30.0
        t = arc_contact_time(
            (pts * np.cos(ang))[keep],
            (pts * np.sin(ang))[keep],
            np.full(keep.sum(), v[c, 0]),
            np.full(keep.sum(), w[c, 0]),
            JACKAL,
        )
        ttc = min(float(t.min()), TTC_MAX_S)
        assert vals["ttc_mean_s"] == pytest.approx(ttc, abs=1e-6)
        expected = ttc <= float(stop_time(v[c, :1], w[c, :1], Robot(), Controller())[0])
        assert vals["contact_rate"] == (1.0 if expected else 0.0)


@pytest.mark.parametrize("fp", [JACKAL, DISC], ids=["rectangle", "disc"])
def test_the_candidate_search_leaves_out_no_point(fp: Footprint) -> None:
    """rollout() tests only the points the sweep can reach: its times are those of testing
    every point of the frame (the brute force), for commands of every kind."""
    rng = np.random.default_rng(3)
    f, p, c = 40, 90, 6
    ang = np.linspace(-2.4, 2.4, p)
    r = rng.uniform(0.1, 7.0, (f, p))
    x, y = r * np.cos(ang), r * np.sin(ang)
    obstacle = rng.random((f, p)) < 0.8
    h = rng.choice(np.radians([-60.0, -2.5, 0.0, 0.01, 2.5, 30.0]), (c, f))  # 0.01 deg: a 5.7 km radius
    v = np.where(rng.random((c, f)) < 0.2, 0.0, 2.0 * np.cos(h))
    w = np.where(v == 0, np.pi, 2.0 * h)
    robot = Robot(footprint=fp)
    done = rollout(x, y, obstacle, v, w, robot, Controller())
    for ci in range(c):
        for fi in range(f):
            keep = obstacle[fi]
            t = arc_contact_time(
                x[fi, keep], y[fi, keep], np.full(keep.sum(), v[ci, fi]), np.full(keep.sum(), w[ci, fi]), fp
            )
            assert done.ttc[ci, fi] == min(float(t.min(initial=math.inf)), TTC_MAX_S)
    assert (done.ttc < TTC_MAX_S).mean() > 0.3


def test_decisions_about_a_goal_drive_other_rollouts() -> None:
    """The sweep decides about a logged goal as the closed loop does (``add(batch, goal)``): in a
    ring of obstacles 1 m out, a goal 60 deg to the left makes the robot turn on a tight arc that
    never reaches the ring (the 3 s cap), while without it the robot drives ahead into it."""
    ones = np.ones(181, np.float32)
    scans = [Scan("/scan", k, k, "laser", -math.pi / 2, math.pi / 180, 0.05, 30.0, ones) for k in range(4)]
    (batch,) = batch_scans(scans, max_frames=4)
    configs = [Config(parse_kernel("greedy"))]
    toward = MetricAccumulator(Evaluator(configs, Settings()), MetricOptions())
    toward.add(batch, np.full(4, math.radians(60.0)))
    ahead = MetricAccumulator(Evaluator(configs, Settings()), MetricOptions())
    ahead.add(batch)
    assert toward.sums.values(0)["ttc_mean_s"] == pytest.approx(TTC_MAX_S)
    # ahead: the sector at -2.5 deg (a tie with +2.5 goes to the lower index, the right)
    h = -math.radians(2.5)
    v, w = 2.0 * (1.0 - 0.3) / 2.0 * math.cos(h), 2.0 * h
    ang = np.radians(np.linspace(-90, 90, 181))
    t = arc_contact_time(np.cos(ang), np.sin(ang), np.full(181, v), np.full(181, w), JACKAL)
    assert ahead.sums.values(0)["ttc_mean_s"] == pytest.approx(float(t.min()), abs=1e-6)
    assert float(t.min()) < 1.5


def test_the_path_at_top_speed_credits_no_slowness() -> None:
    """A slow command 0.5 m short of an obstacle stops in time (``contact``), but the same path
    at the robot's top speed does not (``contact_full``): 1.2 m to stop from 2 m/s."""
    robot, ctl = Robot(), Controller()
    x = np.array([[0.21 + 0.5], [0.21 + 1.3]])
    y = np.zeros_like(x)
    obstacle = np.ones_like(x, dtype=bool)
    v = np.array([[0.4, 0.4]])
    w = np.zeros_like(v)
    done = rollout(x, y, obstacle, v, w, robot, ctl)
    assert done.contact.tolist() == [[False, False]]
    assert done.contact_full.tolist() == [[True, False]]
    # a turn in place is at its top rate already when blocked (w_max): both agree
    spin = rollout(
        np.array([[0.0]]),
        np.array([[0.2]]),
        np.ones((1, 1), bool),
        np.zeros((1, 1)),
        np.full((1, 1), np.pi),
        robot,
        ctl,
    )
    assert spin.contact.tolist() == spin.contact_full.tolist() == [[True]]
