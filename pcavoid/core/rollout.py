"""Rollout metrics: the section-7 controller driven in the frozen scan of a recorded frame.

The ray along the chosen heading knows neither the robot's body nor its motion. A rollout does:
each frame's decision becomes the controller's command (ALGORITHM.md section 7:
``w = clip(k_w h, +-w_max)``, ``v = v_max clip((R_h - d_stop) / d_slow, 0, 1) max(0, cos h)``,
a blocked frame, or one whose chosen sector is nearer than ``d_stop``, turns in place at
``w_max`` towards the side with more clearance), and the robot's footprint is driven along the
arc that command makes, with the frame's obstacle points (every valid echo below ``range_max``)
frozen where they were seen. Pure numpy.

The model (docs/metrics.md, "Rollout metrics"):

- The robot already moves at the command (steady state: the log does not say how fast the
  robot a configuration would have driven was going), so its path is the arc of constant
  curvature ``w / v`` through the origin, heading ahead (a turn in place when ``v = 0``).
- **Time to contact** ``ttc``: the time until the footprint first touches an obstacle point
  driving that arc at the command, exact (each point's path relative to the robot is a circle
  about the instantaneous centre of rotation, crossed with the outline's edges), capped at
  :data:`TTC_MAX_S` (also the value when the arc never touches).
- **Contact** (the rollout touches): the robot holds the command for one control period
  (its reaction), then brakes along the same arc at its acceleration limits
  (``t_b = max(v / a_max, |w| / alpha_max)``, both speeds falling together so the curvature
  stays), and touches an obstacle before it stands still: ``ttc <= period + t_b / 2``.

A rollout depends on a configuration only through its command, so each distinct (frame,
command) is driven once, however many configurations chose it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.robot import Controller, Footprint, Robot

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Times to contact are capped here (seconds): beyond it nothing is in the way that matters.
TTC_MAX_S: Final = 3.0
#: Below this ratio |w| / |v| (1/m: a radius of 10 km) an arc is driven as a straight line.
STRAIGHT_CURVATURE: Final = 1e-4


def arc_contact_time(
    px: FloatArray, py: FloatArray, v: FloatArray, w: FloatArray, footprint: Footprint
) -> FloatArray:
    """The time until the footprint, driving at constant ``v``, ``w`` from the origin (heading
    along +x), first touches the point ``(px, py)``: pair by pair, all arrays of one shape.

    0 when the point is inside the footprint already; ``inf`` when the motion never brings it
    in (behind a robot driving straight, outside the swept ring of an arc, or no motion).
    Exact: the point's path in the robot's frame is a circle about the centre of rotation
    ``(0, v / w)`` (a line for a straight drive), intersected with the outline's boundary.
    """
    px, py, v, w = (np.asarray(a, dtype=np.float64) for a in (px, py, v, w))
    out = np.full(px.shape, np.inf)
    inside = inside_footprint(px, py, footprint)
    out[inside] = 0.0
    straight = ~inside & (np.abs(w) <= STRAIGHT_CURVATURE * np.abs(v))
    turning = ~inside & ~straight & (w != 0)
    if straight.any():
        out[straight] = _straight_time(px[straight], py[straight], v[straight], footprint)
    if turning.any():
        out[turning] = _arc_time(px[turning], py[turning], v[turning], w[turning], footprint)
    return out


def inside_footprint(px: FloatArray, py: FloatArray, footprint: Footprint) -> BoolArray:
    """Whether each point lies inside (or on) the outline, robot frame."""
    if footprint.radius is not None:
        out: BoolArray = px * px + py * py <= footprint.radius**2
        return out
    inside: BoolArray = (np.abs(px) <= footprint.length / 2) & (np.abs(py) <= footprint.width / 2)
    return inside


def _straight_time(px: FloatArray, py: FloatArray, v: FloatArray, footprint: Footprint) -> FloatArray:
    """Driving along x at ``v``, the point moves along -x (or +x backwards) in the robot frame."""
    if footprint.radius is not None:
        r = footprint.radius
        reach = np.sqrt(np.maximum(r * r - py * py, 0.0))
        lateral_ok = np.abs(py) <= r
    else:
        reach = np.full(px.shape, footprint.length / 2)
        lateral_ok = np.abs(py) <= footprint.width / 2
    forward = v > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        gap = np.where(forward, px - reach, -px - reach)  # >0: the distance left to the front (back)
        t = gap / np.abs(v)
    ok = lateral_ok & (gap >= 0) & (v != 0)
    out: FloatArray = np.where(ok, t, np.inf)
    return out


def _arc_time(
    px: FloatArray, py: FloatArray, v: FloatArray, w: FloatArray, footprint: Footprint
) -> FloatArray:
    """Turning at ``w`` (nonzero) about ``(0, rho)``, ``rho = v / w``: in the robot's frame the
    point runs on the circle of radius ``d = |p - c|`` about ``c``, its angle falling by
    ``w t``; the first boundary crossing of the outline is where it enters."""
    rho = v / w
    dx, dy = px, py - rho
    d2 = dx * dx + dy * dy
    psi0 = np.arctan2(dy, dx)
    crossings: list[tuple[FloatArray, FloatArray]] = []  # (x, y) of candidate entry points

    def on_vertical(x_line: float, half_y: float) -> None:  # x = x_line, |y| <= half_y
        h2 = d2 - (x_line) ** 2
        ok = h2 >= 0
        h = np.sqrt(np.where(ok, h2, 0.0))
        for sign in (1.0, -1.0):
            y = rho + sign * h
            good = ok & (np.abs(y) <= half_y)
            crossings.append((np.where(good, x_line, np.nan), np.where(good, y, np.nan)))

    def on_horizontal(y_line: float, half_x: float) -> None:  # y = y_line, |x| <= half_x
        h2 = d2 - (y_line - rho) ** 2
        ok = h2 >= 0
        h = np.sqrt(np.where(ok, h2, 0.0))
        for sign in (1.0, -1.0):
            x = sign * h
            good = ok & (np.abs(x) <= half_x)
            crossings.append((np.where(good, x, np.nan), np.where(good, y_line, np.nan)))

    if footprint.radius is not None:
        r = footprint.radius
        with np.errstate(divide="ignore", invalid="ignore"):
            y = (r * r - d2 + rho * rho) / (2 * rho)  # the two circles' common chord
        h2 = r * r - y * y
        ok = np.isfinite(y) & (h2 >= 0)
        h = np.sqrt(np.where(ok, h2, 0.0))
        for sign in (1.0, -1.0):
            crossings.append((np.where(ok, sign * h, np.nan), np.where(ok, y, np.nan)))
    else:
        a, b = footprint.length / 2, footprint.width / 2
        on_vertical(a, b)
        on_vertical(-a, b)
        on_horizontal(b, a)
        on_horizontal(-b, a)
    turn = np.sign(w)
    best = np.full(px.shape, np.inf)
    for cx, cy in crossings:
        psi = np.arctan2(cy - rho, cx)
        travel = np.mod(turn * (psi0 - psi), 2 * math.pi)  # the angle the robot turns to get there
        best = np.fmin(best, travel)  # NaN (no crossing) never wins
    with np.errstate(divide="ignore", invalid="ignore"):
        out: FloatArray = best / np.abs(w)
    return out


@dataclass(frozen=True)
class RolloutResult:
    """Per configuration and frame (C, F): the command, the time to contact (capped at
    :data:`TTC_MAX_S`) and whether the stopping rollout touches."""

    v: FloatArray
    w: FloatArray
    ttc: FloatArray
    contact: BoolArray
    contact_full: BoolArray  # the same path driven at the robot's top speed touches before it stops


def commands(
    heading: FloatArray,
    r_chosen: FloatArray,
    blocked: BoolArray,
    turn_left: BoolArray,
    robot: Robot,
    controller: Controller,
) -> tuple[FloatArray, FloatArray]:
    """The section-7 command ``(v, w)`` for decisions of any shape, as the closed loop gives it:
    a chosen sector nearer than ``d_stop`` is blocked (the robot turns in place)."""
    near = ~(np.nan_to_num(r_chosen, nan=0.0) >= controller.d_stop)
    stop = blocked | near
    shape = np.shape(heading)
    v, w = controller.command(
        robot,
        np.ravel(heading),
        np.ravel(r_chosen),
        np.ravel(stop),
        np.ravel(np.broadcast_to(turn_left, shape)),
    )
    return v.reshape(shape), w.reshape(shape)


def stop_time(v: FloatArray, w: FloatArray, robot: Robot, controller: Controller) -> FloatArray:
    """The time at the command that the stopping rollout covers: one period, then braking along
    the arc (half the braking time at full speed)."""
    brake = np.maximum(np.abs(v) / robot.a_max, np.abs(w) / robot.alpha_max)
    out: FloatArray = controller.period + brake / 2
    return out


def _swept_band(
    v: FloatArray, w: FloatArray, footprint: Footprint
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Where a point must be for the motion (v, w) to reach it: ``(rho, d_min, d_max)`` per
    rollout, the centre of rotation ``(0, rho)`` and the distances from it between which the
    footprint sweeps (``rho`` inf for a straight drive: then ``d_max`` is the half width)."""
    straight = np.abs(w) <= STRAIGHT_CURVATURE * np.abs(v)
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = np.where(straight, np.inf, v / np.where(straight, 1.0, w))
    if footprint.radius is not None:
        r = footprint.radius
        lo, hi = np.maximum(0.0, np.abs(rho) - r), np.abs(rho) + r
        half = r
    else:
        a, b = footprint.length / 2, footprint.width / 2
        lo = np.maximum(0.0, np.abs(rho) - b)
        hi = np.hypot(a, np.abs(rho) + b)
        half = b
    lo = np.where(straight, 0.0, lo)
    hi = np.where(straight, half, hi)
    return rho, lo, hi


