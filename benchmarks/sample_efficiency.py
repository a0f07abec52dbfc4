"""Sample efficiency: BDPI against SB3 DQN and PPO (rl-zoo3's tuned hyperparameters).

    python benchmarks/sample_efficiency.py                       # every algo on both envs, 3 seeds
    python benchmarks/sample_efficiency.py --envs CartPole-v1 --algos bdpi dqn \\
        --steps bdpi:CartPole-v1=8000 CartPole-v1=50000 --eval-freq CartPole-v1=500 --jobs 2
    python benchmarks/sample_efficiency.py --report-only         # plot and table from the CSVs

Each (algo, env, seed) trains in its own process (at most ``--jobs`` at once, one torch
thread each). Every ``--eval-freq`` env steps the deterministic policy is evaluated on a
separate env for ``--eval-episodes`` episodes; every training episode (Monitor) is recorded
with its env step and episode index. Per run, two CSVs go to ``--out``:

- ``sample_efficiency__ALGO__ENV__sSEED__eval.csv``: one row per evaluation point;
- ``sample_efficiency__ALGO__ENV__sSEED__episodes.csv``: one row per training episode.

While a run is going they are written as ``...partial.csv`` (so a stopped run still leaves its
curve, labelled partial); a finished run with the same budget is skipped on the next call.

Runs longer than a sitting: off-policy runs on one env (BDPI, DQN) save a checkpoint (model with
its optimizers, replay buffer, torch/numpy/random RNG states, the curves so far) under
``--out``/checkpoints/NAME at the first rollout boundary after an episode end, once per
evaluation point: for BDPI (train_freq 1) the step after the episode's last transition (stored
and trained on); for DQN up to train_freq steps into the next episode, whose steps then stay in
the buffer while that episode is cut at a resume and never recorded. A later call with the same
budget, evaluation settings and hyperparameters resumes from it (checked before any run starts;
``--no-resume`` refuses to, and the run starts again from step 0 only once the checkpoint is
deleted by hand). A resume starts a fresh episode, reseeds the training env and action space
with seed + env step, and re-creates the evaluation env, so a resumed run is not bit-identical
to an uninterrupted one. ``--extend`` continues a checkpoint up to a larger budget than it was
made with (BDPI runs without a schedule only, since a schedule runs over the budget: the rows so far
are relabelled with the new budget), e.g. to reach an episode count the first budget falls short of;
a finished run cannot be extended. The checkpoint is deleted when the run finishes; while the run is
unfinished it is meant to be committed with the partial CSVs, so that a later sitting can go on.
The plot goes to ``docs/_static/sample_efficiency.png`` and the table to
``docs/_bench_sample_efficiency.md``.

Hyperparameters: ``dqn`` and ``ppo`` read rl-zoo3's own ``hyperparams/{dqn,ppo}.yml``
(installed package), ``bdpi`` reads this project's ``hyperparams/bdpi.yml`` as shipped.
Schedules (``lin_0.001``) go through rl-zoo3's ``ExperimentManager._preprocess_schedules``
(linear over the budget of the run), ``policy_kwargs`` strings are evaluated as the zoo does,
``n_envs`` is honoured (env steps are summed over the envs, as ``num_timesteps`` is).
``bdpi-sequential`` is the ``bdpi`` entry with ``actor_update="sequential"`` (the paper's actor
update and BDPI's default; the CartPole-v1 and LunarLander-v3 entries ship the joint one);
``bdpi-light`` is the ``bdpi`` entry with 8 critics,
N_t 1, 5 critic and actor epochs, gamma 0.99, a constant learning rate of 1e-4 and the joint
actor update (about 5x cheaper per env step), for budgets the shipped settings do not fit in;
``bdpi-constlr`` the entry with a constant learning rate of 1e-4 and the joint actor update.
Add an entry to ``VARIANTS`` to compare other settings.
"""

from __future__ import annotations

import argparse
import csv
import glob
import multiprocessing as mp
import os
import platform
import shlex
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "benchmarks" / "results"
DEFAULT_PNG = ROOT / "docs" / "_static" / "sample_efficiency.png"
DEFAULT_MD = ROOT / "docs" / "_bench_sample_efficiency.md"

# the ``bdpi`` entry with some settings changed (the name is the algo in the CSVs and the plot)
VARIANTS = {
    # the paper's actor update, BDPI's default (the shipped CartPole-v1 and LunarLander-v3 entries
    # use the joint one); the variants below were measured with the joint update, and keep it
    "bdpi-sequential": dict(actor_update="sequential"),
    # about 5x cheaper per env step; it keeps the settings it was measured with before CartPole-v1's
    # entry got gamma 0.98 and lin_1e-4 (LunarLander-v3's entry has them already)
    "bdpi-light": dict(
        n_critics=8,
        n_critic_iterations=1,
        critic_epochs=5,
        actor_epochs=5,
        learning_rate=1e-4,
        gamma=0.99,
        actor_update="joint",
    ),
    "bdpi-constlr": dict(learning_rate=1e-4, actor_update="joint"),  # CartPole-v1's entry before lin_1e-4
}
BDPI_ALGOS = ("bdpi", *VARIANTS)
ALGOS = (*BDPI_ALGOS, "dqn", "ppo")
ENVS = ("CartPole-v1", "LunarLander-v3")
SOLVED = {"CartPole-v1": 475.0}  # evaluation return that counts as solved
EPISODE_MARK = {"LunarLander-v3": 300}  # training episode at which the mean return is read
EPISODE_TARGET = {"LunarLander-v3": 150.0}
EPISODE_AXIS = {"LunarLander-v3": 1000}  # episodes shown: PPO's 16 envs run 3,000+ short ones
EPISODE_WINDOW = 10  # training returns are averaged over this many episodes
# rough training env steps/s on one core, only to order the runs (longest first)
RATE = {
    ("bdpi", "CartPole-v1"): 11.0,
    ("bdpi-light", "CartPole-v1"): 50.0,
    ("bdpi-sequential", "CartPole-v1"): 11.0,
    ("bdpi-constlr", "CartPole-v1"): 11.0,
    ("bdpi-sequential", "LunarLander-v3"): 3.0,
    ("bdpi", "LunarLander-v3"): 3.0,
    ("bdpi-light", "LunarLander-v3"): 25.0,
    ("dqn", "LunarLander-v3"): 500.0,
    ("ppo", "LunarLander-v3"): 1500.0,
}
COLORS = {
    "bdpi": "tab:red",
    "bdpi-light": "tab:orange",
    "bdpi-sequential": "tab:purple",
    "bdpi-constlr": "tab:brown",
    "dqn": "tab:blue",
    "ppo": "tab:green",
}
EVAL_FIELDS = [
    "algo",
    "env",
    "seed",
    "budget",
    "eval_point",
    "env_step",
    "episodes",
    "mean_return",
    "std_return",
    "wall_s",
]
INVOCATION_FIELDS = ["started", "command", "jobs", "runs", "wall_s"]
EPISODE_FIELDS = ["algo", "env", "seed", "budget", "episode", "env_step", "return", "length", "wall_s"]


