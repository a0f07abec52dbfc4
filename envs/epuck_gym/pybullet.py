"""The one place that owns a PyBullet client.

Every other module talks to PyBullet through :class:`PyBullet`, so each call carries this
client's ``physicsClientId`` and several environments can live in one process.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pybullet as p


class PyBullet:
    """A headless (DIRECT) PyBullet client with a fixed physics step.

    :param timestep: physics time step in seconds (PyBullet's default 1/240 s).
    :param solver_iterations: constraint solver iterations per physics step. PyBullet's default
        is 50; 5 gives the same driving speed and spin rate for this small robot (checked by the
        tests) with the physics step about twice as fast.
    """

    # Constants other modules need, so that only this module imports pybullet.
    GEOM_BOX = p.GEOM_BOX
    GEOM_CYLINDER = p.GEOM_CYLINDER
    GEOM_SPHERE = p.GEOM_SPHERE
    JOINT_REVOLUTE = p.JOINT_REVOLUTE

    def __init__(self, timestep: float = 1.0 / 240.0, solver_iterations: int = 5) -> None:
        self.timestep = float(timestep)
        self.client_id: int = p.connect(p.DIRECT)
        if self.client_id < 0:
            raise RuntimeError("could not start a PyBullet DIRECT client")
        self._connected = True
        cid = self.client_id
        p.setGravity(0.0, 0.0, -9.81, physicsClientId=cid)
        p.setPhysicsEngineParameter(
            fixedTimeStep=self.timestep,
            numSolverIterations=int(solver_iterations),
            deterministicOverlappingPairs=1,
            physicsClientId=cid,
        )

    # ------------------------------------------------------------------ lifetime
    @property
    def connected(self) -> bool:
        return self._connected

    def close(self) -> None:
        """Disconnect the client. Safe to call more than once."""
        if self._connected:
            self._connected = False
            try:
                p.disconnect(physicsClientId=self.client_id)
            except p.error:  # already gone (e.g. interpreter shutting down)
                pass

    def __del__(self) -> None:
        # A forgotten close() must not leak a physics server.
        try:
            self.close()
        except Exception:  # noqa: BLE001 - never raise from __del__
            pass

    # ------------------------------------------------------------------ building
    def create_box(
        self,
        half_extents: Sequence[float],
        position: Sequence[float],
        rgba: Sequence[float],
        mass: float = 0.0,
    ) -> int:
        """A box body (static when ``mass`` is 0) with matching collision and visual shapes."""
        cid = self.client_id
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(half_extents), physicsClientId=cid)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=list(half_extents), rgbaColor=list(rgba), physicsClientId=cid)
        return p.createMultiBody(
            baseMass=mass,
            baseCollisionShapeIndex=col,
            baseVisualShapeIndex=vis,
            basePosition=list(position),
            physicsClientId=cid,
        )

    def create_collision_shape_array(self, **kwargs) -> int:
        return p.createCollisionShapeArray(physicsClientId=self.client_id, **kwargs)

    def create_visual_shape_array(self, **kwargs) -> int:
        return p.createVisualShapeArray(physicsClientId=self.client_id, **kwargs)

    def create_cylinder_shapes(self, radius: float, length: float, rgba: Sequence[float]) -> tuple[int, int]:
        """Collision and visual cylinder shapes (axis along the local z axis)."""
        cid = self.client_id
        col = p.createCollisionShape(p.GEOM_CYLINDER, radius=radius, height=length, physicsClientId=cid)
        vis = p.createVisualShape(
            p.GEOM_CYLINDER, radius=radius, length=length, rgbaColor=list(rgba), physicsClientId=cid
        )
        return col, vis

    def create_multibody(self, **kwargs) -> int:
        return p.createMultiBody(physicsClientId=self.client_id, **kwargs)

    def set_friction(self, body: int, link: int, lateral: float, spinning: float = 0.0, rolling: float = 0.0) -> None:
        p.changeDynamics(
            body,
            link,
            lateralFriction=lateral,
            spinningFriction=spinning,
            rollingFriction=rolling,
            physicsClientId=self.client_id,
        )

    # ------------------------------------------------------------------ state
    def reset_base_pose(self, body: int, position: Sequence[float], yaw: float) -> None:
        """Place a body (its centre of mass) and zero its velocity."""
        cid = self.client_id
        quat = (0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw))
        p.resetBasePositionAndOrientation(body, list(position), quat, physicsClientId=cid)
        p.resetBaseVelocity(body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=cid)

    def forget_contacts(self, body: int) -> None:
        """Drop the contacts PyBullet caches for ``body``, so a reset does not depend on the past.

        The solver warm-starts from cached contact points; after a teleport those stale points
        make the first steps differ by millimetres. Detecting collisions with the body far
        away clears them; it stays there until the caller places it (``reset_base_pose``).
        """
        upright = (0.0, 0.0, 0.0, 1.0)
        p.resetBasePositionAndOrientation(body, [0.0, 0.0, 100.0], upright, physicsClientId=self.client_id)
        p.performCollisionDetection(physicsClientId=self.client_id)

    def reset_joint(self, body: int, joint: int, angle: float = 0.0, velocity: float = 0.0) -> None:
        p.resetJointState(body, joint, angle, velocity, physicsClientId=self.client_id)

    def base_pose(self, body: int) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
        """Centre-of-mass position and orientation quaternion (x, y, z, w)."""
        return p.getBasePositionAndOrientation(body, physicsClientId=self.client_id)

    def set_joint_velocities(
        self, body: int, joints: Sequence[int], velocities: Sequence[float], max_forces: Sequence[float]
    ) -> None:
        p.setJointMotorControlArray(
            body,
            list(joints),
            p.VELOCITY_CONTROL,
            targetVelocities=list(velocities),
            forces=list(max_forces),
            physicsClientId=self.client_id,
        )

    def step(self, n_substeps: int) -> None:
        """Advance the physics by ``n_substeps`` time steps."""
        step, cid = p.stepSimulation, self.client_id
        for _ in range(n_substeps):
            step(physicsClientId=cid)

    # ------------------------------------------------------------------ sensing
    def ray_test_batch(self, ray_from: list, ray_to: list) -> list[float]:
        """Hit fractions along each ray (1.0 = no hit) of a batch of rays, in one PyBullet call."""
        return [hit[2] for hit in p.rayTestBatch(ray_from, ray_to, physicsClientId=self.client_id)]

    def camera_image(self, width: int, height: int, view: Sequence[float], projection: Sequence[float]) -> np.ndarray:
        """An RGB uint8 image (height, width, 3) from the TinyRenderer (CPU, works in DIRECT mode)."""
        _, _, rgba, _, _ = p.getCameraImage(
            width,
            height,
            viewMatrix=view,
            projectionMatrix=projection,
            renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK,
            physicsClientId=self.client_id,
        )
        # rgba is a fresh (height, width, 4) uint8 array when PyBullet is built with numpy.
        return np.ascontiguousarray(np.reshape(rgba, (height, width, 4))[:, :, :3])

    @staticmethod
    def view_matrix(eye: Sequence[float], target: Sequence[float], up: Sequence[float]) -> tuple[float, ...]:
        return p.computeViewMatrix(eye, target, up)

    @staticmethod
    def perspective(vertical_fov_deg: float, aspect: float, near: float, far: float) -> tuple[float, ...]:
        return p.computeProjectionMatrixFOV(vertical_fov_deg, aspect, near, far)
