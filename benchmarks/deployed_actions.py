"""What deployed policies do alone: their return from fixed start poses and their greedy actions.

Usage:
    python benchmarks/deployed_actions.py results/paper            # every final model of an experiment
    python benchmarks/deployed_actions.py run1/best_model.zip ...  # any BDPI zips, or LABEL=ZIP
    [--poses 10] [--steps 2000] [--seed 0] [--csv out.csv] [--stochastic]
    [--env-kwargs camera_fov:120]                                 # a problem the models were trained on
    [--no-baselines]                                              # the models alone

A policy is "deployed" when it acts alone: ``predict(deterministic=True)``, no advisor, as the
zoo's evaluation does (``--stochastic``: sampling from its actor, still alone). Each model gets,
on the frame size it was trained on:

- **return** on ``--poses`` fixed start poses (env seeds 1000, 1001, ...: the same poses for
  every model, since a seeded reset does not depend on earlier episodes), 500-step episodes;
- the return's two terms, per episode: **forward** actions ("accelerate both", +1 each) and
  **penalty steps** (within the penalty distance of a wall, -1 each): where a policy loses return;
- the share of **probe states** given each action. The probe states are collected once per
  frame size by driving the room with the scripted BraitenbergController (sampled, plus 10%
  uniformly random actions, so the robot also meets walls head-on and the states cover the
  room);
- "turns or brakes": the share of probe states whose action is not "accelerate both"
  (0 = drives forward everywhere, i.e. ignores what it sees);
- "agrees": the share of probe states where it picks the controller's most likely action;
- "critics agree": the share of its N_c critics whose greedy action (argmax of Q^A) is the
  critics' most common one, averaged over probe states (1 = the ensemble acts as one critic;
  how independent the critics stay, e.g. under ``critic_sampling="bootstrap"``);
- "critics forward": the share of probe states where the critics' most common greedy action is
  "accelerate both" (the greedy controller's row gives its own share of that action, for scale:
  critics that pick it where the controller turns have not learned what the walls cost);
  privileged critics read the probe state's ``info`` entry (``proximity``,
  ``proximity_and_wheels`` or ``state``);
- "critics forward near walls": the same share over the probe states where the controller turns
  or brakes (a wall or box is near): critics that would override the advice there with
  "accelerate both" (+1 now, the wall later) would drive an actor they take over into walls.

Baselines on the same poses, in the same run: the controller itself (sampled, and greedy: its
most likely action), the WheelAwareController (deterministic; it also reads the wheel speeds) and
"always accelerate both". A model trained with the zoo's ``frame_stack``
is deployed on the same stacked frames (``sb3_bdpi.common.wrappers.StackedFrames``). A trained proximity model is
run on EpuckProximity-v0 from the same poses.
"""

from __future__ import annotations

import argparse
import ast
import csv
import functools
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th

import epuck_gym
from epuck_gym import POSE_SEED, controller_states, evaluate_fixed_poses
from epuck_gym.envs.task import ACTION_NAMES
from epuck_gym.evaluation import FixedPoseEvaluation
from sb3_bdpi import BDPI
from sb3_bdpi.common.wrappers import StackedFrames

FORWARD = ACTION_NAMES.index("accelerate both")
RANDOM_SHARE = 0.1
N_RAYS = 8  # the e-puck's proximity sensors
POSE_COLUMNS = 4  # info["state"] starts with x, y, cos(theta), sin(theta)
RGB = 3


def env_kwargs(model: BDPI) -> tuple[str, dict]:
    """The env id and frame size (or wheel speeds) a model was trained on, from its observation space."""
    shape = frame_shape(model)
    if len(shape) != 3:  # proximity; 2 more numbers when trained with observe_wheel_speeds
        return "EpuckProximity-v0", {"observe_wheel_speeds": True} if proximity_reading(model) > N_RAYS else {}
    height, width = shape[1:] if channels_first(shape) else shape[:2]
    wheels = {"observe_wheel_speeds": True} if isinstance(model.observation_space, gym.spaces.Dict) else {}
    return "EpuckCamera-v0", {"camera_width": int(width), "camera_height": int(height)} | wheels


