"""The parts of an e-puck env (robot, room, task) as base classes, and the env that composes them.

An env is a robot in a room doing a task, all in one PyBullet client that the env owns. The
parts of the paper's setting are :class:`~epuck_gym.envs.robot.Epuck`,
:class:`~epuck_gym.envs.room.Room` and :class:`~epuck_gym.envs.task.NavigationTask`; a new room
or task is a subclass of :class:`BaseRoom` or :class:`BaseTask` in a file of its own, passed
to :class:`EpuckEnv`.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from epuck_gym.pybullet import PyBullet

PHYSICS_TIMESTEP = 1.0 / 240.0
CONTROL_SUBSTEPS = 12  # control period dt = 12 / 240 s = 0.05 s
OBS_MODES = ("proximity", "camera")
# A frame or readings; a Dict {"image", "wheel_speeds"} for a camera with observe_wheel_speeds
Observation = np.ndarray | dict[str, np.ndarray]
_TOPDOWN_HEIGHT = 10.0  # metres above the floor

Pose = tuple[float, float, float]  # x, y (m), heading theta (rad), world frame


def positive_int(name: str, value: Any) -> int:
    """``value`` as an int, or a ValueError naming ``name`` unless it is a positive integer."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value <= 0:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def positive_float(name: str, value: Any) -> float:
    """``value`` as a float, or a ValueError naming ``name`` unless it is positive and finite."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = float("nan")
    if isinstance(value, bool) or not math.isfinite(v) or v <= 0.0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return v


class BaseRobot(ABC):
    """A two-wheeled robot with proximity rays and a front camera.

    A robot is made first and built later, by the env, in the env's PyBullet client
    (:meth:`build`). Subclasses set these attributes in ``__init__``:

    - ``radius``: body radius (m); start poses keep the body clear of every obstacle;
    - ``max_wheel_speed``: wheel speed limit, both directions (rad/s);
    - ``ray_length``: proximity ray length (m), ``n_rays``: how many rays;
    - ``camera_width``, ``camera_height``: camera image size (pixels).
    """

    radius: float
    max_wheel_speed: float
    ray_length: float
    n_rays: int
    camera_width: int
    camera_height: int
    sim: PyBullet | None = None
    body_id: int = -1

    def build(self, sim: PyBullet) -> None:
        """Create the robot's body in ``sim``. A robot lives in one client: build it once."""
        if self.sim is not None:
            raise ValueError(
                f"this {type(self).__name__} is already built in another env; give each env its own "
                "robot (pass the class or a factory, e.g. functools.partial, to share settings)"
            )
        self.sim = sim
        self.body_id = self._create_body(sim)

    @abstractmethod
    def _create_body(self, sim: PyBullet) -> int:
        """Create the body in ``sim`` and return its id."""

    @abstractmethod
    def reset(self, x: float, y: float, theta: float) -> None:
        """Place the robot at rest at (x, y) facing ``theta``, wheels stopped."""

    @abstractmethod
    def set_wheel_speeds(self, left: float, right: float) -> None:
        """Motor target angular velocities (rad/s), held until changed."""

    @abstractmethod
    def pose(self) -> Pose:
        """(x, y, yaw) of the body centre."""

    @abstractmethod
    def ray_endpoints(self, x: float, y: float, theta: float) -> tuple[list, list]:
        """Start and end points [(x, y, z)] of the ``n_rays`` proximity rays at this pose."""

    @abstractmethod
    def camera(self, x: float, y: float, theta: float) -> np.ndarray:
        """What the front camera sees at this pose: (camera_height, camera_width, 3) uint8."""


