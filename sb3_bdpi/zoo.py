"""Plug BDPI into rl-zoo3: the algorithm, its Optuna sampler, the shipped hyperparameters.

rl-zoo3 has no plugin mechanism: its commands read module-level dicts (``rl_zoo3.ALGOS``,
``HYPERPARAMS_SAMPLER``, ``HYPERPARAMS_CONVERTER``) when they run, so adding entries to
them before calling the zoo's own code is enough. :func:`register` does that, once, and gives
the zoo's ``-optimize --storage <database URL>`` heartbeats (:func:`heartbeat_storage`).
"""

from __future__ import annotations

import argparse
import importlib.resources
import importlib.util
import inspect
import os
import random
import time
import traceback
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

from torch import nn

from sb3_bdpi.bdpi import BDPI

if TYPE_CHECKING:
    import optuna

ALGO = "bdpi"
HYPERPARAMS_PACKAGE = "sb3_bdpi.hyperparams"

# Hidden layers offered to the tuner: "<layers>x<units>"
NET_ARCHS = ("1x32", "1x64", "1x100", "1x256", "2x64", "2x256")
ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU}


ENV_PACKAGES = ("epuck_gym",)  # imported by the zoo (--gym-packages), never by sb3_bdpi

# Seconds between the heartbeats of a trial running on a database storage (0: none); a trial
# whose worker has been silent for 4 heartbeats is marked failed and queued again, once
HEARTBEAT_ENV = "SB3_BDPI_OPTUNA_HEARTBEAT"
HEARTBEAT_S = 30


def register() -> None:
    """Make ``--algo bdpi`` known to rl-zoo3 (idempotent)."""
    from rl_zoo3 import ALGOS
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER

    ALGOS[ALGO] = BDPI
    HYPERPARAMS_SAMPLER[ALGO] = sample_bdpi_params
    HYPERPARAMS_CONVERTER[ALGO] = convert_bdpi_params
    _use_heartbeat_storage()


def use_advised_eval() -> None:
    """Make the zoo's ``--eval-freq`` evaluation an :class:`AdvisedEvalCallback`.

    It logs what the zoo's ``EvalCallback`` logs (``eval/mean_reward`` is the policy alone,
    and best_model.zip / evaluations.npz are written as before) and, for a model with an
    advisor, ``eval/advised_mean_reward`` too. The zoo builds that callback by the name
    ``EvalCallback`` in its ``exp_manager`` module, hence the swap there.
    """
    import rl_zoo3.exp_manager

    from sb3_bdpi.common.callbacks import AdvisedEvalCallback

    rl_zoo3.exp_manager.EvalCallback = AdvisedEvalCallback  # type: ignore[misc]


def register_for_playback() -> None:
    """Like :func:`register`, for ``enjoy`` and ``record_video``: load BDPI without a replay buffer."""
    register()
    from rl_zoo3 import ALGOS

    ALGOS[ALGO] = PlaybackBDPI


class PlaybackBDPI(BDPI):
    """``ALGOS["bdpi"]`` while playing a trained agent.

    The zoo's ``enjoy`` and ``record_video`` load off-policy models with ``buffer_size=1``
    only for a hard-coded list of algorithm names; this gives BDPI the same (a camera model
    would otherwise allocate its 50,000-image buffer just to act).
    """

    @classmethod
    def load(cls, path: Any, *args: Any, **kwargs: Any) -> BDPI:  # type: ignore[override]
        kwargs.setdefault("buffer_size", 1)
        kwargs.setdefault("optimize_memory_usage", False)
        return super().load(path, *args, **kwargs)


# --------------------------------------------------------------------------------------------
# Shipped hyperparameter files
# --------------------------------------------------------------------------------------------
def shipped_conf_names() -> list[str]:
    """Names (without ``.yml``) of the hyperparameter files installed with the package."""
    files = importlib.resources.files(HYPERPARAMS_PACKAGE)
    return sorted(f.name[: -len(".yml")] for f in files.iterdir() if f.name.endswith(".yml"))


