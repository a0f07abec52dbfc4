"""Training throughput of BDPI (env steps/s), next to baselines measured in the same run.

    python benchmarks/bench_bdpi.py                      # everything below, both settings
    python benchmarks/bench_bdpi.py --parts turns --settings cartpole --steps 100 --rounds 5

Three parts, each printing its figures and the baseline it is compared with:

``turns``: env steps/s of ``model.learn`` after the warm-up, for each implementation, taking
turns (``--rounds`` rounds of ``--steps`` env steps each; the median round is printed), so that
the ratios stay fair on a machine whose speed drifts:

- ``native``: BDPI as it trains by default (``backend="auto"``: the C++ kernels of
  ``sb3_bdpi.bdpi.native``; the joint actor update);
- ``native, sequential``: the same with ``actor_update="sequential"`` (the papers' rule);
- ``pytorch``: the PyTorch reference (``backend="pytorch"``: autograd, ``optimizer.step()``);
- ``naive loop``: the update written the straightforward way: the critics as separate
  networks trained one at a time in a Python loop (the reference implementation's structure),
  the actor as in ``pytorch``;
- ``SB3 DQN``: DQN with one gradient step per env step (train_freq=1, gradient_steps=1).

``run``: one whole run of BDPI with default settings from step 0 (CartPole: 10,000 env steps;
ECML LunarLander: 3,000), env steps/s over its first thousand steps of training (those after
``learning_starts``) and its last thousand, and SB3 DQN's whole run of the same length.
Target: the last thousand within 1.3x of the first.

``side``: one default run alone, then two at once (separate processes, as a user running two
seeds would), each for ``--side-steps`` env steps. Target: each of the two at >= 0.5x the rate
of the one alone. Nothing is set for them: sb3_bdpi makes idle OpenMP threads sleep
(``OMP_WAIT_POLICY=PASSIVE``, set when ``sb3_bdpi`` is imported before torch).

``wait``: what that costs a run alone: one run with it and one with libgomp's default (torch
imported first), in turns, ``--rounds`` times.
"""

# isort: off
import sb3_bdpi  # noqa: F401  (first: it makes idle OpenMP threads sleep, which must be set before torch loads)

# isort: on
import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
import warnings

import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback
from torch import nn
from torch.nn import functional as F

from sb3_bdpi import BDPI
from sb3_bdpi.bdpi.targets import critic_target

SETTINGS = {
    # BDPI's defaults are the seed paper's proximity settings
    "cartpole": dict(env="CartPole-v1", kwargs={}, run_steps=10_000),
    # ECML 2019 LunarLander: 16 critics, N_t 4, 20 epochs, hidden 256
    "lunarlander": dict(
        env="LunarLander-v3", kwargs=dict(n_critic_iterations=4, policy_kwargs=dict(net_arch=[256])), run_steps=3_000
    ),
}


class NaiveLoopBDPI(BDPI):
    """The same update, the critics one small network at a time: 2 N_c modules and optimizers,
    trained in a Python loop; the actor fitted by the PyTorch reference."""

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
                        layers.append(nn.Tanh())
                net = nn.Sequential(*layers)
                pair.append((net, th.optim.Adam(net.parameters(), lr=self.lr_schedule(1))))
            self.naive_q.append(pair)
        self.naive_a_slot = 0

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        fits = self._choose_fits()
        for _ in range(gradient_steps):
            batch = self.replay_buffer.sample(self.n_critics * batch_size)
            shape = (self.n_critics, batch_size, -1)
            s, s_next = self.policy.preprocess(batch.observations), self.policy.preprocess(batch.next_observations)
            a, r, done = batch.actions.long().view(shape), batch.rewards.view(shape), batch.dones.view(shape)
            features, next_features = self.policy.critic_features(s, True), self.policy.critic_features(s_next, True)
            q_a_all = []
            for i in range(self.n_critics):
                a_slot = self.naive_a_slot
                for _ in range(self.n_critic_iterations):
                    a_slot = 1 - a_slot  # swap Q^A and Q^B of critic i
                    (q_a_net, opt), (q_b_net, _) = self.naive_q[i][a_slot], self.naive_q[i][1 - a_slot]
                    with th.no_grad():
                        q_next = th.stack([q_a_net(next_features[i]), q_b_net(next_features[i])])[:, None]
                        target = critic_target(
                            q_a_net(features[i])[None], q_next, a[i : i + 1], r[i : i + 1], done[i : i + 1],
                            self.gamma, self.critic_alpha,
                        )[0]  # fmt: skip
                    for _ in range(self.critic_epochs):
                        loss = F.mse_loss(q_a_net(features[i]), target)
                        opt.zero_grad(set_to_none=True)
                        loss.backward()
                        opt.step()
                with th.no_grad():
                    q_a_all.append(q_a_net(features[i]))
            self.naive_a_slot = (self.naive_a_slot + self.n_critic_iterations) % 2
            q_a = th.stack(q_a_all)
            fits.fit_actor(s, q_a, batch.advice.view(q_a.shape), self.actor_lambda, 0.0, self.actor_epochs, 1)


