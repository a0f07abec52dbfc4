"""DAgger (Ross et al., 2011) of the camera student on the same teacher: the baseline a user would
pick instead of BDPI with transfer.

Usage: python benchmarks/dagger.py --out dagger.zip [--steps 15000] [--rounds 5] [--seed 0] [--camera-fov 56]
                                  [--frame-stack 4]
then:  python benchmarks/deployed_actions.py dagger.zip

A short DAgger written for this benchmark (the ``imitation`` library pins stable-baselines3 2.2
and gymnasium 0.29, so it cannot be installed beside this project). The student is the camera
actor of ``BDPI("CnnPolicy", ...)`` that the RL runs train (``imitation_ceiling.POLICY_KWARGS``),
the teacher the scripted BraitenbergController reading ``info["proximity"]`` (the deployment
profile's default advisor). ``--steps`` env steps in all (the RL runs' budget), in ``--rounds``
equal rounds: the first driven by the teacher (sampled, with ``--random-share`` uniformly random
actions, as the imitation ceiling's frames), each later one by the current student alone
(greedy, as deployed: its own mistakes, walls included). Every frame is labelled with the
teacher's action probabilities; after each round the student is fitted by cross-entropy to all
frames so far (the aggregate dataset), ``--epochs`` epochs per round, continuing from the
previous round's weights. ``--frame-stack N``: the student sees its last N frames, as the
deployment profile's does (its 4). ``--teacher`` and ``--wheel-speeds``: as imitation_ceiling.py's.
"""

from __future__ import annotations

# isort: off
import sb3_bdpi  # noqa: F401  (before torch: sets OMP_WAIT_POLICY=PASSIVE for runs that share the cores)

# isort: on
import argparse
import time
from pathlib import Path

import numpy as np
from imitation_ceiling import (
    TEACHERS,
    add_camera_fov_argument,
    add_frame_stack_argument,
    add_teacher_arguments,
    advised_frames,
    camera_actor,
    camera_env,
    camera_kwargs,
    fit_to_advice,
)


def student_frames(
    model, steps: int, seed: int, frame_stack: int = 1, teacher: str = "braitenberg", **env_kwargs
) -> tuple[np.ndarray | dict[str, np.ndarray], np.ndarray]:
    """Frames of episodes the student drives alone (greedy), with the teacher's probabilities there."""
    controller_class, key = TEACHERS[teacher]
    env = camera_env(frame_stack, **env_kwargs)
    frames, readings = [], []
    obs, info = env.reset(seed=seed)
    for _ in range(steps):
        frames.append(obs)
        readings.append(info[key])
        action, _ = model.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(int(action))
        if terminated or truncated:
            obs, info = env.reset()
    env.close()
    advice = controller_class()(np.asarray(readings, np.float32))
    if isinstance(frames[0], dict):  # a camera that observes its wheel speeds
        return {entry: np.asarray([f[entry] for f in frames]) for entry in frames[0]}, advice
    return np.asarray(frames), advice


def joined(old: np.ndarray | dict, new: np.ndarray | dict) -> np.ndarray | dict:
    if isinstance(old, dict):
        return {key: np.concatenate([old[key], new[key]]) for key in old}
    return np.concatenate([old, new])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="where to save the student (a BDPI zip)")
    parser.add_argument("--steps", type=int, default=15_000, help="env steps in all (the RL runs' budget)")
    parser.add_argument("--rounds", type=int, default=5, help="data-collection rounds; the first is the teacher's")
    parser.add_argument("--epochs", type=int, default=6, help="epochs over the aggregate dataset per round")
    parser.add_argument("--random-share", type=float, default=0.1, help="random actions in the teacher's round")
    parser.add_argument("--seed", type=int, default=0)
    add_camera_fov_argument(parser)
    add_frame_stack_argument(parser)
    add_teacher_arguments(parser)
    args = parser.parse_args()
    if args.rounds < 1 or args.steps < args.rounds:
        parser.error("need --rounds >= 1 and --steps >= --rounds")
    per_round = args.steps // args.rounds
    camera = camera_kwargs(args)
    model = camera_actor(args.seed, args.frame_stack, **camera)
    start = time.perf_counter()
    frames, advice = advised_frames(per_round, args.seed, args.random_share, args.frame_stack, args.teacher, **camera)
    optimizer = None
    for round_ in range(args.rounds):
        if round_ > 0:  # the student drives: frames of its own states, labelled by the teacher
            new_frames, new_advice = student_frames(
                model, per_round, args.seed + 100 * round_, args.frame_stack, args.teacher, **camera
            )
            frames, advice = joined(frames, new_frames), np.concatenate([advice, new_advice])
        print(f"round {round_ + 1}/{args.rounds}: {len(advice)} labelled frames", flush=True)
        optimizer = fit_to_advice(
            model, frames, advice, args.epochs, seed=args.seed + round_, held_out=0.0, optimizer=optimizer
        )
    print(f"DAgger: {len(advice)} env steps, {time.perf_counter() - start:.0f} s", flush=True)
    model.save(args.out)
    print(f"saved {args.out}")


if __name__ == "__main__":
    main()
