"""Is "accelerate both" worse than the controller's turn where the controller turns? Rollouts.

Usage: python benchmarks/turn_rollouts.py [--episodes 10] [--branches 20] [--horizon 460] [--seed 0]
       [--fit-controller-q KEY [--fit-steps 30000] [--fit-iterations 2000] [--fit-n-step 1 ...]]
       [--predict KEY ...]
       [LABEL=ZIP ...]  # BDPI models whose critics read info["proximity"], ["proximity_and_wheels"] or ["state"]

``deployed_actions.py``'s "critics forward near walls" counts the probe states where the
controller turns or brakes and the critics would press on. That is an error only where pressing
on is worse. This script checks it by the env itself: it drives ``EpuckProximity-v0`` with the
sampled BraitenbergController (10% uniformly random actions, as the probe states), picks
``--branches`` states per episode where the greedy controller turns or brakes, and from each
replays the episode to that state (a seeded reset and the same actions give the same
trajectory) and compares two branches over ``--horizon`` steps, both followed by the greedy
controller: its own action first, or "accelerate both" first. It prints the share of those
states where "accelerate both" first returns at least as much (discounted with gamma 0.99,
the critics' return, and undiscounted), and the mean differences. For each model given, whose
critics read an ``info`` entry of those states (privileged critics, ``critic_obs_key``), it
prints how often the critics' most common greedy action is "accelerate both" there, and how
often that choice (pressing on or not) is the one the rollouts found at least as good.

The branches run ``--horizon`` 460 steps by default, past the episode's 500-step limit, since
the critics' return has no end (time limits bootstrap): gamma^460 < 0.01 of it is left out (100
steps, the earlier default, left 0.37 out). ``--fit-controller-q KEY`` also scores the critics'
easiest version of the problem: Q of the greedy controller itself, fitted offline on
``info[KEY]`` of 30,000 controller-driven transitions (``fit_controller_q``). ``--predict KEY ...``
asks whether any learner could do better: how well ``info[KEY]`` predicts the rollouts' label,
cross-validated (``predictable``).
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch as th
from deployed_actions import N_RAYS, RANDOM_SHARE, critics_plurality

import epuck_gym
from epuck_gym.controller import ACCELERATE_BOTH
from sb3_bdpi import BDPI

GAMMA = 0.99  # the critics' discount
COSTLY = 5.0  # a loss of 5 discounted reward: several steps near a wall, not a delayed turn
ENTRIES = ("proximity", "proximity_and_wheels", "state")  # what privileged critics may read of a state


def probe_episode(
    env: gym.Env, controller, seed: int, rng: np.random.Generator
) -> tuple[list[int], list[int], list[dict]]:
    """One probe episode: the actions taken, the greedy controller's action in each state, and
    each state's ``ENTRIES`` of ``info``."""
    obs, info = env.reset(seed=seed)
    actions, greedy, entries, done = [], [], [], False
    while not done:
        greedy.append(int(controller.predict(info["proximity"])))
        entries.append({key: info[key] for key in ENTRIES})
        random_action = rng.random() < RANDOM_SHARE
        action = (
            int(rng.integers(env.action_space.n)) if random_action else int(controller.predict(info["proximity"], rng))
        )
        actions.append(action)
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    return actions, greedy, entries


def branch_return(
    env: gym.Env, controller, seed: int, prefix: list[int], first: int, horizon: int
) -> tuple[float, float]:
    """Discounted and plain return of ``first`` then the greedy controller, from the state ``prefix`` reaches."""
    _, info = env.reset(seed=seed)
    for action in prefix:
        _, _, _, _, info = env.step(action)
    discounted, total, action = 0.0, 0.0, first
    for t in range(horizon):
        _, reward, terminated, truncated, info = env.step(action)
        discounted += GAMMA**t * float(reward)
        total += float(reward)
        if terminated or truncated:
            break
        action = int(controller.predict(info["proximity"]))
    return discounted, total


