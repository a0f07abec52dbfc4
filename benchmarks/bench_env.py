"""Env steps per second of EpuckProximity-v0 / EpuckCamera-v0 next to the bare PyBullet cost.

Usage: python benchmarks/bench_env.py [--steps 3000] [--rounds 5]

For each observation mode it times ``env.step`` with uniformly random actions:

- "env" is the bare :class:`epuck_gym.EpuckEnv` (``gym.make(...).unwrapped``);
- "gym.make" adds Gymnasium's default wrappers (TimeLimit, OrderEnforcing, PassiveEnvChecker)
  and resets every 500 steps, as a training loop sees it;
- "bare PyBullet" is the same simulator work with raw ``pybullet`` calls in a fresh client
  holding the same room and robot: the same wheel commands, 12 ``stepSimulation`` calls, one
  ``rayTestBatch`` of the 8 rays and (camera mode) one TinyRenderer ``getCameraImage`` of the
  same size, with fixed ray and camera matrices, so no Python work of the env.

Rounds alternate env and bare runs and the best round of each is kept, which filters out
some of the noise when other jobs share the CPU. The load average is printed.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import gymnasium as gym
import numpy as np
import pybullet as p

import epuck_gym
from epuck_gym.envs.core import CONTROL_SUBSTEPS, PHYSICS_TIMESTEP
from epuck_gym.envs.robot import Epuck
from epuck_gym.envs.room import Room
from epuck_gym.pybullet import PyBullet


def time_env(env: gym.Env, actions: np.ndarray, reset_every: int | None = None) -> float:
    env.reset(seed=0)
    step = env.step
    t0 = time.perf_counter()
    for i, a in enumerate(actions.tolist()):
        step(a)
        if reset_every and (i + 1) % reset_every == 0:
            env.reset()
    return len(actions) / (time.perf_counter() - t0)


class Bare:
    """The same room and robot in a fresh client, driven by raw pybullet calls."""

    def __init__(self, camera: bool, width: int, height: int, speed_increment: float) -> None:
        self.sim = PyBullet(timestep=PHYSICS_TIMESTEP)
        Room().build(self.sim)
        self.robot = Epuck(self.sim, camera_width=width, camera_height=height)
        self.camera = camera
        self.inc = speed_increment
        self.cid = self.sim.client_id

    def run(self, actions: np.ndarray) -> float:
        cid, body, robot = self.cid, self.robot.body_id, self.robot
        robot.reset(-0.2, -0.25, 0.3)
        start, end = robot.ray_endpoints(-0.2, -0.25, 0.3)
        ray_from, ray_to = start, end
        eye, w, h = (-0.17, -0.24, 0.028), robot.camera_width, robot.camera_height
        view = p.computeViewMatrix(eye, (eye[0] + 1.0, eye[1], eye[2]), (0, 0, 1))
        proj = robot._projection
        # The wheel commands the env would send for these actions, computed beforehand.
        deltas = np.array([(0, 0), (1, 0), (0, 1), (1, 1), (-1, -1)], dtype=float) * self.inc
        speeds = np.clip(np.cumsum(deltas[actions], axis=0), -6.28, 6.28).tolist()
        forces = [robot.motor_force] * 2
        step, ray_test, camera = p.stepSimulation, p.rayTestBatch, p.getCameraImage
        motors, vel = p.setJointMotorControlArray, p.VELOCITY_CONTROL
        tiny, no_seg = p.ER_TINY_RENDERER, p.ER_NO_SEGMENTATION_MASK
        t0 = time.perf_counter()
        for s in speeds:
            motors(body, [0, 1], vel, targetVelocities=s, forces=forces, physicsClientId=cid)
            for _ in range(CONTROL_SUBSTEPS):
                step(physicsClientId=cid)
            ray_test(ray_from, ray_to, physicsClientId=cid)
            if self.camera:
                camera(w, h, view, proj, renderer=tiny, flags=no_seg, physicsClientId=cid)
        return len(speeds) / (time.perf_counter() - t0)

    def parts(self, n: int) -> dict[str, float]:
        """Calls per second of each bare operation alone."""
        cid, robot = self.cid, self.robot
        robot.reset(-0.2, -0.25, 0.3)
        start, end = robot.ray_endpoints(-0.2, -0.25, 0.3)
        ray_from, ray_to = start, end
        out = {}
        t0 = time.perf_counter()
        for _ in range(n):
            for _ in range(CONTROL_SUBSTEPS):
                p.stepSimulation(physicsClientId=cid)
        out[f"{CONTROL_SUBSTEPS} stepSimulation"] = n / (time.perf_counter() - t0)
        t0 = time.perf_counter()
        for _ in range(n):
            p.rayTestBatch(ray_from, ray_to, physicsClientId=cid)
        out["rayTestBatch (8 rays)"] = n / (time.perf_counter() - t0)
        view = p.computeViewMatrix((-0.17, -0.24, 0.028), (0.83, -0.24, 0.028), (0, 0, 1))
        w, h = robot.camera_width, robot.camera_height
        t0 = time.perf_counter()
        for _ in range(n // 3):
            p.getCameraImage(
                w, h, view, robot._projection, renderer=p.ER_TINY_RENDERER,
                flags=p.ER_NO_SEGMENTATION_MASK, physicsClientId=cid,
            )  # fmt: skip
        out[f"getCameraImage {w}x{h}"] = (n // 3) / (time.perf_counter() - t0)
        return out

    def close(self) -> None:
        self.sim.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=3000, help="steps per round (camera: a third)")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()

    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}")
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    rows = []
    parts = {}
    for env_id, mode in (("EpuckProximity-v0", "proximity"), ("EpuckCamera-v0", "camera")):
        n = args.steps if mode == "proximity" else args.steps // 3
        actions = np.random.default_rng(0).integers(5, size=n)
        made = gym.make(env_id)
        env = made.unwrapped
        cam_w, cam_h = env.robot.camera_width, env.robot.camera_height
        bare = Bare(mode == "camera", cam_w, cam_h, env.task.speed_increment)
        best_env = best_made = best_bare = 0.0
        for _ in range(args.rounds):
            best_env = max(best_env, time_env(env, actions))
            best_bare = max(best_bare, bare.run(actions))
            best_made = max(best_made, time_env(made, actions, reset_every=500))
        if mode == "camera":
            parts = bare.parts(args.steps)
        bare.close()
        made.close()
        label = f"{mode}" + (f" {cam_w}x{cam_h}" if mode == "camera" else "")
        rows.append((label, best_env, best_made, best_bare))

    print(f"load average after:  {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print()
    print("| mode | env steps/s | gym.make steps/s | bare PyBullet steps/s | env time / bare time |")
    print("|---|---:|---:|---:|---:|")
    for label, e, m, b in rows:
        print(f"| {label} | {e:,.0f} | {m:,.0f} | {b:,.0f} | {b / e:.2f} |")
    print()
    print("| bare PyBullet operation | calls/s |")
    print("|---|---:|")
    for name, rate in parts.items():
        print(f"| {name} | {rate:,.0f} |")
    print(f"\nepuck_gym {epuck_gym.__version__}, pybullet API {p.getAPIVersion()}, dt = {CONTROL_SUBSTEPS} x 1/240 s")


if __name__ == "__main__":
    main()
