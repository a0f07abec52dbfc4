"""What Stable-Baselines3's tests/test_predict.py checks for DQN, checked for BDPI."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.envs import FakeImageEnv, IdentityEnv, SimpleMultiObsEnv
from stable_baselines3.common.utils import get_device
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from sb3_bdpi import BDPI
from tests.conftest import TINY


def test_auto_wrap():
    """A gymnasium env is wrapped in a VecEnv, and the model learns on it."""
    model = BDPI("MlpPolicy", gym.make("CartPole-v1"), seed=0, **TINY)
    assert isinstance(model.get_env(), VecEnv) and model.n_envs == 1
    model.learn(100)
    assert model.num_timesteps == 100


@pytest.mark.parametrize("device", ["cpu", "cuda", "auto"])
def test_predict(device):
    if device == "cuda" and not th.cuda.is_available():
        pytest.skip("CUDA not available")
    # BDPI's defaults, as SB3 tests DQN's
    model = BDPI("MlpPolicy", "CartPole-v1", device=device)
    assert model.policy.device.type == get_device(device).type

    env = gym.make("CartPole-v1")
    vec_env = DummyVecEnv([lambda: gym.make("CartPole-v1")] * 2)
    obs, _ = env.reset(seed=0)
    vec_obs = vec_env.reset()
    for deterministic in (True, False):  # the actor's argmax, or a sample of it (BDPI has no epsilon)
        action, state = model.predict(obs, deterministic=deterministic)
        assert isinstance(action, np.ndarray) and state is None
        assert action.shape == env.action_space.shape
        assert env.action_space.contains(action)

        actions, _ = model.predict(vec_obs, deterministic=deterministic)
        assert isinstance(actions, np.ndarray)
        assert actions.shape == (vec_obs.shape[0],)
        assert all(env.action_space.contains(a) for a in actions)


def test_predict_discrete_observations():
    """SB3's test_dqn_epsilon_greedy: a stochastic predict on one Discrete observation is not
    mistaken for a batch."""
    env = IdentityEnv(2)
    model = BDPI("MlpPolicy", env, seed=0, **TINY)
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=False)
    assert action.shape == () and env.action_space.contains(action)
    actions, _ = model.predict(np.array([0, 1, 1]), deterministic=False)
    assert actions.shape == (3,)


def test_predict_deterministic_is_repeatable():
    model = BDPI("MlpPolicy", "CartPole-v1", seed=0, **TINY)
    obs = np.random.default_rng(0).normal(size=(32, 4)).astype(np.float32)
    first, _ = model.predict(obs, deterministic=True)
    for _ in range(3):
        np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], first)


def test_mixing_gym_vecenv_api():
    env = gym.make("CartPole-v1")
    model = BDPI("MlpPolicy", env, **TINY)
    wrong_obs = env.reset()  # gymnasium's (obs, info), given where SB3 expects obs
    with pytest.raises(ValueError, match=r"mixing Gym API"):
        model.predict(wrong_obs)


def _image_model(channel_first: bool) -> BDPI:
    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=3, channel_first=channel_first)
    kwargs = {**TINY, "policy_kwargs": dict(net_arch=[8], features_extractor_kwargs=dict(features_dim=16))}
    return BDPI("CnnPolicy", env, seed=0, **kwargs)


@pytest.mark.parametrize("dtype", [np.uint8, np.float32])
@pytest.mark.parametrize("channel_first", [False, True])
@pytest.mark.parametrize("batched", [False, True])
def test_predict_leaves_the_callers_frames_untouched(dtype, channel_first, batched):
    """SB3's algorithms never modify their inputs: a float frame is not scaled in place."""
    model = _image_model(channel_first)
    shape = (3, 36, 36) if channel_first else (36, 36, 3)
    frame = np.random.default_rng(0).integers(0, 256, ((2,) if batched else ()) + shape).astype(dtype)
    frame[(0,) * frame.ndim] = 200  # a known value, as in the report
    original = frame.copy()
    for _ in range(2):
        model.predict(frame, deterministic=True)
        model.predict(frame, deterministic=False)
    np.testing.assert_array_equal(frame, original)


def test_predict_leaves_dict_observations_untouched():
    env = SimpleMultiObsEnv(random_start=True)
    kwargs = {**TINY, "policy_kwargs": dict(net_arch=[8], features_extractor_kwargs=dict(cnn_output_dim=16))}
    model = BDPI("MultiInputPolicy", env, seed=0, **kwargs)
    obs, _ = env.reset(seed=0)
    obs = {key: value.astype(np.float32) if key == "img" else value for key, value in obs.items()}
    original = {key: value.copy() for key, value in obs.items()}
    model.predict(obs, deterministic=True)
    for key, value in obs.items():
        np.testing.assert_array_equal(value, original[key])


def test_training_leaves_the_replay_buffers_frames_untouched():
    """The training step's in-place scaling works on a float copy of the buffer's uint8 frames."""
    model = _image_model(channel_first=False).learn(40)
    before = model.replay_buffer.observations.copy()
    model.train(gradient_steps=2, batch_size=8)
    np.testing.assert_array_equal(model.replay_buffer.observations, before)
