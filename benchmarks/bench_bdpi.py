"""Training throughput of BDPI (env steps/s), next to baselines measured in the same run.

    python benchmarks/bench_bdpi.py                 # CartPole defaults and ECML LunarLander settings
    python benchmarks/bench_bdpi.py --steps 100 --rounds 5 --settings cartpole

For each setting it prints env steps/s of ``model.learn`` (after the warm-up, with one
training epoch per env step) for:

- ``fused``: sb3_bdpi's BDPI as it trains by default: the critic ensemble and the actor fitted
  by the C++ kernels of ``sb3_bdpi.bdpi.native`` (one pass per chunk of samples, Adam in place);
- ``fused, joint``: the same with ``actor_update="joint"`` (the actor fitted once towards all
  critics' targets instead of critic after critic, the paper's rule; BDPI's only actor update
  before ``actor_update`` existed);
- ``batched``: the same update as tensor operations (``SB3_BDPI_NATIVE=0``, and the default
  of earlier releases): the critic ensemble as one batched tensor computation, with the
  hand-written gradients of ``sb3_bdpi.bdpi.regression`` and the lean Adam step of
  ``sb3_bdpi.bdpi.optim``;
- ``autograd``: the same batched update in plain PyTorch: gradients from autograd,
  ``optimizer.step()``;
- ``naive loop``: the same update written the straightforward way, kept here as the baseline:
  the critics as separate networks trained one at a time in a Python loop (the reference
  implementation's structure), the actor fitted as in ``autograd``;
- ``naive critics``: the critics looped as in ``naive loop``, the actor fitted as in
  ``batched`` (the baseline of earlier releases of this benchmark, for comparison);
- ``SB3 DQN``: DQN with one gradient step per env step (train_freq=1, gradient_steps=1).

The variants take turns: ``--rounds`` rounds, each timing every variant for ``--steps`` env
steps (the naive loop for a fifth of them), and the median round of each variant is printed.
On a shared machine whose speed drifts, this keeps the ratios fair.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import os
import platform
import statistics
import time
import warnings

import torch as th
from stable_baselines3 import DQN
from torch import nn
from torch.nn import functional as F

from sb3_bdpi import BDPI
from sb3_bdpi.bdpi import bdpi as bdpi_module
from sb3_bdpi.bdpi import regression
from sb3_bdpi.bdpi.targets import critic_target

SETTINGS = {
    # BDPI's defaults are the seed paper's proximity settings
    "cartpole": dict(env="CartPole-v1", kwargs={}),
    # ECML 2019 LunarLander: 16 critics, N_t 4, 20 epochs, hidden 256
    "lunarlander": dict(env="LunarLander-v3", kwargs=dict(n_critic_iterations=4, policy_kwargs=dict(net_arch=[256]))),
}


@contextlib.contextmanager
def without_native():
    """Fits as tensor operations, as with SB3_BDPI_NATIVE=0 (read at every fit)."""
    saved = os.environ.get("SB3_BDPI_NATIVE")
    os.environ["SB3_BDPI_NATIVE"] = "0"
    try:
        yield
    finally:
        if saved is None:
            del os.environ["SB3_BDPI_NATIVE"]
        else:
            os.environ["SB3_BDPI_NATIVE"] = saved


class BatchedBDPI(BDPI):
    """sb3_bdpi's update as tensor operations: hand-written gradients, the lean Adam step."""

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        with without_native():
            super().train(gradient_steps, batch_size)


class AutogradBDPI(BatchedBDPI):
    """The same batched update in plain PyTorch: gradients by autograd, ``optimizer.step()``."""

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        hand_written, regression._ACTIVATIONS = regression._ACTIVATIONS, {}
        lean_step, bdpi_module.step_function = bdpi_module.step_function, lambda optimizer: optimizer.step
        try:
            super().train(gradient_steps, batch_size)
        finally:
            regression._ACTIVATIONS, bdpi_module.step_function = hand_written, lean_step