# --------------------------------------------------------------------------- hyperparameters
def hyperparams(algo: str, env_id: str) -> dict:
    """The raw yml entry (rl-zoo3's for dqn/ppo, this project's for bdpi), unprocessed."""
    import yaml

    if algo in BDPI_ALGOS:
        path = ROOT / "hyperparams" / "bdpi.yml"
    else:
        import rl_zoo3

        path = Path(rl_zoo3.__file__).parent / "hyperparams" / f"{algo}.yml"
    with open(path) as f:
        entries = yaml.safe_load(f)
    if env_id not in entries:
        raise KeyError(f"{path} has no entry for {env_id}")
    params = dict(entries[env_id])
    params.update(VARIANTS.get(algo, {}))
    return params


def model_kwargs(algo: str, env_id: str) -> tuple[dict, int, int]:
    """(constructor kwargs, n_envs, the yml's n_timesteps), processed the way rl-zoo3 does."""
    from rl_zoo3.exp_manager import ExperimentManager

    params = hyperparams(algo, env_id)
    n_envs = int(params.pop("n_envs", 1))
    n_timesteps = int(float(params.pop("n_timesteps")))
    if params.pop("normalize", False):
        raise NotImplementedError(f"{algo} on {env_id}: VecNormalize entries are not supported here")
    for key in ("env_wrapper", "vec_env_wrapper", "callback", "frame_stack", "env_kwargs", "monitor_kwargs"):
        if key in params:
            raise NotImplementedError(f"{algo} on {env_id}: '{key}' in the yml is not supported here")
    params = ExperimentManager._preprocess_schedules(params)
    if isinstance(params.get("train_freq"), list):
        params["train_freq"] = tuple(params["train_freq"])
    for key in ("policy_kwargs", "replay_buffer_kwargs"):
        if isinstance(params.get(key), str):
            params[key] = eval(params[key])  # the zoo's convention: trusted yml strings
    return params, n_envs, n_timesteps


def algo_class(algo: str):
    if algo in BDPI_ALGOS:
        from sb3_bdpi import BDPI

        return BDPI
    from stable_baselines3 import DQN, PPO

    return {"dqn": DQN, "ppo": PPO}[algo]


# --------------------------------------------------------------------------- one run
def run_name(algo: str, env_id: str, seed: int) -> str:
    return f"sample_efficiency__{algo}__{env_id}__s{seed}"


