"""Small envs whose info carries a privileged observation, for the transfer tests."""

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class CountingEnv(gym.Env):
    """Every state has a unique id, observed (as a number or an image) and put in info["proximity"].

    Episodes last ``episode_length`` steps (terminated), so that two envs with different
    lengths reset at different times.
    """

    def __init__(self, env_index: int = 0, episode_length: int = 3, image: bool = False):
        self.env_index, self.episode_length, self.image = env_index, episode_length, image
        self.observation_space = (
            spaces.Box(0, 255, (36, 36, 1), np.uint8) if image else spaces.Box(0, 1e6, (1,), np.float32)
        )
        self.action_space = spaces.Discrete(2)
        self.next_id = 1000 * env_index

    def _observe(self):
        state_id = self.next_id % (256 if self.image else 10**6)
        self.state = state_id
        self.next_id += 1
        obs = np.full((36, 36, 1), state_id, np.uint8) if self.image else np.array([state_id], np.float32)
        return obs, {"proximity": np.array([state_id], np.float32), "other": 0}

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._observe()

    def step(self, action):
        self.t += 1
        obs, info = self._observe()
        return obs, 0.0, self.t >= self.episode_length, False, info


def id_advisor(proximity):
    """Advice that encodes the state id exactly: p(1) = (id + 1) / (id + 2)."""
    state_id = np.asarray(proximity, dtype=np.float64)[:, 0]
    return np.stack([np.ones_like(state_id), state_id + 1], axis=1)


def reversed_id_advisor(proximity):
    """id_advisor's advice with the actions swapped."""
    return id_advisor(proximity)[:, ::-1].copy()


def expected_advice(state_id):
    state_id = np.asarray(state_id, dtype=np.float64)
    return np.stack([1 / (state_id + 2), (state_id + 1) / (state_id + 2)], axis=-1)


class HiddenGoalEnv(gym.Env):
    """The right action is hidden in info["proximity"] (one-hot); the observation says nothing.

    Reward 1 for the right action (or 0 everywhere with ``reward=False``).
    With ``observable=True`` the observation is the one-hot goal too.
    """

    def __init__(self, n_actions: int = 4, reward: bool = True, observable: bool = False):
        self.n_actions, self.reward, self.observable = n_actions, reward, observable
        self.observation_space = spaces.Box(0, 1, (n_actions,), np.float32)
        self.action_space = spaces.Discrete(n_actions)

    def _observe(self):
        self.goal = int(self.np_random.integers(self.n_actions))
        one_hot = np.eye(self.n_actions, dtype=np.float32)[self.goal]
        return (one_hot if self.observable else np.zeros(self.n_actions, np.float32)), {"proximity": one_hot}

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._observe()

    def step(self, action):
        reward = float(action == self.goal) if self.reward else 0.0
        self.t += 1
        obs, info = self._observe()
        return obs, reward, False, self.t >= 20, info


def perfect_advisor(proximity):
    return np.asarray(proximity, dtype=np.float32)
