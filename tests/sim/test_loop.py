"""The closed loop against what geometry and kinematics predict (issue 13, "How it is checked")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pcavoid.core.engine import Config, Settings
from pcavoid.core.kernels import parse_kernel
from pcavoid.core.robot import Controller, Robot, substeps
from pcavoid.sim.geometry import cast_rays, cone_readings
from pcavoid.sim.loop import Outcome, SimSettings, simulate_world
from pcavoid.sim.obstacles import Obstacles
from pcavoid.sim.sensors import Dropout, Laser, Noise, SonarRing, reading_keys
from pcavoid.sim.world import World, empty_world, generate_world

GAUSSIAN = Config(parse_kernel("gaussian"))
GREEDY = Config(parse_kernel("greedy"))
#: 45 sectors of 4 deg over 180 deg: one sector straight ahead (5 deg sectors have none)
AHEAD = Config(parse_kernel("gaussian"), sector_width_deg=4.0)


def ramp_distance(t: float, v_max: float = 2.0, accel: float = 2.0, dt: float = 0.1) -> float:
    """Distance after ``t`` seconds from rest at full command: the speed steps up by
    ``accel * dt`` at the start of each period (held over the period) to ``v_max``."""
    d, v, time = 0.0, 0.0, 0.0
    while time + dt <= t + 1e-12:
        v = min(v + accel * dt, v_max)
        d += v * dt
        time += dt
    return d + min(v + accel * dt, v_max) * (t - time) if t > time + 1e-12 else d


def time_to(distance: float, v_max: float = 2.0, accel: float = 2.0, dt: float = 0.1) -> float:
    """When the ramp of :func:`ramp_distance` has covered ``distance``."""
    d, v, time = 0.0, 0.0, 0.0
    while True:
        v = min(v + accel * dt, v_max)
        if d + v * dt >= distance:
            return time + (distance - d) / v
        d += v * dt
        time += dt


def test_an_empty_world_is_crossed_in_the_time_the_kinematics_predict() -> None:
    world = empty_world(10.0)  # the goal 10 m ahead, reached within 1 m: after 9 m
    [run] = simulate_world(world, [AHEAD], [0], Settings(), SimSettings())
    assert run.outcome is Outcome.SUCCESS
    predicted = time_to(9.0)
    assert predicted == pytest.approx(4.95)
    substep = 0.1 / substeps(Robot(), 0.1, 0.02)  # 2 cm of footprint motion per check
    assert predicted - 1e-9 <= run.time_s <= predicted + substep + 1e-9
    assert run.path_m == pytest.approx(ramp_distance(run.time_s), abs=1e-9)
    assert run.score == pytest.approx(0.5)  # faster than 2 OT: the best score


def _wall_world(x: float, *, circles: bool, half: float = 3.0) -> World:
    if circles:  # a wall of touching cylinders, as BARN's
        ys = np.arange(-half, half + 1e-9, 0.15)
        ob = Obstacles(np.column_stack([np.full(ys.size, x + 0.075), ys]), np.full(ys.size, 0.075))
    else:
        ob = Obstacles(segments=np.array([[[x, -half], [x, half]]]))
    return World("wall", 7, ob, (0.0, 0.0, 0.0), (x + 5.0, 0.0))


@pytest.mark.parametrize("circles", [False, True])
def test_a_controller_that_ignores_a_wall_collides_when_the_kinematics_say(circles: bool) -> None:
    wall = 4.0
    reckless = Controller(d_stop=0.0, d_slow=1e-9)  # full speed whenever R > 0
    sim = SimSettings(controller=reckless)
    # beta = 4: every sector sees the wall at about the same range, the goal straight ahead wins
    cfg = Config(parse_kernel("gaussian"), alpha=0.0, beta=4.0, sector_width_deg=4.0)
    [run] = simulate_world(_wall_world(wall, circles=circles), [cfg], [0], Settings(), sim)
    assert run.outcome is Outcome.COLLISION
    front = 0.42 / 2
    predicted = time_to(wall - front)
    substep = 0.1 / substeps(Robot(), 0.1, 0.02)
    assert predicted - 1e-9 <= run.time_s <= predicted + substep + 1e-9
    assert run.steps == math.floor(predicted / 0.1) + 1  # the period in which it happened
    assert run.contact is not None
    assert run.contact[0] == pytest.approx(wall, abs=0.02)
    assert abs(run.contact[1]) <= 0.33 / 2 + 1e-9


def test_the_avoider_stops_short_of_the_same_wall() -> None:
    [run] = simulate_world(
        _wall_world(4.0, circles=False, half=100.0), [GAUSSIAN], [0], Settings(), SimSettings(time_limit=8.0)
    )
    assert run.outcome is Outcome.TIMEOUT  # it stops at d_stop and turns; nowhere to go
    assert run.contact is None


def test_every_ray_equals_the_analytic_distance_to_a_wall() -> None:
    laser = Laser()
    wall = 3.0
    ob = Obstacles(segments=np.array([[[wall, -100.0], [wall, 100.0]]]))
    ranges, _ = cast_rays(ob, np.array([[0.0, 0.0, 0.0]]), laser.angle_min, laser.increment, 720, 30.0)
    angles = laser.angle_min + laser.increment * np.arange(720)
    expected = np.where(np.cos(angles) > 0, wall / np.cos(angles), np.inf)
    expected[expected > 30.0] = np.inf
    np.testing.assert_allclose(ranges[0], expected, rtol=0, atol=1e-12)
    # the same from a turned and shifted pose
    ranges, _ = cast_rays(ob, np.array([[1.0, 0.5, 0.3]]), laser.angle_min, laser.increment, 720, 30.0)
    world_angle = angles + 0.3
    expected = np.where(np.cos(world_angle) > 0, (wall - 1.0) / np.cos(world_angle), np.inf)
    expected[expected > 30.0] = np.inf
    np.testing.assert_allclose(ranges[0], expected, rtol=0, atol=1e-12)


def test_every_ray_equals_the_analytic_distance_to_a_circle() -> None:
    ob = Obstacles(np.array([[2.0, 0.5]]), np.array([0.4]))
    angles = np.linspace(-0.3, 0.6, 901)
    inc = angles[1] - angles[0]
    ranges, cos = cast_rays(ob, np.array([[0.0, 0.0, 0.0]]), -0.3, inc, 901, 30.0, incidence=True)
    assert cos is not None
    for k, a in enumerate(angles):
        d = np.array([math.cos(a), math.sin(a)])
        b = d @ np.array([2.0, 0.5])
        disc = b * b - (2.0**2 + 0.5**2 - 0.4**2)
        if disc < 0:
            assert ranges[0, k] == math.inf
        else:
            t = b - math.sqrt(disc)
            assert ranges[0, k] == pytest.approx(t, abs=1e-12)
            normal = (t * d - np.array([2.0, 0.5])) / 0.4
            assert cos[0, k] == pytest.approx(abs(normal @ d), abs=1e-9)


def test_a_sonar_cone_reads_the_nearest_point_inside_it() -> None:
    ring = SonarRing(count=4, cone_deg=30.0, range_max=5.0)
    ob = Obstacles(segments=np.array([[[2.0, -10.0], [2.0, 10.0]]]))  # a wall 2 m ahead
    ranges, cos = cone_readings(ob, np.array([[0.0, 0.0, 0.0]]), ring.axes, ring.half_width, 5.0)
    # the sensor facing the wall reads 2 m straight back; the others (90, 180, -90 deg) see no
    # point of it inside their cones within 5 m (the side cones reach it only beyond 5 m)
    assert ranges[0, 0] == pytest.approx(2.0)
    assert cos[0, 0] == pytest.approx(1.0)
    assert np.isinf(ranges[0, 1:]).all()
    # turned by 40 deg the cone's nearer edge (25 deg off the wall's normal) sees it first
    ranges, cos = cone_readings(ob, np.array([[0.0, 0.0, math.radians(40)]]), ring.axes, ring.half_width, 5.0)
    assert ranges[0, 0] == pytest.approx(2.0 / math.cos(math.radians(25)))
    assert cos[0, 0] == pytest.approx(math.cos(math.radians(25)))


def test_runs_are_deterministic_per_seed_and_alone_as_in_lockstep() -> None:
    world = generate_world(3, fill=0.1)
    sim = SimSettings(noise=Noise(sigma=0.05, dropout=0.05, crosstalk=0.02), time_limit=20.0)
    configs = [GREEDY, GAUSSIAN]
    together = simulate_world(world, configs, [0, 1, 2], Settings(), sim)
    again = simulate_world(world, configs, [0, 1, 2], Settings(), sim)
    for a, b in zip(together, again, strict=True):
        assert (a.outcome, a.time_s, a.path_m) == (b.outcome, b.time_s, b.path_m)
        np.testing.assert_array_equal(a.trace, b.trace)
    [alone] = simulate_world(world, [GAUSSIAN], [2], Settings(), sim)
    paired = together[5]  # gaussian, seed 2
    assert (paired.config, paired.seed) == (1, 2)
    assert (alone.outcome, alone.time_s, alone.path_m) == (paired.outcome, paired.time_s, paired.path_m)
    np.testing.assert_array_equal(alone.trace, paired.trace)
    # and the seed matters: with noise, another seed drives another path
    assert any(not np.array_equal(together[3].trace, t.trace) for t in together[4:6])


def test_noise_rates_are_what_they_say() -> None:
    n = 200_000
    keys = reading_keys(np.array([11], dtype=np.uint64), 3, n)
    true = np.full((1, n), 2.0)
    noise = Noise(sigma=0.1)
    v = noise.apply(true, None, keys, 0.1, 30.0, specular=False)
    assert float(np.std(v - 2.0)) == pytest.approx(0.1, rel=0.02)
    assert abs(float(np.mean(v - 2.0))) < 0.002
    v = Noise(dropout=0.1).apply(true, None, keys, 0.1, 30.0, specular=False)
    assert float(np.isnan(v).mean()) == pytest.approx(0.1, abs=0.003)
    v = Noise(dropout=0.1, dropout_as=Dropout.NO_RETURN).apply(true, None, keys, 0.1, 30.0, specular=False)
    assert float(np.isposinf(v).mean()) == pytest.approx(0.1, abs=0.003)
    v = Noise(crosstalk=0.05).apply(true, None, keys, 0.1, 30.0, specular=False)
    assert float((v == 30.0).mean()) == pytest.approx(0.05, abs=0.003)
    grazing = np.where(np.arange(n) % 2 == 0, math.cos(math.radians(70)), 1.0)[None, :]
    v = Noise(specular=0.5).apply(true, grazing, keys, 0.2, 5.0, specular=True)
    lost = v == 5.0
    assert float(lost[0, 1::2].mean()) == 0.0  # head-on echoes come back
    assert float(lost[0, ::2].mean()) == pytest.approx(0.5, abs=0.01)


def test_a_fast_robot_checks_contact_along_its_motion_not_only_at_the_end() -> None:
    # a thin post passed through within one period: 1.2 m per 0.1 s, the post 0.5 m ahead
    post = Obstacles(np.array([[0.9, 0.0]]), np.array([0.02]))
    world = World("post", 1, post, (0.0, 0.0, 0.0), (3.0, 0.0))
    fast = Robot(v_max=12.0, a_max=1000.0)
    sim = SimSettings(robot=fast, controller=Controller(d_stop=0.0, d_slow=1e-9), time_limit=2.0)
    blind = SimSettings(
        robot=fast, controller=Controller(d_stop=0.0, d_slow=1e-9), time_limit=2.0, resolution=10.0
    )
    cfg = Config(parse_kernel("gaussian"), alpha=0.0, beta=8.0, sector_width_deg=4.0)
    [checked] = simulate_world(world, [cfg], [0], Settings(), sim)
    [ends_only] = simulate_world(world, [cfg], [0], Settings(), blind)
    assert checked.outcome is Outcome.COLLISION
    assert ends_only.outcome is Outcome.SUCCESS  # one check per period steps over the post
