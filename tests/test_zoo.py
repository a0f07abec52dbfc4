"""rl-zoo3 integration: real zoo runs in subprocesses, with tiny settings."""

from __future__ import annotations

import inspect
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import epuck_gym  # noqa: F401  (registers the e-puck envs)
from sb3_bdpi import BDPI, zoo

pytest.importorskip("rl_zoo3", reason="the zoo extra is not installed")
yaml = pytest.importorskip("yaml")

HAS_ADVISOR = "advisor" in inspect.signature(BDPI).parameters
needs_advisor = pytest.mark.skipif(not HAS_ADVISOR, reason="BDPI has no advisor argument yet")

TINY_PARAMS = [
    "-params",
    "n_critics:2",
    "batch_size:16",
    "buffer_size:1000",
    "learning_starts:50",
    "critic_epochs:1",
    "actor_epochs:1",
    'policy_kwargs:"dict(net_arch=[16])"',
]
TB_TRAIN_KEYS = ["train/critic_loss", "train/actor_loss", "train/entropy", "train/q_mean", "train/n_updates"]


def run(cwd: Path, module: str, *args: str, check: bool = True) -> subprocess.CompletedProcess:
    """``python -m <module> args`` in ``cwd``; fails the test with the output on error."""
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONWARNINGS="ignore")
    proc = subprocess.run(
        [sys.executable, "-m", module, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300
    )
    if check and proc.returncode != 0:
        pytest.fail(f"{module} {' '.join(args)} exited {proc.returncode}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return proc


def train(cwd: Path, env_id: str, *args: str) -> subprocess.CompletedProcess:
    return run(cwd, "sb3_bdpi.train", "--algo", "bdpi", "--env", env_id, "--num-threads", "1", "--seed", "0", *args)


def scalar_tags(tb_dir: Path) -> set[str]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = list(tb_dir.rglob("events.out.tfevents.*"))
    assert events, f"no event file under {tb_dir}"
    tags: set[str] = set()
    for event_file in events:
        accumulator = EventAccumulator(str(event_file))
        accumulator.Reload()
        tags |= set(accumulator.Tags()["scalars"])
    return tags


@pytest.fixture(scope="module")
def cartpole(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cwd = tmp_path_factory.mktemp("cartpole")
    train(cwd, "CartPole-v1", "-n", "400", "--eval-freq", "200", "--eval-episodes", "2", "-tb", "runs", *TINY_PARAMS)
    return cwd


@pytest.fixture(scope="module")
def epuck(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cwd = tmp_path_factory.mktemp("epuck")
    # 100-step episodes, so that a few hundred steps make whole episodes (monitor, eval)
    train(
        cwd,
        "EpuckProximity-v0",
        *("-n", "300", "--eval-freq", "150", "--eval-episodes", "1"),
        *("--env-kwargs", "max_episode_steps:100", "-tb", "runs"),
        *TINY_PARAMS,
    )
    return cwd


# --------------------------------------------------------------------------------------------
# train
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("run_name", ["cartpole", "epuck"])
def test_train_writes_the_zoo_layout(run_name: str, request: pytest.FixtureRequest) -> None:
    cwd: Path = request.getfixturevalue(run_name)
    env_id = {"cartpole": "CartPole-v1", "epuck": "EpuckProximity-v0"}[run_name]
    run_dir = cwd / "logs" / "bdpi" / f"{env_id}_1"
    for name in (f"{env_id}.zip", "best_model.zip", "evaluations.npz", "0.monitor.csv"):
        assert (run_dir / name).is_file(), name
    evaluations = np.load(run_dir / "evaluations.npz")
    assert len(evaluations["timesteps"]) == 2  # at 150/200 and 300/400 steps

    with open(run_dir / env_id / "config.yml") as f:
        config = dict(yaml.load(f, Loader=yaml.UnsafeLoader))
    assert config["n_critics"] == 2  # from -params
    assert config["critic_alpha"] == 0.2  # from the shipped bdpi.yml
    assert config["policy_kwargs"] == "dict(net_arch=[16])"

    model = BDPI.load(run_dir / f"{env_id}.zip", env=gym.make(env_id))
    assert model.n_critics == 2 and model.policy.actor_arch == [16]


@pytest.mark.parametrize("run_name", ["cartpole", "epuck"])
def test_tensorboard_has_bdpi_and_eval_keys(run_name: str, request: pytest.FixtureRequest) -> None:
    cwd: Path = request.getfixturevalue(run_name)
    tags = scalar_tags(cwd / "runs")
    assert set(TB_TRAIN_KEYS) <= tags, sorted(tags)
    assert {"eval/mean_reward", "eval/mean_ep_length"} <= tags, sorted(tags)


# --------------------------------------------------------------------------------------------
# enjoy, record_video, plots
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("run_name", ["cartpole", "epuck"])
def test_enjoy_loads_the_trained_agent(run_name: str, request: pytest.FixtureRequest) -> None:
    cwd: Path = request.getfixturevalue(run_name)
    env_id = {"cartpole": "CartPole-v1", "epuck": "EpuckProximity-v0"}[run_name]
    proc = run(cwd, "sb3_bdpi.enjoy", "--algo", "bdpi", "--env", env_id, "-f", "logs", "--no-render", "-n", "250")
    assert "Mean reward:" in proc.stdout, proc.stdout[-2000:]


def test_playback_loads_without_replay_buffer(cartpole: Path) -> None:
    model = zoo.PlaybackBDPI.load(cartpole / "logs" / "bdpi" / "CartPole-v1_1" / "CartPole-v1.zip")
    assert isinstance(model, BDPI)
    assert model.replay_buffer.buffer_size == 1


def test_record_video_writes_an_mp4(epuck: Path) -> None:
    run(epuck, "sb3_bdpi.record_video", "--algo", "bdpi", "--env", "EpuckProximity-v0", "-f", "logs", "-n", "30")
    videos = list((epuck / "logs" / "bdpi" / "EpuckProximity-v0_1" / "videos").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000


def test_zoo_plots_read_the_logs(cartpole: Path) -> None:
    pytest.importorskip("seaborn")
    # plot_from_file needs more than one run
    train(cartpole, "CartPole-v1", "-n", "400", "--eval-freq", "200", "--eval-episodes", "2", *TINY_PARAMS)
    plot_args = ["-a", "bdpi", "-e", "CartPole-v1", "-f", "logs", "--no-display", "-o", "res"]
    run(cartpole, "rl_zoo3.plots.all_plots", *plot_args)
    run(cartpole, "rl_zoo3.plots.plot_from_file", "-i", "res.pkl", "-o", "curve", "--format", "png", "--no-million")
    assert (cartpole / "res.pkl").is_file()
    assert (cartpole / "curve").stat().st_size > 1000


# --------------------------------------------------------------------------------------------
# -optimize
# --------------------------------------------------------------------------------------------
def test_optimize_with_sqlite_storage(tmp_path: Path) -> None:
    import optuna

    study_args = ["--storage", "sqlite:///study.db", "--study-name", "bdpi-test"]
    train(
        tmp_path,
        "CartPole-v1",
        *("-optimize", "--n-trials", "2", "-n", "100", "--n-evaluations", "1", "--eval-episodes", "2"),
        *("--sampler", "random", "--pruner", "none", "--no-optim-plots", *study_args),
        # 2 training steps per trial: the sampled settings may be large
        *("-params", "learning_starts:98", "buffer_size:1000"),
    )
    study = optuna.load_study(study_name="bdpi-test", storage=f"sqlite:///{tmp_path / 'study.db'}")
    trials = study.get_trials(states=[optuna.trial.TrialState.COMPLETE])
    assert len(trials) == 2
    assert set(trials[0].params) >= {"n_critics", "n_critic_iterations", "critic_alpha", "actor_lambda"}
    assert list((tmp_path / "logs" / "bdpi").glob("report_CartPole-v1_2-trials-100-*.csv"))

    # Train with a stored trial: the zoo converts its parameters with our converter
    train(tmp_path, "CartPole-v1", *study_args, "--trial-id", "1", "-n", "50", "--eval-freq", "-1")
    with open(tmp_path / "logs" / "bdpi" / "CartPole-v1_2" / "CartPole-v1" / "config.yml") as f:
        config = dict(yaml.load(f, Loader=yaml.UnsafeLoader))
    assert config["n_critics"] == trials[1].params["n_critics"]
    assert config["batch_size"] == 2 ** trials[1].params["batch_size_pow"]


def test_sampler_ranges() -> None:
    import optuna

    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for _ in range(30):
        params = zoo.sample_bdpi_params(study.ask(), n_actions=0, n_envs=1, additional_args={})
        assert 4 <= params["n_critics"] <= 32
        assert 1 <= params["n_critic_iterations"] <= 4
        assert 0 < params["critic_alpha"] <= 1 and 0 < params["actor_lambda"] <= 1
        assert 0.95 <= params["gamma"] < 1
        assert params["batch_size"] in (32, 64, 128, 256, 512)
        assert set(params["policy_kwargs"]) == {"net_arch", "activation_fn"}


# --------------------------------------------------------------------------------------------
# Shipped hyperparameters
# --------------------------------------------------------------------------------------------
def shipped_entries() -> list[tuple[str, str]]:
    entries = []
    for name in zoo.shipped_conf_names():
        with open(zoo.shipped_conf(name)) as f:
            entries += [(name, env_id) for env_id in yaml.safe_load(f)]
    return entries


def test_shipped_files() -> None:
    assert {"bdpi", "bdpi_camera_acting", "bdpi_camera_learning", "bdpi_camera_both"} <= set(zoo.shipped_conf_names())
    envs = {env_id for name, env_id in shipped_entries() if name == "bdpi"}
    expected = {"EpuckProximity-v0", "EpuckCamera-v0", "CartPole-v1", "LunarLander-v3", "Acrobot-v1", "MountainCar-v0"}
    assert envs == expected
    settings = {}
    for name in ("acting", "learning", "both"):
        with open(zoo.shipped_conf(f"bdpi_camera_{name}")) as f:
            entry = yaml.safe_load(f)["EpuckCamera-v0"]
        assert entry["advisor"] == "epuck_gym:BraitenbergController"
        settings[name] = (entry["acting_advice"], entry["learning_advice"])
    assert settings == {"acting": (True, 0.0), "learning": (False, 0.03), "both": (True, 0.01)}


def test_the_deployment_profile_is_camera_settings() -> None:
    """hyperparams/bdpi_camera_deploy.yml says what sb3_bdpi.CAMERA_SETTINGS and CAMERA_FRAME_STACK
    say, with the scripted controller as default advisor and the paper's ensemble and minibatch."""
    from sb3_bdpi import CAMERA_FRAME_STACK, CAMERA_SETTINGS

    with open(zoo.shipped_conf("bdpi_camera_deploy")) as f:
        entry = yaml.safe_load(f)["EpuckCamera-v0"]
    assert {key: entry[key] for key in CAMERA_SETTINGS} == CAMERA_SETTINGS
    assert entry["frame_stack"] == CAMERA_FRAME_STACK
    assert entry["advisor"] == "epuck_gym:BraitenbergController" and entry["policy"] == "CnnPolicy"
    assert (entry["n_critics"], entry["batch_size"]) == (16, 256)


@pytest.mark.parametrize(("conf", "env_id"), shipped_entries())
def test_every_shipped_entry_builds_a_model(conf: str, env_id: str, tmp_path: Path) -> None:
    """The zoo's own preprocessing turns each entry into a BDPI model (not trained)."""
    import argparse

    from rl_zoo3.exp_manager import ExperimentManager

    if env_id == "LunarLander-v3":
        pytest.importorskip("Box2D")
    with open(zoo.shipped_conf(conf)) as f:
        entry = yaml.safe_load(f)[env_id]
    assert "n_timesteps" in entry and "policy" in entry
    if "advisor" in entry and not HAS_ADVISOR:
        pytest.skip("BDPI has no advisor argument yet")
    zoo.register()
    manager = ExperimentManager(
        argparse.Namespace(),
        "bdpi",
        env_id,
        str(tmp_path),
        eval_freq=-1,
        hyperparams={"buffer_size": 1000},  # the shipped 50,000 images would take 0.9 GB
        config=zoo.shipped_conf(conf),
        verbose=0,
    )
    model, saved = manager.setup_experiment()
    assert isinstance(model, BDPI)
    for key in ("n_critics", "critic_alpha", "actor_lambda", "critic_epochs", "actor_epochs", "batch_size"):
        assert getattr(model, key) == entry[key], key
    rate = entry["learning_rate"]
    if isinstance(rate, str):  # the zoo's linear schedule, from rate at the start to 0 at the end
        assert rate.startswith("lin_"), rate
        rate = float(rate.removeprefix("lin_"))
        assert model.lr_schedule(0.5) == pytest.approx(rate / 2)
    assert model.lr_schedule(1.0) == pytest.approx(rate)
    if "advisor" in entry:
        assert model.acting_advice == entry["acting_advice"]
        assert model.learning_advice == entry["learning_advice"]
    model.env.close()


@needs_advisor
def test_transfer_config_trains_with_its_advisor(tmp_path: Path) -> None:
    train(
        tmp_path,
        "EpuckCamera-v0",
        *("--conf-file", "bdpi_camera_both", "-n", "120", "--eval-freq", "100", "--eval-episodes", "1"),
        *("--env-kwargs", "max_episode_steps:50", "-tb", "runs"),
        *("-params", "n_critics:2", "batch_size:8", "buffer_size:500", "learning_starts:50"),
    )
    with open(tmp_path / "logs" / "bdpi" / "EpuckCamera-v0_1" / "EpuckCamera-v0" / "config.yml") as f:
        config = dict(yaml.load(f, Loader=yaml.UnsafeLoader))
    assert config["advisor"] == "epuck_gym:BraitenbergController" and config["learning_advice"] == 0.01
    tags = scalar_tags(tmp_path / "runs")
    assert {"train/advice_agreement", "eval/mean_reward", "eval/advised_mean_reward"} <= tags, sorted(tags)


# --------------------------------------------------------------------------------------------
# Conf-file lookup and bad usage
# --------------------------------------------------------------------------------------------
def conf_of(argv: list[str]) -> str | None:
    import argparse

    parser = argparse.ArgumentParser()
    parser.add_argument("--algo", default="ppo")
    parser.add_argument("-conf", "--conf-file")
    known, _ = parser.parse_known_args(argv)
    return known.conf_file


def test_conf_file_lookup(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    shipped = zoo.shipped_conf("bdpi")
    assert Path(shipped).is_file() and shipped.endswith("bdpi.yml")
    assert conf_of(zoo.with_default_conf(["--algo", "bdpi", "--env", "CartPole-v1"])) == shipped
    assert conf_of(zoo.with_default_conf(["--env", "CartPole-v1"])) == shipped  # --algo defaults to bdpi
    assert conf_of(zoo.with_default_conf(["--algo", "ppo"])) is None  # the zoo's own file
    acting = zoo.shipped_conf("bdpi_camera_acting")
    assert conf_of(zoo.with_default_conf(["--conf-file", "bdpi_camera_acting"])) == acting
    assert conf_of(zoo.with_default_conf(["--conf", "bdpi_camera_acting.yml"])) == acting
    assert conf_of(zoo.with_default_conf(["-conf=bdpi_camera_acting"])) == acting
    # A file of the user's wins, even with a shipped name
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bdpi_camera_acting.yml").write_text("{}")
    assert conf_of(zoo.with_default_conf(["--conf-file", "bdpi_camera_acting.yml"])) == "bdpi_camera_acting.yml"
    (tmp_path / "my").mkdir()
    (tmp_path / "my" / "own.yml").write_text("{}")
    assert conf_of(zoo.with_default_conf(["--conf-file", "my/own.yml"])) == "my/own.yml"
    assert conf_of(zoo.with_default_conf(["--conf-file", "yaml"])) == "yaml"  # a module: the zoo imports it
    with pytest.raises(FileNotFoundError, match="shipped: bdpi"):
        zoo.with_default_conf(["--conf-file", "my/missing.yml"])


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--env", "NoSuchEnv-v0"], "NoSuchEnv-v0 not found in gym registry"),
        (["--env", "Pendulum-v1"], "Hyperparameters not found for bdpi-Pendulum-v1"),
        (["--env", "CartPole-v1", "--conf-file", "bdpi_camera_nope"], "No hyperparameter file named"),
        (["--env", "CartPole-v1", "-n", "10", "-params", "n_critics:0"], "n_critics must be an integer >= 1"),
    ],
)
def test_bad_usage_is_explained(args: list[str], message: str, tmp_path: Path) -> None:
    proc = run(tmp_path, "sb3_bdpi.train", *args, check=False)
    assert proc.returncode != 0
    assert message in proc.stderr, proc.stderr[-2000:]
