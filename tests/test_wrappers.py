"""StackedFrames: a model trained on the zoo's frame_stack sees the same arrays on one plain env."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack

import epuck_gym  # noqa: F401  (registers the environments)
from sb3_bdpi.common.wrappers import StackedFrames


@pytest.mark.parametrize(("env_id", "shape"), [("EpuckCamera-v0", (48, 64, 12)), ("EpuckProximity-v0", (32,))])
def test_stacked_frames_match_vec_frame_stack(env_id: str, shape: tuple[int, ...]) -> None:
    ours = StackedFrames(gym.make(env_id), 4)
    zoo = VecFrameStack(DummyVecEnv([lambda: gym.make(env_id)]), 4)
    zoo.seed(5)
    expected = zoo.reset()[0]
    observed, _ = ours.reset(seed=5)
    assert observed.shape == expected.shape == shape == ours.observation_space.shape
    for action in [3, 3, 1, 4, 0, 2, 3, 3]:
        np.testing.assert_array_equal(observed, expected)
        expected = zoo.step(np.array([action]))[0][0]
        observed = ours.step(action)[0]
    np.testing.assert_array_equal(observed, expected)
    assert ours.observation_space.contains(observed)


def test_stacked_dict_entries_match_vec_frame_stack() -> None:
    # The camera robot that also observes its wheel speeds: each Dict entry is stacked on its own.
    make = lambda: gym.make("EpuckCamera-v0", observe_wheel_speeds=True)  # noqa: E731
    ours = StackedFrames(make(), 4)
    zoo = VecFrameStack(DummyVecEnv([make]), 4)
    zoo.seed(5)
    expected = zoo.reset()
    observed, _ = ours.reset(seed=5)
    for action in [3, 3, 1, 4, 0, 2, 3, 3]:
        assert observed["image"].shape == (48, 64, 12) and observed["wheel_speeds"].shape == (8,)
        for key in ("image", "wheel_speeds"):
            np.testing.assert_array_equal(observed[key], expected[key][0])
        assert ours.observation_space.contains(observed)
        expected = zoo.step(np.array([action]))[0]
        observed = ours.step(action)[0]
    # In quarters of the top speed the actions leave left 3 - 1 + 2 and right 2 - 1 + 1 + 2: both at top speed.
    np.testing.assert_array_equal(observed["wheel_speeds"][-2:], [1.0, 1.0])


def test_a_new_episode_starts_from_zeros() -> None:
    env = StackedFrames(gym.make("EpuckProximity-v0"), 3)
    env.reset(seed=0)
    for _ in range(5):
        env.step(3)
    observation, _ = env.reset(seed=1)
    first, _ = gym.make("EpuckProximity-v0").reset(seed=1)
    assert not observation[:16].any()
    np.testing.assert_array_equal(observation[16:], first)


def test_bad_arguments_are_named() -> None:
    with pytest.raises(ValueError, match="n must be >= 1"):
        StackedFrames(gym.make("EpuckProximity-v0"), 0)
    with pytest.raises(TypeError, match="Box observations"):
        StackedFrames(gym.make("FrozenLake-v1"), 2)
