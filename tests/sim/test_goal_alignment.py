"""Eq. 1's alignment in the closed loop: ``max(0, cos(theta - g))`` by default (ALGORITHM.md
section 7), the paper's ``|cos(theta - g)|`` with ``--alignment abs``."""

from __future__ import annotations

import pytest

from pcavoid.core.clearance import Alignment
from pcavoid.core.engine import Config, Settings
from pcavoid.core.kernels import parse_kernel
from pcavoid.sim.loop import SimSettings, StepRecord, simulate_world
from pcavoid.sim.obstacles import Obstacles
from pcavoid.sim.world import World

#: 45 sectors of 4 deg over 180 deg: one sector straight ahead
AHEAD = Config(parse_kernel("gaussian"), sector_width_deg=4.0)


@pytest.mark.parametrize(
    ("alignment", "blocked"), [(None, True), (Alignment.FORWARD, True), (Alignment.ABS, False)]
)
def test_a_goal_behind_turns_the_robot_unless_abs_rewards_driving_away(
    alignment: Alignment | None, blocked: bool
) -> None:
    world = World("behind", 0, Obstacles(), (0.0, 0.0, 0.0), (-10.0, 0.0))  # nothing in sight
    steps: list[StepRecord] = []
    simulate_world(
        world, [AHEAD], [0], Settings(alignment=alignment), SimSettings(time_limit=0.3), recorder=steps.append
    )
    first = steps[0]
    # forward: every sector of the 180 deg view is 90 deg or more from the goal: no alignment,
    # blocked, and the robot turns in place; |cos| weighs the sector ahead as much as the goal's
    assert bool(first.blocked[0]) is blocked
    if blocked:
        assert first.v[0] == 0.0 and first.w[0] != 0.0
    else:
        assert first.heading[0] == pytest.approx(0.0) and first.v[0] > 0.0
