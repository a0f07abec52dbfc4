"""Reproduce the seed paper's experiment: five settings, N seeds, a figure and a table.

    python -m sb3_bdpi.experiments.paper --seeds 3 --out results/paper     # the full run
    python -m sb3_bdpi.experiments.paper --quick --out results/quick       # minutes
    python -m sb3_bdpi.experiments.paper --seeds 10 --out /shared/paper --cluster tcp://scheduler:8786

Settings (Plisnier et al. 2019, "Results"): (i) proximity, no transfer, whose best model
becomes the source of the same seed's camera runs; (ii) camera, no transfer; (iii) camera,
transfer at acting time (tl 0); (iv) camera, at learning time only (tl 0.03); (v) camera, both
(tl 0.01). Every run is a zoo training run (``python -m sb3_bdpi.train``) with the shipped
configurations; up to ``--jobs`` run in parallel, or, with ``--cluster ADDRESS``, on the workers
of a Dask distributed cluster (``sb3_bdpi.experiments.grid``; OUT must then be on a filesystem
the workers share). Each camera run waits only for its own seed's source. Finished runs are
skipped, so an interrupted experiment resumes where it stopped. The zoo's evaluation
(``eval/mean_reward``, ``evaluations.npz``) is the camera policy alone, i.e. its deployment return.

CPU profile (the default): the camera renders 16x12 frames whose pixels are the policy's
features (an MLP per critic). ``--cnn`` trains on the env's 64x48 frames with ``CnnPolicy``'s
default encoder (``RobotCameraCNN``, critics on bootstrap resamples of one minibatch; ~15 env
steps/s alone on 2 cores, ``benchmarks/bench_camera.py``; NatureCNN would be 0.4).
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
# The experiment's budget (the paper states none): 30 proximity and 20 camera episodes per run,
# so that the 15 runs take about 1.7 hours on 2 cores; --source-steps and --steps change it
SOURCE_STEPS, CAMERA_STEPS, EVAL_FREQ = 15_000, 10_000, 2_500
# CPU profile of the camera runs: a 16x12 camera, its pixels flattened into each network
CPU_CAMERA_KWARGS = ["camera_width:16", "camera_height:12"]
CPU_CAMERA_POLICY = (
    "dict(net_arch=[100], features_extractor_class='stable_baselines3.common.torch_layers:FlattenExtractor')"
)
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
class Setting:
    name: str
    label: str
    env: str
    conf: str
    advised: bool = False


SETTINGS = (
    Setting("proximity", "proximity, no transfer", PROXIMITY, "bdpi"),
    Setting("camera", "camera, no transfer", CAMERA, "bdpi"),
    Setting("camera_acting", "camera, acting time (tl 0)", CAMERA, "bdpi_camera_acting", advised=True),
    Setting("camera_learning", "camera, learning time (tl 0.03)", CAMERA, "bdpi_camera_learning", advised=True),
    Setting("camera_both", "camera, both (tl 0.01)", CAMERA, "bdpi_camera_both", advised=True),
)


@dataclass
class Run:
    setting: Setting
    seed: int
    root: Path
    needs: tuple[Run, ...] = ()  # runs that must finish first (an advised run's source)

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


def zoo_command(run: Run, steps: int, eval_freq: int, eval_episodes: int, quick: bool, cnn: bool) -> list[str]:
    """The run's zoo command, after the Python interpreter (``-m sb3_bdpi.train ...``)."""
    params: list[str] = []
    env_kwargs = ["max_episode_steps:100"] if quick else []
    if run.setting.env == CAMERA and not cnn:
        params.append(f"policy_kwargs:{CPU_CAMERA_POLICY!r}")
        env_kwargs += CPU_CAMERA_KWARGS
    if quick:
        params += QUICK_PARAMS
    if run.setting.advised:
        source = Run(SETTINGS[0], run.seed, run.root).log_dir / "best_model.zip"
        params.append(f"advisor:{str(source)!r}")
    command = [
        "-m",
        "sb3_bdpi.train",
        "--algo",
        "bdpi",
        "--env",
        run.setting.env,
        "--conf-file",
        run.setting.conf,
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


def job(run: Run, command: list[str], jobs: dict[int, grid.Job]) -> grid.Job:
    """The grid job of a run (``jobs`` holds those of the runs it needs, by ``id``)."""
    name = f"{run.setting.name} seed {run.seed}"
    return grid.Job(name, run.folder, command, needs=tuple(jobs[id(need)] for need in run.needs))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("results/paper"), help="output folder")
    parser.add_argument("--seeds", type=int, default=3, help="runs per setting (the paper: 3)")
    parser.add_argument("--steps", type=int, default=None, help=f"env steps per camera run ({CAMERA_STEPS:,})")
    parser.add_argument(
        "--source-steps", type=int, default=None, help=f"env steps per proximity run ({SOURCE_STEPS:,})"
    )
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
    parser.add_argument("--quick", action="store_true", help="tiny budgets and settings, one seed: for CI")
    parser.add_argument("--cnn", action="store_true", help="64x48 camera through CnnPolicy's convolutional encoder")
    parser.add_argument("--results-md", type=Path, default=None, help="where to write the report (default OUT)")
    args = parser.parse_args(argv)
    if args.quick:
        args.seeds, args.eval_freq, args.eval_episodes = 1, 150, 1
    camera_steps, source_steps = (300, 300) if args.quick else (CAMERA_STEPS, SOURCE_STEPS)
    args.steps = camera_steps if args.steps is None else args.steps
    args.source_steps = source_steps if args.source_steps is None else args.source_steps
    if args.seeds < 1 or args.jobs < 1 or args.steps < 1 or args.source_steps < 1:
        parser.error("--seeds, --jobs, --steps and --source-steps must be >= 1")

    from sb3_bdpi.experiments import report  # matplotlib is only needed here

    start = time.perf_counter()
    args.out = args.out.absolute()  # the same path on every worker of a cluster
    runs, jobs = [], {}
    sources = {seed: Run(SETTINGS[0], seed, args.out) for seed in range(args.seeds)}
    for setting in SETTINGS:  # the sources first, then the camera runs
        steps = args.source_steps if setting.env == PROXIMITY else args.steps
        for seed in range(args.seeds):
            if setting is SETTINGS[0]:
                run = sources[seed]
            else:
                run = Run(setting, seed, args.out, needs=(sources[seed],) if setting.advised else ())
            command = zoo_command(run, steps, args.eval_freq, args.eval_episodes, args.quick, args.cnn)
            jobs[id(run)] = job(run, command, jobs)
            runs.append(run)
    try:
        failed = grid.run(list(jobs.values()), parallel=args.jobs, cluster=args.cluster, shared=args.out)
    except KeyboardInterrupt:
        sys.exit("interrupted: the runs started are stopped; run the same command again to resume")
    if failed:
        names = ", ".join(j.name for j in failed)
        sys.exit(f"{len(failed)} of {len(runs)} runs did not finish ({names}); run the same command again to resume")
    wall = time.perf_counter() - start
    machine = f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    command = "python -m sb3_bdpi.experiments.paper " + " ".join(argv if argv is not None else sys.argv[1:])
    report.write(runs, args.out, args.results_md or args.out / "results.md", command, machine, wall)


if __name__ == "__main__":
    main()
