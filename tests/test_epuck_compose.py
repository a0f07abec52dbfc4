"""epuck_gym composes like panda-gym: an env is a robot + a room + a task, each replaceable."""

from __future__ import annotations

import functools
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

from epuck_gym import BaseRoom, BaseTask, Epuck, EpuckEnv, NavigationTask, Room
from epuck_gym.envs.core import Pose
from epuck_gym.envs.room import box_clearance, build_walls


class DividedRoom(BaseRoom):
    """A 1.2 m square room, no pillar, split halfway by a wall from the −y wall to the centre."""

    half_size = 0.6
    divider_center, divider_half_extents = (0.0, -0.3), (0.01, 0.3)

    @property
    def extent(self) -> float:
        return self.half_size + 0.02

    def build(self, sim) -> list[int]:
        ids = build_walls(sim, self.half_size, wall_height=0.2, wall_thickness=0.02)
        (hx, hy), (cx, cy) = self.divider_half_extents, self.divider_center
        return [*ids, sim.create_box((hx, hy, 0.1), (cx, cy, 0.1), (0.9, 0.9, 0.9, 1.0))]

    def clearance(self, x: float, y: float) -> float:
        wall = self.half_size - max(abs(x), abs(y))
        return min(wall, box_clearance(x, y, self.divider_center, self.divider_half_extents))


class ReachTask(BaseTask):
    """Three actions (forward, spin left, spin right) at fixed speeds; −1 per step until the goal is reached."""

    n_actions = 3
    goal = (0.3, 0.3)

    def reset(self, rng: np.random.Generator) -> None:
        self.steps = 0

    def wheel_speeds(self, action: int, left: float, right: float) -> tuple[float, float]:
        top = self.robot.max_wheel_speed
        return ((top, top), (-top / 2, top / 2), (top / 2, -top / 2))[action]

    def _distance(self, pose: Pose) -> float:
        return math.hypot(pose[0] - self.goal[0], pose[1] - self.goal[1])

    def reward(self, action: int, pose: Pose, distances: np.ndarray) -> float:
        self.steps += 1
        return -1.0

    def terminated(self, action: int, pose: Pose, distances: np.ndarray) -> bool:
        return self._distance(pose) < 0.1


@pytest.fixture
def env():
    env = EpuckEnv(room=DividedRoom(), task=ReachTask(), render_mode="rgb_array")
    yield env
    env.close()


def test_custom_room_and_task_step_and_reset(env):
    assert env.action_space == gym.spaces.Discrete(3)
    assert env.observation_space == gym.spaces.Box(0.0, 1.0, (8,), np.float32)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs) and env.task.steps == 0
    for t in range(30):
        obs, reward, terminated, truncated, info = env.step(t % 3)
        assert env.observation_space.contains(obs)
        assert reward == -1.0
        assert isinstance(terminated, bool) and truncated is False
    assert env.task.steps == 30
    env.reset(seed=1)
    assert env.task.steps == 0
    frame = env.render()
    assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8


def test_custom_task_terminates_at_its_goal(env):
    env.reset(options={"pose": (0.0, 0.3, 0.0)})  # 0.3 m west of the goal, facing it
    terminated, steps = False, 0
    while not terminated and steps < 60:
        _, _, terminated, _, info = env.step(0)
        steps += 1
    assert terminated and 1 < steps < 60 and env.task.steps == steps
    assert np.hypot(*(info["pose"][:2] - ReachTask.goal)) < 0.1
    _, info = env.reset(seed=2)  # a terminated episode resets like any other
    assert info["pose"].shape == (3,)


def test_custom_room_is_the_scene(env):
    # No pillar: the default room's pillar position is free here; the divider is not.
    env.reset(options={"pose": (0.15, 0.1, 0.0)})
    with pytest.raises(ValueError, match="overlaps an obstacle"):
        env.reset(options={"pose": (0.0, -0.3, 0.0)})
    # The rays see the divider, which the default room does not have.
    pose = (-0.15, -0.3, 0.0)  # 14 cm west of the divider, facing it
    _, info = env.reset(options={"pose": pose})
    assert info["distances"][[0, 7]].max() < 0.11
    default = EpuckEnv()
    _, info = default.reset(options={"pose": pose})
    assert np.all(info["distances"][[0, 7]] == default.robot.ray_length)
    default.close()
    # Random starts fill the larger room and keep clear of the divider.
    starts = np.array([env.reset(seed=s)[1]["pose"] for s in range(50)])
    assert np.abs(starts[:, :2]).max() > 0.5
    assert min(env.room.clearance(x, y) for x, y, _ in starts) >= env.robot.radius + env.task.start_clearance


def test_custom_parts_pass_the_gymnasium_checker():
    # Classes, not objects: the checker makes more envs from the same spec.
    env = gym.make("EpuckCamera-v0", room=DividedRoom, task=ReachTask, render_mode="rgb_array").unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # Known: a seeded reset's first steps still depend on the previous episode by up to a few
        # mm (test_seeded_reset_forgets_the_previous_episode); this task's fast wheels show it.
        warnings.filterwarnings("ignore", message=".*Step info are not equal although similar")
        gym_check_env(env, skip_render_check=False)
    env.close()


def rollout(env: gym.Env, seed: int = 5, n: int = 120) -> list[np.ndarray]:
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in np.random.default_rng(seed).integers(5, size=n).tolist():
        obs, reward, terminated, _, info = env.step(a)
        out += [obs, np.array((reward, terminated)), info["distances"], info["pose"]]
    return out


def test_default_parts_passed_explicitly_behave_as_the_defaults():
    runs = []
    for kwargs in (
        {},
        {"robot": Epuck(), "room": Room(), "task": NavigationTask()},
        {"room": Room, "task": NavigationTask},
    ):
        env = gym.make("EpuckCamera-v0", **kwargs)
        runs.append(rollout(env))
        env.close()
    for other in runs[1:]:
        assert all(np.array_equal(a, b) for a, b in zip(runs[0], other, strict=True))


def test_configured_robot_and_task():
    env = EpuckEnv(
        obs_mode="camera",
        robot=Epuck(camera_width=32, camera_height=24, ray_length=0.3),
        task=NavigationTask(speed_increment=1.0),
    )
    obs, info = env.reset(seed=0)
    assert obs.shape == (24, 32, 3) and info["distances"].max() <= 0.3
    env.step(3)
    assert env.wheel_speeds == (1.0, 1.0)
    env.close()
    with pytest.raises(ValueError, match="camera_width configure the default robot"):
        EpuckEnv(robot=Epuck(), camera_width=32)
    with pytest.raises(ValueError, match="speed_increment configures the default task"):
        EpuckEnv(task=NavigationTask(), speed_increment=1.0)
    with pytest.raises(TypeError, match="room must be a BaseRoom"):
        EpuckEnv(room="square")


def test_each_env_gets_its_own_robot_and_task():
    robot, task, room = Epuck(), ReachTask(), DividedRoom()
    first = EpuckEnv(robot=robot, room=room, task=task)
    with pytest.raises(ValueError, match="already built in another env"):
        EpuckEnv(robot=robot, room=room)
    with pytest.raises(ValueError, match="already attached to another env"):
        EpuckEnv(room=room, task=task)
    # Classes and factories make a fresh part per env; a room is a description and may be shared.
    make = functools.partial(EpuckEnv, robot=functools.partial(Epuck, ray_length=0.3), room=room, task=ReachTask)
    second, third = make(), make()
    assert second.robot is not third.robot and second.task is not third.task
    for env in (first, second, third):
        env.reset(seed=0)
        env.step(1)
        env.close()
