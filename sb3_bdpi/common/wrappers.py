"""Deploying a model trained on stacked observations (the zoo's ``frame_stack``) on a plain env."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

Observation = np.ndarray | dict[str, np.ndarray]


class StackedFrames(gym.Wrapper):
    """The last ``n`` observations of ``env``, stacked on their last axis as SB3's ``VecFrameStack``
    stacks them (oldest first, zeros before an episode's first one); for a Dict of Box spaces,
    each entry stacked so.

    A model trained on ``VecFrameStack(venv, n)`` (what the zoo's ``frame_stack: n`` builds) sees
    the same arrays through this wrapper on one Gymnasium env, e.g. to deploy it with
    ``model.predict(obs)`` or ``epuck_gym.evaluate_fixed_poses``:
    ``StackedFrames(gym.make("EpuckCamera-v0"), CAMERA_FRAME_STACK)``.
    """

    def __init__(self, env: gym.Env, n: int) -> None:
        space = env.observation_space
        entries = space.spaces if isinstance(space, gym.spaces.Dict) else {None: space}
        if not all(isinstance(entry, gym.spaces.Box) for entry in entries.values()):
            raise TypeError(f"StackedFrames stacks Box observations (or a Dict of them), got {space}")
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        super().__init__(env)
        stacked = {
            key: gym.spaces.Box(np.repeat(entry.low, n, axis=-1), np.repeat(entry.high, n, axis=-1), dtype=entry.dtype)
            for key, entry in entries.items()
        }
        self.observation_space = gym.spaces.Dict(stacked) if None not in stacked else stacked[None]
        self.width = {key: entry.shape[-1] for key, entry in entries.items()}  # one observation's share
        self.stack = {key: np.zeros(entry.shape, dtype=entry.dtype) for key, entry in stacked.items()}

    def _push(self, observation: Observation) -> Observation:
        given = observation if isinstance(observation, dict) else {None: observation}
        for key, stack in self.stack.items():
            stack[..., : -self.width[key]] = stack[..., self.width[key] :].copy()
            stack[..., -self.width[key] :] = given[key]
        copies = {key: stack.copy() for key, stack in self.stack.items()}
        return copies[None] if None in copies else copies

    def reset(self, **kwargs: Any) -> tuple[Observation, dict]:
        observation, info = self.env.reset(**kwargs)
        for stack in self.stack.values():
            stack[...] = 0
        return self._push(observation), info

    def step(self, action: Any) -> tuple[Observation, Any, bool, bool, dict]:
        observation, reward, terminated, truncated, info = self.env.step(action)
        return self._push(observation), reward, terminated, truncated, info