class StepClock(BaseCallback):
    """The wall-clock time at every env step of a run."""

    def __init__(self) -> None:
        super().__init__()
        self.times: list[float] = []

    def _on_training_start(self) -> None:
        self.times.append(time.perf_counter())

    def _on_step(self) -> bool:
        self.times.append(time.perf_counter())
        return True


def steps_per_second(model, steps: int) -> float:
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - start)


def whole_run(model, steps: int) -> tuple[float, float, float]:
    """Env steps/s over the whole run, over its first thousand steps of training (after
    ``learning_starts``, whose steps do not train) and over its last thousand."""
    clock = StepClock()
    model.learn(steps, callback=clock)
    t, start = clock.times, model.learning_starts
    return steps / (t[-1] - t[0]), 1000 / (t[start + 1000] - t[start]), 1000 / (t[-1] - t[-1001])


def turns(name: str, setting: dict, steps: int, n_rounds: int) -> None:
    env, kw = setting["env"], setting["kwargs"]
    models = {
        "native": BDPI("MlpPolicy", env, seed=0, **kw),
        "native, sequential": BDPI("MlpPolicy", env, seed=0, actor_update="sequential", **kw),
        "pytorch": BDPI("MlpPolicy", env, seed=0, backend="pytorch", **kw),
        "naive loop": NaiveLoopBDPI("MlpPolicy", env, seed=0, backend="pytorch", **kw),
        "SB3 DQN": DQN("MlpPolicy", env, seed=0, learning_starts=256, train_freq=1, gradient_steps=1),
    }
    for model in models.values():
        model.learn(model.learning_starts + 10)  # warm-up: fill the buffer past learning_starts
    rounds: dict[str, list[float]] = {variant: [] for variant in models}
    for _ in range(n_rounds):
        for variant, model in models.items():
            n = max(10, steps // 5) if variant in ("naive loop", "pytorch") else steps
            rounds[variant].append(steps_per_second(model, n))
    results = {variant: statistics.median(rates) for variant, rates in rounds.items()}
    print(f"{'setting':<13}{'variant':<20}{'env steps/s':>12}{'vs naive':>10}{'rounds':>14}")
    for variant, rate in results.items():
        spread = f"{min(rounds[variant]):.1f}-{max(rounds[variant]):.1f}"
        print(f"{name:<13}{variant:<20}{rate:>12.1f}{rate / results['naive loop']:>10.2f}{spread:>14}", flush=True)
    print(f"{name:<13}{'native/pytorch':<20}{results['native'] / results['pytorch']:>12.2f}x")


def run(name: str, setting: dict) -> None:
    env, kw, steps = setting["env"], setting["kwargs"], setting["run_steps"]
    rate, first, last = whole_run(BDPI("MlpPolicy", env, seed=0, **kw), steps)
    print(
        f"{name:<13}run of {steps} steps: BDPI {rate:.1f} env steps/s (first 1000 trained: {first:.1f}, last 1000: "
        f"{last:.1f}, first/last {first / last:.2f}; target <= 1.3)",
        flush=True,
    )
    dqn_rate, dqn_first, dqn_last = whole_run(DQN("MlpPolicy", env, seed=0, train_freq=1, gradient_steps=1), steps)
    print(f"{name:<13}run of {steps} steps: SB3 DQN {dqn_rate:.1f} (first 1000: {dqn_first:.1f}, last: {dqn_last:.1f})")


def one_run_command(name: str, steps: int, torch_first: bool = False) -> list[str]:
    """A process timing one default run; ``torch_first``: torch loads before sb3_bdpi, so
    OpenMP keeps libgomp's default wait policy (idle threads spin a while)."""
    argv = [__file__, "--one-run", name, "--side-steps", str(steps)]
    if not torch_first:
        return [sys.executable, *argv]
    run = f"import torch, runpy, sys; sys.argv = {argv!r}; runpy.run_path({__file__!r}, run_name='__main__')"
    return [sys.executable, "-c", run]


def rates(commands: list[list[str]]) -> list[float]:
    """Env steps/s of one-run processes started together."""
    processes = [subprocess.Popen(command, stdout=subprocess.PIPE, text=True) for command in commands]
    return [json.loads(p.communicate()[0].strip().splitlines()[-1])["rate"] for p in processes]


def wait_policies(name: str, steps: int, n_rounds: int) -> None:
    """One run alone, with sb3_bdpi's passive wait policy and with libgomp's default, in turns."""
    results: dict[str, list[float]] = {"passive": [], "default": []}
    for _ in range(n_rounds):
        for policy in results:
            results[policy] += rates([one_run_command(name, steps, torch_first=policy == "default")])
    for policy, values in results.items():
        print(f"{name:<13}alone, {policy} wait policy: " + " / ".join(f"{v:.1f}" for v in values) + " env steps/s")


def side_by_side(name: str, steps: int) -> None:
    command = one_run_command(name, steps)

    (alone,) = rates([command])
    both = rates([command, command])
    ratios = ", ".join(f"{rate:.1f} ({rate / alone:.2f}x)" for rate in both)
    print(f"{name:<13}side by side, {steps} steps: alone {alone:.1f} env steps/s; two at once {ratios}; target >= 0.5x")


def one_run(name: str, steps: int) -> None:
    setting = SETTINGS[name]
    model = BDPI("MlpPolicy", setting["env"], seed=0, **setting["kwargs"])
    model.learn(model.learning_starts + 10)
    print(json.dumps({"rate": steps_per_second(model, steps)}))


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            return next(line.split(":", 1)[1].strip() for line in cpuinfo if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parts = ["turns", "run", "side", "wait"]
    parser.add_argument("--parts", nargs="+", default=parts, choices=parts)
    parser.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    parser.add_argument("--steps", type=int, default=100, help="timed env steps per variant and round (turns)")
    parser.add_argument("--rounds", type=int, default=3, help="rounds of turns over the variants")
    parser.add_argument("--side-steps", type=int, default=1000, help="timed env steps of each side-by-side run")
    parser.add_argument("--one-run", choices=list(SETTINGS), help=argparse.SUPPRESS)  # a side-by-side process
    args = parser.parse_args()
    warnings.filterwarnings("ignore")
    if args.one_run:
        one_run(args.one_run, args.side_steps)
        return
    print(
        f"machine: {cpu_model()}, {os.cpu_count()} cores, {th.get_num_threads()} torch threads, "
        f"torch {th.__version__}, python {platform.python_version()}"
    )
    for name in args.settings:
        if "turns" in args.parts:
            turns(name, SETTINGS[name], args.steps, args.rounds)
        if "run" in args.parts:
            run(name, SETTINGS[name])
        if "side" in args.parts:
            side_by_side(name, args.side_steps)
        if "wait" in args.parts:
            wait_policies(name, args.side_steps, args.rounds)


if __name__ == "__main__":
    main()
