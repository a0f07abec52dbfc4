"""Privileged critics (BDPI(critic_obs_key=...)): critics that read an info entry, not the observation."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_bdpi import BDPI
from sb3_bdpi.common.advisor import load_policy

TINY = dict(n_critics=4, batch_size=16, learning_starts=16, critic_epochs=1, actor_epochs=1, seed=0)


class HiddenStateEnv(gym.Env):
    """The observation shows nothing; ``info["state"]`` shows the hidden state (one-hot of 2),
    and the reward is 1 for the action equal to it. ``info["t"]``: the step within the episode."""

    observation_space = spaces.Box(0.0, 1.0, (3,), np.float32)
    action_space = spaces.Discrete(2)

    def __init__(self, episode_length: int = 7):
        self.episode_length = episode_length

    def _info(self):
        return {"state": np.eye(2, dtype=np.float32)[self.state], "t": np.array([self.t], np.float32)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t, self.state = 0, int(self.np_random.integers(2))
        return np.zeros(3, np.float32), self._info()

    def step(self, action):
        reward = float(action == self.state)
        self.t, self.state = self.t + 1, int(self.np_random.integers(2))
        return np.zeros(3, np.float32), reward, False, self.t >= self.episode_length, self._info()


class SourceObservationEnv(HiddenStateEnv):
    """HiddenStateEnv whose ``info["source"]`` is what a source trained on its observation reads."""

    def _info(self):
        return {**super()._info(), "source": np.zeros(3, np.float32)}


def test_each_transition_keeps_the_entry_of_its_state_and_of_the_state_it_reached():
    model = BDPI("MlpPolicy", HiddenStateEnv(), critic_obs_key="t", **TINY).learn(30)
    buffer = model.replay_buffer
    acted_in, reached = buffer.critic_observations[:30, 0, 0], buffer.next_critic_observations[:30, 0, 0]
    steps = np.arange(30) % 7  # 7-step episodes: t of s runs 0..6, t of s' 1..7, then a new episode
    np.testing.assert_array_equal(acted_in, steps)
    np.testing.assert_array_equal(reached, steps + 1)
    assert model.policy.critic.features_extractor.features_dim == 1  # the critics read t, not the 3 zeros


def test_the_critics_learn_what_only_the_info_entry_shows():
    model = BDPI("MlpPolicy", HiddenStateEnv(), critic_obs_key="state", gamma=0.0, critic_alpha=1.0, **TINY)
    model.learn(600)
    states = th.eye(2)  # info["state"] of hidden state 0 and of hidden state 1
    rows = th.arange(2).expand(model.n_critics, -1)  # every critic reads both
    greedy = model.policy.critic(model.policy.critic_features(states, rows=rows)).argmax(dim=-1)
    assert (greedy == th.tensor([0, 1])).all()  # each state's rewarded action, though the observation is blank


def test_a_saved_model_keeps_what_its_critics_read_and_deploys_without_an_env(tmp_path):
    model = BDPI("MlpPolicy", HiddenStateEnv(), critic_obs_key="state", **TINY).learn(40)
    model.save(tmp_path / "model.zip")
    loaded = BDPI.load(tmp_path / "model.zip")
    assert loaded.critic_obs_key == "state" and loaded.critic_observation_space.shape == (2,)
    assert loaded.policy.critic.features_extractor.features_dim == 2
    assert loaded.action_space.contains(int(loaded.predict(np.zeros(3, np.float32))[0]))
    loaded.set_env(HiddenStateEnv())
    loaded.learn(20)  # the buffer of the loaded model stores the entry again
    assert loaded.replay_buffer.critic_observations[:20, 0].sum(axis=-1).tolist() == [1.0] * 20


def test_a_model_with_privileged_critics_advises_another_learner(tmp_path):
    # A learned source trained with privileged critics (the paper experiment's) must load as an advisor
    source = BDPI("MlpPolicy", HiddenStateEnv(), critic_obs_key="state", **TINY).learn(40)
    source.save(tmp_path / "source.zip")
    advisor = load_policy(str(tmp_path / "source.zip"))
    observations = th.zeros(2, 3)
    with th.no_grad():
        expected = source.policy.action_probabilities(observations)
    th.testing.assert_close(advisor.action_probabilities(observations), expected)
    advised = dict(advisor=str(tmp_path / "source.zip"), advisor_obs_key="source")
    student = BDPI("MlpPolicy", SourceObservationEnv(), **advised, **TINY)
    student.learn(20)
    stored = student.replay_buffer.advice[:20, 0]  # pi_src of each state: the source's, for its blank observation
    np.testing.assert_allclose(stored, np.tile(expected[0].numpy(), (20, 1)), rtol=1e-5)


def test_a_missing_info_entry_is_named_with_the_ones_present():
    with pytest.raises(KeyError, match=r"info\['proximity'\].*'state', 't'.*critic_obs_key"):
        BDPI("MlpPolicy", HiddenStateEnv(), critic_obs_key="proximity", **TINY)


def test_privileged_critics_cannot_share_the_actors_encoder():
    with pytest.raises(ValueError, match="share_features_extractor=True needs critics that read the observation"):
        BDPI(
            "MlpPolicy",
            HiddenStateEnv(),
            critic_obs_key="state",
            policy_kwargs=dict(share_features_extractor=True),
            **TINY,
        )


def test_dict_observations_keep_the_entry_too():
    class DictHiddenStateEnv(HiddenStateEnv):
        observation_space = spaces.Dict({"blank": HiddenStateEnv.observation_space})

        def reset(self, **kwargs):
            obs, info = super().reset(**kwargs)
            return {"blank": obs}, info

        def step(self, action):
            obs, *rest = super().step(action)
            return {"blank": obs}, *rest

    model = BDPI("MultiInputPolicy", DictHiddenStateEnv(), critic_obs_key="t", **TINY).learn(30)
    np.testing.assert_array_equal(model.replay_buffer.critic_observations[:30, 0, 0], np.arange(30) % 7)


def test_each_env_keeps_its_own_entries_when_episodes_end_at_different_steps():
    from stable_baselines3.common.vec_env import DummyVecEnv

    env = DummyVecEnv([lambda: HiddenStateEnv(episode_length=7), lambda: HiddenStateEnv(episode_length=5)])
    model = BDPI("MlpPolicy", env, critic_obs_key="t", **TINY).learn(40)  # 20 steps of each env
    buffer = model.replay_buffer
    for column, length in ((0, 7), (1, 5)):
        np.testing.assert_array_equal(buffer.critic_observations[:20, column, 0], np.arange(20) % length)
        np.testing.assert_array_equal(buffer.next_critic_observations[:20, column, 0], np.arange(20) % length + 1)
