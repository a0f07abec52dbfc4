"""BDPI training throughput of two source trees, measured in turns (an A/B on one machine).

    git worktree add /tmp/before <commit>
    python benchmarks/compare_trees.py /tmp/before . --rounds 3 --steps 100

Each round trains BDPI (CartPole-v1 at the defaults, or ``--settings lunarlander``) in a fresh
process per tree, the trees taking turns, so a machine whose speed drifts slows both alike.
Prints env steps/s per round and the median ratio.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
from pathlib import Path

# Runs in the child: sb3_bdpi imported from the given tree, not the installed one
_CHILD = """
import sys, time, warnings
sys.path.insert(0, {tree!r})
warnings.filterwarnings("ignore")
import sb3_bdpi
from sb3_bdpi import BDPI
assert sb3_bdpi.__file__.startswith({tree!r}), sb3_bdpi.__file__
model = BDPI("MlpPolicy", {env!r}, seed=0, **{kwargs!r})
model.learn(model.learning_starts + 10)  # warm-up: fill the buffer past learning_starts
start = time.perf_counter()
model.learn({steps}, reset_num_timesteps=False)
print({steps} / (time.perf_counter() - start))
"""

SETTINGS = {
    "cartpole": ("CartPole-v1", {}),
    "lunarlander": ("LunarLander-v3", dict(n_critic_iterations=4, policy_kwargs=dict(net_arch=[256]))),
}


def rate(tree: Path, setting: str, steps: int) -> float:
    env, kwargs = SETTINGS[setting]
    code = _CHILD.format(tree=str(tree.resolve()), env=env, kwargs=kwargs, steps=steps)
    return float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("before", type=Path, help="source tree (a folder holding sb3_bdpi/)")
    parser.add_argument("after", type=Path, help="source tree to compare with it")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=100, help="timed env steps per run")
    parser.add_argument("--settings", default="cartpole", choices=list(SETTINGS))
    args = parser.parse_args()
    for tree in (args.before, args.after):
        if not (tree / "sb3_bdpi" / "__init__.py").exists():
            parser.error(f"{tree} holds no sb3_bdpi/ package")
    ratios = []
    for i in range(args.rounds):
        before, after = rate(args.before, args.settings, args.steps), rate(args.after, args.settings, args.steps)
        ratios.append(after / before)
        print(f"round {i + 1}: before {before:.1f}  after {after:.1f} env steps/s  ({ratios[-1]:.2f}x)", flush=True)
    print(f"median ratio after/before: {statistics.median(ratios):.2f}x over {args.rounds} rounds")


if __name__ == "__main__":
    main()