def shipped_conf(name: str = ALGO) -> str:
    """Installed path of ``hyperparams/<name>.yml`` (works editable and from a wheel)."""
    stem = name[: -len(".yml")] if name.endswith(".yml") else name
    path = importlib.resources.files(HYPERPARAMS_PACKAGE) / f"{stem}.yml"
    if not path.is_file():
        raise FileNotFoundError(_not_found(name))
    # The package data lies on disk (setuptools never zips it), so the zoo can open() it
    return os.fspath(path)


def with_env_packages(argv: list[str]) -> list[str]:
    """Add the installed env packages (``epuck_gym``) to the zoo's ``--gym-packages``.

    The zoo imports them, which registers their env ids; the user's own packages are kept.
    """
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--gym-packages", nargs="+", default=[])
    known, _ = parser.parse_known_args(argv)
    missing = [p for p in ENV_PACKAGES if p not in known.gym_packages and importlib.util.find_spec(p) is not None]
    return [*argv, "--gym-packages", *known.gym_packages, *missing] if missing else list(argv)


def with_default_conf(argv: list[str]) -> list[str]:
    """Arguments for ``rl_zoo3.train`` with BDPI's defaults filled in.

    - no ``--algo``: ``--algo bdpi`` (the zoo's own default is ppo);
    - ``--algo bdpi`` and no ``--conf-file``: ``--conf-file <installed hyperparams/bdpi.yml>``;
    - ``--conf-file NAME`` where NAME is no existing file but the name of a shipped file
      (``bdpi_camera_acting``): the installed path of that file.

    The additions are appended: argparse keeps the last value of an option.
    """
    # Same option strings as the zoo's parser, so abbreviations (``--conf``) resolve alike
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--algo", default=None)
    parser.add_argument("-conf", "--conf-file", default=None)
    known, _ = parser.parse_known_args(argv)
    extra: list[str] = []
    if known.algo is None:
        known.algo = ALGO
        extra += ["--algo", ALGO]
    if known.conf_file is None:
        if known.algo == ALGO:
            extra += ["--conf-file", shipped_conf(ALGO)]
    elif not os.path.exists(known.conf_file):
        if _is_shipped_name(known.conf_file):
            extra += ["--conf-file", shipped_conf(known.conf_file)]
        elif not _is_module(known.conf_file):
            raise FileNotFoundError(_not_found(known.conf_file))
    return with_env_packages([*argv, *extra])


def _is_shipped_name(name: str) -> bool:
    stem = name[: -len(".yml")] if name.endswith(".yml") else name
    return "/" not in stem and os.sep not in stem and stem in shipped_conf_names()


def _is_module(name: str) -> bool:
    """Whether the zoo could import ``name`` (it reads a module's ``hyperparams`` dict)."""
    if name.endswith((".yml", ".yaml", ".py")):
        return False
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


def _not_found(name: str) -> str:
    return (
        f"No hyperparameter file named {name!r}: it is no file, no Python module and no shipped file "
        f"(shipped: {', '.join(shipped_conf_names())})"
    )


# --------------------------------------------------------------------------------------------
# Optuna (``-optimize``)
# --------------------------------------------------------------------------------------------
def sample_bdpi_params(
    trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]
) -> dict[str, Any]:
    """Sampler for BDPI's hyperparameters (rl-zoo3's ``HYPERPARAMS_SAMPLER`` signature).

    The ranges are centred on the papers' settings: 16 critics, N_t 1 to 4, alpha 0.2,
    lambda 0.05, 1 to 20 epochs, minibatch 256, learning rates 1e-6 to 1e-4.
    """
    params: dict[str, Any] = {
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", 1e-4, 0.05, log=True),
        "learning_rate": trial.suggest_float("learning_rate", 1e-6, 3e-3, log=True),
        "actor_learning_rate": trial.suggest_float("actor_learning_rate", 1e-6, 3e-3, log=True),
        "batch_size_pow": trial.suggest_int("batch_size_pow", 5, 9),  # 32 to 512
        "n_critics": trial.suggest_int("n_critics", 4, 32, log=True),
        "n_critic_iterations": trial.suggest_int("n_critic_iterations", 1, 4),
        "critic_alpha": trial.suggest_float("critic_alpha", 0.05, 1.0),
        "actor_lambda": trial.suggest_float("actor_lambda", 0.01, 0.5, log=True),
        "critic_epochs": trial.suggest_int("critic_epochs", 1, 20, log=True),
        "actor_epochs": trial.suggest_int("actor_epochs", 1, 20, log=True),
        "net_arch": trial.suggest_categorical("net_arch", NET_ARCHS),
        "activation_fn": trial.suggest_categorical("activation_fn", tuple(ACTIVATIONS)),
    }
    trial.set_user_attr("gamma", 1 - params["one_minus_gamma"])
    trial.set_user_attr("batch_size", 2 ** params["batch_size_pow"])
    return convert_bdpi_params(params)


