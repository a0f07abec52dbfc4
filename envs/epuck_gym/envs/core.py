"""The gymnasium environment: an e-puck robot + a room + the navigation task."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from epuck_gym.envs import robot as epuck
from epuck_gym.envs.robot import Epuck
from epuck_gym.envs.room import Room
from epuck_gym.envs.task import N_ACTIONS, NavigationTask
from epuck_gym.pybullet import PyBullet

PHYSICS_TIMESTEP = 1.0 / 240.0
CONTROL_SUBSTEPS = 12  # control period dt = 12 / 240 s = 0.05 s
DEFAULT_SPEED_INCREMENT = epuck.MAX_WHEEL_SPEED / 4  # four presses from standstill to top speed
OBS_MODES = ("proximity", "camera")
_TOPDOWN_HEIGHT = 10.0  # metres above the floor


def _positive_int(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value <= 0:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _positive_float(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = float("nan")
    if isinstance(value, bool) or not math.isfinite(v) or v <= 0.0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return v


class EpuckEnv(gym.Env):
    """An e-puck in a square room with a pillar (the paper's navigation task).

    Actions (``Discrete(5)``): 0 stay (keep wheel speeds), 1 accelerate the left motor,
    2 accelerate the right motor, 3 accelerate both, 4 decelerate both. Each changes the
    wheel speed by ``speed_increment``; speeds are clipped to ±6.28 rad/s.

    Reward: +1 when the action is 3, −1 when any proximity ray sees an obstacle closer than
    10 cm (from the body surface); the two add up.

    Observations: ``obs_mode="proximity"``: the 8 proximity activations,
    ``1 − min(d, ray_length) / ray_length`` (0 = nothing in range, 1 = touching), float32.
    ``obs_mode="camera"``: the front camera image (camera_height, camera_width, 3) uint8.
    In both modes ``info`` holds ``"proximity"`` (the 8 activations), ``"distances"`` (metres,
    at most ``ray_length``) and ``"pose"`` (x, y, theta).

    Episodes never terminate; the registered ids truncate them after 500 steps.

    :param obs_mode: "proximity" or "camera".
    :param render_mode: None or "rgb_array" (top-down view with the proximity rays).
    :param camera_width: camera image width in pixels.
    :param camera_height: camera image height in pixels.
    :param camera_fov: horizontal camera field of view in degrees (real e-puck: 56°).
    :param ray_length: proximity ray length from the body surface in metres.
    :param speed_increment: wheel speed change per accelerate/decelerate action in rad/s.
    :param render_size: side of the square top-down render in pixels.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(1.0 / (CONTROL_SUBSTEPS * PHYSICS_TIMESTEP))}

    def __init__(
        self,
        obs_mode: str = "proximity",
        render_mode: str | None = None,
        camera_width: int = 64,
        camera_height: int = 48,
        camera_fov: float = 56.0,
        ray_length: float = 0.2,
        speed_increment: float = DEFAULT_SPEED_INCREMENT,
        render_size: int = 256,
    ) -> None:
        if obs_mode not in OBS_MODES:
            raise ValueError(f"obs_mode must be one of {OBS_MODES}, got {obs_mode!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        camera_width = _positive_int("camera_width", camera_width)
        camera_height = _positive_int("camera_height", camera_height)
        camera_fov = _positive_float("camera_fov", camera_fov)
        if camera_fov >= 180.0:
            raise ValueError(f"camera_fov must be below 180 degrees, got {camera_fov!r}")
        ray_length = _positive_float("ray_length", ray_length)
        speed_increment = _positive_float("speed_increment", speed_increment)
        self.render_size = _positive_int("render_size", render_size)

        self.obs_mode = obs_mode
        self.render_mode = render_mode
        self.dt = CONTROL_SUBSTEPS * PHYSICS_TIMESTEP
        self.n_substeps = CONTROL_SUBSTEPS

        self.action_space = spaces.Discrete(N_ACTIONS)
        if obs_mode == "proximity":
            self.observation_space = spaces.Box(0.0, 1.0, (len(epuck.SENSOR_ANGLES_DEG),), np.float32)
        else:
            self.observation_space = spaces.Box(0, 255, (camera_height, camera_width, 3), np.uint8)

        self._sim = PyBullet(timestep=PHYSICS_TIMESTEP)
        self.room = Room()
        self.room.build(self._sim)
        self.robot = Epuck(
            self._sim,
            ray_length=ray_length,
            camera_width=camera_width,
            camera_height=camera_height,
            camera_fov=camera_fov,
        )
        self.task = NavigationTask(
            self.room,
            robot_radius=epuck.BODY_RADIUS,
            max_wheel_speed=epuck.MAX_WHEEL_SPEED,
            speed_increment=speed_increment,
        )
        self._camera = obs_mode == "camera"
        self._ray_length = ray_length
        self._left = self._right = 0.0
        self._last_pose = (0.0, 0.0, 0.0)
        self._last_fraction = np.ones(len(epuck.SENSOR_ANGLES_DEG))
        self._topdown_projection: tuple[float, ...] | None = None

    # ------------------------------------------------------------------ gymnasium API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at rest. ``options={"pose": (x, y, theta)}`` picks the start pose."""
        super().reset(seed=seed)
        options = {} if options is None else dict(options)
        pose = options.pop("pose", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; the only option is 'pose'")
        if pose is None:
            x, y, theta = self.task.sample_start_pose(self.np_random)
        else:
            x, y, theta = self.task.check_pose(pose)
        # Reset pose and joints in place: rebuilding the scene would be about 20 times slower.
        self.robot.reset(x, y, theta)
        self._left = self._right = 0.0
        obs, _, info = self._observe(-1)
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = self._check_action(action)
        left, right = self.task.wheel_speeds(a, self._left, self._right)
        if left != self._left or right != self._right:  # motor targets persist in PyBullet
            self._left, self._right = left, right
            self.robot.set_wheel_speeds(left, right)
        self._sim.step(CONTROL_SUBSTEPS)
        obs, reward, info = self._observe(a)
        return obs, reward, False, False, info

    def render(self) -> np.ndarray | None:
        """Top-down view (render_size × render_size × 3 uint8) of the room, robot and rays."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; make the env with render_mode='rgb_array'")
            return None
        return self._render_topdown()

    def close(self) -> None:
        """Disconnect the PyBullet client (idempotent)."""
        self._sim.close()

    # ------------------------------------------------------------------ helpers
    @property
    def wheel_speeds(self) -> tuple[float, float]:
        """Current (left, right) motor target speeds in rad/s."""
        return self._left, self._right

    @property
    def client_id(self) -> int:
        """The PyBullet client id this env owns."""
        return self._sim.client_id

    @staticmethod
    def _check_action(action: Any) -> int:
        if type(action) is int:  # fast path
            a = action
        elif isinstance(action, np.integer) or (
            isinstance(action, np.ndarray) and action.shape == () and np.issubdtype(action.dtype, np.integer)
        ):
            a = int(action)
        else:
            raise ValueError(f"action must be an integer in 0..{N_ACTIONS - 1}, got {action!r}")
        if not 0 <= a < N_ACTIONS:
            raise ValueError(f"action must be an integer in 0..{N_ACTIONS - 1}, got {action!r}")
        return a

    def _observe(self, action: int) -> tuple[np.ndarray, float, dict[str, Any]]:
        # The hot path of step(): few numpy calls on 8 numbers (each costs about a microsecond).
        x, y, theta = self.robot.pose()
        start, end = self.robot.ray_endpoints(x, y, theta)
        hits = self._sim.ray_test_batch(start, end)  # fractions, 1.0 where a ray hits nothing
        reward = self.task.reward(action, min(hits) * self._ray_length)
        fraction = np.array(hits)
        distances = fraction * self._ray_length
        proximity = np.subtract(1.0, fraction, dtype=np.float32)
        self._last_pose = (x, y, theta)
        self._last_fraction = fraction
        obs = self.robot.camera(x, y, theta) if self._camera else proximity.copy()
        info = {"proximity": proximity, "pose": np.array((x, y, theta)), "distances": distances}
        return obs, reward, info

    def _render_topdown(self) -> np.ndarray:
        size = self.render_size
        half = self.room.half_size + self.room.wall_thickness + 0.03  # metres shown around the centre
        if self._topdown_projection is None:
            # A far camera with a narrow field of view: nearly orthographic (TinyRenderer
            # does not take an orthographic matrix), so metres map linearly to pixels.
            fov = math.degrees(2.0 * math.atan(half / _TOPDOWN_HEIGHT))
            self._topdown_projection = self._sim.perspective(fov, 1.0, _TOPDOWN_HEIGHT - 0.5, _TOPDOWN_HEIGHT + 0.5)
        view = self._sim.view_matrix((0.0, 0.0, _TOPDOWN_HEIGHT), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0))
        img = self._sim.camera_image(size, size, view, self._topdown_projection)
        # Draw the rays: red within the penalty distance, orange when they see something, white otherwise.
        x, y, theta = self._last_pose
        start, end = (np.asarray(e) for e in self.robot.ray_endpoints(x, y, theta))
        frac = self._last_fraction[:, None, None]
        t = np.linspace(0.0, 1.0, 2 * size // 10)[None, :, None]
        pts = start[:, None, :2] + t * frac * (end[:, None, :2] - start[:, None, :2])
        cols = np.clip(((pts[..., 0] + half) / (2 * half) * size).astype(int), 0, size - 1)
        rows = np.clip(((half - pts[..., 1]) / (2 * half) * size).astype(int), 0, size - 1)
        colour = np.where(
            (self._last_fraction * self._ray_length < self.task.penalty_distance)[:, None],
            np.array([[230, 20, 20]]),
            np.where((frac[:, 0] < 1.0), np.array([[255, 150, 0]]), np.array([[255, 255, 255]])),
        )
        img[rows, cols] = colour[:, None, :].astype(np.uint8)
        return img
