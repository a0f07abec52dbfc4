"""Mean return of the scripted controllers and of a uniformly random policy.

Usage: python benchmarks/controller_return.py [--episodes 20] [--seed 0]

All run on EpuckProximity-v0 (500-step episodes) from the same start poses (env seeds
seed, seed+1, ...); the BraitenbergController's actions are sampled from its probabilities, the
WheelAwareController's are its one-hot choice (it reads info["proximity_and_wheels"]).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import epuck_gym


def run(policy: str, episodes: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Returns, steps within 10 cm and "accelerate both" steps, one per episode."""
    env = gym.make("EpuckProximity-v0")
    controller = epuck_gym.BraitenbergController()
    wheel_aware = epuck_gym.WheelAwareController()
    rng = np.random.default_rng(seed)
    returns, close, forward = [], [], []
    for ep in range(episodes):
        obs, info = env.reset(seed=seed + ep)
        total, n_close, n_forward, done = 0.0, 0, 0, False
        while not done:
            if policy == "random":
                action = int(rng.integers(env.action_space.n))
            elif policy == "WheelAwareController":
                action = int(wheel_aware(info["proximity_and_wheels"]).argmax())
            else:
                action = controller.predict(info["proximity"], rng)
            obs, reward, terminated, truncated, info = env.step(action)
            total += reward
            n_close += bool(info["distances"].min() < 0.10)
            n_forward += action == 3
            done = terminated or truncated
        returns.append(total)
        close.append(n_close)
        forward.append(n_forward)
    env.close()
    return np.array(returns), np.array(close), np.array(forward)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print(f"EpuckProximity-v0, {args.episodes} episodes of 500 steps, env seeds {args.seed}..")
    print(f"{'policy':<22}{'mean return':>12}{'std':>8}{'min':>8}{'max':>8}{'steps <10cm':>13}{'forward':>9}")
    for policy in ("BraitenbergController", "WheelAwareController", "random"):
        t0 = time.perf_counter()
        ret, close, fwd = run(policy, args.episodes, args.seed)
        print(
            f"{policy:<22}{ret.mean():>12.1f}{ret.std():>8.1f}{ret.min():>8.0f}{ret.max():>8.0f}"
            f"{close.mean():>13.1f}{fwd.mean():>9.1f}   ({time.perf_counter() - t0:.1f} s)"
        )


if __name__ == "__main__":
    main()
