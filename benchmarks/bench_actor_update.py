"""Training throughput of BDPI's two actor updates, in turns (env steps/s of ``model.learn``).

    python benchmarks/bench_actor_update.py                  # CartPole defaults and ECML LunarLander
    python benchmarks/bench_actor_update.py --settings lunarlander --rounds 5

``sequential`` is the paper's update (BDPI's default): the CPI step critic after critic, N_c
fits of ``actor_epochs`` steps on one minibatch each. ``joint`` fits the actor once, towards all
critics' targets, for ``actor_epochs`` steps on the N_c minibatches together: the same number
of sample gradients, N_c times fewer optimizer steps and calls. Both use the fused kernels.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
import warnings

import torch as th

from sb3_bdpi import BDPI

SETTINGS = {
    "cartpole": ("CartPole-v1", {}),  # BDPI's defaults, the seed paper's proximity settings
    "lunarlander": ("LunarLander-v3", dict(n_critic_iterations=4, policy_kwargs=dict(net_arch=[256]))),  # ECML
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=100, help="timed env steps per variant and round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    args = parser.parse_args()
    warnings.filterwarnings("ignore")
    print(f"machine: {platform.machine()}, {th.get_num_threads()} torch threads, torch {th.__version__}")
    for name in args.settings:
        env, kwargs = SETTINGS[name]
        models = {
            update: BDPI("MlpPolicy", env, seed=0, actor_update=update, **kwargs) for update in ("sequential", "joint")
        }
        for model in models.values():
            model.learn(model.learning_starts + 10)  # warm-up: fill the buffer past learning_starts
        rates: dict[str, list[float]] = {update: [] for update in models}
        for _ in range(args.rounds):
            for update, model in models.items():
                start = time.perf_counter()
                model.learn(args.steps, reset_num_timesteps=False)
                rates[update].append(args.steps / (time.perf_counter() - start))
        for update, values in rates.items():
            print(
                f"{name:<12} {update:<11} {statistics.median(values):7.1f} env steps/s"
                f"  (rounds {min(values):.1f}-{max(values):.1f})",
                flush=True,
            )
        ratio = statistics.median(rates["joint"]) / statistics.median(rates["sequential"])
        print(f"{name:<12} joint/sequential {ratio:.2f}x", flush=True)


if __name__ == "__main__":
    main()
