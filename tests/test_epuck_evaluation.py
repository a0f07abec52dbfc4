"""Fixed-pose evaluation and controller-driven states (epuck_gym.evaluation)."""

import gymnasium as gym
import numpy as np
import pytest

import epuck_gym
from epuck_gym import ACTION_NAMES, controller_states, evaluate_fixed_poses

FORWARD = ACTION_NAMES.index("accelerate both")


def test_fixed_poses_are_the_same_episodes_whatever_ran_before():
    forward = evaluate_fixed_poses("EpuckProximity-v0", lambda obs, info: FORWARD, poses=3)
    env = gym.make("EpuckProximity-v0")
    env.reset(seed=7)
    for _ in range(200):  # an unrelated episode first, in the same env
        env.step(1)
    again = evaluate_fixed_poses(env, lambda obs, info: FORWARD, poses=3)
    np.testing.assert_array_equal(forward.returns, again.returns)
    assert forward.returns.shape == (3,) and len(forward.actions) == 3 * epuck_gym.MAX_EPISODE_STEPS
    assert forward.action_shares(len(ACTION_NAMES))[FORWARD] == 1.0
    env.close()


def test_fixed_poses_tell_policies_apart():
    controller = epuck_gym.BraitenbergController()
    steered = evaluate_fixed_poses("EpuckProximity-v0", lambda obs, info: controller.predict(obs), poses=2)
    standing = evaluate_fixed_poses("EpuckProximity-v0", lambda obs, info: 0, poses=2)
    assert steered.returns.mean() > standing.returns.mean()
    with pytest.raises(ValueError, match="poses must be >= 1"):
        evaluate_fixed_poses("EpuckProximity-v0", lambda obs, info: 0, poses=0)


def test_controller_states_follow_the_controller_or_random_actions():
    obs, proximity = controller_states("EpuckCamera-v0", 40, seed=1, camera_width=16, camera_height=12)
    assert obs.shape == (40, 12, 16, 3) and obs.dtype == np.uint8 and proximity.shape == (40, 8)
    same, _ = controller_states("EpuckCamera-v0", 40, seed=1, camera_width=16, camera_height=12)
    np.testing.assert_array_equal(obs, same)
    other, _ = controller_states("EpuckCamera-v0", 40, seed=1, random_share=1.0, camera_width=16, camera_height=12)
    assert not np.array_equal(obs, other)
    # Another info entry of the same states: the readings and the wheel speeds
    same, joined = controller_states("EpuckProximity-v0", 40, seed=1, info_key="proximity_and_wheels")
    readings, proximity = controller_states("EpuckProximity-v0", 40, seed=1)
    np.testing.assert_array_equal(same, readings)
    assert joined.shape == (40, 10)
    np.testing.assert_array_equal(joined[:, :8], proximity)
    assert np.abs(joined[:, 8:]).max() > 0  # the wheels turn
    with pytest.raises(KeyError, match=r"info_key='wheels'.*'proximity_and_wheels'"):
        controller_states("EpuckProximity-v0", 5, info_key="wheels")


def test_controller_states_drive_a_given_env_and_leave_it_open():
    """A wrapped env (here one that observes its last two readings) is driven as given, and stays
    usable; env arguments for it are refused rather than ignored."""
    by_id, proximity = controller_states("EpuckProximity-v0", 30, seed=2)
    env = gym.wrappers.TransformObservation(
        gym.make("EpuckProximity-v0"), lambda obs: np.concatenate([obs, obs]), gym.spaces.Box(0, 1, (16,))
    )
    doubled, same_proximity = controller_states(env, 30, seed=2)
    np.testing.assert_array_equal(doubled, np.concatenate([by_id, by_id], axis=1))
    np.testing.assert_array_equal(same_proximity, proximity)
    env.reset(seed=0)  # not closed by controller_states
    with pytest.raises(TypeError, match=r"env arguments \['camera_fov'\] apply to an env id only"):
        controller_states(env, 5, camera_fov=120)
    with pytest.raises(TypeError, match="apply to an env id only"):
        evaluate_fixed_poses(env, lambda obs, info: FORWARD, poses=1, camera_fov=120)
    env.close()
