"""PyBullet e-puck navigation environments (Gymnasium).

Importing this package registers ``EpuckProximity-v0`` and ``EpuckCamera-v0``; nothing else
happens at import (no PyBullet client is started until an environment is made).
"""

from gymnasium.envs.registration import register

from epuck_gym.controller import BraitenbergController, WheelAwareController
from epuck_gym.envs.core import BaseRobot, BaseRoom, BaseTask, EpuckEnv
from epuck_gym.envs.robot import Epuck
from epuck_gym.envs.room import Room
from epuck_gym.envs.task import ACTION_NAMES, NavigationTask
from epuck_gym.evaluation import POSE_SEED, FixedPoseEvaluation, controller_states, evaluate_fixed_poses

__all__ = [
    "ACTION_NAMES",
    "BaseRobot",
    "BaseRoom",
    "BaseTask",
    "BraitenbergController",
    "Epuck",
    "EpuckEnv",
    "FixedPoseEvaluation",
    "NavigationTask",
    "POSE_SEED",
    "Room",
    "WheelAwareController",
    "controller_states",
    "evaluate_fixed_poses",
]
__version__ = "0.1.0"

MAX_EPISODE_STEPS = 500  # the paper's episode length (truncation, never termination)

register(
    id="EpuckProximity-v0",
    entry_point="epuck_gym.envs.core:EpuckEnv",
    max_episode_steps=MAX_EPISODE_STEPS,
    kwargs={"obs_mode": "proximity"},
)
register(
    id="EpuckCamera-v0",
    entry_point="epuck_gym.envs.core:EpuckEnv",
    max_episode_steps=MAX_EPISODE_STEPS,
    kwargs={"obs_mode": "camera"},
)