def critics_input(model: BDPI) -> str | None:
    """The info entry the model's critics read: its ``critic_obs_key``, or for a proximity model
    whose critics read its observation, ``proximity``."""
    if model.critic_obs_key is None and model.observation_space.shape == (N_RAYS,):
        return "proximity"
    return model.critic_obs_key


def critics_press_on(model: BDPI, entries: dict[str, np.ndarray]) -> np.ndarray:
    """Whether the critics' most common greedy action (argmax of Q^A) is "accelerate both", per state."""
    _, plurality = critics_plurality(model, th.as_tensor(entries[critics_input(model)]))
    return (plurality == ACCELERATE_BOTH).numpy()


def fit_controller_q(key: str, steps: int, iterations: int, seed: int, n_step: int = 1) -> th.nn.Module:
    """The critics' easiest version of the problem: Q of the greedy controller itself (not of a
    policy that changes), fitted offline (fitted Q evaluation, 20 Adam steps per iteration) on
    ``steps`` transitions of the sampled controller with ``RANDOM_SHARE`` random actions, reading
    ``info[key]``: an MLP of two hidden layers of 100. ``n_step`` > 1 bootstraps n steps later
    (the behaviour's rewards in between, uncorrected, as n-step DQN does), so that fewer bootstraps
    carry the fit's error into the target."""
    env = gym.make("EpuckProximity-v0")
    controller = epuck_gym.BraitenbergController()
    rng = np.random.default_rng(seed)
    n_actions = int(env.action_space.n)
    rows: dict[str, list] = {"s": [], "a": [], "r": [], "s_next": [], "a_next": [], "last": []}
    _, info = env.reset(seed=seed)
    for _ in range(steps):
        random_action = rng.random() < RANDOM_SHARE
        action = int(rng.integers(n_actions)) if random_action else int(controller.predict(info["proximity"], rng))
        rows["s"].append(info[key])
        _, reward, terminated, truncated, info = env.step(action)
        rows["a"].append(action)
        rows["r"].append(reward)
        rows["s_next"].append(info[key])  # a truncated episode's last state bootstraps, as in BDPI
        rows["a_next"].append(int(controller.predict(info["proximity"])))
        rows["last"].append(terminated or truncated)
        if terminated or truncated:
            _, info = env.reset()
    env.close()
    last = np.asarray(rows.pop("last"))
    last[-1] = True  # the data's end closes its episode
    rewards, bootstrap, discount = n_step_returns(np.asarray(rows["r"], dtype=np.float64), last, n_step)
    rows["r"] = rewards
    rows["s_next"] = [rows["s_next"][i] for i in bootstrap]
    rows["a_next"] = [rows["a_next"][i] for i in bootstrap]
    s, a, r, s_next, a_next = (th.as_tensor(np.asarray(v)) for v in rows.values())
    s, s_next, r, discount = s.float(), s_next.float(), r.float(), th.as_tensor(discount).float()
    with th.random.fork_rng():  # a seeded initialisation, the caller's generator untouched
        th.manual_seed(seed)
        q = th.nn.Sequential(
            th.nn.Linear(s.shape[1], 100),
            th.nn.Tanh(),
            th.nn.Linear(100, 100),
            th.nn.Tanh(),
            th.nn.Linear(100, n_actions),
        )
    optimizer = th.optim.Adam(q.parameters(), 1e-3)
    generator = th.Generator().manual_seed(seed)
    for _ in range(iterations):
        with th.no_grad():  # r + gamma^n Q(s_t+n, the greedy controller's action there)
            target = r + discount * q(s_next).gather(1, a_next[:, None]).squeeze(1)
        for _ in range(20):
            i = th.randint(len(s), (512,), generator=generator)
            loss = ((q(s[i]).gather(1, a[i, None]).squeeze(1) - target[i]) ** 2).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    return q


