"""The e-puck: a cylinder body on two velocity-controlled wheels, 8 proximity rays, a front camera.

Geometry and speed follow the real robot (GCtronic e-puck / the Webots model). The robot is
moved by PyBullet physics (wheel motors and friction), never teleported, except at reset.
"""

from __future__ import annotations

import math

import numpy as np

from epuck_gym.envs.core import BaseRobot, positive_float, positive_int
from epuck_gym.pybullet import PyBullet

# Real e-puck figures (metres, kilograms, radians).
BODY_RADIUS = 0.037
BODY_HEIGHT = 0.045
BODY_CLEARANCE = 0.003  # gap between the floor and the bottom of the body
WHEEL_RADIUS = 0.0205
AXLE_LENGTH = 0.053  # distance between the two wheels' contact points
WHEEL_WIDTH = 0.003
MASS = 0.15
WHEEL_MASS = 0.01
MAX_WHEEL_SPEED = 6.28  # 1000 motor steps/s
SENSOR_ANGLES_DEG = (-17.0, -46.0, -90.0, -152.0, 151.0, 90.0, 46.0, 17.0)  # ps0..ps7, yaw
SENSOR_HEIGHT = 0.033  # above the floor
CAMERA_FORWARD = 0.03  # camera ahead of the body centre
CAMERA_HEIGHT = 0.028  # above the floor
CASTER_RADIUS = 0.005
CASTER_OFFSET = 0.025  # casters ahead of and behind the axle

# The base frame sits on the wheel axle, which is also the centre of mass: PyBullet's
# reset/getBasePositionAndOrientation work on the centre of mass, so the base z is WHEEL_RADIUS.
BASE_Z = WHEEL_RADIUS


