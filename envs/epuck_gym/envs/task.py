"""The navigation task of the paper: actions → wheel speeds, reward, start poses."""

from __future__ import annotations

import numpy as np

from epuck_gym.envs.core import BaseRobot, BaseRoom, BaseTask, Pose, positive_float

STAY, ACCELERATE_LEFT, ACCELERATE_RIGHT, ACCELERATE_BOTH, DECELERATE_BOTH = range(5)
ACTION_NAMES = ("stay", "accelerate left", "accelerate right", "accelerate both", "decelerate both")
N_ACTIONS = len(ACTION_NAMES)


class NavigationTask(BaseTask):
    """Drive forward as much as possible without coming within ``penalty_distance`` of anything.

    Actions: see :data:`ACTION_NAMES`. Episodes never end (the registered ids truncate them).

    :param speed_increment: wheel speed change of one accelerate/decelerate action (rad/s);
        None: a quarter of the robot's top speed (four presses from standstill to top speed).
    :param penalty_distance: an obstacle closer than this on any proximity ray costs −1 (m).
    :param start_clearance: free space kept around the body in random start poses (m).
    """

    n_actions = N_ACTIONS

    def __init__(
        self,
        speed_increment: float | None = None,
        penalty_distance: float = 0.10,
        start_clearance: float = 0.02,
    ) -> None:
        self.speed_increment = None if speed_increment is None else positive_float("speed_increment", speed_increment)
        self.penalty_distance = float(penalty_distance)
        self.start_clearance = float(start_clearance)

    def attach(self, robot: BaseRobot, room: BaseRoom) -> None:
        super().attach(robot, room)
        if self.speed_increment is None:
            self.speed_increment = robot.max_wheel_speed / 4
        self.max_wheel_speed = float(robot.max_wheel_speed)
        # (left, right) speed change per action.
        inc = self.speed_increment
        self._deltas = ((0.0, 0.0), (inc, 0.0), (0.0, inc), (inc, inc), (-inc, -inc))

    def wheel_speeds(self, action: int, left: float, right: float) -> tuple[float, float]:
        """New (left, right) wheel speeds after ``action``, clipped to ±max_wheel_speed."""
        dl, dr = self._deltas[action]
        m = self.max_wheel_speed
        return min(max(left + dl, -m), m), min(max(right + dr, -m), m)

    def reward(self, action: int, pose: Pose, distances: np.ndarray) -> float:
        """+1 for accelerating both motors, −1 when an obstacle is within the penalty distance; summed."""
        return float(action == ACCELERATE_BOTH) - float(distances.min() < self.penalty_distance)
