"""Sample efficiency: BDPI against SB3 DQN and PPO (rl-zoo3's tuned hyperparameters).

    python benchmarks/sample_efficiency.py                       # every algo on both envs, 3 seeds
    python benchmarks/sample_efficiency.py --envs CartPole-v1 --algos bdpi dqn \\
        --steps bdpi:CartPole-v1=8000 CartPole-v1=50000 --eval-freq CartPole-v1=500 --jobs 2
    python benchmarks/sample_efficiency.py --envs LunarLander-v3 --algos bdpi --finish
    python benchmarks/sample_efficiency_report.py                # plot and table from the CSVs

Each (algo, env, seed) is one job, ``train_one(job)``, run in its own process (at most
``--jobs`` at once, ``--threads`` torch threads each; with ``--cluster ADDRESS``, on the workers
of a Dask cluster, see docs/scaling.md: ``--out`` and this script must then lie on a filesystem
that the workers share at the same path). The processes are run by ``sb3_bdpi.experiments.grid``,
which prints what is queued, running, done or failed, each with its log,
``--out``/logs/NAME-BUDGET/train.log. Every ``--eval-freq`` env steps the
deterministic policy is evaluated on a separate env for ``--eval-episodes`` episodes; every
training episode (Monitor) is recorded with its env step. Per run, two CSVs go to ``--out``:
``sample_efficiency__ALGO__ENV__sSEED__eval.csv`` (one row per evaluation point) and
``...__episodes.csv`` (one row per training episode). While a run is going they are
``...partial.csv``; the final ``__eval.csv``, written last, marks the run finished, and a later
call with the same budget skips it.

Checkpoints: off-policy runs on one env (BDPI, DQN) save their state (model with its
optimizers, replay buffer, torch/numpy/random RNG states; the curves so far are the partial
CSVs) under ``--out``/checkpoints/NAME once per evaluation point, at the first rollout
boundary after an episode end: for BDPI (train_freq 1) the step after the episode's last
transition; for DQN up to train_freq steps into the next episode (steps then kept in the buffer
while that episode is cut at a resume). A later call with the same budget, evaluation settings
and hyperparameters continues the run (checked before any run starts). A resume starts a fresh
episode and reseeds the training env and action space with seed + env step, so a resumed run is
not bit-identical to an uninterrupted one. ``--extend`` continues a checkpoint up to a larger
budget (BDPI runs without a schedule only: a schedule runs over the budget); the rows so far are
relabelled with the new budget. ``--finish`` ends the selected runs at their checkpoints (for a
run that has what it was run for before its budget): the curves up to the checkpoint become the
final CSVs, whose last env step then lies below the budget, and the checkpoint is deleted. A run
that reaches its budget deletes its checkpoint itself.

Hyperparameters: ``dqn`` and ``ppo`` read rl-zoo3's own ``hyperparams/{dqn,ppo}.yml``
(installed package), ``bdpi`` this project's ``hyperparams/bdpi.yml`` as shipped, and the
entries of ``VARIANTS`` the ``bdpi`` entry with some settings changed. Schedules
(``lin_0.001``) go through rl-zoo3's ``ExperimentManager._preprocess_schedules`` (linear over the
budget of the run), ``policy_kwargs`` strings are evaluated as the zoo does, ``n_envs`` is
honoured (env steps are summed over the envs, as ``num_timesteps`` is).

After the runs, ``sample_efficiency_report.py`` writes the plot (``docs/_static/sample_efficiency.png``)
and the table (``docs/_bench_sample_efficiency.md``) from every CSV in ``--out``; for another
``--out`` than ``benchmarks/results``, into that folder.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import shlex
import shutil
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from sb3_bdpi.experiments import grid

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "benchmarks" / "results"

# the ``bdpi`` entry with some settings changed (the name is the algo in the CSVs and the plot)
VARIANTS = {
    # the paper's actor update (the shipped entries use the joint one)
    "bdpi-sequential": dict(actor_update="sequential"),
    # about 5x cheaper per env step, with the settings its runs were made with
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
EPISODE_FIELDS = ["algo", "env", "seed", "budget", "episode", "env_step", "return", "length", "wall_s"]
INVOCATION_FIELDS = ["started", "command", "jobs", "runs", "wall_s", "machine"]
INVOCATIONS = "sample_efficiency_invocations.csv"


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


# --------------------------------------------------------------------------- files of a run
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


class Curves:
    """A run's two CSVs: partial while it goes, final (the eval CSV written last) once it is done."""

    def __init__(self, job: dict):
        stem = Path(job["out"]) / run_name(job["algo"], job["env"], job["seed"])
        self.eval, self.eval_partial = Path(f"{stem}__eval.csv"), Path(f"{stem}__eval.partial.csv")
        self.episodes, self.episodes_partial = Path(f"{stem}__episodes.csv"), Path(f"{stem}__episodes.partial.csv")

    def write_partial(self, evals: list[dict], episodes: list[dict]) -> None:
        write_csv(self.eval_partial, EVAL_FIELDS, evals)
        write_csv(self.episodes_partial, EPISODE_FIELDS, episodes)

    def read_partial(self, up_to_step: int) -> tuple[list[dict], list[dict]]:
        """The partial rows up to an env step (those after a checkpoint are not continued)."""
        if not (self.eval_partial.exists() and self.episodes_partial.exists()):
            raise RuntimeError(
                f"the run's partial curves {self.eval_partial.name} and {self.episodes_partial.name} are missing"
            )
        evals = [r for r in read_csv(self.eval_partial) if int(r["env_step"]) <= up_to_step]
        episodes = [r for r in read_csv(self.episodes_partial) if int(r["env_step"]) <= up_to_step]
        return evals, episodes

    def write_final(self, evals: list[dict], episodes: list[dict]) -> None:
        write_csv(self.episodes, EPISODE_FIELDS, episodes)
        write_csv(self.eval, EVAL_FIELDS, evals)  # written last: marks the run finished
        self.eval_partial.unlink(missing_ok=True)
        self.episodes_partial.unlink(missing_ok=True)

    def finished_budget(self) -> int | None:
        """The budget of the run's final curves, None if it has none."""
        rows = read_csv(self.eval) if self.eval.exists() else []
        return int(rows[0]["budget"]) if rows else None


