"""What the deployed policies of a paper experiment do: their greedy actions on a fixed set of states.

Usage: python benchmarks/deployed_actions.py results/paper [--steps 2000] [--seed 0]

The deployment return of docs/results.md says how well a policy scores, not whether it reacts
to what it sees: a policy that always drives forward scores well from some start poses and
badly from others. This script collects states by driving the camera room (16x12, the CPU
profile of the experiment) with the scripted BraitenbergController (sampled, so the robot
turns at walls and the states cover the room), then runs every finished run's final model on
them with ``predict(deterministic=True)``, as the zoo's evaluation does. Per run it prints:

- the share of states given each action;
- "reacts": the share of states whose action is not the run's most frequent one
  (0 = the same action everywhere, a policy that ignores its observation);
- "agrees": the share of states where it picks the controller's most likely action.

Baseline, in the same run: an untrained BDPI with the same networks for each kind of run
(proximity, camera): where training starts from, up to the seed.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th

import epuck_gym
from epuck_gym.envs.task import ACTION_NAMES
from sb3_bdpi import BDPI

CAMERA_KWARGS = {"camera_width": 16, "camera_height": 12}


def probe_states(steps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Camera frames and proximity activations along controller-driven episodes."""
    env = gym.make("EpuckCamera-v0", **CAMERA_KWARGS)
    controller = epuck_gym.BraitenbergController()
    rng = np.random.default_rng(seed)
    frames, proximity = [], []
    obs, info = env.reset(seed=seed)
    for _ in range(steps):
        frames.append(obs)
        proximity.append(info["proximity"])
        obs, _, terminated, truncated, info = env.step(controller.predict(info["proximity"], rng))
        if terminated or truncated:
            obs, info = env.reset()
    env.close()
    return np.asarray(frames), np.asarray(proximity, dtype=np.float32)


def untrained_like(model: BDPI, seed: int) -> BDPI:
    """A fresh BDPI with ``model``'s policy and networks: where training started from."""
    camera = len(model.observation_space.shape) == 3
    env = gym.make("EpuckCamera-v0", **CAMERA_KWARGS) if camera else gym.make("EpuckProximity-v0")
    return BDPI(type(model.policy), env, policy_kwargs=model.policy_kwargs, seed=seed, device="cpu")


def describe(actions: np.ndarray, controller_actions: np.ndarray, n_actions: int) -> str:
    """A table row's tail: action shares, "reacts", "agrees"."""
    shares = np.bincount(actions, minlength=n_actions) / len(actions)
    reacts = 1.0 - shares.max()
    agrees = float(np.mean(actions == controller_actions))
    return " | ".join(f"{s:.2f}" for s in shares) + f" | {reacts:.2f} | {agrees:.2f} |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("results", type=Path, help="the experiment's --out folder")
    parser.add_argument("--steps", type=int, default=2000, help="probe states to collect")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    models = sorted((args.results / "runs").glob("*/seed*/bdpi/*_1/*-v0.zip"))
    if not models:
        expected = "<setting>/seed<k>/bdpi/<env>_1/<env>.zip"
        raise SystemExit(f"no final models under {args.results / 'runs'} (expected {expected})")
    th.set_num_threads(1)
    frames, proximity = probe_states(args.steps, args.seed)
    states = {"proximity": proximity, "camera": frames}
    controller_actions = epuck_gym.BraitenbergController()(proximity).argmax(axis=1)
    print(f"{len(frames)} probe states (EpuckCamera-v0 16x12, BraitenbergController, seed {args.seed})\n")
    print("| run | seed | " + " | ".join(ACTION_NAMES) + " | reacts | agrees |")
    print("|---|---|" + "---:|" * (len(ACTION_NAMES) + 2))
    untrained: dict[str, BDPI] = {}
    for path in models:
        setting, seed = path.parts[-5], path.parts[-4].removeprefix("seed")
        kind = "proximity" if setting == "proximity" else "camera"
        model = BDPI.load(path, device="cpu")
        actions, _ = model.predict(states[kind], deterministic=True)
        print(f"| {setting} | {seed} | {describe(actions, controller_actions, len(ACTION_NAMES))}")
        untrained.setdefault(kind, untrained_like(model, int(seed)))
    for kind, model in untrained.items():
        actions, _ = model.predict(states[kind], deterministic=True)
        print(f"| untrained ({kind}) | – | {describe(actions, controller_actions, len(ACTION_NAMES))}")


if __name__ == "__main__":
    main()
