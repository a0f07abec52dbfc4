"""Train a camera-only e-puck with and without a proximity-sensor advisor, then deploy both alone.

    python examples/transfer_demo.py                    # 7.7 minutes alone on 2 CPU cores (2026-12-24)
    python examples/transfer_demo.py --steps 10000 --advisor path/to/proximity_source.zip

The learner sees only its last 4 64x48 camera images (``CAMERA_FRAME_STACK``, SB3's
``VecFrameStack``), through CnnPolicy's defaults (a small CNN) and the deployment profile
``CAMERA_SETTINGS``, whose critics read the proximity readings in the lab (privileged critics:
only the actor is deployed). The advisor (by default the scripted Braitenberg controller of
``epuck_gym``; or any saved SB3 model trained on ``EpuckProximity-v0``) reads
``info["proximity"]``, the 8 proximity sensors the robot will not have once deployed. A second
camera learner trains for the same steps without it, its critics on the camera too.
Both are then deployed alone (greedy ``predict``, no advisor) from the same fixed start poses,
beside their teacher (greedy, with its proximity sensors) and driving forward everywhere: the
last lines say what transfer bought, and how far the student is from its teacher.
"""

from __future__ import annotations

# isort: off
from sb3_bdpi import BDPI, CAMERA_FRAME_STACK, CAMERA_SETTINGS  # before torch: idle threads sleep (docs/benchmarks.md)

# isort: on
import argparse
import time

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecFrameStack

from epuck_gym import ACTION_NAMES, evaluate_fixed_poses  # registers the envs
from sb3_bdpi.common.advisor import make_advisor
from sb3_bdpi.common.wrappers import StackedFrames

FORWARD = ACTION_NAMES.index("accelerate both")
ADVICE = ("acting_advice", "learning_advice", "advised_episodes", "critic_obs_key")  # what the learner alone leaves out
# ... and its critics read the frames with the paper's camera epochs: 20 through a CNN would
# make each step many times dearer (its critics' 20 epochs are cheap on 8 proximity readings)
ALONE = dict(critic_epochs=1)


class PrintProgress(BaseCallback):
    """One line every ``every`` env steps: steps, speed, and the last training episodes' return."""

    def __init__(self, name: str, every: int) -> None:
        super().__init__()
        self.name, self.every = name, every

    def _on_training_start(self) -> None:
        self.start = time.perf_counter()

    def _on_step(self) -> bool:
        if self.num_timesteps % self.every == 0:
            rate = self.num_timesteps / (time.perf_counter() - self.start)
            returns = [e["r"] for e in self.model.ep_info_buffer]
            recent = f", training episodes' mean return {np.mean(returns[-5:]):6.1f}" if returns else ""
            print(f"  [{self.name}] {self.num_timesteps:6d} steps, {rate:4.1f} env steps/s{recent}", flush=True)
        return True


def train(name: str, steps: int, seed: int, tensorboard_log: str | None, **advice) -> BDPI:
    alone = {k: v for k, v in CAMERA_SETTINGS.items() if k not in ADVICE} | ALONE
    settings = dict(CAMERA_SETTINGS) if advice else alone
    env = VecFrameStack(make_vec_env("EpuckCamera-v0", seed=seed), CAMERA_FRAME_STACK)
    model = BDPI("CnnPolicy", env, **settings, **advice, tensorboard_log=tensorboard_log, seed=seed)
    print(f"training the camera policy {name} ({steps} env steps):", flush=True)
    model.learn(steps, callback=PrintProgress(name, every=max(steps // 10, 1)), tb_log_name=f"BDPI_camera_{name}")
    return model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=5000, help="training env steps per camera policy")
    parser.add_argument("--advisor", default="epuck_gym:BraitenbergController", help="advisor spec or .zip path")
    parser.add_argument("--poses", type=int, default=5, help="fixed start poses of the deployment (500 steps each)")
    parser.add_argument("--out", default="transfer_demo_camera.zip", help="where to save the advised camera policy")
    parser.add_argument("--tensorboard-log", default="runs", help="TensorBoard folder ('' to disable)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    tb = args.tensorboard_log or None
    with_transfer = train("with transfer", args.steps, args.seed, tb, advisor=args.advisor)
    with_transfer.save(args.out)
    without = train("without transfer", args.steps, args.seed, tb)

    deployed = BDPI.load(args.out)  # deployment needs only the saved camera policy: no advisor, no sensors
    teacher = make_advisor(args.advisor)  # the teacher drives with its proximity sensors, greedy
    print(f"\ndeployed alone (greedy, no advisor) from {args.poses} fixed start poses, beside the teacher:")
    for name, policy in (
        ("with transfer", lambda obs, info: deployed.predict(obs, deterministic=True)[0]),
        ("teacher", lambda obs, info: int(np.argmax(teacher(info["proximity"][None])[0]))),
        ("without transfer", lambda obs, info: without.predict(obs, deterministic=True)[0]),
        ("always forward", lambda obs, info: FORWARD),
    ):
        frames = StackedFrames(gym.make("EpuckCamera-v0"), CAMERA_FRAME_STACK)  # the teacher reads info only
        result = evaluate_fixed_poses(frames, policy, args.poses)
        frames.close()
        turns = 1.0 - result.action_shares(len(ACTION_NAMES))[FORWARD]
        print(f"  {name:17s} mean return {result.returns.mean():6.1f}, turns or brakes in {turns:4.0%} of its steps")
    print(f"(the advised camera policy is saved in {args.out})")


if __name__ == "__main__":
    main()
