"""Environment modules: the base classes and the env (core), and the paper's robot, room and task."""

from epuck_gym.envs.core import BaseRobot, BaseRoom, BaseTask, EpuckEnv

__all__ = ["BaseRobot", "BaseRoom", "BaseTask", "EpuckEnv"]
