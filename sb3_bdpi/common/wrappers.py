"""Deploying a model trained on stacked observations (the zoo's ``frame_stack``) on a plain env."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


class StackedFrames(gym.Wrapper):
    """The last ``n`` observations of ``env``, stacked on their last axis as SB3's ``VecFrameStack``
    stacks them (oldest first, zeros before an episode's first one).

    A model trained on ``VecFrameStack(venv, n)`` (what the zoo's ``frame_stack: n`` builds) sees
    the same arrays through this wrapper on one Gymnasium env, e.g. to deploy it with
    ``model.predict(obs)`` or ``epuck_gym.evaluate_fixed_poses``:
    ``StackedFrames(gym.make("EpuckCamera-v0"), CAMERA_FRAME_STACK)``.
    """

    def __init__(self, env: gym.Env, n: int) -> None:
        if not isinstance(env.observation_space, gym.spaces.Box):
            raise TypeError(f"StackedFrames stacks Box observations, got {env.observation_space}")
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        super().__init__(env)
        space = env.observation_space
        self.observation_space = gym.spaces.Box(
            np.repeat(space.low, n, axis=-1), np.repeat(space.high, n, axis=-1), dtype=space.dtype
        )
        self.width = space.shape[-1]  # one observation's share of the last axis
        self.stack = np.zeros(self.observation_space.shape, dtype=space.dtype)

    def _push(self, observation: np.ndarray) -> np.ndarray:
        self.stack = np.roll(self.stack, -self.width, axis=-1)
        self.stack[..., -self.width :] = observation
        return self.stack.copy()

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict]:
        observation, info = self.env.reset(**kwargs)
        self.stack[...] = 0
        return self._push(observation), info

    def step(self, action: Any) -> tuple[np.ndarray, Any, bool, bool, dict]:
        observation, reward, terminated, truncated, info = self.env.step(action)
        return self._push(observation), reward, terminated, truncated, info