#: (rollout, point) cells the candidate search holds at once.
ROLLOUT_CELLS: Final = 1 << 20
#: Slack of the float32 candidate search (metres): far more than its round-off, so that it
#: never leaves out a point that the exact test would count.
SEARCH_SLACK_M: Final = 1e-3


def _unique_commands(
    v: FloatArray, w: FloatArray
) -> tuple[NDArray[np.intp], FloatArray, FloatArray, NDArray[np.intp]]:
    """The distinct (frame, v, w) of (C, F) commands: their frames, speeds, and each entry's
    index into them (C * F,)."""
    c, f = v.shape
    cmd, cmd_of = np.unique(v.ravel() + 1j * w.ravel(), return_inverse=True)
    key = np.broadcast_to(np.arange(f, dtype=np.int64), (c, f)).ravel() * cmd.size + cmd_of.reshape(-1)
    uniq, inverse = np.unique(key, return_inverse=True)
    u_cmd = cmd[uniq % cmd.size]
    return (uniq // cmd.size).astype(np.intp), u_cmd.real.copy(), u_cmd.imag.copy(), inverse.reshape(-1)


def rollout(
    x: FloatArray,
    y: FloatArray,
    obstacle: BoolArray,
    v: FloatArray,
    w: FloatArray,
    robot: Robot,
    controller: Controller,
) -> RolloutResult:
    """Drive every command ``v``, ``w`` (C, F) in its frame's frozen points ``x``, ``y``,
    ``obstacle`` (F, P), robot frame.

    Each distinct (frame, command) is driven once. A point is tested exactly only if the
    footprint's sweep can reach it: within reach of the distance driven in :data:`TTC_MAX_S`,
    and inside the ring about the centre of rotation that the footprint sweeps (the band as
    wide as the robot along a straight drive); no other point can be touched. That search runs
    in float32 with :data:`SEARCH_SLACK_M` to spare; the test itself in float64.
    """
    c, f = v.shape
    uf, uv, uw, inverse = _unique_commands(v, w)
    fp = robot.footprint
    rho, lo, hi = _swept_band(uv, uw, fp)
    scale = _full_speed(uv, uw, robot)
    full_stop = stop_time(uv * scale, uw * scale, robot, controller)
    far = np.maximum(np.abs(uv) * TTC_MAX_S, np.abs(uv) * scale * full_stop)
    reach = fp.bounding_radius + far + SEARCH_SLACK_M  # (U,)
    first = np.full(uf.size, np.inf)
    x32, y32 = x.astype(np.float32), y.astype(np.float32)
    r2 = np.where(obstacle, x32 * x32 + y32 * y32, np.float32(np.inf))  # not an obstacle: out of reach
    turning = np.isfinite(rho)
    lo2 = (np.maximum(lo - SEARCH_SLACK_M, 0.0) ** 2).astype(np.float32)
    hi2 = ((hi + SEARCH_SLACK_M) ** 2).astype(np.float32)
    step = max(1, ROLLOUT_CELLS // max(1, x.shape[1]))
    for part in (np.flatnonzero(turning), np.flatnonzero(~turning)):
        for s0 in range(0, part.size, step):
            idx = part[s0 : s0 + step]
            fr = uf[idx]
            dist2, py = r2[fr], y32[fr]  # (u, P)
            near = dist2 <= (reach[idx] ** 2).astype(np.float32)[:, None]
            if turning[idx[0]]:  # |p - (0, rho)|^2 = |p|^2 - 2 rho y + rho^2
                r = rho[idx].astype(np.float32)[:, None]
                d2 = dist2 - py * (2 * r) + r * r
                near &= (d2 >= lo2[idx][:, None]) & (d2 <= hi2[idx][:, None])
            else:
                near &= np.abs(py) <= (hi[idx] + SEARCH_SLACK_M).astype(np.float32)[:, None]
            rows, cols = np.nonzero(near)
            t = arc_contact_time(x[fr[rows], cols], y[fr[rows], cols], uv[idx[rows]], uw[idx[rows]], fp)
            np.minimum.at(first, idx[rows], t)
    ttc_u = np.minimum(first, TTC_MAX_S)
    contact_u = first <= stop_time(uv, uw, robot, controller)
    full_u = first / scale <= full_stop
    return RolloutResult(
        v=v,
        w=w,
        ttc=ttc_u[inverse].reshape(c, f),
        contact=contact_u[inverse].reshape(c, f),
        contact_full=full_u[inverse].reshape(c, f),
    )


def _full_speed(v: FloatArray, w: FloatArray, robot: Robot) -> FloatArray:
    """How much faster the command could drive its path before a limit binds (1 for none)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.minimum(robot.v_max / np.abs(v), robot.w_max / np.abs(w))
    out: FloatArray = np.where(np.isfinite(k) & (k > 0), k, 1.0)
    return out