def write_csv(path: Path, fields: list[str], rows: list[dict]) -> None:
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    os.replace(tmp, path)


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def train_one(job: dict) -> dict:
    """Train one (algo, env, seed); runs in a child process."""
    import torch as th

    th.set_num_threads(job.get("threads", 1))
    warnings.filterwarnings("ignore", category=UserWarning)
    warnings.filterwarnings("ignore", category=DeprecationWarning)
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    algo, env_id, seed, budget = job["algo"], job["env"], job["seed"], job["budget"]
    eval_freq, n_eval = job["eval_freq"], job["eval_episodes"]
    out = Path(job["out"])
    name = run_name(algo, env_id, seed)
    eval_partial, ep_partial = out / f"{name}__eval.partial.csv", out / f"{name}__episodes.partial.csv"
    start = time.time()

    checkpoint = checkpoint_of(job)
    if not checkpoint.lock():
        return dict(job, skipped="another call is running it")
    if finished(job):  # by another call, while this one waited
        return dict(job, skipped="finished by another call")
    kwargs, n_envs, _ = model_kwargs(algo, env_id)
    policy = kwargs.pop("policy")
    env = make_vec_env(env_id, n_envs=n_envs, seed=seed)
    eval_env = make_vec_env(env_id, n_envs=1, seed=seed + 10_000)
    base = dict(algo=algo, env=env_id, seed=seed, budget=budget)
    evals: list[dict] = []
    episodes: list[dict] = []
    checkpointing = n_envs == 1 and algo != "ppo"
    if checkpointing and checkpoint.exists():  # main() checked that it can be continued
        model, evals, episodes, elapsed = checkpoint.load(algo_class(algo), env, eval_partial, ep_partial)
        start -= elapsed  # wall_s continues from the checkpoint (the time between calls is not counted)
        print(f"[{algo} {env_id} s{seed}] resumed at step {model.num_timesteps}, {len(episodes)} episodes", flush=True)
    else:
        model = algo_class(algo)(policy, env, seed=seed, verbose=0, device="cpu", **kwargs)

    def evaluate(point: int, step: int) -> None:
        mean, std = evaluate_policy(model, eval_env, n_eval_episodes=n_eval, deterministic=True)
        evals.append(
            dict(
                base,
                eval_point=point,
                env_step=step,
                episodes=len(episodes),
                mean_return=f"{mean:.2f}",
                std_return=f"{std:.2f}",
                wall_s=f"{time.time() - start:.1f}",
            )
        )
        write_csv(eval_partial, EVAL_FIELDS, evals)
        write_csv(ep_partial, EPISODE_FIELDS, episodes)
        print(
            f"[{algo} {env_id} s{seed}] step {step:>7d}  episodes {len(episodes):>5d}  eval {mean:8.2f} +- {std:6.2f}"
            f"  ({time.time() - start:.0f} s)",
            flush=True,
        )

    class Recorder(BaseCallback):
        next_eval = int(evals[-1]["eval_point"]) + eval_freq if evals else eval_freq
        checkpoint_due = False

        def _on_rollout_start(self) -> None:
            # here the last episode's final transition is in the buffer and trained on
            if self.checkpoint_due:
                checkpoint.save(model, evals, episodes, time.time() - start, eval_partial, ep_partial)
                self.checkpoint_due = False

        def _on_step(self) -> bool:
            for info in self.locals.get("infos", []):
                if "episode" in info:
                    self.checkpoint_due = (
                        checkpointing and bool(evals) and int(evals[-1]["eval_point"]) > checkpoint.step
                    )
                    ep = info["episode"]
                    episodes.append(
                        dict(
                            base,
                            episode=len(episodes) + 1,
                            env_step=self.num_timesteps,
                            **{"return": f"{ep['r']:.2f}"},
                            length=int(ep["l"]),
                            wall_s=f"{time.time() - start:.1f}",
                        )
                    )
            if self.num_timesteps >= self.next_eval:
                point = (self.num_timesteps // eval_freq) * eval_freq
                evaluate(point, self.num_timesteps)
                self.next_eval = point + eval_freq
            return True

    if not evals:
        evaluate(0, 0)
    resumed = model.num_timesteps > 0
    model.learn(total_timesteps=budget - model.num_timesteps, callback=Recorder(), reset_num_timesteps=not resumed)
    if int(evals[-1]["env_step"]) != model.num_timesteps:
        evaluate(model.num_timesteps, model.num_timesteps)
    write_csv(out / f"{name}__episodes.csv", EPISODE_FIELDS, episodes)
    write_csv(out / f"{name}__eval.csv", EVAL_FIELDS, evals)  # written last: marks the run finished
    for path in (eval_partial, ep_partial):
        path.unlink(missing_ok=True)
    checkpoint.delete()
    return dict(job, wall_s=time.time() - start, episodes=len(episodes))


class Checkpoint:
    """A run's state at a rollout boundary after an episode end, so that a later call can continue it.

    Written as NAME.tmp, then swapped in for NAME (the previous one kept as NAME.old until the
    swap is done): a call killed at any moment leaves at least one complete checkpoint, the one
    whose state.json (written last) exists, and the next load promotes it back to NAME.
    """

    def __init__(self, path: Path, job: dict):
        self.path, self.job = path, job
        self.step = -1  # env step of the last checkpoint written or read

    def _variant(self, suffix: str) -> Path:
        return self.path.with_name(self.path.name + suffix)

    def current(self) -> Path | None:
        """The newest complete checkpoint folder, if any."""
        for folder in (self.path, self._variant(".tmp"), self._variant(".old")):
            if (folder / "state.json").exists():
                return folder
        return None

    def exists(self) -> bool:
        return self.current() is not None

    def run_settings(self) -> dict:
        """What must not change between the calls that make one run."""
        job = self.job
        settings = repr(sorted(hyperparams(job["algo"], job["env"]).items()))
        return dict(
            budget=job["budget"], eval_freq=job["eval_freq"], eval_episodes=job["eval_episodes"], settings=settings
        )

    def problem(self) -> str | None:
        """Why this call cannot continue the checkpoint (None: it can, or there is none)."""
        import json

        folder = self.current()
        if folder is None:
            return None
        if not self.job.get("resume", True):
            return f"{folder} holds a checkpoint of this run and --no-resume was given: delete it to start again"
        state = json.loads((folder / "state.json").read_text())
        for key, value in self.run_settings().items():
            if key not in state or state[key] == value:  # checkpoints of the first version lack some keys
                continue
            hint = ""
            if key == "budget" and state[key] < value:
                why_not = self.why_not_extendable(state["settings"])
                if why_not is None and self.job.get("extend"):
                    continue
                hint = f" (--extend cannot continue it: {why_not})" if why_not else " (--extend would continue it)"
            return (
                f"{folder} is a checkpoint of a run with {key} = {state[key]!r}, this call has {value!r}{hint}: "
                "run with the checkpoint's settings, or delete it to start again"
            )
        return None

    def why_not_extendable(self, settings: str) -> str | None:
        """Why a larger budget would change the run so far (None: it would not)."""
        if self.job["algo"] not in BDPI_ALGOS:
            return f"{self.job['algo']}'s exploration or clipping schedules run over the budget"
        if "lin_" in settings:
            return "its settings have a schedule, which runs over the budget"
        return None

    def save(
        self, model, evals: list[dict], episodes: list[dict], elapsed: float, eval_csv: Path, ep_csv: Path
    ) -> None:
        import json
        import pickle
        import random
        import shutil

        import torch as th

        # the curves first: they must hold everything up to the checkpoint's step
        write_csv(eval_csv, EVAL_FIELDS, evals)
        write_csv(ep_csv, EPISODE_FIELDS, episodes)
        tmp, old = self._variant(".tmp"), self._variant(".old")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        model.save(tmp / "model.zip")
        model.save_replay_buffer(tmp / "replay_buffer.pkl")
        rng = dict(torch=th.get_rng_state(), numpy=np.random.get_state(), python=random.getstate())
        with open(tmp / "rng.pkl", "wb") as f:
            pickle.dump(rng, f)
        state = dict(
            self.run_settings(),
            env_step=model.num_timesteps,
            episodes=len(episodes),
            evals=len(evals),
            elapsed_s=round(elapsed, 1),
        )
        (tmp / "state.json").write_text(json.dumps(state, indent=1) + "\n")  # last: marks it complete
        shutil.rmtree(old, ignore_errors=True)
        if self.path.exists():
            os.replace(self.path, old)
        os.replace(tmp, self.path)
        shutil.rmtree(old, ignore_errors=True)
        self.step = model.num_timesteps

    def load(self, cls, env, eval_csv: Path, ep_csv: Path):
        """(model, evals, episodes, elapsed wall seconds) as saved; the env reseeded."""
        import json
        import pickle
        import random
        import shutil

        import torch as th

        problem = self.problem()
        if problem:
            raise RuntimeError(problem)
        folder = self.current()
        if folder != self.path:  # a call was killed while swapping: promote the complete one
            shutil.rmtree(self.path, ignore_errors=True)
            os.replace(folder, self.path)
        state = json.loads((self.path / "state.json").read_text())
        if not (eval_csv.exists() and ep_csv.exists()):
            raise RuntimeError(f"{self.path} needs the run's partial curves {eval_csv.name} and {ep_csv.name}")
        evals = [r for r in read_csv(eval_csv) if int(r["env_step"]) <= state["env_step"]]
        episodes = [r for r in read_csv(ep_csv) if int(r["env_step"]) <= state["env_step"]]
        if (len(evals), len(episodes)) != (state["evals"], state["episodes"]):
            raise RuntimeError(f"{self.path}: the partial curves do not match the checkpoint (state.json)")
        for row in evals + episodes:  # --extend: the whole run is labelled with its new budget
            row["budget"] = self.job["budget"]
        model = cls.load(self.path / "model.zip", env=env, device="cpu")
        model.load_replay_buffer(self.path / "replay_buffer.pkl")
        with open(self.path / "rng.pkl", "rb") as f:
            rng = pickle.load(f)
        th.set_rng_state(rng["torch"])
        np.random.set_state(rng["numpy"])
        random.setstate(rng["python"])
        # load() reseeded the env and the action space with the run's seed, which would replay
        # the run's first initial states: a seed of their own for every resume
        model.env.seed(self.job["seed"] + model.num_timesteps)
        model.action_space.seed(self.job["seed"] + model.num_timesteps)
        self.step = state["env_step"]
        return model, evals, episodes, float(state["elapsed_s"])

    def delete(self) -> None:
        import shutil

        for folder in (self.path, self._variant(".tmp"), self._variant(".old")):
            shutil.rmtree(folder, ignore_errors=True)
        self._variant(".lock").unlink(missing_ok=True)
        try:
            self.path.parent.rmdir()  # the last one
        except OSError:
            pass

    def lock(self) -> bool:
        """Hold the run for this process (False: another call is running it)."""
        import fcntl

        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = open(self._variant(".lock"), "w")
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        return True


def checkpoint_of(job: dict) -> Checkpoint:
    return Checkpoint(Path(job["out"]) / "checkpoints" / run_name(job["algo"], job["env"], job["seed"]), job)


def finished_budget(job: dict) -> int | None:
    """The budget of the run's finished curves, None if it has none."""
    path = Path(job["out"]) / f"{run_name(job['algo'], job['env'], job['seed'])}__eval.csv"
    rows = read_csv(path) if path.exists() else []
    return int(rows[0]["budget"]) if rows else None


def finished(job: dict) -> bool:
    return finished_budget(job) == job["budget"]


# --------------------------------------------------------------------------- flags
def per_run_value(entries: list[str] | None, algo: str, env_id: str, default: int | None) -> int | None:
    """Entries 'N', 'ALGO=N', 'ENV=N' or 'ALGO:ENV=N'; the most specific one wins."""
    best, rank = default, -1
    for entry in entries or []:
        key, _, value = entry.rpartition("=")
        if not key:
            candidates = {"": 0}
        else:
            candidates = {f"{algo}:{env_id}": 3, env_id: 2, algo: 1}
        if key in candidates and candidates[key] > rank:
            best, rank = int(float(value)), candidates[key]
    return best


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=list(ENVS))
    p.add_argument("--algos", nargs="+", default=["bdpi", "dqn", "ppo"], choices=ALGOS)
    p.add_argument(
        "--seeds",
        nargs="+",
        default=["3"],
        help="seeds 0..N-1, same syntax as --steps (e.g. '3 bdpi:LunarLander-v3=1')",
    )
    p.add_argument(
        "--first-seed",
        type=int,
        default=0,
        help="run only seeds FIRST-SEED..N-1 of --seeds (e.g. to give one seed's run the cores)",
    )
    p.add_argument(
        "--steps",
        nargs="*",
        help="budget in env steps: N, ALGO=N, ENV=N or ALGO:ENV=N (most specific wins; default: the yml's n_timesteps)",
    )
    p.add_argument(
        "--eval-freq",
        nargs="*",
        default=["CartPole-v1=500", "LunarLander-v3=10000"],
        help="env steps between evaluations, same syntax as --steps",
    )
    p.add_argument("--eval-episodes", type=int, default=5)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--threads", type=int, default=1, help="torch threads per run")
    p.add_argument(
        "--no-resume", dest="resume", action="store_false", help="refuse to continue runs from their checkpoints"
    )
    p.add_argument(
        "--extend",
        action="store_true",
        help="continue checkpoints made with a smaller budget up to this call's (BDPI runs without schedules only)",
    )
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="folder for the CSVs")
    p.add_argument("--png", type=Path, default=DEFAULT_PNG)
    p.add_argument("--md", type=Path, default=DEFAULT_MD)
    p.add_argument("--report-only", action="store_true", help="only the plot and the table, from the CSVs")
    p.add_argument(
        "--note",
        action="append",
        default=[],
        help="a line for the table file's notes (repeatable), after those in --out's sample_efficiency_notes.md",
    )
    args = p.parse_args(argv)
    if args.first_seed < 0:
        p.error(f"--first-seed must be >= 0, got {args.first_seed}")
    return args


