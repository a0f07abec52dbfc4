"""Environment modules: robot, room, task, and the env that composes them."""

from epuck_gym.envs.core import EpuckEnv

__all__ = ["EpuckEnv"]