class Epuck(BaseRobot):
    """The e-puck: real geometry and top speed, 8 proximity rays, a front camera.

    The env builds it in its client; ``Epuck(sim)`` builds it at once in ``sim``.

    :param sim: a client wrapper to build in now, or None to let the env build it.
    :param ray_length: proximity ray length from the body surface (m). Longer than the real
        4–7 cm infrared range so that the 10 cm penalty distance is visible.
    :param camera_width: camera image width (pixels).
    :param camera_height: camera image height (pixels).
    :param camera_fov: horizontal field of view of the camera (degrees); the real sensor's is 56°.
    :param motor_force: maximum wheel motor torque (N·m).
    """

    def __init__(
        self,
        sim: PyBullet | None = None,
        ray_length: float = 0.2,
        camera_width: int = 64,
        camera_height: int = 48,
        camera_fov: float = 56.0,
        motor_force: float = 0.05,
    ) -> None:
        self.ray_length = positive_float("ray_length", ray_length)
        self.camera_width = positive_int("camera_width", camera_width)
        self.camera_height = positive_int("camera_height", camera_height)
        self.camera_fov = positive_float("camera_fov", camera_fov)
        if self.camera_fov >= 180.0:
            raise ValueError(f"camera_fov must be below 180 degrees, got {camera_fov!r}")
        self.motor_force = float(motor_force)
        self.radius = BODY_RADIUS
        self.max_wheel_speed = MAX_WHEEL_SPEED
        self.sensor_angles = np.deg2rad(np.asarray(SENSOR_ANGLES_DEG))
        self.n_rays = len(self.sensor_angles)
        self._wheel_joints = (0, 1)  # left, right
        self._forces = (self.motor_force, self.motor_force)
        # Rays start on the body surface (a ray starting inside a body does not hit it).
        self._ray_r0 = BODY_RADIUS
        self._ray_r1 = BODY_RADIUS + self.ray_length
        self._sensor_dirs = tuple((math.cos(a), math.sin(a)) for a in self.sensor_angles.tolist())
        # PyBullet takes a vertical field of view.
        aspect = self.camera_width / self.camera_height
        vfov = math.degrees(2.0 * math.atan(math.tan(math.radians(0.5 * self.camera_fov)) / aspect))
        self._projection = PyBullet.perspective(vfov, aspect, 0.01, 3.0)
        if sim is not None:
            self.build(sim)

    def _create_body(self, sim: PyBullet) -> int:
        body_z = BODY_CLEARANCE + 0.5 * BODY_HEIGHT - BASE_Z
        caster_z = CASTER_RADIUS - BASE_Z
        col = sim.create_collision_shape_array(
            shapeTypes=[PyBullet.GEOM_CYLINDER, PyBullet.GEOM_SPHERE, PyBullet.GEOM_SPHERE],
            radii=[BODY_RADIUS, CASTER_RADIUS, CASTER_RADIUS],
            lengths=[BODY_HEIGHT, 0.0, 0.0],
            collisionFramePositions=[
                [0, 0, body_z],
                [CASTER_OFFSET, 0, caster_z],
                [-CASTER_OFFSET, 0, caster_z],
            ],
        )
        top = BODY_CLEARANCE + BODY_HEIGHT - BASE_Z
        vis = sim.create_visual_shape_array(
            shapeTypes=[PyBullet.GEOM_CYLINDER, PyBullet.GEOM_BOX],
            radii=[BODY_RADIUS, 0.0],
            lengths=[BODY_HEIGHT, 0.0],
            halfExtents=[[0, 0, 0], [0.014, 0.008, 0.002]],
            # Dark body, orange marker at the front so the heading shows from above.
            rgbaColors=[[0.25, 0.25, 0.28, 1], [1.0, 0.55, 0.0, 1]],
            visualFramePositions=[[0, 0, body_z], [0.02, 0, top + 0.002]],
        )
        wheel_col, wheel_vis = sim.create_cylinder_shapes(WHEEL_RADIUS, WHEEL_WIDTH, (0.05, 0.05, 0.05, 1))
        # Rotate the wheel cylinders (local z axis) onto the body's y axis; positive joint
        # velocity then rolls the robot forward (+x).
        q = (-math.sin(math.pi / 4), 0.0, 0.0, math.cos(math.pi / 4))
        body = sim.create_multibody(
            baseMass=MASS - 2 * WHEEL_MASS,
            baseCollisionShapeIndex=col,
            baseVisualShapeIndex=vis,
            basePosition=[0, 0, BASE_Z],
            linkMasses=[WHEEL_MASS, WHEEL_MASS],
            linkCollisionShapeIndices=[wheel_col, wheel_col],
            linkVisualShapeIndices=[wheel_vis, wheel_vis],
            linkPositions=[[0, 0.5 * AXLE_LENGTH, 0], [0, -0.5 * AXLE_LENGTH, 0]],
            linkOrientations=[q, q],
            linkInertialFramePositions=[[0, 0, 0], [0, 0, 0]],
            linkInertialFrameOrientations=[[0, 0, 0, 1], [0, 0, 0, 1]],
            linkParentIndices=[0, 0],
            linkJointTypes=[PyBullet.JOINT_REVOLUTE, PyBullet.JOINT_REVOLUTE],
            linkJointAxis=[[0, 0, 1], [0, 0, 1]],
        )
        # Frictionless body and casters; gripping wheels.
        sim.set_friction(body, -1, lateral=0.0)
        for j in self._wheel_joints:
            sim.set_friction(body, j, lateral=1.0)
        return body

    # ------------------------------------------------------------------ control
    def reset(self, x: float, y: float, theta: float) -> None:
        """Place the robot at rest, wheels stopped, with no memory of the previous episode."""
        self.sim.forget_contacts(self.body_id)
        self.sim.reset_base_pose(self.body_id, (x, y, BASE_Z), theta)
        for j in self._wheel_joints:
            self.sim.reset_joint(self.body_id, j)
        self.set_wheel_speeds(0.0, 0.0)

    def set_wheel_speeds(self, left: float, right: float) -> None:
        """Motor target angular velocities (rad/s), held until changed."""
        self.sim.set_joint_velocities(self.body_id, self._wheel_joints, (left, right), self._forces)

    # ------------------------------------------------------------------ sensing
    def pose(self) -> tuple[float, float, float]:
        """(x, y, yaw) of the body centre."""
        (x, y, _), (qx, qy, qz, qw) = self.sim.base_pose(self.body_id)
        return x, y, math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))

    def ray_endpoints(self, x: float, y: float, theta: float) -> tuple[list, list]:
        """Start and end points [(x, y, z)] × 8 of the proximity rays, from the body surface outwards."""
        # Plain floats: for 8 rays this is several times faster than numpy, and rayTestBatch takes lists.
        c, s = math.cos(theta), math.sin(theta)
        r0, r1, z = self._ray_r0, self._ray_r1, SENSOR_HEIGHT
        start, end = [], []
        for ca, sa in self._sensor_dirs:
            dx, dy = ca * c - sa * s, sa * c + ca * s
            start.append((x + r0 * dx, y + r0 * dy, z))
            end.append((x + r1 * dx, y + r1 * dy, z))
        return start, end

    def distances(self, x: float, y: float, theta: float) -> np.ndarray:
        """Distance (m) from the body surface to the first obstacle along each ray, ≤ ray_length."""
        start, end = self.ray_endpoints(x, y, theta)
        return np.array(self.sim.ray_test_batch(start, end)) * self.ray_length

    def camera(self, x: float, y: float, theta: float) -> np.ndarray:
        """What the front camera sees: (camera_height, camera_width, 3) uint8."""
        c, s = math.cos(theta), math.sin(theta)
        eye = (x + CAMERA_FORWARD * c, y + CAMERA_FORWARD * s, CAMERA_HEIGHT)
        target = (eye[0] + c, eye[1] + s, CAMERA_HEIGHT)
        view = self.sim.view_matrix(eye, target, (0.0, 0.0, 1.0))
        return self.sim.camera_image(self.camera_width, self.camera_height, view, self._projection)