# --------------------------------------------------------------------------- report
def load_runs(out: Path) -> dict:
    """{(algo, env): {seed: dict(eval=rows, episodes=rows, partial=bool)}}, finished runs preferred."""
    runs: dict = {}
    for path in sorted(glob.glob(str(out / "sample_efficiency__*__eval*.csv"))):
        partial = path.endswith(".partial.csv")
        rows = read_csv(Path(path))
        if not rows:
            continue
        key, seed = (rows[0]["algo"], rows[0]["env"]), int(rows[0]["seed"])
        if not partial or seed not in runs.get(key, {}):
            ep_path = Path(path.replace("__eval", "__episodes"))
            episodes = read_csv(ep_path) if ep_path.exists() else []
            runs.setdefault(key, {})[seed] = dict(eval=rows, episodes=episodes, partial=partial)
    return runs


def eval_curve(seed_runs: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Eval points common to every seed: (points, mean over seeds, std over seeds, n seeds)."""
    per_seed = [{int(r["eval_point"]): float(r["mean_return"]) for r in run["eval"]} for run in seed_runs.values()]
    points = sorted(set.intersection(*(set(d) for d in per_seed)))
    values = np.array([[d[p] for p in points] for d in per_seed])
    return np.array(points), values.mean(0), values.std(0), len(per_seed)


def episode_curve(seed_runs: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Training return (running mean over EPISODE_WINDOW episodes) against episode index,
    over the episodes every seed reached: (episode, mean over seeds, std over seeds)."""
    series = [np.array([float(r["return"]) for r in run["episodes"]]) for run in seed_runs.values()]
    n = min(len(s) for s in series)
    if n == 0:
        return np.array([]), np.array([]), np.array([])
    smooth = []
    for s in series:
        c = np.cumsum(np.insert(s[:n], 0, 0.0))
        idx = np.arange(1, n + 1)
        lo = np.maximum(idx - EPISODE_WINDOW, 0)
        smooth.append((c[idx] - c[lo]) / (idx - lo))
    smooth = np.array(smooth)
    return np.arange(1, n + 1), smooth.mean(0), smooth.std(0)


def make_plot(runs: dict, envs: list[str], png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(envs), figsize=(6.5 * len(envs), 8.5), squeeze=False)
    for col, env_id in enumerate(envs):
        ax_s, ax_e = axes[0, col], axes[1, col]
        for algo in ALGOS:
            seed_runs = runs.get((algo, env_id))
            if not seed_runs:
                continue
            partial = any(r["partial"] for r in seed_runs.values())
            label = f"{algo} ({len(seed_runs)} seed{'s' if len(seed_runs) > 1 else ''}{', partial' if partial else ''})"
            pts, mean, std, _ = eval_curve(seed_runs)
            ax_s.plot(pts, mean, color=COLORS[algo], label=label, marker="." if len(pts) < 40 else None)
            ax_s.fill_between(pts, mean - std, mean + std, color=COLORS[algo], alpha=0.2)
            ep, emean, estd = episode_curve(seed_runs)
            if len(ep):
                ax_e.plot(ep, emean, color=COLORS[algo], label=label)
                ax_e.fill_between(ep, emean - estd, emean + estd, color=COLORS[algo], alpha=0.2)
        ax_s.set_title(f"{env_id}: deterministic evaluation return")
        ax_s.set_xlabel("env steps")
        ax_s.set_xscale("symlog", linthresh=1000)
        right = ax_s.get_xlim()[1]
        ax_s.set_xticks([0] + [10**k for k in range(3, 7) if 10**k <= right])  # no crowding near 0
        ax_e.set_title(f"{env_id}: training return (mean of last {EPISODE_WINDOW} episodes)")
        ax_e.set_xlabel("training episodes")
        for ax in (ax_s, ax_e):
            ax.set_ylabel("return (mean ± std over seeds)")
            ax.grid(alpha=0.3)
            ax.legend(loc="best", fontsize=8)
        if env_id in SOLVED:
            for ax in (ax_s, ax_e):
                ax.axhline(SOLVED[env_id], color="k", ls=":", lw=1)
        if env_id == "LunarLander-v3":  # early crashes go far below -500: keep the learning part readable
            for ax in (ax_s, ax_e):
                ax.set_ylim(bottom=max(ax.get_ylim()[0], -600))
        if env_id in EPISODE_TARGET:
            ax_e.axhline(EPISODE_TARGET[env_id], color="k", ls=":", lw=1)
            ax_e.axvline(EPISODE_MARK[env_id], color="k", ls=":", lw=1)
        if env_id in EPISODE_AXIS:  # around the mark, not the longest curve
            ax_e.set_xlim(0, EPISODE_AXIS[env_id])
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)


