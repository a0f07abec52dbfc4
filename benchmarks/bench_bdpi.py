"""Training throughput of BDPI (env steps/s), next to baselines measured in the same run.

    python benchmarks/bench_bdpi.py                 # CartPole defaults and ECML LunarLander settings
    python benchmarks/bench_bdpi.py --steps 300 --settings cartpole

For each setting it prints env steps/s of ``model.learn`` (after the warm-up, with one
training epoch per env step) for:

- ``batched``: sb3_bdpi's BDPI, the critic ensemble as one batched tensor computation, with
  the hand-written gradients of ``sb3_bdpi.bdpi.regression``;
- ``autograd``: the same batched update with its gradients from autograd;
- ``naive loop``: the same update with the critics as separate networks trained one at a
  time in a Python loop (the reference implementation's structure), kept here as the baseline;
- ``SB3 DQN``: DQN with one gradient step per env step (train_freq=1, gradient_steps=1).
"""

from __future__ import annotations

import argparse
import copy
import platform
import time
import warnings

import torch as th
from stable_baselines3 import DQN
from torch import nn
from torch.nn import functional as F

from sb3_bdpi import BDPI
from sb3_bdpi.bdpi import regression
from sb3_bdpi.bdpi.targets import critic_target

SETTINGS = {
    # BDPI's defaults are the seed paper's proximity settings
    "cartpole": dict(env="CartPole-v1", kwargs={}),
    # ECML 2019 LunarLander: 16 critics, N_t 4, 20 epochs, hidden 256
    "lunarlander": dict(env="LunarLander-v3", kwargs=dict(n_critic_iterations=4, policy_kwargs=dict(net_arch=[256]))),
}


class NaiveLoopBDPI(BDPI):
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


class AutogradBDPI(BDPI):
    """The same batched update, its gradients through autograd instead of written out."""

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        hand_written, regression._ACTIVATIONS = regression._ACTIVATIONS, {}
        try:
            super().train(gradient_steps, batch_size)
        finally:
            regression._ACTIVATIONS = hand_written


def steps_per_second(model, steps: int) -> float:
    model.learn(model.learning_starts + 10)  # warm-up: fill the buffer past learning_starts
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=200, help="timed env steps per measurement")
    parser.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    args = parser.parse_args()
    warnings.filterwarnings("ignore")
    print(
        f"machine: {platform.processor() or platform.machine()}, {th.get_num_threads()} torch threads, "
        f"torch {th.__version__}, python {platform.python_version()}"
    )
    print(f"{'setting':<13}{'variant':<14}{'env steps/s':>12}{'vs naive':>10}")
    for name in args.settings:
        setting = SETTINGS[name]
        results = {}
        env, kw = setting["env"], setting["kwargs"]
        for variant, make in (
            ("batched", lambda env=env, kw=kw: BDPI("MlpPolicy", env, seed=0, **kw)),
            ("autograd", lambda env=env, kw=kw: AutogradBDPI("MlpPolicy", env, seed=0, **kw)),
            ("naive loop", lambda env=env, kw=kw: NaiveLoopBDPI("MlpPolicy", env, seed=0, **kw)),
            (
                "SB3 DQN",
                lambda env=env: DQN("MlpPolicy", env, seed=0, learning_starts=256, train_freq=1, gradient_steps=1),
            ),
        ):
            n = args.steps if variant != "naive loop" else max(20, args.steps // 5)
            results[variant] = steps_per_second(make(), n)
            ratio = results[variant] / results["naive loop"] if "naive loop" in results else float("nan")
            print(f"{name:<13}{variant:<14}{results[variant]:>12.1f}{ratio:>10.2f}", flush=True)
        print(f"{name:<13}{'batched/naive':<14}{results['batched'] / results['naive loop']:>12.2f}x")
        print(f"{name:<13}{'batched/autog.':<14}{results['batched'] / results['autograd']:>12.2f}x")


if __name__ == "__main__":
    main()
