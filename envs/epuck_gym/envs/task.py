"""The navigation task of the paper: actions → wheel speeds, reward, start poses."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from epuck_gym.envs.room import Room

STAY, ACCELERATE_LEFT, ACCELERATE_RIGHT, ACCELERATE_BOTH, DECELERATE_BOTH = range(5)
ACTION_NAMES = ("stay", "accelerate left", "accelerate right", "accelerate both", "decelerate both")
N_ACTIONS = len(ACTION_NAMES)


class NavigationTask:
    """Drive forward as much as possible without coming within ``penalty_distance`` of anything.

    :param room: the room (used to sample and check start poses).
    :param robot_radius: body radius of the robot (m).
    :param max_wheel_speed: wheel speed limit, both directions (rad/s).
    :param speed_increment: wheel speed change of one accelerate/decelerate action (rad/s).
    :param penalty_distance: an obstacle closer than this on any proximity ray costs −1 (m).
    :param start_clearance: free space kept around the body in random start poses (m).
    """

    def __init__(
        self,
        room: Room,
        robot_radius: float,
        max_wheel_speed: float,
        speed_increment: float,
        penalty_distance: float = 0.10,
        start_clearance: float = 0.02,
    ) -> None:
        self.room = room
        self.robot_radius = float(robot_radius)
        self.max_wheel_speed = float(max_wheel_speed)
        self.speed_increment = float(speed_increment)
        self.penalty_distance = float(penalty_distance)
        self.start_clearance = float(start_clearance)
        # (left, right) speed change per action.
        inc = self.speed_increment
        self._deltas = ((0.0, 0.0), (inc, 0.0), (0.0, inc), (inc, inc), (-inc, -inc))

    def wheel_speeds(self, action: int, left: float, right: float) -> tuple[float, float]:
        """New (left, right) wheel speeds after ``action``, clipped to ±max_wheel_speed."""
        dl, dr = self._deltas[action]
        m = self.max_wheel_speed
        return min(max(left + dl, -m), m), min(max(right + dr, -m), m)

    def reward(self, action: int, min_distance: float) -> float:
        """+1 for accelerating both motors, −1 when an obstacle is within the penalty distance; summed."""
        return float(action == ACCELERATE_BOTH) - float(min_distance < self.penalty_distance)

    def sample_start_pose(self, rng: np.random.Generator) -> tuple[float, float, float]:
        """A uniformly random collision-free pose (x, y, theta), by rejection sampling."""
        margin = self.robot_radius + self.start_clearance
        lim = self.room.half_size - margin
        while True:
            x, y = rng.uniform(-lim, lim, size=2)
            if self.room.clearance(x, y) >= margin:
                return float(x), float(y), float(rng.uniform(-math.pi, math.pi))

    def check_pose(self, pose: Sequence[float]) -> tuple[float, float, float]:
        """Validate a user-chosen pose; raise ValueError saying what is allowed."""
        try:
            x, y, theta = (float(v) for v in pose)
        except (TypeError, ValueError) as err:
            raise ValueError(f"pose must be three numbers (x, y, theta), got {pose!r}") from err
        if not all(math.isfinite(v) for v in (x, y, theta)):
            raise ValueError(f"pose must be finite, got {pose!r}")
        lim = self.room.half_size - self.robot_radius
        if max(abs(x), abs(y)) > lim:
            raise ValueError(f"pose ({x:.3f}, {y:.3f}) puts the robot through a wall: need |x|, |y| <= {lim:.3f} m")
        if self.room.clearance(x, y) < self.robot_radius:
            cx, cy = self.room.pillar_center
            raise ValueError(
                f"pose ({x:.3f}, {y:.3f}) overlaps the pillar: keep the centre more than "
                f"{self.robot_radius:.3f} m from the square of half-side {self.room.pillar_half_size} m "
                f"at ({cx}, {cy})"
            )
        return x, y, theta
