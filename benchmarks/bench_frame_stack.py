"""What stacking camera frames costs the deployment profile's training step, and what one
shared encoder gives back, in turns.

Usage: python benchmarks/bench_frame_stack.py [--frames 4] [--steps 400] [--rounds 2]

The deployment profile (``CAMERA_SETTINGS``, the controller as advisor) on ``EpuckCamera-v0``:
one frame (the baseline), ``--frames`` frames through SB3's ``VecFrameStack`` (what the zoo's
``frame_stack`` does), and those frames with one encoder for the actor and the critics
(``policy_kwargs=dict(share_features_extractor=True)``). Each model learns 300 steps first
(past ``learning_starts``), then ``--steps`` more are timed. The variants alternate,
``--rounds`` times, so that all see the same machine.
"""

from __future__ import annotations

# isort: off
from sb3_bdpi import BDPI, CAMERA_SETTINGS  # before torch: idle threads sleep (docs/benchmarks.md)

# isort: on
import argparse
import time

from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecFrameStack

import epuck_gym  # noqa: F401  (registers the environments)


def rate(frames: int, steps: int, shared: bool = False) -> float:
    env = make_vec_env("EpuckCamera-v0", n_envs=1, seed=0)
    env = VecFrameStack(env, frames) if frames > 1 else env
    settings = dict(CAMERA_SETTINGS)
    settings["policy_kwargs"] = {**settings.get("policy_kwargs", {}), "share_features_extractor": shared}
    model = BDPI("CnnPolicy", env, advisor="epuck_gym:BraitenbergController", seed=0, **settings)
    model.learn(300)
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=4)
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    for round_ in range(args.rounds):
        one, stacked = rate(1, args.steps), rate(args.frames, args.steps)
        shared = rate(args.frames, args.steps, shared=True)
        print(
            f"round {round_ + 1}: 1 frame {one:.1f}, {args.frames} frames {stacked:.1f} ({stacked / one:.2f}x), "
            f"{args.frames} frames with one shared encoder {shared:.1f} env steps/s ({shared / one:.2f}x)"
        )


if __name__ == "__main__":
    main()