class BaseRoom(ABC):
    """A room centred at the origin whose floor lies within |x|, |y| ≤ ``half_size``.

    A room is a description: :meth:`build` creates its static bodies in a client and keeps
    nothing, so one room object may serve several envs. Subclasses set ``half_size`` and
    implement :meth:`build` and :meth:`clearance`; random start positions and the check of a
    chosen one come from these.
    """

    half_size: float

    @abstractmethod
    def build(self, sim: PyBullet) -> list[int]:
        """Create the floor (top face at z = 0), walls and obstacles in ``sim``; return their ids."""

    @abstractmethod
    def clearance(self, x: float, y: float) -> float:
        """Distance (m) from the point (x, y) to the nearest wall or obstacle; negative inside one."""

    @property
    def extent(self) -> float:
        """Half the side of the square that holds the whole room (what a top-down render shows)."""
        return self.half_size

    def sample_position(self, rng: np.random.Generator, margin: float) -> tuple[float, float]:
        """A uniformly random (x, y) at least ``margin`` from every wall and obstacle (rejection sampling)."""
        lim = self.half_size - margin
        while True:
            x, y = rng.uniform(-lim, lim, size=2)
            if self.clearance(x, y) >= margin:
                return float(x), float(y)

    def check_position(self, x: float, y: float, radius: float) -> None:
        """Raise a ValueError saying what is allowed unless a body of ``radius`` fits at (x, y)."""
        lim = self.half_size - radius
        if max(abs(x), abs(y)) > lim:
            raise ValueError(f"pose ({x:.3f}, {y:.3f}) puts the robot through a wall: need |x|, |y| <= {lim:.3f} m")
        if self.clearance(x, y) < radius:
            raise ValueError(self.overlap_error(x, y, radius))

    def overlap_error(self, x: float, y: float, radius: float) -> str:
        """The message of :meth:`check_position` when a body at (x, y) overlaps an obstacle."""
        return f"pose ({x:.3f}, {y:.3f}) overlaps an obstacle: keep the centre at least {radius:.3f} m from it"


class BaseTask(ABC):
    """What the robot is asked to do: what the actions do, the reward, when an episode ends, where it starts.

    The env attaches the task to its robot and room (:meth:`attach`; then ``self.robot`` and
    ``self.room``). Subclasses set ``n_actions`` (the action space is ``Discrete(n_actions)``)
    and implement :meth:`wheel_speeds` and :meth:`reward`; the other methods have defaults.
    ``penalty_distance`` only colours the rendered rays (red when nearer).
    """

    n_actions: int
    penalty_distance: float = 0.0
    start_clearance: float = 0.02  # free space kept around the body in random start poses (m)
    robot: BaseRobot | None = None
    room: BaseRoom | None = None

    def attach(self, robot: BaseRobot, room: BaseRoom) -> None:
        """Give the task the robot and room of its env. A task serves one env: attach it once."""
        if self.robot is not None:
            raise ValueError(
                f"this {type(self).__name__} is already attached to another env; give each env its own "
                "task (pass the class or a factory, e.g. functools.partial, to share settings)"
            )
        self.robot, self.room = robot, room

    @abstractmethod
    def wheel_speeds(self, action: int, left: float, right: float) -> tuple[float, float]:
        """New (left, right) wheel speeds (rad/s) after ``action``, from the current ones."""

    @abstractmethod
    def reward(self, action: int, pose: Pose, distances: np.ndarray) -> float:
        """Reward of a step: ``action`` taken, then the robot at ``pose`` saw ``distances`` (m) on its rays."""

    def terminated(self, action: int, pose: Pose, distances: np.ndarray) -> bool:
        """Whether the episode ends after this step (the same arguments as :meth:`reward`). Never, by default."""
        return False

    def reset(self, rng: np.random.Generator) -> None:
        """Start an episode, after the robot is placed (for tasks that keep episode state)."""
        return None

    def sample_start_pose(self, rng: np.random.Generator) -> Pose:
        """A uniformly random pose ``start_clearance`` clear of everything, heading uniform in [−π, π)."""
        x, y = self.room.sample_position(rng, self.robot.radius + self.start_clearance)
        return x, y, float(rng.uniform(-math.pi, math.pi))

    def check_pose(self, pose: Sequence[float]) -> Pose:
        """Validate a user-chosen start pose; raise ValueError saying what is allowed."""
        try:
            x, y, theta = (float(v) for v in pose)
        except (TypeError, ValueError) as err:
            raise ValueError(f"pose must be three numbers (x, y, theta), got {pose!r}") from err
        if not all(math.isfinite(v) for v in (x, y, theta)):
            raise ValueError(f"pose must be finite, got {pose!r}")
        self.room.check_position(x, y, self.robot.radius)
        return x, y, theta