def frame_shape(model: BDPI) -> tuple[int, ...]:
    """The shape of what a model observes, or of its image when it also observes its wheel speeds (a Dict)."""
    space = model.observation_space
    return space["image"].shape if isinstance(space, gym.spaces.Dict) else space.shape


def env_kwarg(text: str) -> tuple[str, object]:
    """One ``--env-kwargs`` entry, ``KEY:VALUE`` as the zoo writes it (the value a Python literal)."""
    key, sep, value = text.partition(":")
    if not sep or not key.isidentifier():
        raise argparse.ArgumentTypeError(f"--env-kwargs entries are KEY:VALUE, got {text!r}")
    try:
        return key, ast.literal_eval(value)
    except (ValueError, SyntaxError) as error:
        raise argparse.ArgumentTypeError(f"--env-kwargs {key}: {value!r} is not a Python literal") from error


def channels_first(shape: tuple[int, ...]) -> bool:
    return shape[0] < shape[-1]  # (C, H, W) as SB3 saves it, C = 3 frames' worth or a stack of them


def proximity_reading(model: BDPI) -> int:
    """The length of one proximity observation of a proximity model (of each, when stacked): the 8
    rays, or 8 + 2 wheel speeds, the only entries whose lower bound is below 0."""
    return N_RAYS + 2 if (model.observation_space.low < 0).any() else N_RAYS


