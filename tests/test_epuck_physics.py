"""epuck_gym physics: speeds, spin rate, sensing geometry and the 10 cm penalty."""

from __future__ import annotations

import numpy as np
import pytest

from epuck_gym import EpuckEnv
from epuck_gym.envs import robot

ACCEL_BOTH = 3


@pytest.fixture
def env():
    env = EpuckEnv()
    yield env
    env.close()


def test_top_speed_forward(env):
    env.reset(options={"pose": (-0.35, -0.3, 0.0)})
    for _ in range(10):  # reach top speed and settle
        _, _, _, _, info = env.step(ACCEL_BOTH)
    start = info["pose"]
    n = 20
    for _ in range(n):
        _, _, _, _, info = env.step(ACCEL_BOTH)
    speed = np.hypot(*(info["pose"][:2] - start[:2])) / (n * env.dt)
    assert 0.12 <= speed <= 0.13
    assert speed == pytest.approx(robot.MAX_WHEEL_SPEED * robot.WHEEL_RADIUS, rel=0.02)
    assert abs(info["pose"][1] - start[1]) < 0.002  # straight
    # The robot rolls on the floor: it neither sinks nor lifts off.
    (_, _, z), _ = env._sim.base_pose(env.robot.body_id)
    assert z == pytest.approx(robot.BASE_Z, abs=5e-4)


def test_spin_rate_matches_axle_length(env):
    env.reset(options={"pose": (-0.2, -0.2, 0.0)})
    for a in (2, 2, 2, 2, 4, 4):  # → wheel speeds (-3.14, +3.14)
        _, _, _, _, info = env.step(a)
    left, right = env.wheel_speeds
    assert (left, right) == (pytest.approx(-3.14), pytest.approx(3.14))
    for _ in range(5):
        _, _, _, _, info = env.step(0)
    yaws, xy = [info["pose"][2]], info["pose"][:2]
    n = 10
    for _ in range(n):
        _, _, _, _, info = env.step(0)
        yaws.append(info["pose"][2])
    omega = (np.unwrap(yaws)[-1] - yaws[0]) / (n * env.dt)
    ideal = 2 * robot.WHEEL_RADIUS * right / robot.AXLE_LENGTH
    assert omega == pytest.approx(ideal, rel=0.03)
    assert np.hypot(*(info["pose"][:2] - xy)) < 0.005  # spins on the spot


def test_wheels_reset_to_rest(env):
    env.reset(options={"pose": (-0.3, -0.3, 0.0)})
    for _ in range(8):
        env.step(ACCEL_BOTH)
    _, info = env.reset(options={"pose": (-0.2, -0.25, 0.5)})
    for _ in range(5):
        _, _, _, _, info2 = env.step(0)
    assert np.allclose(info2["pose"], info["pose"], atol=1e-4)


def test_proximity_geometry_and_convention(env):
    x = 0.3
    _, info = env.reset(options={"pose": (x, -0.1, 0.0)})  # facing the +x wall
    angles = np.deg2rad(robot.SENSOR_ANGLES_DEG)
    r = robot.BODY_RADIUS
    # Rays start on the body surface; the ±17° ones hit the wall face at x = 0.5.
    for i in (0, 7):
        expected = (0.5 - x - r * np.cos(angles[i])) / np.cos(angles[i])
        assert info["distances"][i] == pytest.approx(expected, abs=1e-3)
    length = env.robot.ray_length
    assert np.allclose(info["proximity"], 1.0 - info["distances"] / length, atol=1e-6)
    # Backward and sideways rays see nothing within 0.2 m.
    assert np.all(info["distances"][[2, 3, 4, 5]] == length)
    assert np.all(info["proximity"][[2, 3, 4, 5]] == 0.0)


def test_rays_see_the_pillar(env):
    # Pillar square x in [0.1, 0.2], y in [0.05, 0.15]; robot left of it, facing +x.
    _, info = env.reset(options={"pose": (-0.05, 0.1, 0.0)})
    expected = 0.1 - (-0.05) - robot.BODY_RADIUS * np.cos(np.deg2rad(17.0))
    assert info["distances"][7] == pytest.approx(expected / np.cos(np.deg2rad(17.0)), abs=1e-3)


def test_penalty_before_touching_a_wall(env):
    env.reset(options={"pose": (-0.1, -0.3, 0.0)})
    first = None
    for t in range(150):
        _, reward, _, _, info = env.step(ACCEL_BOTH)
        gap = 0.5 - info["pose"][0] - robot.BODY_RADIUS  # body surface to the +x wall
        if reward < 1.0 and first is None:
            first = t
            assert reward == 0.0  # +1 for accelerating, −1 for the wall: summed
            assert 0.085 < gap < 0.1  # the −1 comes while the body is still clear of the wall
    assert first is not None
    assert gap > -0.003  # pushing into the wall does not pass through it


def test_penalty_with_stay_action_is_minus_one(env):
    env.reset(options={"pose": (0.4, -0.3, 0.0)})  # 6 cm from the wall
    _, reward, _, _, _ = env.step(0)
    assert reward == -1.0
    env.reset(options={"pose": (-0.2, -0.25, 0.0)})
    _, reward, _, _, _ = env.step(0)
    assert reward == 0.0
