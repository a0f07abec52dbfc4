"""epuck_gym: registration, spaces, observations, info, rendering and argument checking."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import epuck_gym
from epuck_gym import EpuckEnv

MODES = ("EpuckProximity-v0", "EpuckCamera-v0")


@pytest.fixture(params=MODES)
def env(request):
    env = gym.make(request.param, render_mode="rgb_array")
    yield env
    env.close()


def test_import_starts_no_client_and_needs_no_sb3():
    code = (
        "import sys, pybullet as p, epuck_gym, gymnasium as gym;"
        "assert not p.getConnectionInfo(0)['isConnected'];"
        "assert 'stable_baselines3' not in sys.modules, 'sb3 imported';"
        "assert 'sb3_bdpi' not in sys.modules, 'sb3_bdpi imported';"
        "specs = {k: gym.spec(k) for k in ('EpuckProximity-v0', 'EpuckCamera-v0')};"
        "assert all(s.max_episode_steps == 500 for s in specs.values())"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd="/tmp")


def test_spaces_and_dt():
    prox = gym.make("EpuckProximity-v0")
    cam = gym.make("EpuckCamera-v0")
    try:
        assert prox.observation_space == gym.spaces.Box(0.0, 1.0, (8,), np.float32)
        assert cam.observation_space == gym.spaces.Box(0, 255, (48, 64, 3), np.uint8)
        assert prox.action_space == gym.spaces.Discrete(5) == cam.action_space
        assert prox.unwrapped.dt == pytest.approx(0.05)
        assert prox.metadata["render_fps"] == 20
    finally:
        prox.close()
        cam.close()


def test_camera_size_is_configurable():
    env = gym.make("EpuckCamera-v0", camera_width=32, camera_height=24)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (24, 32, 3) and obs.dtype == np.uint8
    env.close()


def test_reset_and_step_outputs(env):
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    for key in ("proximity", "pose", "distances"):
        assert key in info
    assert info["proximity"].shape == (8,) and info["proximity"].dtype == np.float32
    assert info["pose"].shape == (3,) and info["distances"].shape == (8,)
    obs2, reward, terminated, truncated, info2 = env.step(3)
    assert env.observation_space.contains(obs2)
    assert isinstance(reward, float) and reward in (1.0, 0.0)
    assert terminated is False and truncated is False
    # Fresh arrays: nothing returned earlier changes when stepping again.
    kept = obs2.copy(), info2["proximity"].copy(), info2["distances"].copy(), info2["pose"].copy()
    kept_state = info2["state"].copy()
    for _ in range(5):
        obs3, _, _, _, info3 = env.step(3)
        assert obs3 is not obs2 and info3["proximity"] is not info2["proximity"]
    assert np.array_equal(obs2, kept[0]) and np.array_equal(info2["proximity"], kept[1])
    assert np.array_equal(info2["distances"], kept[2]) and np.array_equal(info2["pose"], kept[3])
    assert np.array_equal(info2["state"], kept_state)


def test_info_state_is_the_pose_and_what_the_robot_reads(env):
    _, info = env.reset(options={"pose": (0.26, -0.13, 2.5)})
    for _ in range(3):
        _, _, _, _, info = env.step(1)  # the left wheel speeds up: the state changes
    state = info["state"]
    assert state.shape == (14,) and state.dtype == np.float32
    x, y, theta = info["pose"]
    extent = env.unwrapped.room.extent
    np.testing.assert_allclose(state[:4], (x / extent, y / extent, np.cos(theta), np.sin(theta)), rtol=1e-6)
    np.testing.assert_array_equal(state[4:], info["proximity_and_wheels"])
    assert state[-2] > 0 and state[-1] == 0  # the left wheel's speed, then the right's


def test_proximity_obs_equals_info_but_is_another_array():
    env = gym.make("EpuckProximity-v0")
    obs, info = env.reset(options={"pose": (0.35, -0.3, 0.0)})  # wall ahead, in range
    assert np.array_equal(obs, info["proximity"]) and obs is not info["proximity"]
    assert obs.max() > 0.0
    obs[:] = 0.5
    assert not np.array_equal(obs, info["proximity"])
    env.close()


def test_episode_truncates_at_500_never_terminates():
    env = gym.make("EpuckProximity-v0")
    env.reset(seed=3)
    for t in range(500):
        _, _, terminated, truncated, _ = env.step(t % 5)
        assert not terminated
        assert truncated == (t == 499)
    env.close()


def test_render_topdown_and_none(env):
    env.reset(seed=1)
    frame = env.render()
    assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8
    # The room's four wall colours all appear in the top-down view.
    colours = {tuple(c) for c in frame.reshape(-1, 3)[::7]}
    assert len(colours) > 10
    plain = EpuckEnv()
    plain.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert plain.render() is None
    plain.close()


def test_camera_sees_distinct_walls():
    env = gym.make("EpuckCamera-v0")
    means = []
    for theta in (0.0, np.pi / 2, np.pi, -np.pi / 2):  # face +x, +y, -x, -y from below the pillar
        obs, _ = env.reset(options={"pose": (-0.1, -0.2, theta)})
        means.append(obs[: obs.shape[0] // 2].reshape(-1, 3).mean(axis=0))
    env.close()
    dominant = [int(np.argmax(m)) for m in means[:3]]
    assert dominant == [0, 1, 2]  # red, green, blue walls
    assert means[3][0] > 100 and means[3][1] > 100 and means[3][2] < 100  # yellow wall


@pytest.mark.parametrize("action", [5, -1, 2.5, "3", None, True, np.array([1, 2])])
def test_invalid_actions(action):
    env = EpuckEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="0..4"):
        env.step(action)
    env.close()


def test_numpy_integer_actions_accepted():
    env = EpuckEnv()
    env.reset(seed=0)
    env.step(np.int64(3))
    env.step(np.array(2))
    assert env.wheel_speeds == (pytest.approx(1.57), pytest.approx(3.14))
    env.close()


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"obs_mode": "lidar"}, "obs_mode must be one of"),
        ({"render_mode": "human"}, "render_mode must be None or one of"),
        ({"camera_width": 0}, "camera_width must be a positive integer"),
        ({"camera_height": -4}, "camera_height must be a positive integer"),
        ({"camera_width": 6.5}, "camera_width must be a positive integer"),
        ({"camera_fov": 0}, "camera_fov must be a positive"),
        ({"camera_fov": 200}, "camera_fov must be below 180"),
        ({"ray_length": -0.1}, "ray_length must be a positive"),
        ({"speed_increment": float("nan")}, "speed_increment must be a positive"),
        ({"render_size": 0}, "render_size must be a positive integer"),
        ({"observe_wheel_speeds": "yes"}, "observe_wheel_speeds must be True or False"),
        ({"info_history": 0}, "info_history must be a positive integer"),
    ],
)
def test_bad_constructor_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        EpuckEnv(**kwargs)


@pytest.mark.parametrize(
    "pose, message",
    [
        ((0.49, 0.0, 0.0), "through a wall"),
        ((0.0, -0.6, 0.0), "through a wall"),
        ((0.15, 0.1, 0.0), "overlaps the pillar"),
        ((0.0, 0.0), "three numbers"),
        ((0.0, float("inf"), 0.0), "finite"),
    ],
)
def test_bad_start_pose(pose, message):
    env = EpuckEnv()
    with pytest.raises(ValueError, match=message):
        env.reset(options={"pose": pose})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"poes": (0, 0, 0)})
    env.close()


def test_chosen_pose_and_random_poses_are_collision_free():
    env = EpuckEnv()
    _, info = env.reset(options={"pose": (-0.2, 0.3, 1.0)})
    assert np.allclose(info["pose"], (-0.2, 0.3, 1.0), atol=1e-6)
    room = env.room
    for seed in range(200):
        _, info = env.reset(seed=seed)
        x, y, theta = info["pose"]
        assert room.clearance(x, y) > epuck_gym.envs.robot.BODY_RADIUS
        assert -np.pi <= theta <= np.pi
    env.close()


def test_speed_increment_and_clipping():
    env = EpuckEnv()
    env.reset(seed=0, options={"pose": (-0.3, -0.3, 0.0)})
    inc = env.task.speed_increment
    env.step(1)
    assert env.wheel_speeds == (pytest.approx(inc), 0.0)
    env.step(2)
    env.step(0)
    assert env.wheel_speeds == (pytest.approx(inc), pytest.approx(inc))
    for _ in range(10):
        env.step(3)
    assert env.wheel_speeds == (6.28, 6.28)
    for _ in range(20):
        env.step(4)
    assert env.wheel_speeds == (-6.28, -6.28)
    env.reset(seed=1)
    assert env.wheel_speeds == (0.0, 0.0)
    env.close()


def test_wheel_speeds_in_info_and_optionally_observed():
    plain = gym.make("EpuckProximity-v0")
    env = gym.make("EpuckProximity-v0", observe_wheel_speeds=True)
    try:
        low = np.r_[np.zeros(8), -1.0, -1.0].astype(np.float32)
        assert env.observation_space == gym.spaces.Box(low, np.ones(10, np.float32), dtype=np.float32)
        obs, info = env.reset(seed=4)
        plain_obs, plain_info = plain.reset(seed=4)
        assert np.array_equal(obs[:8], plain_obs) and np.array_equal(obs[8:], [0.0, 0.0])
        for action in (3, 3, 1, 4, 4, 4, 4):  # up to 0.5/0.75, then into reverse
            obs, _, _, _, info = env.step(action)
            plain_obs, _, _, _, plain_info = plain.step(action)
            top = env.unwrapped.robot.max_wheel_speed
            assert np.allclose(info["wheel_speeds"], np.array(env.unwrapped.wheel_speeds) / top)
            assert np.array_equal(obs, info["proximity_and_wheels"]) and obs is not info["proximity_and_wheels"]
            assert np.array_equal(obs[:8], plain_obs)  # the same physics, two more numbers
            assert np.array_equal(plain_info["proximity_and_wheels"], obs)
            assert env.observation_space.contains(obs)
        assert np.allclose(obs[8:], [-0.25, -0.5])
    finally:
        env.close()
        plain.close()


def test_a_camera_that_observes_its_wheel_speeds_sees_a_dict():
    plain = gym.make("EpuckCamera-v0")
    env = gym.make("EpuckCamera-v0", observe_wheel_speeds=True)
    try:
        assert env.observation_space == gym.spaces.Dict(
            {"image": plain.observation_space, "wheel_speeds": gym.spaces.Box(-1.0, 1.0, (2,), np.float32)}
        )
        obs, _ = env.reset(seed=4)
        plain_obs, _ = plain.reset(seed=4)
        assert np.array_equal(obs["image"], plain_obs) and np.array_equal(obs["wheel_speeds"], [0.0, 0.0])
        for action in (3, 2, 4):
            obs, _, _, _, info = env.step(action)
            plain_obs, _, _, _, _ = plain.step(action)
            assert np.array_equal(obs["image"], plain_obs)  # the same physics and frame, two more numbers
            assert np.array_equal(obs["wheel_speeds"], info["wheel_speeds"])
            assert obs["wheel_speeds"] is not info["wheel_speeds"]
            assert env.observation_space.contains(obs)
        assert np.allclose(obs["wheel_speeds"], [0.0, 0.25])
    finally:
        env.close()
        plain.close()


@pytest.mark.parametrize("key, wheels", [("proximity", False), ("proximity_and_wheels", True)])
def test_info_history_is_what_a_frame_stacked_proximity_policy_sees(key, wheels):
    from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack

    k = 3
    camera = gym.make("EpuckCamera-v0", info_history=k)  # the camera learner's env, its advisor's input
    stacked = VecFrameStack(DummyVecEnv([lambda: gym.make("EpuckProximity-v0", observe_wheel_speeds=wheels)]), k)
    pose = {"pose": (0.0, -0.38, -1.2)}  # facing the wall: readings change from step to step
    try:
        _, info = camera.reset(seed=0, options=pose)
        stacked.seed(0)
        stacked.set_options(pose)
        stacked_obs = stacked.reset()  # the stack of the env's first observation, zeros before it
        actions = [3, 3, 3, 1, 1, 4, 0, 2, 3, 3]
        histories = [info[f"{key}_history"]]
        for action in actions:
            histories.append(camera.step(action)[-1][f"{key}_history"])
        frames = [stacked_obs[0]]
        for action in actions:
            frames.append(stacked.step([action])[0][0])
        assert any(h.any() for h in histories)
        for history, frame in zip(histories, frames):
            np.testing.assert_array_equal(history, frame)
        assert histories[1] is not histories[2]  # each step's info its own
        _, info = camera.reset(seed=1)
        assert not info[f"{key}_history"][: -len(info[key])].any()  # a new episode starts with zeros
    finally:
        camera.close()
        stacked.close()


def test_no_history_in_info_by_default():
    env = gym.make("EpuckProximity-v0")
    try:
        _, info = env.reset(seed=0)
        assert "proximity_history" not in info and "proximity_and_wheels_history" not in info
    finally:
        env.close()