def convert_bdpi_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """Turn sampled (or stored trial) parameters into BDPI constructor arguments."""
    hyperparams = dict(sampled_params)
    if "one_minus_gamma" in hyperparams:
        hyperparams["gamma"] = 1 - hyperparams.pop("one_minus_gamma")
    if "batch_size_pow" in hyperparams:
        hyperparams["batch_size"] = 2 ** hyperparams.pop("batch_size_pow")
    policy_kwargs = dict(hyperparams.get("policy_kwargs") or {})
    if "net_arch" in hyperparams:
        layers, units = hyperparams.pop("net_arch").split("x")
        policy_kwargs["net_arch"] = [int(units)] * int(layers)
    if "activation_fn" in hyperparams:
        policy_kwargs["activation_fn"] = ACTIVATIONS[hyperparams.pop("activation_fn")]
    if policy_kwargs:
        hyperparams["policy_kwargs"] = policy_kwargs
    return hyperparams


def heartbeat_storage(url: str | None, interval: int | None = None) -> optuna.storages.RDBStorage | None:
    """The Optuna storage for ``--storage url``, with heartbeats, opened safely beside other workers.

    The zoo hands the URL to Optuna as a string, which opens a database storage without
    heartbeats: a trial whose worker is killed stays RUNNING forever. With heartbeats every
    running trial writes one every ``interval`` seconds; when a worker starts a trial, trials
    silent for 4 intervals are marked FAIL and queued again (WAITING, same parameters) once.

    Optuna creates its tables when a storage is first opened, which is not safe when several
    workers open an empty database at once (PostgreSQL: ``UniqueViolation ... CREATE TYPE``):
    a worker that loses that race retries (:func:`open_rdb_storage`).

    :param url: an SQLAlchemy URL (``postgresql://user@host/db``, ``sqlite:///file.db``, ...)
    :param interval: seconds between heartbeats (default: ``$SB3_BDPI_OPTUNA_HEARTBEAT`` or 30;
        0: no heartbeats)
    :return: None for no storage or a ``.log`` journal file (the zoo opens those itself)
    """
    import optuna

    if url is None or url.endswith(".log"):
        return None
    interval = int(os.environ.get(HEARTBEAT_ENV, HEARTBEAT_S)) if interval is None else interval
    if interval <= 0:
        return open_rdb_storage(url)
    retry = (
        getattr(optuna.storages, "RetryHeartbeatStaleTrialCallback", None) or optuna.storages.RetryFailedTrialCallback
    )
    # Optuna 4.9 renamed failed_trial_callback
    parameters = inspect.signature(optuna.storages.RDBStorage).parameters
    callback = (
        "heartbeat_stale_trial_callback" if "heartbeat_stale_trial_callback" in parameters else "failed_trial_callback"
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        return open_rdb_storage(
            url, heartbeat_interval=interval, grace_period=4 * interval, **{callback: retry(max_retry=1)}
        )


def open_rdb_storage(url: str, attempts: int = 20, **kwargs: Any) -> optuna.storages.RDBStorage:
    """``optuna.storages.RDBStorage(url, **kwargs)``, retried while other workers create the schema.

    Optuna's maintainers advise creating the storage once before starting workers; this makes
    that unnecessary. A worker whose ``CREATE TYPE``/``CREATE TABLE`` or version row collides
    with another's (an ``IntegrityError`` or ``ProgrammingError``) waits a random moment and
    opens the storage again, which then finds the tables in place. Other errors (a refused
    connection, a wrong password) are raised at once.
    """
    import optuna
    import sqlalchemy.exc

    for attempt in range(attempts):
        try:
            return optuna.storages.RDBStorage(url, **kwargs)
        except (sqlalchemy.exc.IntegrityError, sqlalchemy.exc.ProgrammingError):
            if attempt == attempts - 1:
                raise
            time.sleep(random.uniform(0.05, 0.25) * (attempt + 1))
    raise AssertionError("unreachable")


def close_storage(storage: optuna.storages.BaseStorage) -> None:
    """Release a database storage's connections (its engine's pool)."""
    engine = getattr(storage, "engine", None)
    if engine is not None:
        storage.remove_session()  # type: ignore[attr-defined]
        engine.dispose()


def _use_heartbeat_storage() -> None:
    """Make the zoo's ``-optimize`` open a database ``--storage`` with :func:`heartbeat_storage`.

    The zoo builds its ``ExperimentManager`` by that name in ``rl_zoo3.train``; this puts a
    subclass there whose optimization gives the zoo's ``optuna.create_study`` call the storage
    object instead of the URL (the rest of the zoo's optimization, report included, is unchanged).
    """
    import rl_zoo3.train
    from rl_zoo3.exp_manager import ExperimentManager

    if getattr(rl_zoo3.train.ExperimentManager, "heartbeats", False):
        return

    class HeartbeatExperimentManager(ExperimentManager):
        heartbeats = True

        def hyperparameters_optimization(self) -> None:
            storage = heartbeat_storage(self.storage)
            if storage is None:
                return super().hyperparameters_optimization()
            zoo_optuna = _OptunaOnStorage(storage)
            try:
                with _zoo_module_uses(zoo_optuna):
                    try:
                        return super().hyperparameters_optimization()
                    except ValueError as error:
                        if not _no_completed_trial(error, zoo_optuna.study):
                            raise
                        print(
                            f"No trial of study {zoo_optuna.study.study_name!r} has completed yet (every "  # type: ignore[union-attr]
                            "finished trial was pruned or failed): no best trial and no report; run more trials."
                        )
            finally:
                close_storage(storage)

    rl_zoo3.train.ExperimentManager = HeartbeatExperimentManager  # type: ignore[misc]


class _OptunaOnStorage:
    """``optuna`` as the zoo's ``exp_manager`` module sees it during one optimization: its
    ``create_study(storage=<url>)`` opens ``storage`` instead, and the study is kept. Everything
    else is optuna's own; optuna itself is not modified."""

    def __init__(self, storage: optuna.storages.BaseStorage) -> None:
        import optuna

        self._optuna, self._storage = optuna, storage
        self.study: optuna.Study | None = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self._optuna, name)

    def create_study(self, *args: Any, **kwargs: Any) -> optuna.Study:
        if isinstance(kwargs.get("storage"), str):
            kwargs["storage"] = self._storage
        study = self._optuna.create_study(*args, **kwargs)
        wanted = kwargs.get("direction", "minimize")
        if study.directions != [self._optuna.study.StudyDirection[str(wanted).upper()]]:
            # optuna loads a stored study of the other direction silently: its "best" trial would be the worst
            raise ValueError(
                f"study {study.study_name!r} in the storage {_directions(study)}, and the zoo {wanted}s the "
                "evaluation return: pass another --study-name (or delete that study)"
            )
        self.study = study
        return study


def _directions(study: optuna.Study) -> str:
    return "optimizes in direction " + ", ".join(d.name.lower() for d in study.directions)


@contextmanager
def _zoo_module_uses(zoo_optuna: _OptunaOnStorage) -> Iterator[None]:
    import rl_zoo3.exp_manager

    original = rl_zoo3.exp_manager.optuna
    rl_zoo3.exp_manager.optuna = zoo_optuna  # type: ignore[assignment]
    try:
        yield
    finally:
        rl_zoo3.exp_manager.optuna = original


def _no_completed_trial(error: ValueError, study: optuna.Study | None) -> bool:
    """Whether ``error`` is the zoo asking for ``study.best_trial`` of a study with no completed
    trial (every finished one pruned or failed), and nothing else."""
    import optuna

    from_best_trial = any(frame.name == "best_trial" for frame in traceback.extract_tb(error.__traceback__))
    return (
        from_best_trial
        and study is not None
        and not study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
    )