class Checkpoint:
    """A run's state at a rollout boundary after an episode end, so that a later call can continue it.

    Written as NAME.tmp, then swapped in for NAME (the previous one kept as NAME.old until the
    swap is done): a call killed at any moment leaves at least one complete checkpoint, the one
    whose state.json (written last) exists, and the next load promotes it back to NAME.
    """

    def __init__(self, job: dict):
        self.job = job
        self.path = Path(job["out"]) / "checkpoints" / run_name(job["algo"], job["env"], job["seed"])
        self.step = -1  # env step of the last checkpoint written or read

    def _variant(self, suffix: str) -> Path:
        return self.path.with_name(self.path.name + suffix)

    def current(self) -> Path | None:
        """The newest complete checkpoint folder, if any."""
        for folder in (self.path, self._variant(".tmp"), self._variant(".old")):
            if (folder / "state.json").exists():
                return folder
        return None

    def run_settings(self) -> dict:
        """What must not change between the calls that make one run."""
        job = self.job
        settings = repr(sorted(hyperparams(job["algo"], job["env"]).items()))
        return dict(
            budget=job["budget"], eval_freq=job["eval_freq"], eval_episodes=job["eval_episodes"], settings=settings
        )

    def problem(self) -> str | None:
        """Why this call cannot continue the checkpoint (None: it can, or there is none)."""
        folder = self.current()
        if folder is None:
            return None
        state = json.loads((folder / "state.json").read_text())
        for key, value in self.run_settings().items():
            if state[key] == value:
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

    def save(self, model, evals: list[dict], episodes: list[dict], elapsed: float, curves: Curves) -> None:
        import pickle
        import random

        import torch as th

        curves.write_partial(evals, episodes)  # first: they must hold everything up to the checkpoint's step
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

    def state(self) -> dict:
        """The checkpoint's state.json, after promoting the complete folder of a killed swap to NAME."""
        folder = self.current()
        if folder is None:
            raise RuntimeError(f"{self.path}: no checkpoint")
        if folder != self.path:
            shutil.rmtree(self.path, ignore_errors=True)
            os.replace(folder, self.path)
        return json.loads((self.path / "state.json").read_text())

    def curves(self, curves: Curves) -> tuple[list[dict], list[dict], dict]:
        """(evals, episodes, state): the partial curves up to the checkpoint, checked against it."""
        state = self.state()
        evals, episodes = curves.read_partial(state["env_step"])
        if (len(evals), len(episodes)) != (state["evals"], state["episodes"]):
            raise RuntimeError(f"{self.path}: the partial curves do not match the checkpoint (state.json)")
        return evals, episodes, state

    def load(self, cls, env, curves: Curves):
        """(model, evals, episodes, elapsed wall seconds) as saved; the env reseeded."""
        import pickle
        import random

        import torch as th

        problem = self.problem()
        if problem:
            raise RuntimeError(problem)
        evals, episodes, state = self.curves(curves)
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


