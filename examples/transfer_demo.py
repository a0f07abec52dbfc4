"""Train a camera-only e-puck with the help of a proximity-sensor advisor, then deploy it alone.

    python examples/transfer_demo.py                    # a few minutes on a laptop CPU
    python examples/transfer_demo.py --steps 5000 --advisor path/to/proximity_source.zip

The learner sees only 64x48 camera images. The advisor (by default the scripted Braitenberg
controller of ``epuck_gym``; or any saved SB3 model trained on ``EpuckProximity-v0``) reads
``info["proximity"]``, the 8 proximity sensors the robot will not have once deployed. Both
transfer forms of the paper are on (acting time, and learning time with tl = 0.01).
At the end the camera policy is evaluated with its advisor (lab) and without it (deployment).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv, VecTransposeImage

import epuck_gym  # noqa: F401  (registers EpuckProximity-v0 and EpuckCamera-v0)
from sb3_bdpi import BDPI, TRANSFER_SETTINGS
from sb3_bdpi.common.callbacks import evaluate_advised_policy
from sb3_bdpi.common.torch_layers import PooledImageExtractor


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=2000, help="training env steps (default 2000)")
    parser.add_argument("--advisor", default="epuck_gym:BraitenbergController", help="advisor spec or .zip path")
    parser.add_argument("--setting", default="both", choices=list(TRANSFER_SETTINGS), help="the paper's setting")
    parser.add_argument("--episodes", type=int, default=3, help="evaluation episodes (500 steps each)")
    parser.add_argument("--out", default="transfer_demo_camera.zip", help="where to save the camera policy")
    parser.add_argument("--tensorboard-log", default="runs", help="TensorBoard folder ('' to disable)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    # Small, CPU-friendly settings (the paper's camera run uses 16 critics and batch 256)
    model = BDPI(
        "CnnPolicy",
        "EpuckCamera-v0",
        advisor=args.advisor,
        **TRANSFER_SETTINGS[args.setting],
        n_critics=4,
        batch_size=64,
        critic_epochs=1,
        actor_epochs=1,
        learning_rate=3e-4,
        learning_starts=64,
        # A fixed 12x16 thumbnail of each frame instead of a CNN: fast on a CPU
        policy_kwargs=dict(net_arch=[64], features_extractor_class=PooledImageExtractor),
        tensorboard_log=args.tensorboard_log or None,
        seed=args.seed,
        verbose=0,
    )
    start = time.perf_counter()
    model.learn(args.steps, progress_bar=False, tb_log_name=f"BDPI_camera_{args.setting}")
    train_s = time.perf_counter() - start
    model.save(args.out)
    print(f"trained {args.steps} steps in {train_s:.0f} s ({args.steps / train_s:.1f} env steps/s), saved {args.out}")

    eval_env = VecTransposeImage(DummyVecEnv([lambda: gym.make("EpuckCamera-v0")]))
    advised, _ = evaluate_advised_policy(model, eval_env, args.episodes, deterministic=False)
    alone, _ = evaluate_policy(model, eval_env, args.episodes, deterministic=False, return_episode_rewards=True)
    print(f"camera policy + advisor (lab):      mean return {np.mean(advised):7.1f} over {args.episodes} episodes")
    print(f"camera policy alone (deployment):   mean return {np.mean(alone):7.1f} over {args.episodes} episodes")
    deployed = BDPI.load(args.out)  # deployment needs only the saved camera policy
    obs = eval_env.reset()
    action, _ = deployed.predict(obs, deterministic=True)
    print(f"reloaded {args.out}: predict() on a camera frame -> action {int(action[0])} (no advisor involved)")
    eval_env.close()


if __name__ == "__main__":
    main()