def summarize(algo: str, env_id: str, seed_runs: dict) -> dict:
    finals = [float(run["eval"][-1]["mean_return"]) for run in seed_runs.values()]
    steps = [int(run["eval"][-1]["env_step"]) for run in seed_runs.values()]
    n_eps = [len(run["episodes"]) for run in seed_runs.values()]
    walls = [float(run["eval"][-1]["wall_s"]) for run in seed_runs.values()]
    budgets = sorted({int(run["eval"][0]["budget"]) for run in seed_runs.values()})
    partial = [s for s, r in seed_runs.items() if r["partial"]]
    s = dict(
        algo=algo,
        env=env_id,
        seeds=sorted(seed_runs),
        partial=partial,
        budgets=budgets,
        steps=steps,
        final=(np.mean(finals), np.std(finals)),
        episodes=np.mean(n_eps),
        wall=np.mean(walls),
        solved=None,
        solved_seeds=None,
        mark=None,
    )
    if env_id in SOLVED:
        pts, mean, _, _ = eval_curve(seed_runs)
        hit = np.nonzero((mean >= SOLVED[env_id]) & (pts > 0))[0]  # not the untrained policy at step 0
        s["solved"] = int(pts[hit[0]]) if len(hit) else None
        per_seed = []
        for run in seed_runs.values():
            first = [
                int(r["eval_point"])
                for r in run["eval"]
                if float(r["mean_return"]) >= SOLVED[env_id] and int(r["eval_point"]) > 0
            ]
            per_seed.append(first[0] if first else None)
        s["solved_seeds"] = per_seed
    if env_id in EPISODE_MARK:
        mark = EPISODE_MARK[env_id]
        vals = []
        for run in seed_runs.values():
            rets = [float(r["return"]) for r in run["episodes"]]
            if len(rets) >= mark:
                vals.append(np.mean(rets[mark - EPISODE_WINDOW : mark]))
        s["mark"] = (np.mean(vals), np.std(vals), len(vals)) if vals else None
    return s