# --------------------------------------------------------------------------- one run
def train_one(job: dict) -> dict:
    """Train one (algo, env, seed) to its budget, from its checkpoint if it has one.

    ``job``: algo, env, seed, budget, eval_freq, eval_episodes, out (folder of the CSVs),
    threads, extend. Self-contained (it may run in any process on a machine that sees ``out``);
    returns the job with ``wall_s`` and ``episodes``, or with ``skipped`` (the reason).
    """
    import torch as th

    th.set_num_threads(job.get("threads", 1))
    warnings.filterwarnings("ignore", category=UserWarning)
    warnings.filterwarnings("ignore", category=DeprecationWarning)
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    algo, env_id, seed, budget = job["algo"], job["env"], job["seed"], job["budget"]
    eval_freq, n_eval = job["eval_freq"], job["eval_episodes"]
    tag = f"[{algo} {env_id} s{seed}]"
    curves, checkpoint = Curves(job), Checkpoint(job)
    start = time.time()
    if not checkpoint.lock():
        return dict(job, skipped="another call is running it")
    if curves.finished_budget() == budget:  # by another call, while this one waited
        return dict(job, skipped="finished by another call")
    kwargs, n_envs, _ = model_kwargs(algo, env_id)
    policy = kwargs.pop("policy")
    env = make_vec_env(env_id, n_envs=n_envs, seed=seed)
    eval_env = make_vec_env(env_id, n_envs=1, seed=seed + 10_000)
    base = dict(algo=algo, env=env_id, seed=seed, budget=budget)
    evals: list[dict] = []
    episodes: list[dict] = []
    checkpointing = n_envs == 1 and algo != "ppo"
    if checkpointing and checkpoint.current() is not None:  # main() checked that it can be continued
        model, evals, episodes, elapsed = checkpoint.load(algo_class(algo), env, curves)
        start -= elapsed  # wall_s continues from the checkpoint (the time between calls is not counted)
        print(f"{tag} resumed at step {model.num_timesteps}, {len(episodes)} episodes", flush=True)
    else:
        model = algo_class(algo)(policy, env, seed=seed, verbose=0, device="cpu", **kwargs)

    def evaluate(point: int, step: int) -> None:
        mean, std = evaluate_policy(model, eval_env, n_eval_episodes=n_eval, deterministic=True)
        wall = time.time() - start
        evals.append(
            dict(
                base,
                eval_point=point,
                env_step=step,
                episodes=len(episodes),
                mean_return=f"{mean:.2f}",
                std_return=f"{std:.2f}",
                wall_s=f"{wall:.1f}",
            )
        )
        curves.write_partial(evals, episodes)
        print(
            f"{tag} step {step:>7d}  episodes {len(episodes):>5d}  eval {mean:8.2f} +- {std:6.2f}  ({wall:.0f} s)",
            flush=True,
        )

    class Recorder(BaseCallback):
        next_eval = int(evals[-1]["eval_point"]) + eval_freq if evals else eval_freq
        checkpoint_due = False

        def _on_rollout_start(self) -> None:
            # here the last episode's final transition is in the buffer and trained on
            if self.checkpoint_due:
                checkpoint.save(model, evals, episodes, time.time() - start, curves)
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
    curves.write_final(evals, episodes)
    checkpoint.delete()
    return dict(job, wall_s=time.time() - start, episodes=len(episodes))


def finish_at_checkpoint(job: dict) -> str:
    """End a run at its checkpoint: its curves up to there become final, the checkpoint goes."""
    checkpoint = Checkpoint(job)
    if checkpoint.current() is None:
        return "no checkpoint"
    if not checkpoint.lock():
        return "another call is running it"
    evals, episodes, state = checkpoint.curves(Curves(job))
    Curves(job).write_final(evals, episodes)
    checkpoint.delete()
    return f"finished at env step {state['env_step']:,} ({len(episodes)} episodes, budget {state['budget']:,})"


