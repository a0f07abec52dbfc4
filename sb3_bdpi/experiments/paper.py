"""Reproduce the seed paper's experiment: five settings, N seeds, a figure and a table.

    python -m sb3_bdpi.experiments.paper --seeds 3 --out results/paper     # the full run
    python -m sb3_bdpi.experiments.paper --quick --out results/quick       # minutes
    python -m sb3_bdpi.experiments.paper --settings camera_both --out results/both  # one setting and its source
    python -m sb3_bdpi.experiments.paper --seeds 10 --out /shared/paper --cluster tcp://scheduler:8786

Settings (Plisnier et al. 2019, "Results"): (i) proximity, no transfer, whose model (the
profile's ``source_model``) becomes the source of the same seed's camera runs; (ii) camera, no
transfer; (iii) camera, transfer at acting time (tl 0); (iv) camera, at learning time only;
(v) camera, both. Every run is a zoo training run (``python -m sb3_bdpi.train``) with the
shipped configurations; up to ``--jobs`` run in parallel, or, with ``--cluster ADDRESS``, on the
workers of a Dask distributed cluster (``sb3_bdpi.experiments.grid``; OUT must then be on a
filesystem the workers share). Each camera run waits only for its own seed's source. Finished
runs are skipped, so an interrupted experiment resumes where it stopped. The zoo's evaluation
(``eval/mean_reward``, ``evaluations.npz``) is the camera policy alone, i.e. its deployment return.

Profiles (``--profile``), i.e. how the camera runs learn:

- ``deploy`` (the default): the deployment profile, ``hyperparams/bdpi_camera_deploy.yml``, for
  every camera setting (the last 4 64x48 frames, ``CnnPolicy``'s ``RobotCameraCNN``, learning
  rate 1e-4, tl 0.5 where there is transfer at learning time, half the episodes unadvised where
  there is transfer at acting time); the settings differ in their transfer only.
- ``paper-16x12``: the paper's values (learning rate 1e-6, tl 0.03 and 0.01) on 16x12 frames
  whose pixels are the features of an MLP per critic: the project's first CPU profile.
- ``paper-cnn`` (also ``--cnn``): the paper's values on 64x48 frames through ``CnnPolicy``.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from sb3_bdpi.experiments import grid

PROXIMITY, CAMERA = "EpuckProximity-v0", "EpuckCamera-v0"
EVAL_FREQ = 2_500
# Tiny settings of the quick profile: every code path, in minutes
QUICK_PARAMS = [
    "n_critics:2",
    "batch_size:16",
    "buffer_size:2000",
    "learning_starts:32",
    "critic_epochs:1",
    "actor_epochs:1",
]


@dataclass(frozen=True)
class Profile:
    """How the camera runs learn: their configuration file, camera, policy and ``tl``.

    :param conf: one zoo configuration for every camera setting, or None for each setting's own
        (``bdpi``, ``bdpi_camera_acting``, ...: the paper's values)
    :param tl: ``learning_advice`` of the learning-time and of the both setting
    :param source_model: the file of a proximity run that advises the camera runs of its seed
    """

    name: str
    camera_steps: int
    source_steps: int
    tl: tuple[float, float]
    conf: str | None = None
    camera_params: tuple[str, ...] = ()
    camera_env_kwargs: tuple[str, ...] = ()
    source_params: tuple[str, ...] = ()
    source_model: str = "best_model.zip"


PROFILES = {
    # The deployment profile (hyperparams/bdpi_camera_deploy.yml: 64x48 frames, RobotCameraCNN,
    # learning rate 1e-4, tl 0.5) for every camera setting. Its sources (docs/results.md, "The
    # source", 3 seeds x 15,000 steps on the fixed poses): bootstrap minibatches (one seed at
    # 10,000 steps: 211.9 against 50.3) and a learning rate decaying linearly from 1e-4 (final
    # models 217.7 +- 88.1 against 115.7 at a constant 1e-4). They advise with their final model,
    # which deployed better than the best of their 3-episode evaluations (217.7 against 175.9).
    # The budget (the paper states none) is ours: 30 proximity and 20 camera episodes per run, so
    # that the 15 runs fit an afternoon on 2 cores; a single deploy-profile run takes 15,000.
    "deploy": Profile(
        "deploy",
        camera_steps=10_000,
        source_steps=15_000,
        tl=(0.5, 0.5),
        conf="bdpi_camera_deploy",
        source_params=("critic_sampling:'bootstrap'", "learning_rate:'lin_1e-4'"),
        source_model=f"{PROXIMITY}.zip",  # the zoo's final model
        # Critics on the frames, as before the profile's privileged critics: advised by these
        # learned sources, privileged critics deployed worse ("both", seeds 0-2: 207.7, 186.0,
        # 168.8 against 230.9, 186.5, 211.9; docs/results.md), and results/paper was made so
        camera_params=("critic_obs_key:None", "critic_epochs:1"),
    ),
    # The paper's values (learning rate 1e-6, tl 0.03 and 0.01) on 16x12 frames whose pixels are
    # each critic's features (an MLP): the project's first CPU profile
    "paper-16x12": Profile(
        "paper-16x12",
        camera_steps=10_000,
        source_steps=15_000,
        tl=(0.03, 0.01),
        camera_params=(
            'policy_kwargs:"dict(net_arch=[100], '
            "features_extractor_class='stable_baselines3.common.torch_layers:FlattenExtractor')\"",
        ),
        camera_env_kwargs=("camera_width:16", "camera_height:12"),
    ),
    # The paper's values on the env's 64x48 frames through CnnPolicy's default encoder
    "paper-cnn": Profile("paper-cnn", camera_steps=10_000, source_steps=15_000, tl=(0.03, 0.01)),
}


@dataclass(frozen=True)
class Setting:
    name: str
    env: str
    conf: str  # the paper profiles' configuration file
    acting: bool = False  # transfer at acting time
    learning: int | None = None  # transfer at learning time: index of its tl in Profile.tl

    @property
    def advised(self) -> bool:
        return self.acting or self.learning is not None

    def tl(self, profile: Profile) -> float:
        return 0.0 if self.learning is None else profile.tl[self.learning]

    def label(self, profile: Profile) -> str:
        if self.env == PROXIMITY:
            return "proximity, no transfer"
        if not self.advised:
            return "camera, no transfer"
        kinds = {(True, False): "acting time", (False, True): "learning time", (True, True): "both"}
        when = kinds[self.acting, self.learning is not None]
        return f"camera, {when} (tl {self.tl(profile):g})"


SETTINGS = (
    Setting("proximity", PROXIMITY, "bdpi"),
    Setting("camera", CAMERA, "bdpi"),
    Setting("camera_acting", CAMERA, "bdpi_camera_acting", acting=True),
    Setting("camera_learning", CAMERA, "bdpi_camera_learning", learning=0),
    Setting("camera_both", CAMERA, "bdpi_camera_both", acting=True, learning=1),
)


@dataclass
class Run:
    setting: Setting
    seed: int
    root: Path
    needs: tuple[Run, ...] = ()  # runs that must finish first (an advised run's source)
    profile: Profile = PROFILES["deploy"]

    @property
    def label(self) -> str:
        return self.setting.label(self.profile)

    @property
    def folder(self) -> Path:
        return self.root / "runs" / self.setting.name / f"seed{self.seed}"

    @property
    def log_dir(self) -> Path:
        """The zoo's run folder: <folder>/bdpi/<env>_1."""
        return self.folder / "bdpi" / f"{self.setting.env}_1"

    @property
    def finished(self) -> bool:
        return (self.folder / "finished.json").is_file()


def zoo_command(run: Run, steps: int, eval_freq: int, eval_episodes: int, quick: bool) -> list[str]:
    """The run's zoo command, after the Python interpreter (``-m sb3_bdpi.train ...``)."""
    setting, profile = run.setting, run.profile
    params: list[str] = []
    env_kwargs = ["max_episode_steps:100"] if quick else []
    conf = setting.conf
    if setting.env == PROXIMITY:
        params += profile.source_params
    else:
        conf = profile.conf or conf
        params += profile.camera_params
        env_kwargs += profile.camera_env_kwargs
        # Explicit, so that the settings differ in their transfer only, whatever the conf says
        params += [f"acting_advice:{setting.acting}", f"learning_advice:{setting.tl(profile)}"]
        if setting.advised:
            source = Run(SETTINGS[0], run.seed, run.root).log_dir / profile.source_model
            params.append(f"advisor:{str(source)!r}")
        else:  # the camera alone: no advisor, and critics that read the camera too
            params += ["advisor:None", "critic_obs_key:None"]
    if quick:
        params += QUICK_PARAMS
    command = [
        "-m",
        "sb3_bdpi.train",
        "--algo",
        "bdpi",
        "--env",
        setting.env,
        "--conf-file",
        conf,
        "-f",
        str(run.folder),
        "--seed",
        str(run.seed),
        "-n",
        str(steps),
        "--eval-freq",
        str(eval_freq),
        "--eval-episodes",
        str(eval_episodes),
        "--num-threads",
        "1",
        "-tb",
        str(run.folder / "tb"),
        "--verbose",
        "0",
    ]
    if env_kwargs:
        command += ["--env-kwargs", *env_kwargs]
    return command + ["-params", *params] if params else command


def chosen_settings(names: str) -> list[Setting]:
    """The settings named (comma-separated), in the experiment's order, with the source where an
    advised camera setting needs it."""
    wanted = {name.strip() for name in names.split(",") if name.strip()}
    unknown = wanted - {s.name for s in SETTINGS}
    if unknown or not wanted:
        raise ValueError(
            f"--settings: unknown {sorted(unknown) or 'none given'}; choose from {', '.join(s.name for s in SETTINGS)}"
        )
    if any(s.advised for s in SETTINGS if s.name in wanted):
        wanted.add(SETTINGS[0].name)
    return [s for s in SETTINGS if s.name in wanted]


def job(run: Run, command: list[str], jobs: dict[int, grid.Job]) -> grid.Job:
    """The grid job of a run (``jobs`` holds those of the runs it needs, by ``id``)."""
    name = f"{run.setting.name} seed {run.seed}"
    return grid.Job(name, run.folder, command, needs=tuple(jobs[id(need)] for need in run.needs))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("results/paper"), help="output folder")
    parser.add_argument("--seeds", type=int, default=3, help="runs per setting (the paper: 3)")
    parser.add_argument(
        "--profile",
        choices=sorted(PROFILES),
        default="deploy",
        help="how the camera runs learn (default: deploy; see the module's docstring)",
    )
    parser.add_argument("--cnn", action="store_true", help="the same as --profile paper-cnn (earlier name)")
    parser.add_argument("--steps", type=int, default=None, help="env steps per camera run (the profile's)")
    parser.add_argument("--source-steps", type=int, default=None, help="env steps per proximity run (the profile's)")
    parser.add_argument("--eval-freq", type=int, default=EVAL_FREQ, help="deployment evaluation every N steps")
    parser.add_argument("--eval-episodes", type=int, default=3)
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="runs in parallel (here)")
    parser.add_argument(
        "--cluster",
        default=None,
        metavar="ADDRESS",
        help="run on the Dask cluster whose scheduler is at ADDRESS (tcp://host:8786, or a scheduler file); "
        "OUT must be on a filesystem that the workers share at the same path",
    )
    parser.add_argument(
        "--settings",
        default=",".join(s.name for s in SETTINGS),
        help="comma-separated settings to run (default: all five); an advised camera setting brings its "
        "source, proximity",
    )
    parser.add_argument("--quick", action="store_true", help="tiny budgets and settings, one seed: for CI")
    parser.add_argument("--results-md", type=Path, default=None, help="where to write the report (default OUT)")
    parser.add_argument(
        "--rerun",
        action="store_true",
        help="run again the finished runs of OUT that were made differently (other arguments, package "
        "versions or training code); by default the command names them and stops",
    )
    args = parser.parse_args(argv)
    if args.quick:
        args.seeds, args.eval_freq, args.eval_episodes = 1, 150, 1
    profile = PROFILES["paper-cnn" if args.cnn else args.profile]
    camera_steps, source_steps = (300, 300) if args.quick else (profile.camera_steps, profile.source_steps)
    args.steps = camera_steps if args.steps is None else args.steps
    args.source_steps = source_steps if args.source_steps is None else args.source_steps
    if args.seeds < 1 or args.jobs < 1 or args.steps < 1 or args.source_steps < 1:
        parser.error("--seeds, --jobs, --steps and --source-steps must be >= 1")
    try:
        chosen = chosen_settings(args.settings)
    except ValueError as error:
        parser.error(str(error))

    from sb3_bdpi.experiments import report  # matplotlib is only needed here

    start = time.perf_counter()
    args.out = args.out.absolute()  # the same path on every worker of a cluster
    runs, jobs = [], {}
    sources = {seed: Run(SETTINGS[0], seed, args.out, profile=profile) for seed in range(args.seeds)}
    for setting in chosen:  # the sources first, then the camera runs
        steps = args.source_steps if setting.env == PROXIMITY else args.steps
        for seed in range(args.seeds):
            if setting is SETTINGS[0]:
                run = sources[seed]
            else:
                needs = (sources[seed],) if setting.advised else ()
                run = Run(setting, seed, args.out, needs=needs, profile=profile)
            command = zoo_command(run, steps, args.eval_freq, args.eval_episodes, args.quick)
            jobs[id(run)] = job(run, command, jobs)
            runs.append(run)
    anything_to_run = args.rerun or not all(run.finished for run in runs)
    try:
        failed = grid.run(
            list(jobs.values()), parallel=args.jobs, cluster=args.cluster, shared=args.out, rerun_changed=args.rerun
        )
    except grid.ChangedRuns as error:
        sys.exit(str(error))
    except KeyboardInterrupt:
        sys.exit("interrupted: the runs started are stopped; run the same command again to resume")
    if failed:
        names = ", ".join(j.name for j in failed)
        sys.exit(f"{len(failed)} of {len(runs)} runs did not finish ({names}); run the same command again to resume")
    wall = time.perf_counter() - start if anything_to_run else None
    machine = f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    command = "python -m sb3_bdpi.experiments.paper " + " ".join(argv if argv is not None else sys.argv[1:])
    report.write(runs, args.out, args.results_md or args.out / "results.md", command, machine, wall)


if __name__ == "__main__":
    main()
