"""Advice that fades: unadvised episodes mixed in (advised_episodes) and a tl schedule."""

import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_bdpi import BDPI
from sb3_bdpi.common.fading import fading
from tests.conftest import TINY
from tests.transfer_envs import HiddenGoalEnv, perfect_advisor

EPISODE = 20  # HiddenGoalEnv's length
TINY = {**TINY, "buffer_size": 2_000}  # every episode stays in the buffer


def _episode_rewards(model, n_envs=1):
    """Mean reward of each stored episode, env by env, in order."""
    rewards = model.replay_buffer.rewards[: model.replay_buffer.pos]
    return [rewards[:, env].reshape(-1, EPISODE).mean(axis=1) for env in range(n_envs)]


def test_unadvised_episodes_are_acted_by_the_learner_alone_and_stored_with_advice():
    model = BDPI("MlpPolicy", HiddenGoalEnv(), advisor=perfect_advisor, advised_episodes=0.0, seed=0, **TINY)
    model.learn(10 * EPISODE)
    (per_episode,) = _episode_rewards(model)
    assert per_episode.max() < 1.0  # no episode followed the perfect advisor throughout
    advice = model.replay_buffer.advice[: model.replay_buffer.pos, 0]
    assert np.all(advice.max(axis=-1) == 1.0)  # its advice was stored all the same (one-hot goals)


def test_advised_episodes_are_drawn_per_episode_and_env():
    env = DummyVecEnv([HiddenGoalEnv, HiddenGoalEnv])
    model = BDPI("MlpPolicy", env, advisor=perfect_advisor, advised_episodes=0.5, seed=0, **TINY)
    model.learn(2 * 20 * EPISODE)
    episodes = np.concatenate(_episode_rewards(model, n_envs=2))
    advised = episodes == 1.0  # the perfect advisor's episodes are right at every step
    assert 0.25 < advised.mean() < 0.75
    assert np.all(episodes[~advised] < 0.9)  # the others were the learner's own


def test_a_fade_advises_early_episodes_and_leaves_late_ones_to_the_learner():
    model = BDPI("MlpPolicy", HiddenGoalEnv(), advisor=perfect_advisor, advised_episodes=(1.0, 0.0), seed=0, **TINY)
    model.learn(20 * EPISODE)
    (per_episode,) = _episode_rewards(model)
    assert np.all(per_episode[:3] == 1.0)  # share above 0.85 there
    assert np.mean(per_episode[-5:] == 1.0) < 0.5
    assert model.logger.name_to_value["train/advised_episodes"] < 0.1


def test_learning_advice_fades_linearly_over_training():
    model = BDPI("MlpPolicy", HiddenGoalEnv(), advisor=perfect_advisor, learning_advice=[0.5, 0.1], seed=0, **TINY)
    model.learn(200)
    assert model.logger.name_to_value["train/learning_advice"] == pytest.approx(0.1, abs=0.01)
    schedule = fading("learning_advice", [0.5, 0.1])
    assert schedule(1.0) == pytest.approx(0.5) and schedule(0.5) == pytest.approx(0.3)


def test_fades_are_saved_with_the_model(tmp_path):
    model = BDPI("MlpPolicy", HiddenGoalEnv(), advisor="tests.transfer_envs:perfect_advisor", seed=0, **TINY)
    model.learning_advice, model.advised_episodes = [0.5, 0.0], [1.0, 0.5]
    model.learn(30).save(tmp_path / "model")
    loaded = BDPI.load(tmp_path / "model", env=HiddenGoalEnv())
    assert loaded.learning_advice == [0.5, 0.0] and loaded.advised_episodes == [1.0, 0.5]
    loaded.learn(30, reset_num_timesteps=False)


@pytest.mark.parametrize(
    "name, value, message",
    [
        ("learning_advice", 1.5, "learning_advice must be in"),
        ("learning_advice", [0.5], "two values"),
        ("advised_episodes", [1.0, -0.1], "advised_episodes must be in"),
        ("advised_episodes", "half", "advised_episodes must be a number"),
        ("advised_episodes", True, "advised_episodes must be a number"),
    ],
)
def test_bad_shares_are_refused_by_name(name, value, message):
    with pytest.raises(ValueError, match=message):
        BDPI("MlpPolicy", HiddenGoalEnv(), advisor=perfect_advisor, **{name: value}, **TINY)


def test_a_callable_share_that_leaves_the_range_is_refused_when_used():
    model = BDPI("MlpPolicy", HiddenGoalEnv(), advisor=perfect_advisor, advised_episodes=lambda p: 2.0, **TINY)
    with pytest.raises(ValueError, match="advised_episodes must be in"):
        model.learn(50)
