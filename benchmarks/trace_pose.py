"""Why a deployed camera policy fails from a start pose: its actor, its teacher and its critics,
step by step along the episode.

Usage: python benchmarks/trace_pose.py MODEL.zip --pose-seed 2002 [--pose-seed 3004 ...]
                                       [--every 10] [--env-kwargs camera_fov:120]

Deploys the model alone from each start pose (greedy, no advisor, on its stacked frames, as
``deployed_actions.py`` does) and records in every state the actor's probabilities pi(.|s), the
advice of the scripted controller there (``info["proximity"]``, which the model may have learned
from), and the greedy actions of the model's critics (privileged critics read their ``info``
entry). Prints, per pose: the return and its penalty steps, how often each action was taken, how
often the advice gave the taken action no probability, the mean pi and advice, the critics'
votes, and the median gap between the actor's two likeliest actions in the penalty steps (a
small gap: the greedy action there is a near tie of the actor, which neither advice nor critics
may support). ``--every K`` also prints every K-th step.
"""

from __future__ import annotations

# isort: off
import sb3_bdpi  # noqa: F401  (before torch: sets OMP_WAIT_POLICY=PASSIVE for runs that share the cores)
from sb3_bdpi import BDPI
from sb3_bdpi.common.wrappers import StackedFrames

# isort: on
import argparse
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch as th
from deployed_actions import critics_plurality, env_kwarg, env_kwargs, stacked_frames

import epuck_gym
from epuck_gym import ACTION_NAMES

SHORT_NAMES = ("stay", "left+", "right+", "both+", "both-")  # ACTION_NAMES, in columns
FORWARD = ACTION_NAMES.index("accelerate both")


@dataclass
class Trace:
    """One deployed episode, step by step: (T,) and (T, |A|) arrays."""

    actions: np.ndarray
    rewards: np.ndarray
    pi: np.ndarray
    advice: np.ndarray
    critic_votes: np.ndarray  # how many critics pick each action greedily

    @property
    def penalty(self) -> np.ndarray:
        """Steps within the penalty distance of a wall: -1 each, on top of the +1 of "accelerate
        both" (so a forward step at a wall earns 0, not below 0)."""
        return self.rewards - (self.actions == FORWARD) < 0

    def summary(self) -> dict[str, str | float]:
        steps = np.arange(len(self.actions))
        unadvised = self.advice[steps, self.actions] == 0
        top_two = np.sort(self.pi, axis=1)[:, -2:]
        gap = top_two[:, 1] - top_two[:, 0]
        counts = np.bincount(self.actions, minlength=len(ACTION_NAMES))
        return {
            "return": float(self.rewards.sum()),
            "penalty steps": int(self.penalty.sum()),
            "actions taken": _shares(counts),
            "taken against the advice (its probability 0)": float(unadvised.mean()),
            "mean pi": _shares(self.pi.mean(axis=0)),
            "mean advice": _shares(self.advice.mean(axis=0)),
            "critics' votes": _shares(self.critic_votes.sum(axis=0)),
            "median top-two gap of pi in penalty steps": float(np.median(gap[self.penalty]))
            if self.penalty.any()
            else 0.0,
        }


def _shares(values: np.ndarray) -> str:
    shares = values / max(values.sum(), 1e-12)
    return ", ".join(f"{name} {share:.2f}" for name, share in zip(SHORT_NAMES, shares) if share >= 0.005)


def trace_pose(model: BDPI, pose_seed: int, **kwargs) -> Trace:
    """Deploy ``model`` alone (greedy) from the start pose of env seed ``pose_seed``."""
    env_id, model_kwargs = env_kwargs(model)
    n_stack = stacked_frames(model)
    env = gym.make(env_id, **(model_kwargs | kwargs))
    env = StackedFrames(env, n_stack) if n_stack > 1 else env
    controller = epuck_gym.BraitenbergController()
    key = model.critic_obs_key
    columns: dict[str, list] = {name: [] for name in ("actions", "rewards", "pi", "advice", "critic_votes")}
    obs, info = env.reset(seed=pose_seed)
    done = False
    while not done:
        seen = model.policy.obs_to_tensor(obs)[0]
        with th.no_grad():
            pi = model.policy.action_probabilities(seen)[0].numpy()
        read = seen if key is None else th.as_tensor(info[key][None])  # what the critics read
        votes, _ = critics_plurality(model, read)
        action = int(pi.argmax())  # predict(deterministic=True)
        columns["pi"].append(pi)
        columns["advice"].append(controller(info["proximity"]))
        columns["critic_votes"].append(votes[0].numpy())
        columns["actions"].append(action)
        obs, reward, terminated, truncated, info = env.step(action)
        columns["rewards"].append(float(reward))
        done = terminated or truncated
    env.close()
    return Trace(**{name: np.asarray(values) for name, values in columns.items()})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model", help="a BDPI zip")
    parser.add_argument("--pose-seed", type=int, nargs="+", required=True, help="env seeds of the start poses")
    parser.add_argument("--every", type=int, default=0, help="also print every K-th step (0: the summary only)")
    parser.add_argument(
        "--env-kwargs",
        type=env_kwarg,
        nargs="+",
        default=[],
        help="env arguments (KEY:VALUE), as deployed_actions.py's",
    )
    args = parser.parse_args()
    if args.every < 0:
        parser.error(f"--every must be >= 0, got {args.every}")
    th.set_num_threads(1)
    model = BDPI.load(args.model, device="cpu")
    for pose in args.pose_seed:
        trace = trace_pose(model, pose, **dict(args.env_kwargs))
        print(f"\n{args.model}, start pose of env seed {pose}")
        if args.every:
            print("step | action | pi | advice | critics' votes | reward")
            for t in range(0, len(trace.actions), args.every):
                pi, advice = np.round(trace.pi[t], 2), np.round(trace.advice[t], 2)
                votes = trace.critic_votes[t]
                print(f"{t} | {SHORT_NAMES[trace.actions[t]]} | {pi} | {advice} | {votes} | {trace.rewards[t]:.0f}")
        for name, value in trace.summary().items():
            print(f"- {name}: {value:.2f}" if isinstance(value, float) else f"- {name}: {value}")


if __name__ == "__main__":
    main()