def stacked_frames(model: BDPI) -> int:
    """How many frames (camera images or proximity readings) a model observes at once (the zoo's
    ``frame_stack``; 1 without)."""
    shape = frame_shape(model)
    if len(shape) != 3:
        return shape[0] // proximity_reading(model)
    channels = shape[0] if channels_first(shape) else shape[-1]
    return max(channels // RGB, 1)


def stack_probe_frames(frames: np.ndarray | dict[str, np.ndarray], n: int) -> np.ndarray | dict[str, np.ndarray]:
    """Probe frames (consecutive, HWC) as an n-frame model sees them: each with its n - 1 predecessors
    (each entry of a Dict observation alike)."""
    if isinstance(frames, dict):
        return {key: stack_probe_frames(entry, n) for key, entry in frames.items()}
    padded = np.concatenate([np.zeros((n - 1, *frames.shape[1:]), frames.dtype), frames])
    return np.concatenate([padded[k : k + len(frames)] for k in range(n)], axis=-1)


@functools.cache
def probe_states(env_id: str, frozen_kwargs: tuple, steps: int, seed: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Observations of controller-driven episodes, once per frame size, and their ``info``
    entries that privileged critics may read: ``proximity``, ``proximity_and_wheels`` and ``state``
    (the pose's 4 numbers, then the other two: env docs, "info")."""
    obs, state = controller_states(env_id, steps, seed, RANDOM_SHARE, info_key="state", **dict(frozen_kwargs))
    readings_and_wheels = state[:, POSE_COLUMNS:]
    proximity = readings_and_wheels[:, :N_RAYS]
    return obs, {"proximity": proximity, "proximity_and_wheels": readings_and_wheels, "state": state}


def return_columns(evaluation: FixedPoseEvaluation) -> dict[str, float | str]:
    """Mean and worst return, each pose's (in the CSV: which poses a policy fails from), and the
    return's two terms per episode: the task pays +1 per "accelerate both" and -1 per step within
    the penalty distance of a wall, so the penalty steps are the forward actions minus the return."""
    returns = evaluation.returns
    forward = float(np.sum(evaluation.actions == FORWARD)) / len(returns)
    return {
        "return": returns.mean(),
        "min": returns.min(),
        "forward per episode": forward,
        "penalty steps per episode": forward - float(returns.mean()),
        "per pose": " ".join(f"{r:.0f}" for r in returns),
    }


def action_columns(actions: np.ndarray, controller_actions: np.ndarray) -> dict[str, float]:
    shares = np.bincount(actions, minlength=len(ACTION_NAMES)) / len(actions)
    columns = {name: float(s) for name, s in zip(ACTION_NAMES, shares)}
    columns["turns or brakes"] = 1.0 - float(shares[FORWARD])
    columns["agrees"] = float(np.mean(actions == controller_actions))
    return columns


def critics_plurality(model: BDPI, batch: th.Tensor | dict[str, th.Tensor]) -> tuple[th.Tensor, th.Tensor]:
    """How many critics pick each action greedily (argmax of Q^A) in each state, (B, |A|), and
    the most common one, (B,). ``batch``: what the critics read of the states."""
    policy = model.policy
    with th.no_grad():
        n_states = (
            len(next(iter(batch.values()))) if isinstance(batch, dict) else len(batch)
        )  # a Dict: its entries' rows
        rows = th.arange(n_states).expand(policy.n_critics, -1)
        greedy = policy.critic(policy.critic_features(batch, rows=rows)).argmax(dim=-1)  # (N_c, B)
    counts = th.nn.functional.one_hot(greedy, int(model.action_space.n)).sum(dim=0)
    return counts, counts.argmax(dim=1)


def critics_columns(
    model: BDPI, obs: np.ndarray, entries: dict[str, np.ndarray] | None = None, near_walls: np.ndarray | None = None
) -> dict[str, float]:
    """How the critics' greedy actions (argmax of Q^A) spread over the ensemble and the probe
    states; privileged critics (``critic_obs_key``) read the states' info entry of that name
    (``entries``, from ``probe_states``). ``near_walls``: a mask of the probe states where the
    controller turns or brakes."""
    policy = model.policy
    key = model.critic_obs_key
    if key is not None and key not in (entries or {}):
        return {}  # the probe states carry no such info entry
    batch = policy.obs_to_tensor(obs)[0] if key is None else th.as_tensor(entries[key])
    counts, plurality = critics_plurality(model, batch)
    columns = {
        "critics agree": float((counts.max(dim=1).values / policy.n_critics).mean()),
        "critics forward": float((plurality == FORWARD).float().mean()),
    }
    if near_walls is not None and near_walls.any():
        columns["critics forward near walls"] = float((plurality[th.as_tensor(near_walls)] == FORWARD).float().mean())
    return columns


def baselines(controller: epuck_gym.BraitenbergController, seed: int) -> list[tuple[str, Callable]]:
    """The policies every model is compared with: the advisors themselves, and driving forward."""
    rng = np.random.default_rng(seed)
    wheel_aware = epuck_gym.WheelAwareController()
    return [
        ("BraitenbergController (sampled)", lambda o, i: controller.predict(i["proximity"], rng)),
        ("BraitenbergController (greedy)", lambda o, i: controller.predict(i["proximity"])),
        ("WheelAwareController", lambda o, i: int(wheel_aware(i["proximity_and_wheels"]).argmax())),
        ("always accelerate both", lambda o, i: FORWARD),
    ]


def find_models(paths: list[str]) -> list[tuple[str, Path]]:
    """(label, zip) pairs: zips as given, experiment folders as their final models."""
    found = []
    for given in paths:
        label, sep, name = str(given).rpartition("=")
        path = Path(name)
        if path.suffix == ".zip":
            found.append((label if sep else name, path))
            continue
        models = sorted((path / "runs").glob("*/seed*/bdpi/*_1/*-v0.zip"))
        if not models:
            expected = "<setting>/seed<k>/bdpi/<env>_1/<env>.zip"
            raise SystemExit(f"no final models under {path / 'runs'} (expected {expected}); pass zips or an experiment")
        found += [(f"{m.parts[-5]} seed {m.parts[-4].removeprefix('seed')}", m) for m in models]
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("paths", nargs="+", help="BDPI zips (LABEL=ZIP to name one) or an experiment's --out folder")
    parser.add_argument("--poses", type=int, default=10, help="fixed start poses for the return")
    parser.add_argument("--pose-seed", type=int, default=POSE_SEED, help="env seed of the first start pose")
    parser.add_argument("--steps", type=int, default=2000, help="probe states to collect")
    parser.add_argument("--seed", type=int, default=0, help="seed of the probe episodes and the controller")
    parser.add_argument("--csv", type=Path, help="also write the table as CSV")
    parser.add_argument(
        "--stochastic",
        action="store_true",
        help="deploy sampling from the actor (predict(deterministic=False), seeded by --seed), as the zoo's "
        "enjoy --stochastic; the probe-state actions stay greedy",
    )
    parser.add_argument(
        "--env-kwargs",
        type=env_kwarg,
        nargs="+",
        default=[],
        help="env arguments the models were trained with that their observation space does not show "
        "(KEY:VALUE, as the zoo's --env-kwargs; e.g. camera_fov:120); they apply to the baselines too",
    )
    parser.add_argument(
        "--no-baselines", action="store_true", help="skip the baselines (measured once per pose set is enough)"
    )
    args = parser.parse_args()
    models = find_models(args.paths)
    th.set_num_threads(1)
    controller = epuck_gym.BraitenbergController()
    rows: list[dict] = []
    baselines_done: set[tuple] = set()
    for label, path in models:
        model = BDPI.load(path, device="cpu")
        env_id, kwargs = env_kwargs(model)
        kwargs |= dict(args.env_kwargs)
        key = (env_id, tuple(sorted(kwargs.items())))
        obs, entries = probe_states(*key, args.steps, args.seed)
        controller_actions = controller(entries["proximity"]).argmax(axis=1)
        where = f"{env_id} {kwargs.get('camera_width', '')}x{kwargs.get('camera_height', '')}".rstrip(" x")
        where += " + wheel speeds" if kwargs.get("observe_wheel_speeds") else ""
        where += "".join(f", {k} {v}" for k, v in args.env_kwargs)
        where += f", {stacked_frames(model)} frames stacked" if stacked_frames(model) > 1 else ""
        if not args.no_baselines and key not in baselines_done:
            baselines_done.add(key)
            for name, policy in baselines(controller, args.seed):
                evaluation = evaluate_fixed_poses(env_id, policy, args.poses, args.pose_seed, **kwargs)
                row = {"model": name, "env": where} | return_columns(evaluation)
                if name == "BraitenbergController (greedy)":  # what it does in the probe states, for scale
                    row |= action_columns(controller_actions, controller_actions)
                rows.append(row)

        def deployed(o: np.ndarray, i: dict, model: BDPI = model) -> int:
            return int(model.predict(o, deterministic=not args.stochastic)[0])

        th.manual_seed(args.seed)  # the actor's samples with --stochastic: the same for every model and run

        n_stack = stacked_frames(model)
        env = StackedFrames(gym.make(env_id, **kwargs), n_stack) if n_stack > 1 else gym.make(env_id, **kwargs)
        evaluation = evaluate_fixed_poses(env, deployed, args.poses, args.pose_seed)
        env.close()
        seen = stack_probe_frames(obs, n_stack) if n_stack > 1 else obs
        actions, _ = model.predict(seen, deterministic=True)
        row = {"model": label, "env": where} | return_columns(evaluation)
        row |= action_columns(np.asarray(actions), controller_actions)
        rows.append(row | critics_columns(model, seen, entries, controller_actions != FORWARD))
        print(f"done: {label}", flush=True)
    columns = ["model", "env", "return", "min", "forward per episode", "penalty steps per episode"]
    columns += [*ACTION_NAMES, "turns or brakes", "agrees"]
    columns += ["critics agree", "critics forward", "critics forward near walls"]
    poses = f"{args.poses} fixed start poses (env seeds {args.pose_seed}..)"
    poses += ", models sampling from their actor" if args.stochastic else ""
    print(f"\n{poses}, {args.steps} probe states (seed {args.seed})\n")
    print("| " + " | ".join(columns) + " |")
    print("|---|---|" + "---:|" * (len(columns) - 2))
    for row in rows:
        cells = [row.get(c, "–") for c in columns]  # the per-pose returns go to the CSV only
        print("| " + " | ".join(f"{c:.2f}" if isinstance(c, float) else str(c) for c in cells) + " |")
    if args.csv:
        with args.csv.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=[*columns, "per pose"])
            writer.writeheader()
            writer.writerows(rows)


if __name__ == "__main__":
    main()