def fmt_solved(s: dict) -> str:
    if s["solved_seeds"] is None:
        return "–"
    first = f"{s['solved']:,}" if s["solved"] is not None else f"not within {max(s['steps']):,}"
    seeds = ", ".join(f"{v:,}" if v is not None else "never" for v in s["solved_seeds"])
    return f"{first} (per seed: {seeds})"


def fmt_mark(s: dict, env_id: str) -> str:
    if env_id not in EPISODE_MARK:
        return "–"
    if s["mark"] is None:
        return f"not reached ({s['episodes']:.0f} episodes on average)"
    mean, std, n = s["mark"]
    return f"{mean:.1f} ± {std:.1f} ({n} seed{'s' if n > 1 else ''})"


def settings_text(algo: str, env_id: str) -> str:
    try:
        params = hyperparams(algo, env_id)
    except KeyError:
        return "?"
    params.pop("policy", None)
    params["n_timesteps"] = f"{float(params.get('n_timesteps', 0)):.0f} (yml; the run's budget is in the table)"
    return ", ".join(f"{k}={v}" for k, v in params.items())


def fmt_list(values: list) -> str:
    return "[" + ", ".join(f"{v:,}" if v is not None else "never" for v in values) + "]"


def targets(summaries: dict, summaries_runs: dict) -> list[str]:
    lines = []
    # CartPole: solved in fewer env steps than the zoo's DQN, read two ways
    dqn = summaries.get(("dqn", "CartPole-v1"))
    for algo in BDPI_ALGOS:
        s = summaries.get((algo, "CartPole-v1"))
        if s is None and algo in VARIANTS:
            continue
        name = f"`{algo}`" + (" (shipped defaults)" if algo == "bdpi" else f" ({VARIANTS[algo]})")
        head = f"- CartPole-v1, {name} solved (eval return ≥ 475) in fewer env steps than the zoo's DQN"
        if s is None or dqn is None:
            lines.append(head + ": **not measured**.")
            continue
        # (a) per seed: the first evaluation point of each seed with a mean return >= 475
        mine = [v for v in s["solved_seeds"] if v is not None]
        theirs = [v for v in dqn["solved_seeds"] if v is not None]
        seeds_txt = (
            f"{algo} seeds first at {fmt_list(s['solved_seeds'])}, DQN seeds at "
            f"{fmt_list(dqn['solved_seeds'])} env steps"
        )
        if len(mine) < len(s["solved_seeds"]):
            verdict = "**not met**" if mine else "**not met** (no seed solved)"
        elif not theirs or max(mine) < min(theirs):
            verdict = "**met**, every seed before any DQN seed"
        elif np.median(mine) < np.median(theirs) and len(theirs) == len(dqn["solved_seeds"]):
            verdict = "**met** on the median seed"
        else:
            verdict = "**not met**"
        lines.append(
            head + f", (a) seed by seed: {verdict}: {seeds_txt} ({len(s['seeds'])} vs {len(dqn['seeds'])} seeds)."
        )
        # (b) on the mean curve: the first evaluation point where the mean over seeds is >= 475
        if s["solved"] is None:
            pts, mean, _, _ = eval_curve(summaries_runs[(algo, "CartPole-v1")])
            verdict = (
                f"**not met** within the {max(s['steps']):,}-step budget: the mean over seeds peaks at "
                f"{mean.max():.1f} (at {int(pts[mean.argmax()]):,} steps) and ends at {s['final'][0]:.1f}, "
                "because a solved seed does not stay at 500 in every evaluation"
            )
        elif dqn["solved"] is None or s["solved"] < dqn["solved"]:
            dqn_txt = f"{dqn['solved']:,}" if dqn["solved"] is not None else f"not within {max(dqn['steps']):,}"
            verdict = f"**met**: {algo} at {s['solved']:,} env steps, DQN at {dqn_txt}"
        else:
            verdict = f"**not met**: {algo} at {s['solved']:,} env steps, DQN at {dqn['solved']:,}"
        dqn_txt = f"{dqn['solved']:,}" if dqn["solved"] is not None else "never"
        lines.append(f"  (b) on the mean over seeds: {verdict} (DQN's mean curve first ≥ 475 at {dqn_txt}).")
    for algo in BDPI_ALGOS:
        s = summaries.get((algo, "LunarLander-v3"))
        if s is None and algo in VARIANTS:
            continue
        name = f"`{algo}`" + (" (shipped ECML settings)" if algo == "bdpi" else f" ({VARIANTS[algo]})")
        head = f"- LunarLander-v3, {name} mean training return ≥ +150 by 300 episodes"
        if s is None:
            lines.append(head + ": **not measured**.")
            continue
        mark, goal, n_seeds = EPISODE_MARK["LunarLander-v3"], EPISODE_TARGET["LunarLander-v3"], len(s["seeds"])
        wanted = max(3, n_seeds)  # the target asks for at least 3 seeds
        # (a) at episode 300: the mean of episodes 291-300, over the seeds that got there
        if s["mark"] is None:
            reading = (
                f"**not measured** (partial: {s['episodes']:.0f} episodes on average within "
                f"{max(s['steps']):,} env steps, {n_seeds} seed(s); last eval {s['final'][0]:.1f})"
            )
        else:
            mean, _, n = s["mark"]
            reading = "**met**" if mean >= goal else "**not met**"
            if n < wanted:
                reading += f" so far, provisional ({n} of {wanted} seeds reached episode {mark})"
            reading += f": {mean:.1f} ({n} seed(s))"
        lines.append(head + f", (a) at episode {mark} (episodes {mark - EPISODE_WINDOW + 1}–{mark}): {reading}.")
        # (b) on the mean curve: the first episode <= 300 where the mean over seeds of the
        # running mean of EPISODE_WINDOW training returns reaches the goal
        eps, mean, _ = episode_curve(summaries_runs[(algo, "LunarLander-v3")])
        hit = np.nonzero((mean >= goal) & (eps >= EPISODE_WINDOW) & (eps <= mark))[0]
        common = int(eps[-1]) if len(eps) else 0
        if len(hit):
            reading = f"**met**: first at episode {int(eps[hit[0]])}"
        elif common >= mark:
            reading = f"**not met**: the curve peaks at {mean[:mark].max():.1f} within {mark} episodes"
        else:
            peak = f", peak {mean.max():.1f}" if len(mean) else ""
            if s["partial"]:
                reading = f"**not measured** (not yet within the {common} episodes every seed reached{peak})"
            else:  # the budgets ended first
                reading = f"**not reached** within the budgets ({common} episodes every seed reached{peak})"
        if n_seeds < wanted:
            reading += f", provisional ({n_seeds} of {wanted} seeds)"
        lines.append(
            f"  (b) on the mean curve (running mean of {EPISODE_WINDOW} episodes, mean over seeds, "
            f"the episodes every seed reached): {reading}."
        )
    return lines