# --------------------------------------------------------------------------- many runs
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
    p.add_argument("--seeds", nargs="+", default=["3"], help="seeds 0..N-1, same syntax as --steps")
    p.add_argument("--first-seed", type=int, default=0, help="run only seeds FIRST-SEED..N-1 of --seeds")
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
    p.add_argument("--jobs", type=int, default=2, help="runs in parallel (here)")
    p.add_argument("--cluster", default=None, metavar="ADDRESS", help="run on this Dask scheduler (docs/scaling.md)")
    p.add_argument("--one", default=None, help=argparse.SUPPRESS)  # one job (JSON): what each grid process runs
    p.add_argument("--threads", type=int, default=1, help="torch threads per run")
    p.add_argument("--extend", action="store_true", help="continue checkpoints made with a smaller budget")
    p.add_argument("--finish", action="store_true", help="end the selected runs at their checkpoints (no training)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="folder for the CSVs")
    args = p.parse_args(argv)
    if args.first_seed < 0:
        p.error(f"--first-seed must be >= 0, got {args.first_seed}")
    return args


def make_jobs(args: argparse.Namespace) -> list[dict]:
    """The selected runs that are not finished with this budget, in the order to run them."""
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
                    extend=args.extend,
                )
                done = Curves(job).finished_budget()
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
    return jobs


def machine() -> str:
    import stable_baselines3
    import torch

    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        cpu = platform.processor() or "?"
    return (
        f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, torch {torch.__version__}, "
        f"stable-baselines3 {stable_baselines3.__version__}"
    )


def grid_job(job: dict) -> grid.Job:
    """The grid job of a run: this script with ``--one``, logging to ``out``/logs/NAME-BUDGET."""
    job = dict(job, out=str(Path(job["out"]).resolve()))  # the same on every worker of a cluster
    folder = Path(job["out"]) / "logs" / f"{run_name(job['algo'], job['env'], job['seed'])}-{job['budget']}"
    name = f"{job['algo']} {job['env']} s{job['seed']}"
    return grid.Job(name, folder, [str(Path(__file__).resolve()), "--one", json.dumps(job)])


def run_one(job: dict) -> None:
    """``--one``: train one run in this process; exit with an error if another call has it."""
    res = train_one(job)
    if "skipped" in res:
        sys.exit(f"skipped: {res['skipped']}")
    print(f"done: {res['wall_s']:.0f} s, {res['episodes']} episodes", flush=True)


def run_jobs(jobs: list[dict], n_jobs: int, command: str, log: Path, cluster: str | None = None) -> list[grid.Job]:
    """Run the jobs as a grid (here or on ``cluster``), each call logged in the invocations CSV."""
    start = time.time()
    invocations = read_csv(log) if log.exists() else []
    row = dict(
        started=time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(start)),
        command=command,
        jobs=n_jobs,
        runs=len(jobs),
        wall_s="",  # stays empty if the call is stopped
        machine=machine(),
    )
    write_csv(log, INVOCATION_FIELDS, invocations + [row])
    failed: list[grid.Job] = []
    if jobs:
        grid_jobs = [grid_job(job) for job in jobs]
        for job in grid_jobs:  # make_jobs decides what is finished (the final CSVs), not the grid
            (job.folder / "finished.json").unlink(missing_ok=True)
        shared = [Path(jobs[0]["out"]).resolve(), Path(__file__).resolve().parent]  # the workers run this script
        failed = grid.run(grid_jobs, parallel=n_jobs, cluster=cluster, shared=shared)
    row["wall_s"] = f"{time.time() - start:.0f}"
    # re-read: calls running at the same time each added their own row since
    invocations = [r for r in read_csv(log) if (r["started"], r["command"]) != (row["started"], row["command"])]
    write_csv(log, INVOCATION_FIELDS, invocations + [row])
    return failed


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    if args.one is not None:
        return run_one(json.loads(args.one))
    from sample_efficiency_report import write_report

    command = "python benchmarks/sample_efficiency.py " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    args.out.mkdir(parents=True, exist_ok=True)
    jobs = make_jobs(args)
    failed: list[grid.Job] = []
    if args.finish:
        for job in jobs:
            print(f"{job['algo']} {job['env']} s{job['seed']}: {finish_at_checkpoint(job)}")
    else:
        problems = [problem for job in jobs if (problem := Checkpoint(job).problem())]
        if problems:  # before any run starts: a run failing in the pool would stop the others
            sys.exit("cannot continue these runs:\n" + "\n".join(f"- {problem}" for problem in problems))
        failed = run_jobs(jobs, args.jobs, command, args.out / INVOCATIONS, args.cluster)
    if args.out.resolve() == DEFAULT_OUT.resolve():  # the docs' report
        write_report(args.out, eval_episodes=args.eval_episodes)
    else:  # elsewhere: next to the CSVs, not over the docs' one
        png, md = args.out / "sample_efficiency.png", args.out / "sample_efficiency.md"
        write_report(args.out, png, md, eval_episodes=args.eval_episodes)
    if failed:  # the report has the finished runs
        sys.exit(f"{len(failed)} runs did not finish ({', '.join(job.name for job in failed)}); see their logs")


if __name__ == "__main__":
    main()