Part = TypeVar("Part", BaseRobot, BaseRoom, BaseTask)


def _make_part(name: str, value: Part | Callable[[], Part], base: type[Part]) -> Part:
    """``value`` if it is a part, else what calling it (a class or factory) makes."""
    part = value if isinstance(value, base) or not callable(value) else value()
    if not isinstance(part, base):
        raise TypeError(f"{name} must be a {base.__name__} or a class or factory that makes one, got {value!r}")
    return part


class EpuckEnv(gym.Env):
    """A robot in a room doing a task; by default the paper's: an e-puck in a square room with a pillar.

    Default task (:class:`~epuck_gym.envs.task.NavigationTask`), actions (``Discrete(5)``):
    0 stay (keep wheel speeds), 1 accelerate the left motor, 2 accelerate the right motor,
    3 accelerate both, 4 decelerate both. Each changes the wheel speed by ``speed_increment``;
    speeds are clipped to ±6.28 rad/s. Reward: +1 when the action is 3, −1 when any proximity
    ray sees an obstacle closer than 10 cm (from the body surface); the two add up.

    Observations: ``obs_mode="proximity"``: the robot's proximity activations,
    ``1 − min(d, ray_length) / ray_length`` (0 = nothing in range, 1 = touching), float32.
    ``obs_mode="camera"``: the front camera image (camera_height, camera_width, 3) uint8.
    In both modes ``info`` holds ``"proximity"`` (the activations), ``"distances"`` (metres,
    at most ``ray_length``), ``"pose"`` (x, y, theta), ``"wheel_speeds"`` (the two motor
    targets / the top speed, in [−1, 1]), ``"proximity_and_wheels"`` (the two joined: what
    a policy trained with ``observe_wheel_speeds`` reads, as an advisor's ``advisor_obs_key``) and
    ``"state"`` (float32: x and y over the room's half-width, cos and sin of theta, then
    ``"proximity_and_wheels"``: the robot's whole state, as a lab's tracking system would give
    it; what privileged critics may read, ``critic_obs_key="state"``).

    The default task never terminates an episode; the registered ids truncate them after 500 steps.

    :param obs_mode: "proximity" or "camera".
    :param render_mode: None or "rgb_array" (top-down view with the proximity rays).
    :param camera_width: camera image width in pixels (default robot only; 64).
    :param camera_height: camera image height in pixels (default robot only; 48).
    :param camera_fov: horizontal camera field of view in degrees (default robot only; 56°, the real e-puck's).
    :param ray_length: proximity ray length from the body surface in metres (default robot only; 0.2).
    :param speed_increment: wheel speed change per accelerate/decelerate action in rad/s
        (default task only; a quarter of the robot's top speed).
    :param observe_wheel_speeds: also observe ``info["wheel_speeds"]`` (what the robot commands
        its motors, which a real robot knows without a sensor): in proximity mode appended to the
        readings (shape ``(n_rays + 2,)``); in camera mode a ``Dict`` observation,
        ``{"image": frame, "wheel_speeds": (2,) float32}`` (for ``MultiInputPolicy``). The paper's
        robots observe their sensors only; without its wheel speeds a memoryless policy cannot tell
        a robot pressed against a wall at top speed from one at rest there (docs/results.md, "The
        source").
    :param info_history: with ``k > 1``, ``info`` also holds ``"proximity_history"`` and
        ``"proximity_and_wheels_history"``: the last ``k`` of each, oldest first, zeros before
        the episode's first step, as a policy trained on the proximity env with the zoo's
        ``frame_stack: k`` (SB3's ``VecFrameStack``) sees them. A camera learner's advisor that
        was trained so reads them through ``advisor_obs_key``.
    :param render_size: side of the square top-down render in pixels.
    :param robot: the robot (a :class:`BaseRobot`, or a class or factory that makes one);
        default: an :class:`~epuck_gym.envs.robot.Epuck` with the camera and ray arguments above.
    :param room: the room (a :class:`BaseRoom`, or a class or factory); default: the paper's
        :class:`~epuck_gym.envs.room.Room`.
    :param task: the task (a :class:`BaseTask`, or a class or factory); default: the paper's
        :class:`~epuck_gym.envs.task.NavigationTask` with ``speed_increment``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(1.0 / (CONTROL_SUBSTEPS * PHYSICS_TIMESTEP))}

    def __init__(
        self,
        obs_mode: str = "proximity",
        render_mode: str | None = None,
        camera_width: int | None = None,
        camera_height: int | None = None,
        camera_fov: float | None = None,
        ray_length: float | None = None,
        speed_increment: float | None = None,
        render_size: int = 256,
        observe_wheel_speeds: bool = False,
        info_history: int = 1,
        *,
        robot: BaseRobot | Callable[[], BaseRobot] | None = None,
        room: BaseRoom | Callable[[], BaseRoom] | None = None,
        task: BaseTask | Callable[[], BaseTask] | None = None,
    ) -> None:
        # Imported here: these default parts subclass the base classes of this module.
        from epuck_gym.envs.robot import Epuck
        from epuck_gym.envs.room import Room
        from epuck_gym.envs.task import NavigationTask

        if obs_mode not in OBS_MODES:
            raise ValueError(f"obs_mode must be one of {OBS_MODES}, got {obs_mode!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_size = positive_int("render_size", render_size)
        if not isinstance(observe_wheel_speeds, bool | np.bool_):
            raise ValueError(f"observe_wheel_speeds must be True or False, got {observe_wheel_speeds!r}")
        self.observe_wheel_speeds = bool(observe_wheel_speeds)
        self.info_history = positive_int("info_history", info_history)
        # The camera, ray and speed arguments configure the default robot and task (None: their defaults).
        robot_kwargs = _given(
            camera_width=camera_width, camera_height=camera_height, camera_fov=camera_fov, ray_length=ray_length
        )
        task_kwargs = _given(speed_increment=speed_increment)
        if robot is not None and robot_kwargs:
            raise ValueError(f"{', '.join(robot_kwargs)} configure the default robot; set them on the robot you pass")
        if task is not None and task_kwargs:
            raise ValueError(f"{', '.join(task_kwargs)} configures the default task; set it on the task you pass")
        self.robot = _make_part("robot", robot, BaseRobot) if robot is not None else Epuck(**robot_kwargs)
        self.room = _make_part("room", room, BaseRoom) if room is not None else Room()
        self.task = _make_part("task", task, BaseTask) if task is not None else NavigationTask(**task_kwargs)

        self.obs_mode = obs_mode
        self.render_mode = render_mode
        self.dt = CONTROL_SUBSTEPS * PHYSICS_TIMESTEP
        self.n_substeps = CONTROL_SUBSTEPS

        self._sim = PyBullet(timestep=PHYSICS_TIMESTEP)
        try:
            self.room.build(self._sim)
            self.robot.build(self._sim)
            self.task.attach(self.robot, self.room)
        except BaseException:
            self._sim.close()
            raise
        self._n_actions = int(self.task.n_actions)
        self.action_space = spaces.Discrete(self._n_actions)
        if obs_mode == "proximity" and self.observe_wheel_speeds:
            low = np.r_[np.zeros(self.robot.n_rays), -1.0, -1.0].astype(np.float32)
            self.observation_space = spaces.Box(low, np.ones_like(low), dtype=np.float32)
        elif obs_mode == "proximity":
            self.observation_space = spaces.Box(0.0, 1.0, (self.robot.n_rays,), np.float32)
        else:
            image = spaces.Box(0, 255, (self.robot.camera_height, self.robot.camera_width, 3), np.uint8)
            wheels = spaces.Box(-1.0, 1.0, (2,), np.float32)
            self.observation_space = (
                spaces.Dict({"image": image, "wheel_speeds": wheels}) if self.observe_wheel_speeds else image
            )
        self._camera = obs_mode == "camera"
        self._ray_length = self.robot.ray_length
        self._extent = float(self.room.extent)  # info["state"]'s position scale
        self._left = self._right = 0.0
        self._last_pose = (0.0, 0.0, 0.0)
        self._last_fraction = np.ones(self.robot.n_rays)
        self._topdown_projection: tuple[float, ...] | None = None
        # The last info_history readings of each stacked entry, oldest first (rows)
        self._history = {key: np.zeros((self.info_history, n), np.float32) for key, n in self._stacked_sizes().items()}

    # ------------------------------------------------------------------ gymnasium API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Observation, dict[str, Any]]:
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
        self.task.reset(self.np_random)
        for rows in self._history.values():
            rows.fill(0.0)
        return self._observe()

    def step(self, action: Any) -> tuple[Observation, float, bool, bool, dict[str, Any]]:
        a = self._check_action(action)
        left, right = self.task.wheel_speeds(a, self._left, self._right)
        if left != self._left or right != self._right:  # motor targets persist in PyBullet
            self._left, self._right = left, right
            self.robot.set_wheel_speeds(left, right)
        self._sim.step(CONTROL_SUBSTEPS)
        obs, info = self._observe()
        pose, distances = self._last_pose, info["distances"]
        reward = self.task.reward(a, pose, distances)
        terminated = bool(self.task.terminated(a, pose, distances))
        return obs, reward, terminated, False, info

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

    def _check_action(self, action: Any) -> int:
        if type(action) is int:  # fast path
            a = action
        elif isinstance(action, np.integer) or (
            isinstance(action, np.ndarray) and action.shape == () and np.issubdtype(action.dtype, np.integer)
        ):
            a = int(action)
        else:
            raise ValueError(f"action must be an integer in 0..{self._n_actions - 1}, got {action!r}")
        if not 0 <= a < self._n_actions:
            raise ValueError(f"action must be an integer in 0..{self._n_actions - 1}, got {action!r}")
        return a

    def _observe(self) -> tuple[Observation, dict[str, Any]]:
        # The hot path of step(): few numpy calls on 8 numbers (each costs about a microsecond).
        x, y, theta = self.robot.pose()
        start, end = self.robot.ray_endpoints(x, y, theta)
        fraction = np.array(self._sim.ray_test_batch(start, end))  # 1.0 where a ray hits nothing
        distances = fraction * self._ray_length
        proximity = np.subtract(1.0, fraction, dtype=np.float32)
        self._last_pose = (x, y, theta)
        self._last_fraction = fraction
        top = self.robot.max_wheel_speed
        wheels = np.array((self._left / top, self._right / top), dtype=np.float32)  # 2 µs a step
        proximity_and_wheels = np.concatenate((proximity, wheels))
        if self._camera:
            obs = self.robot.camera(x, y, theta)
            if self.observe_wheel_speeds:
                obs = {"image": obs, "wheel_speeds": wheels.copy()}
        else:
            obs = proximity_and_wheels.copy() if self.observe_wheel_speeds else proximity.copy()
        info = {
            "proximity": proximity,
            "pose": np.array((x, y, theta)),
            "distances": distances,
            "wheel_speeds": wheels,
            "proximity_and_wheels": proximity_and_wheels,
            # What a lab's tracking system measures: a Markov state (the room is fixed), for
            # critics that only train the deployed actor (critic_obs_key="state")
            "state": np.concatenate(
                ((x / self._extent, y / self._extent, math.cos(theta), math.sin(theta)), proximity_and_wheels),
                dtype=np.float32,
            ),
        }
        for key, rows in self._history.items():
            rows[:-1] = rows[1:]
            rows[-1] = info[key]
            info[f"{key}_history"] = rows.flatten()  # a copy: each step's info its own
        return obs, info

    def _stacked_sizes(self) -> dict[str, int]:
        """The ``info`` entries that ``info_history`` stacks, and their lengths."""
        if self.info_history == 1:
            return {}
        return {"proximity": self.robot.n_rays, "proximity_and_wheels": self.robot.n_rays + 2}

    def _render_topdown(self) -> np.ndarray:
        size = self.render_size
        half = self.room.extent + 0.03  # metres shown around the centre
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


def _given(**kwargs: Any) -> dict[str, Any]:
    """The keyword arguments that are not None."""
    return {k: v for k, v in kwargs.items() if v is not None}