def n_step_returns(rewards: np.ndarray, last: np.ndarray, n_step: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per transition t: the discounted sum of up to ``n_step`` rewards from t, within t's episode
    (``last`` marks each episode's last transition; its end bootstraps, time limits being the only
    end here), the transition whose next state bootstraps, and gamma to the power of the rewards
    summed."""
    n = len(rewards)
    episode_end = np.empty(n, dtype=np.int64)  # the index of each transition's episode's last one
    end = n - 1
    for t in range(n - 1, -1, -1):
        end = t if last[t] else end
        episode_end[t] = end
    summed, discount = np.zeros(n), np.ones(n)
    bootstrap = np.arange(n)
    for k in range(n_step):
        inside = np.arange(n) + k <= episode_end
        index = np.minimum(np.arange(n) + k, n - 1)
        summed += np.where(inside, discount * rewards[index], 0.0)
        bootstrap = np.where(inside, index, bootstrap)
        discount = np.where(inside, discount * GAMMA, discount)
    return summed, bootstrap, discount


def predictable(
    x: np.ndarray, better: np.ndarray, folds: int = 5, seed: int = 0, steps: int = 2000
) -> dict[str, float]:
    """How well the label "pressing on is at least as good" follows from a state's ``x``: the
    cross-validated accuracy (``folds`` folds) of the nearest neighbour's label (is the label the
    same in states that look alike?) and of an MLP classifier of two hidden layers of 100 (a
    critic-sized network, fitted on the labels directly rather than by bootstrapping), against
    always predicting the majority label of the training folds."""
    rng = np.random.default_rng(seed)
    fold_of = rng.permutation(len(x)) % folds
    x = (x - x.mean(axis=0)) / (x.std(axis=0) + 1e-6)  # comparable scales for the distances
    hits = {"nearest neighbour": 0, "MLP classifier": 0, "majority": 0}
    for fold in range(folds):
        train, test = fold_of != fold, fold_of == fold
        distances = ((x[test][:, None, :] - x[train][None, :, :]) ** 2).sum(axis=-1)
        hits["nearest neighbour"] += int((better[train][distances.argmin(axis=1)] == better[test]).sum())
        hits["majority"] += int((better[test] == (better[train].mean() >= 0.5)).sum())
        with th.random.fork_rng():
            th.manual_seed(seed + fold)
            net = th.nn.Sequential(
                th.nn.Linear(x.shape[1], 100), th.nn.Tanh(), th.nn.Linear(100, 100), th.nn.Tanh(), th.nn.Linear(100, 1)
            )
            inputs, labels = th.as_tensor(x[train]).float(), th.as_tensor(better[train]).float()
            optimizer = th.optim.Adam(net.parameters(), 1e-3)
            for _ in range(steps):  # full-batch Adam steps
                loss = th.nn.functional.binary_cross_entropy_with_logits(net(inputs).squeeze(1), labels)
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
            with th.no_grad():
                predicted = (net(th.as_tensor(x[test]).float()).squeeze(1) > 0).numpy()
        hits["MLP classifier"] += int((predicted == better[test]).sum())
    return {name: count / len(x) for name, count in hits.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--branches", type=int, default=20, help="turning states per episode")
    parser.add_argument(
        "--horizon", type=int, default=460, help="steps per branch (460: gamma^460 < 0.01, the critics' return to 1%%)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--fit-controller-q",
        metavar="KEY",
        default=None,
        choices=ENTRIES,
        help="also score Q of the greedy controller fitted offline on info[KEY] (fit_controller_q)",
    )
    parser.add_argument("--fit-steps", type=int, default=30000, help="transitions for --fit-controller-q")
    parser.add_argument("--fit-iterations", type=int, default=2000, help="fitted Q iterations for --fit-controller-q")
    parser.add_argument(
        "--fit-n-step", type=int, nargs="+", default=[1], help="n of the fit's n-step targets (one fit per n)"
    )
    parser.add_argument(
        "--predict",
        metavar="KEY",
        nargs="+",
        default=[],
        choices=ENTRIES,
        help="also say how well info[KEY] of a state predicts its label, cross-validated (predictable)",
    )
    parser.add_argument("models", nargs="*", help="LABEL=ZIP: BDPI models with privileged critics")
    args = parser.parse_args()
    models = [(m.split("=", 1) if "=" in m else (m, m)) for m in args.models]
    env = gym.make("EpuckProximity-v0")
    # Branches may run past the episode's 500 steps: the critics' return has no end (the time
    # limit bootstraps), and a branch cut short would leave γ^horizon of it out of the label
    branch_env = gym.make("EpuckProximity-v0", max_episode_steps=env.spec.max_episode_steps + args.horizon)
    controller = epuck_gym.BraitenbergController()
    rng = np.random.default_rng(args.seed)
    gains = []  # (discounted, plain) return of "accelerate both" first minus the controller's action first
    entries: dict[str, list] = {key: [] for key in ENTRIES}  # what critics may read of the branch states
    for episode in range(args.episodes):
        seed = args.seed + episode
        actions, greedy, infos = probe_episode(env, controller, seed, rng)
        turns = np.asarray(greedy) != ACCELERATE_BOTH
        where = np.flatnonzero(turns)
        for t in rng.choice(where, size=min(args.branches, len(where)), replace=False):
            for key in ENTRIES:
                entries[key].append(infos[t][key])
            forward = branch_return(branch_env, controller, seed, actions[:t], ACCELERATE_BOTH, args.horizon)
            turning = branch_return(branch_env, controller, seed, actions[:t], greedy[t], args.horizon)
            gains.append(np.subtract(forward, turning))
    gains = np.asarray(gains)
    print(f"{len(gains)} states where the greedy controller turns or brakes, horizon {args.horizon}")
    print(
        f'"accelerate both" first at least as good: {np.mean(gains[:, 0] >= 0):.2f} (discounted, gamma {GAMMA}), '
        f"{np.mean(gains[:, 1] >= 0):.2f} (plain return)"
    )
    print(f"mean gain: {gains[:, 0].mean():+.2f} discounted, {gains[:, 1].mean():+.2f} plain")
    deciles = " ".join(f"{q:+.1f}" for q in np.percentile(gains[:, 0], [10, 25, 50, 75, 90]))
    print(f"discounted gain, 10/25/50/75/90th percentiles: {deciles}")
    better = gains[:, 0] >= 0
    costly = gains[:, 0] <= -COSTLY  # where pressing on costs enough to matter
    print(f"pressing on costs {COSTLY:g} or more (discounted) in {costly.mean():.2f} of them")
    states = {key: np.asarray(value, dtype=np.float32) for key, value in entries.items()}

    def report(label: str, press_on: np.ndarray) -> None:
        print(
            f"{label}: critics press on in {press_on.mean():.2f}; right about it in {np.mean(press_on == better):.2f} "
            f"(press on where it is at least as good: {press_on[better].mean():.2f}, where it is worse: "
            f"{press_on[~better].mean():.2f}; where it costs {COSTLY:g} or more: "
            f"{press_on[costly].mean() if costly.any() else float('nan'):.2f})"
        )

    for key in args.predict:
        scores = predictable(states[key], better, seed=args.seed)
        print(
            f"label predicted from {key}, 5-fold cross-validated: "
            + ", ".join(f"{name} {accuracy:.2f}" for name, accuracy in scores.items())
        )
    for n_step in args.fit_n_step if args.fit_controller_q is not None else []:
        key = args.fit_controller_q
        q = fit_controller_q(key, args.fit_steps, args.fit_iterations, args.seed + 1000, n_step)
        with th.no_grad():
            press_on = (q(th.as_tensor(states[key])).argmax(dim=1) == ACCELERATE_BOTH).numpy()
        report(f"the greedy controller's Q, fitted offline on {key}, {n_step}-step targets", press_on)
    for label, path in models:
        model = BDPI.load(path, device="cpu")
        if critics_input(model) not in states:
            print(f"{label}: its critics read the camera frames, not an info entry of these states")
            continue
        report(label, critics_press_on(model, states))


if __name__ == "__main__":
    main()