class NaiveCriticsBDPI(BatchedBDPI):
    """The same critic update, one small network at a time: 2 N_c modules and optimizers."""

    def _setup_model(self) -> None:
        super()._setup_model()
        critic = self.policy.critic
        self.naive_q = []  # naive_q[i][slot]: critic i's Q-function in that slot
        for i in range(self.n_critics):
            pair = []
            for slot in critic.slots:
                layers: list[nn.Module] = []
                for j, layer in enumerate(slot.layers):
                    linear = nn.Linear(layer.in_features, layer.out_features)
                    linear.weight.data.copy_(layer.weight.data[i])
                    linear.bias.data.copy_(layer.bias.data[i, :, 0])
                    layers.append(linear)
                    if j < len(slot.layers) - 1:
                        layers.append(copy.deepcopy(slot.activation))
                net = nn.Sequential(*layers)
                pair.append((net, th.optim.Adam(net.parameters(), lr=self.lr_schedule(1))))
            self.naive_q.append(pair)
        self.naive_a_slot = 0

    def _train_critics(self, obs, next_obs, actions, rewards, dones):
        features = self.policy.critic_features(obs, preprocessed=True)
        next_features = self.policy.critic_features(next_obs, preprocessed=True)
        q_a_all = []
        for i in range(self.n_critics):
            a_slot = self.naive_a_slot
            for _ in range(self.n_critic_iterations):
                a_slot = 1 - a_slot  # swap Q^A and Q^B of critic i
                (q_a_net, opt), (q_b_net, _) = self.naive_q[i][a_slot], self.naive_q[i][1 - a_slot]
                with th.no_grad():
                    q_next = th.stack([q_a_net(next_features[i]), q_b_net(next_features[i])])[:, None]
                    target = critic_target(
                        q_a_net(features[i])[None],
                        q_next,
                        actions[i : i + 1],
                        rewards[i : i + 1],
                        dones[i : i + 1],
                        self.gamma,
                        self.critic_alpha,
                    )[0]
                for _ in range(self.critic_epochs):
                    loss = F.mse_loss(q_a_net(features[i]), target)
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    opt.step()
            with th.no_grad():
                q_a_all.append(q_a_net(features[i]))
        self.naive_a_slot = (self.naive_a_slot + self.n_critic_iterations) % 2
        return loss.item(), th.stack(q_a_all)


class NaiveLoopBDPI(NaiveCriticsBDPI, AutogradBDPI):
    """The naive baseline: critics one at a time, the actor fitted in plain PyTorch."""


def steps_per_second(model, steps: int) -> float:
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=100, help="timed env steps per variant and round")
    parser.add_argument("--rounds", type=int, default=3, help="rounds of turns over the variants")
    parser.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    args = parser.parse_args()
    warnings.filterwarnings("ignore")
    print(
        f"machine: {platform.processor() or platform.machine()}, {th.get_num_threads()} torch threads, "
        f"torch {th.__version__}, python {platform.python_version()}"
    )
    print(f"{'setting':<13}{'variant':<14}{'env steps/s':>12}{'vs naive':>10}{'rounds':>14}")
    for name in args.settings:
        env, kw = SETTINGS[name]["env"], SETTINGS[name]["kwargs"]
        models = {
            "fused": BDPI("MlpPolicy", env, seed=0, **kw),
            "fused, joint": BDPI("MlpPolicy", env, seed=0, actor_update="joint", **kw),
            "batched": BatchedBDPI("MlpPolicy", env, seed=0, **kw),
            "autograd": AutogradBDPI("MlpPolicy", env, seed=0, **kw),
            "naive loop": NaiveLoopBDPI("MlpPolicy", env, seed=0, **kw),
            "naive critics": NaiveCriticsBDPI("MlpPolicy", env, seed=0, **kw),
            "SB3 DQN": DQN("MlpPolicy", env, seed=0, learning_starts=256, train_freq=1, gradient_steps=1),
        }
        for model in models.values():
            model.learn(model.learning_starts + 10)  # warm-up: fill the buffer past learning_starts
        rounds: dict[str, list[float]] = {variant: [] for variant in models}
        for _ in range(args.rounds):
            for variant, model in models.items():
                steps = max(10, args.steps // 5) if variant.startswith("naive") else args.steps
                rounds[variant].append(steps_per_second(model, steps))
        results = {variant: statistics.median(rates) for variant, rates in rounds.items()}
        for variant, rate in results.items():
            spread = f"{min(rounds[variant]):.1f}-{max(rounds[variant]):.1f}"
            print(f"{name:<13}{variant:<14}{rate:>12.1f}{rate / results['naive loop']:>10.2f}{spread:>14}", flush=True)
        for variant, short in (("naive loop", "naive"), ("naive critics", "n.crit"), ("batched", "batched")):
            print(f"{name:<13}{'fused/' + short:<14}{results['fused'] / results[variant]:>12.2f}x")
        print(f"{name:<13}{'batched/naive':<14}{results['batched'] / results['naive loop']:>12.2f}x")


if __name__ == "__main__":
    main()
