"""Evaluation from fixed start poses: the same episodes for every policy that is compared.

A seeded reset places the robot at a pose that depends only on the seed, so env seeds
``POSE_SEED, POSE_SEED + 1, ...`` are a fixed set of start poses. Policies are plain callables
``policy(observation, info) -> action``, so that a scripted controller, a trained agent and a
constant baseline are measured the same way (no learning library needed).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

if TYPE_CHECKING:
    from epuck_gym.controller import BraitenbergController

POSE_SEED = 1000  # first env seed of the fixed start poses; away from the seeds runs train on

Policy = Callable[[Any, dict], int]


@dataclass
class FixedPoseEvaluation:
    """One return per start pose, and every action taken."""

    returns: np.ndarray
    actions: np.ndarray

    def action_shares(self, n_actions: int) -> np.ndarray:
        return np.bincount(self.actions, minlength=n_actions) / max(len(self.actions), 1)


def evaluate_fixed_poses(
    env: gym.Env | str, policy: Policy, poses: int = 10, first_seed: int = POSE_SEED, **env_kwargs: Any
) -> FixedPoseEvaluation:
    """Run ``policy`` for one full episode from each of ``poses`` fixed start poses.

    :param env: an env id (made with ``env_kwargs``, closed afterwards) or an env
    :param first_seed: env seed of the first pose (``POSE_SEED``: the project's 10 fixed poses;
        another range, e.g. 2000, gives poses to choose settings on without touching those)
    """
    if poses < 1:
        raise ValueError(f"poses must be >= 1, got {poses}")
    owned = _check_env_kwargs(env, env_kwargs)
    env = gym.make(env, **env_kwargs) if owned else env
    returns, actions = [], []
    try:
        for k in range(poses):
            obs, info = env.reset(seed=first_seed + k)
            total, done = 0.0, False
            while not done:
                action = int(policy(obs, info))
                actions.append(action)
                obs, reward, terminated, truncated, info = env.step(action)
                total += float(reward)
                done = terminated or truncated
            returns.append(total)
    finally:
        if owned:
            env.close()
    return FixedPoseEvaluation(np.asarray(returns), np.asarray(actions, dtype=np.int64))


def controller_states(
    env: gym.Env | str,
    steps: int,
    seed: int = 0,
    random_share: float = 0.0,
    info_key: str = "proximity",
    controller: BraitenbergController | None = None,
    controller_key: str = "proximity",
    **env_kwargs: Any,
) -> tuple[np.ndarray | dict[str, np.ndarray], np.ndarray]:
    """Observations and ``info[info_key]`` along episodes driven by a scripted controller.

    Actions are sampled from the controller's probabilities of ``info[controller_key]``, or
    uniformly with probability ``random_share`` (so that the robot also meets walls head-on).
    Used for probe states and imitation datasets: whatever observes the room, the controller's
    labels come from ``info``. ``info_key="proximity_and_wheels"`` also records the wheel speeds
    (the same states). Dict observations (a camera with ``observe_wheel_speeds``) come back as a
    dict of arrays.

    :param env: an env id (made with ``env_kwargs``, closed afterwards) or an env, e.g. one
        wrapped to observe what a learner observes (its last frames)
    :param controller: the scripted controller that drives; default a BraitenbergController
        (e.g. ``WheelAwareController()`` with ``controller_key="proximity_and_wheels"``)
    """
    from epuck_gym.controller import BraitenbergController

    owned = _check_env_kwargs(env, env_kwargs)
    environment = gym.make(env, **env_kwargs) if owned else env
    controller = BraitenbergController() if controller is None else controller
    rng = np.random.default_rng(seed)
    n_actions = int(environment.action_space.n)
    observations, entries = [], []
    try:
        obs, info = environment.reset(seed=seed)
        for key, name in ((info_key, "info_key"), (controller_key, "controller_key")):
            if key not in info:
                raise KeyError(f"{name}={key!r} is not an info entry of {env}: it has {sorted(info)}")
        for _ in range(steps):
            observations.append(obs)
            entries.append(info[info_key])
            if rng.random() < random_share:
                action = int(rng.integers(n_actions))
            else:
                action = controller.predict(info[controller_key], rng)
            obs, _, terminated, truncated, info = environment.step(action)
            if terminated or truncated:
                obs, info = environment.reset()
    finally:
        if owned:
            environment.close()
    entries = np.asarray(entries, dtype=np.float32)
    if observations and isinstance(observations[0], dict):
        return {key: np.asarray([o[key] for o in observations]) for key in observations[0]}, entries
    return np.asarray(observations), entries


def _check_env_kwargs(env: gym.Env | str, env_kwargs: dict[str, Any]) -> bool:
    """Whether ``env`` is an id to make (and close); env arguments for an env already made are refused."""
    if not isinstance(env, str) and env_kwargs:
        raise TypeError(f"env arguments {sorted(env_kwargs)} apply to an env id only, not to the env {env} given")
    return isinstance(env, str)