def write_report(args: argparse.Namespace) -> None:
    import stable_baselines3
    import torch

    runs = load_runs(args.out)
    log = args.out / "sample_efficiency_invocations.csv"
    invocations = read_csv(log) if log.exists() else []
    envs = [e for e in ENVS if any(k[1] == e for k in runs)] + sorted({k[1] for k in runs} - set(ENVS))
    make_plot(runs, envs, args.png)
    summaries = {k: summarize(*k, v) for k, v in runs.items()}
    total_run_s = sum(float(r["eval"][-1]["wall_s"]) for v in runs.values() for r in v.values())
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        cpu = platform.processor() or "?"
    lines = [
        "<!-- Made by benchmarks/sample_efficiency.py; included by docs/benchmarks.md (under its "
        "'Sample efficiency' heading). Do not edit by hand. -->",
        "",
        "![sample efficiency](_static/sample_efficiency.png)",
        "",
        "Top: deterministic evaluation return (separate env, "
        f"{args.eval_episodes} episodes per point) against env steps. Bottom: training return (Monitor, mean of "
        f"the last {EPISODE_WINDOW} episodes) against training episodes, over the episodes every seed reached. "
        "Lines are the mean over seeds, bands ± one standard deviation over seeds. The env-step axis is linear up "
        "to 1,000 and logarithmic above; LunarLander's return axis is cut at −600 (early crashes go lower) and "
        f"its episode axis at {EPISODE_AXIS['LunarLander-v3']:,} (PPO's curve goes on beyond).",
        "",
        "### Targets",
        "",
        *targets(summaries, runs),
        "",
        "### Table",
        "",
        "| algo | env | seeds | budget (env steps) | training episodes (mean) | final eval return | "
        "first env step with mean eval ≥ 475 | mean training return at episode 300 (eps 291–300) | wall per run (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for env_id in envs:
        for algo in ALGOS:
            s = summaries.get((algo, env_id))
            if s is None:
                continue
            seeds = ", ".join(str(x) for x in s["seeds"])
            if s["partial"]:
                seeds += f" (partial: {', '.join(str(x) for x in s['partial'])}, stopped at {min(s['steps']):,})"
            budget = "/".join(f"{b:,}" for b in s["budgets"])
            lines.append(
                f"| {algo} | {env_id} | {seeds} | {budget} | {s['episodes']:.0f} | "
                f"{s['final'][0]:.1f} ± {s['final'][1]:.1f} | {fmt_solved(s)} | {fmt_mark(s, env_id)} | "
                f"{s['wall']:.0f} |"
            )
    lines += [
        "",
        "Final eval return: the last evaluation point of each seed (mean over its episodes), then mean ± std "
        "over seeds. First env step: the first evaluation point at which the mean over seeds reaches 475 (its "
        "resolution is the evaluation interval; the untrained policy at step 0 does not count, a deterministic "
        "random network sometimes balances CartPole); per seed in brackets. Wall per run includes the evaluations.",
        "",
        "### Settings",
        "",
        "- `dqn`, `ppo`: rl-zoo3's tuned entries (installed `rl_zoo3/hyperparams/{dqn,ppo}.yml`), schedules "
        "converted with rl-zoo3's `ExperimentManager._preprocess_schedules`; a `lin_` schedule runs linearly over "
        "the budget of the run (so over the capped budget where the budget is below the zoo's n_timesteps).",
        "- `bdpi`: this project's `hyperparams/bdpi.yml` as shipped.",
        *(f"- `{name}`: the `bdpi` entry with {changes}." for name, changes in VARIANTS.items()),
        "",
    ]
    for env_id in envs:
        for algo in ALGOS:
            if (algo, env_id) in summaries:
                lines.append(f"- `{algo}` on {env_id}: {settings_text(algo, env_id)}")
    lines += [
        "",
        "### How it was run",
        "",
        "- Commands (`benchmarks/results/sample_efficiency_invocations.csv`; a later call skips the runs an "
        "earlier one finished):",
        *[
            f"  - `{r['command']}` ({r['started']}, {r['runs']} runs, "
            + (f"wall time {float(r['wall_s']) / 60:.1f} min)" if r["wall_s"] else "stopped before the end)")
            for r in invocations
        ],
        f"- Machine: {cpu}, {os.cpu_count()} cores, no GPU; Python {platform.python_version()}, torch "
        f"{torch.__version__} (1 thread per run unless the command says --threads), "
        f"stable-baselines3 {stable_baselines3.__version__}, "
        f"{', '.join(sorted({r['jobs'] for r in invocations})) or args.jobs} runs at once.",
        f"- Wall time of the invocations that ran to the end: "
        f"{sum(float(r['wall_s']) for r in invocations if r['wall_s']) / 60:.1f} min.",
        f"- Sum of the per-run wall times over all runs in the table: {total_run_s / 60:.1f} min.",
        "- Raw data: `benchmarks/results/sample_efficiency__*__eval.csv` (one row per evaluation point) and "
        "`...__episodes.csv` (one row per training episode); `...partial.csv` marks a run that was stopped.",
    ]
    # Notes on how the measurement went live in a file, so that regenerating the table keeps them
    notes_file = args.out / "sample_efficiency_notes.md"
    notes = notes_file.read_text().strip().splitlines() if notes_file.exists() else []
    notes += [f"- {n}" for n in args.note]
    if notes:
        source = f"(kept in `{notes_file.name}` next to the CSVs)" if notes_file.exists() else None
        lines += ["", "### Notes", "", source, *notes]
    args.md.parent.mkdir(parents=True, exist_ok=True)
    args.md.write_text("\n".join(line for line in lines if line is not None) + "\n")
    print(f"wrote {args.png} and {args.md}")


# --------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    command = "python benchmarks/sample_efficiency.py " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    args.out.mkdir(parents=True, exist_ok=True)
    start = time.time()
    if not args.report_only:
        jobs = []
        for env_id in args.envs:
            for algo in args.algos:
                _, _, default_steps = model_kwargs(algo, env_id)
                budget = per_run_value(args.steps, algo, env_id, default_steps)
                eval_freq = per_run_value(args.eval_freq, algo, env_id, 10_000)
                for seed in range(args.first_seed, per_run_value(args.seeds, algo, env_id, 3)):
                    job = dict(
                        algo=algo,
                        env=env_id,
                        seed=seed,
                        budget=budget,
                        eval_freq=eval_freq,
                        eval_episodes=args.eval_episodes,
                        out=str(args.out),
                        threads=args.threads,
                        resume=args.resume,
                        extend=args.extend,
                    )
                    done = finished_budget(job)
                    if done == budget:
                        print(f"skip {algo} {env_id} s{seed}: finished with budget {budget}")
                    elif args.extend and done is not None and done < budget:
                        print(
                            f"skip {algo} {env_id} s{seed}: finished with budget {done:,}, which cannot be "
                            "extended (a finished run's checkpoint is gone); delete its CSVs to run it again"
                        )
                    else:
                        jobs.append(job)
        # env by env in --envs order (the first env's comparison is complete first if a call is stopped),
        # within an env the longest first (rough env steps/s on one core), so that short runs fill the gaps
        jobs.sort(key=lambda j: (args.envs.index(j["env"]), -j["budget"] / RATE.get((j["algo"], j["env"]), 1000.0)))
        problems = [problem for job in jobs if (problem := checkpoint_of(job).problem())]
        if problems:  # before any run starts: a run failing in the pool would stop the others
            sys.exit("cannot continue these runs:\n" + "\n".join(f"- {problem}" for problem in problems))
        log = args.out / "sample_efficiency_invocations.csv"
        invocations = read_csv(log) if log.exists() else []
        row = dict(
            started=time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(start)),
            command=command,
            jobs=args.jobs,
            runs=len(jobs),
            wall_s="",
        )  # wall_s stays empty if the call is stopped
        write_csv(log, INVOCATION_FIELDS, invocations + [row])
        if jobs:
            with mp.get_context("spawn").Pool(args.jobs, maxtasksperchild=1) as pool:
                for res in pool.imap_unordered(train_one, jobs):
                    run = f"{res['algo']} {res['env']} s{res['seed']}"
                    if "skipped" in res:
                        print(f"skip {run}: {res['skipped']}", flush=True)
                    else:
                        print(f"done {run}: {res['wall_s']:.0f} s, {res['episodes']} episodes", flush=True)
        row["wall_s"] = f"{time.time() - start:.0f}"
        # re-read: calls running at the same time each added their own row since
        invocations = [r for r in read_csv(log) if (r["started"], r["command"]) != (row["started"], row["command"])]
        write_csv(log, INVOCATION_FIELDS, invocations + [row])
    write_report(args)


if __name__ == "__main__":
    main()
