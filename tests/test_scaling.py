"""Scaling out, on the real components: a PostgreSQL server shared by tuning workers, and a
Dask cluster of 2 worker processes running the paper experiment's grid. Nothing is mocked.

The PostgreSQL server runs from a temporary data directory on 127.0.0.1 (as an unprivileged
user when the tests run as root: PostgreSQL refuses root); the Dask scheduler and workers are
the ``dask`` command-line processes. Both are skipped only when their programs are missing,
and fail instead under CI (``.ci/run`` installs them).
"""

from __future__ import annotations

import contextlib
import csv
import glob
import json
import os
import pwd
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import pytest

pytest.importorskip("rl_zoo3")

from sb3_bdpi.experiments import grid  # noqa: E402

TRAIN = [sys.executable, "-m", "sb3_bdpi.train"]
STUDY = "bdpi-cartpole"


def missing(what: str) -> None:
    """Skip, or fail under CI, which must have what the tests need."""
    if os.environ.get("CI"):
        pytest.fail(f"{what}: CI must provide it (.ci/run installs it)")
    pytest.skip(what)


def need_module(name: str) -> None:
    try:
        __import__(name)
    except ImportError:
        missing(f"{name} is not installed (pip install -e '.[cluster]')")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def postgres_program(name: str) -> str | None:
    """``name`` on PATH, else in Debian's /usr/lib/postgresql/<version>/bin (newest first)."""
    found = shutil.which(name)
    if found:
        return found
    versions = glob.glob(f"/usr/lib/postgresql/*/bin/{name}")
    return max(versions, key=lambda p: int(re.sub(r"\D", "", p.split("/")[4]) or 0), default=None)


def stop_group(process: subprocess.Popen) -> None:
    """Stop a process started in its own session, and the processes it started."""
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGTERM)
        try:
            process.wait(20)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


# --------------------------------------------------------------------------------------------
# PostgreSQL
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def postgres():
    """The URL of a database on a PostgreSQL server of its own, stopped afterwards."""
    need_module("psycopg")
    initdb, pg_ctl = postgres_program("initdb"), postgres_program("pg_ctl")
    if not (initdb and pg_ctl):
        missing("PostgreSQL's initdb and pg_ctl are not installed (Debian: apt-get install postgresql)")
    as_user: dict = {}
    home = Path(tempfile.mkdtemp(prefix="sb3-bdpi-pg-"))  # under /tmp, which the server's user can reach
    if os.geteuid() == 0:  # PostgreSQL refuses to run as root
        name = next(n for n in ("postgres", "nobody") if _has_user(n))
        user = pwd.getpwnam(name)
        os.chown(home, user.pw_uid, user.pw_gid)
        as_user = {"user": user.pw_uid, "group": user.pw_gid, "extra_groups": []}
    data, port = home / "data", free_port()
    subprocess.run(
        [initdb, "-D", str(data), "-U", "bdpi", "--auth=trust", "-E", "UTF8", "--no-sync"],
        check=True,
        capture_output=True,
        cwd=home,
        **as_user,
    )
    options = f"-h 127.0.0.1 -p {port} -k {home} -c fsync=off"
    start = [pg_ctl, "-D", str(data), "-l", str(home / "server.log"), "-w", "-t", "60", "-o", options, "start"]
    subprocess.run(start, check=True, capture_output=True, cwd=home, **as_user)
    try:
        import psycopg

        with psycopg.connect(host="127.0.0.1", port=port, user="bdpi", dbname="postgres", autocommit=True) as db:
            db.execute("CREATE DATABASE bdpi")
        yield f"postgresql://bdpi@127.0.0.1:{port}/bdpi"
    finally:
        subprocess.run([pg_ctl, "-D", str(data), "-m", "immediate", "stop"], capture_output=True, cwd=home, **as_user)
        shutil.rmtree(home, ignore_errors=True)


def _has_user(name: str) -> bool:
    try:
        pwd.getpwnam(name)
        return True
    except KeyError:
        return False


def tuning_worker(
    url: str, logs: Path, steps: int, trials: int, study: str | None = STUDY, params: tuple[str, ...] = ()
) -> subprocess.Popen:
    """One ``-optimize`` worker of the shared study, with tiny budgets and 1 s heartbeats."""
    command = [
        *TRAIN,
        "--env",
        "CartPole-v1",
        "-optimize",
        "--storage",
        url,
        *(("--study-name", study) if study else ()),
        "--n-trials",
        str(trials),
        "-n",
        str(steps),
        "--n-evaluations",
        "2",
        "--eval-episodes",
        "2",
        "--pruner",
        "halving",
        "--n-startup-trials",
        "1",
        "--num-threads",
        "1",
        "-f",
        str(logs),
        "--no-optim-plots",
        "-params",
        f"learning_starts:{steps - 20}",  # a few training steps, whatever the sampled sizes
        *params,
    ]
    env = {**os.environ, "SB3_BDPI_OPTUNA_HEARTBEAT": "1"}
    log = open(logs.parent / f"worker-{time.monotonic_ns()}.log", "w")
    return subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)


def fresh_database(url: str, name: str) -> str:
    """The URL of a new, empty database on the server of ``url``."""
    import psycopg

    server, _ = url.rsplit("/", 1)
    host, port = server.split("@")[1].split(":")
    with psycopg.connect(host=host, port=int(port), user="bdpi", dbname="postgres", autocommit=True) as db:
        db.execute(f"CREATE DATABASE {name}")
    return f"{server}/{name}"


def worker_logs(logs: Path) -> str:
    return "\n".join(f"==== {log.name}\n{log.read_text()[-4000:]}" for log in logs.parent.glob("worker-*.log"))


def test_tuning_workers_started_together_on_an_empty_database_all_run(postgres, tmp_path):
    """Optuna's schema creation races when workers open an empty database at once; each worker
    must still run its trials (4 started in the same moment, as docs/zoo.md tells users to)."""
    import optuna

    url = fresh_database(postgres, "bdpi_race")
    logs = tmp_path / "logs"
    logs.mkdir()
    workers = [tuning_worker(url, logs, steps=200, trials=1) for _ in range(4)]
    codes = [worker.wait(300) for worker in workers]
    if any(codes):
        print(worker_logs(logs))
    assert codes == [0, 0, 0, 0], "a tuning worker failed: the logs are in the captured output"
    assert len(optuna.load_study(study_name=STUDY, storage=url).get_trials()) == 4


def test_a_tuning_error_reaches_the_user_with_a_non_zero_exit(postgres, tmp_path):
    """A stored study of the other direction is refused by optuna: the worker says so and fails."""
    import optuna

    url = fresh_database(postgres, "bdpi_direction")
    optuna.create_study(study_name="minimized", storage=url, direction="minimize")
    logs = tmp_path / "logs"
    logs.mkdir()
    worker = tuning_worker(url, logs, steps=200, trials=1, study="minimized")
    assert worker.wait(300) != 0
    assert "direction" in worker_logs(logs) and "has completed yet" not in worker_logs(logs)


def test_a_worker_without_study_name_among_several_studies_reports_its_own(postgres, tmp_path):
    """No --study-name: the zoo's new study is the one reported on, whatever else the database holds.
    Every trial here fails its training (an advised share out of range) and is pruned."""
    import optuna

    url = fresh_database(postgres, "bdpi_several")
    for name in ("one", "two"):
        optuna.create_study(study_name=name, storage=url, direction="maximize")
    logs = tmp_path / "logs"
    logs.mkdir()
    out_of_range = "advised_episodes:lambda progress: 2.0"  # accepted by the constructor, refused by learn()
    worker = tuning_worker(url, logs, steps=200, trials=1, study=None, params=(out_of_range,))
    code = worker.wait(300)
    said = worker_logs(logs)
    assert code == 0, said
    assert "has completed yet" in said
    names = {summary.study_name for summary in optuna.get_all_study_summaries(url)}
    assert len(names) == 3 and {"one", "two"} < names


def test_tuning_workers_share_one_study_on_postgresql(postgres, tmp_path):
    import optuna
    from optuna.trial import TrialState

    logs = tmp_path / "logs"
    logs.mkdir()
    # A worker killed in the middle of its trial: the trial stays RUNNING until another worker
    # starts a trial 4 heartbeats later, which marks it FAIL and queues its parameters again.
    doomed = tuning_worker(postgres, logs, steps=1_000_000, trials=1)
    deadline = time.monotonic() + 120
    running: list = []
    while not (running and running[0].params) and doomed.poll() is None and time.monotonic() < deadline:
        time.sleep(0.5)
        try:
            study = optuna.load_study(study_name=STUDY, storage=postgres)
            running = study.get_trials(states=(TrialState.RUNNING,))
        except KeyError:  # no study yet
            pass
    assert running, (logs.parent.glob("worker-*.log"), "the first worker never started a trial")
    time.sleep(2)  # a heartbeat or two, and every parameter sampled
    os.killpg(doomed.pid, signal.SIGKILL)
    doomed.wait()
    killed = running[0]
    time.sleep(5)  # longer than the grace period (4 heartbeats)

    start = time.perf_counter()
    workers = [tuning_worker(postgres, logs, steps=200, trials=2) for _ in range(2)]
    for worker in workers:
        code = worker.wait(240)
        if code != 0:  # pytest shows captured output in full, where it shortens an assertion message
            for log in logs.parent.glob("worker-*.log"):
                print(f"==== {log.name}\n{log.read_text()[-6000:]}")
        assert code == 0, "a tuning worker failed: its log is in the captured output"
    wall = time.perf_counter() - start

    trials = optuna.load_study(study_name=STUDY, storage=postgres).get_trials()
    by_number = {t.number: t for t in trials}
    assert len(by_number) == len(trials) == 5  # 1 killed + 2 workers x 2 trials, numbered once each
    killed = by_number[killed.number]  # as it was when it was failed
    assert killed.state == TrialState.FAIL and killed.params
    retried = [t for t in trials if t.system_attrs.get("failed_trial") == killed.number]
    assert len(retried) == 1 and retried[0].params == killed.params  # run again, by a surviving worker
    finished = [t for t in trials if t.state in (TrialState.COMPLETE, TrialState.PRUNED)]
    assert len(finished) == 4, [t.state for t in trials]
    # pruning: every trial's first evaluation reached the database, where the successive-halving
    # pruner ranked it among those of both workers (it records the rung in the trial)
    assert all(t.intermediate_values and "completed_rung_0" in t.system_attrs for t in finished)
    if not any(t.state == TrialState.COMPLETE for t in finished):
        # The pruner can prune every trial of so short a study: the workers say so, not crash
        said = [log.read_text() for log in logs.parent.glob("worker-*.log")]
        assert any("has completed yet" in text for text in said)
        return
    assert list(logs.glob("bdpi/report_CartPole-v1_2-trials-200-tpe-halving_*.csv"))  # the zoo's report
    print(f"2 workers x 2 trials in {wall:.0f} s; {sum(t.state == TrialState.PRUNED for t in finished)} pruned")

    # The best trial, as an entry of a hyperparameter file that the zoo trains with
    best_yml = tmp_path / "best.yml"
    shown = subprocess.run(
        [sys.executable, "-m", "sb3_bdpi.experiments.study", "--storage", postgres, "--study-name", STUDY]
        + ["--env", "CartPole-v1", "--yml", str(best_yml)],
        check=True,
        capture_output=True,
        text=True,
    )
    assert "5 trials" in shown.stdout and "1 fail" in shown.stdout
    import yaml

    entry = yaml.safe_load(best_yml.read_text())["CartPole-v1"]
    best = optuna.load_study(study_name=STUDY, storage=postgres).best_trial
    assert entry["n_critics"] == best.params["n_critics"]
    assert entry["batch_size"] == 2 ** best.params["batch_size_pow"]
    assert "net_arch=" in entry["policy_kwargs"] and "activation_fn=nn." in entry["policy_kwargs"]
    subprocess.run(
        [*TRAIN, "--env", "CartPole-v1", "--conf-file", str(best_yml), "-n", "64", "-f", str(tmp_path / "best")]
        + ["--num-threads", "1", "-params", "learning_starts:60"],
        check=True,
        capture_output=True,
    )
    config = (tmp_path / "best" / "bdpi" / "CartPole-v1_1" / "CartPole-v1" / "config.yml").read_text()
    assert dict(yaml.unsafe_load(config))["n_critics"] == best.params["n_critics"]  # what the zoo trained with


# --------------------------------------------------------------------------------------------
# Dask distributed
# --------------------------------------------------------------------------------------------
@contextlib.contextmanager
def local_cluster(folder: Path, n_workers: int, wrap: list[str] | None = None):
    """A Dask scheduler and ``n_workers`` worker processes (under one nanny process each), on
    127.0.0.1; yields the scheduler file. ``wrap`` goes before the worker command."""
    need_module("distributed")
    import distributed

    scheduler_file = folder / "scheduler.json"
    quiet = {"stdout": subprocess.DEVNULL, "start_new_session": True}
    scheduler = subprocess.Popen(
        [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0"]
        + ["--no-dashboard", "--scheduler-file", str(scheduler_file)],
        stderr=open(folder / "scheduler.log", "w"),
        **quiet,
    )
    workers = None
    try:
        deadline = time.monotonic() + 60
        while not scheduler_file.is_file() and time.monotonic() < deadline:
            time.sleep(0.2)
        workers = subprocess.Popen(
            [*(wrap or []), sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file"]
            + [str(scheduler_file), "--nworkers", str(n_workers), "--nthreads", "1", "--host", "127.0.0.1"]
            + ["--no-dashboard"],
            stderr=open(folder / "workers.log", "w"),
            **quiet,
        )
        with distributed.Client(scheduler_file=str(scheduler_file), timeout="30s") as client:
            client.wait_for_workers(n_workers, timeout=90)
        yield str(scheduler_file)
    finally:
        for process in (workers, scheduler):
            if process is not None:
                stop_group(process)


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    """The scheduler file of a local Dask cluster of 2 worker processes."""
    with local_cluster(tmp_path_factory.mktemp("dask"), 2) as scheduler_file:
        yield scheduler_file


def children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (Linux /proc)."""
    found = []
    for stat in glob.glob("/proc/[0-9]*/stat"):
        try:
            fields = Path(stat).read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.split("/")[2]))
    return found


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_paper_grid_on_a_cluster_survives_a_killed_worker(dask_cluster, tmp_path):
    import distributed

    out = tmp_path / "quick"
    command = [sys.executable, "-m", "sb3_bdpi.experiments.paper", "--quick", "--out", str(out)]
    command += ["--steps", "150", "--source-steps", "150", "--cluster", dask_cluster]  # 1 evaluation each
    start = time.perf_counter()
    runner = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path)
    lines: list[str] = []
    killed_run, orphans = None, []
    assert runner.stdout is not None
    for line in runner.stdout:
        lines.append(line)
        match = re.match(r"running\s+(\S+ seed \d+)\s+on (\S+) ", line)
        if match and killed_run is None:
            killed_run, address = match.groups()
            time.sleep(3)  # well into its training
            with distributed.Client(scheduler_file=dask_cluster, timeout="30s") as client:
                pid = client.run(os.getpid, workers=[address])[address]
            orphans = [p for p in children(pid) if "sb3_bdpi.train" in _cmdline(p)]  # the run's zoo process
            os.kill(pid, signal.SIGKILL)
    output = "".join(lines)
    assert runner.wait(300) == 0, output
    wall = time.perf_counter() - start
    assert killed_run is not None, output
    assert orphans, "the killed worker ran no zoo process"
    assert wait_until(lambda: not alive(orphans)), "the killed worker's zoo process outlived it"
    assert re.search(rf"running\s+{killed_run}\s+on .*\(attempt 2\)", output), output
    assert len(re.findall(r"^done ", output, re.MULTILINE)) == 5, output

    # every run present once, as in a local run
    settings = {"proximity", "camera", "camera_acting", "camera_learning", "camera_both"}
    for setting in settings:
        folder = out / "runs" / setting / "seed0"
        assert (folder / "finished.json").is_file()
        assert [p.name for p in (folder / "bdpi").iterdir()] == [
            f"{'EpuckProximity' if setting == 'proximity' else 'EpuckCamera'}-v0_1"
        ]
    with open(out / "curves.csv") as f:
        rows = list(csv.DictReader(f))
    assert {(r["setting"], r["seed"]) for r in rows} == {(s, "0") for s in settings}
    episodes = [(r["setting"], r["episode"]) for r in rows if r["curve"] == "training"]
    assert len(episodes) == len(set(episodes))
    assert (out / "paper.png").is_file() and "Wall time" in (out / "results.md").read_text()
    print(f"quick grid on 2 Dask workers, one killed: {wall:.0f} s")

    # resumable on the cluster: nothing runs twice
    again = subprocess.run(command, check=True, capture_output=True, text=True, cwd=tmp_path)
    assert again.stdout.count("(finished)") == 5 and "running" not in again.stdout


def test_sample_efficiency_benchmark_on_the_cluster(dask_cluster, tmp_path):
    """The benchmark's runs go through the same grid: 2 DQN seeds on the 2 workers."""
    script = Path(__file__).resolve().parent.parent / "benchmarks" / "sample_efficiency.py"
    out = tmp_path / "se"
    command = [sys.executable, str(script), "--envs", "CartPole-v1", "--algos", "dqn", "--seeds", "2"]
    command += ["--steps", "300", "--eval-freq", "150", "--eval-episodes", "1", "--out", str(out)]
    result = subprocess.run([*command, "--cluster", dask_cluster], capture_output=True, text=True, cwd=tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    assert len(re.findall(r"^running\s+dqn CartPole-v1 s\d\s+on tcp://127.0.0.1", result.stdout, re.M)) == 2
    for seed in (0, 1):
        rows = list(csv.DictReader(open(out / f"sample_efficiency__dqn__CartPole-v1__s{seed}__eval.csv")))
        assert rows[0]["env_step"] == "0" and int(rows[-1]["env_step"]) >= 300  # DQN steps in rollouts of 256
        assert (out / "logs" / f"sample_efficiency__dqn__CartPole-v1__s{seed}-300" / "train.log").is_file()
    assert (out / "sample_efficiency.md").is_file()


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_text().replace("\0", " ")
    except OSError:
        return ""


def _state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return "zombie"


def test_cluster_check_finds_the_shared_folder_and_sb3_bdpi(dask_cluster, tmp_path):
    client = grid.connect(dask_cluster)
    try:
        facts = grid.check_workers(client, tmp_path / "shared")
    finally:
        client.close()
    assert len(facts) == 2
    assert all(f["sb3_bdpi"] and f["host"] == socket.gethostname() for f in facts.values())
    assert list((tmp_path / "shared").iterdir()) == []  # the probe is cleaned up


def test_cluster_check_names_a_worker_that_cannot_see_the_folder(tmp_path):
    """A worker in a mount namespace of its own, with a tmpfs over the shared folder."""
    unshare = shutil.which("unshare")
    if os.geteuid() != 0 or unshare is None or subprocess.run([unshare, "-m", "true"]).returncode != 0:
        pytest.skip("needs root and unshare(1) to hide a folder from a worker")
    shared = tmp_path / "shared"
    shared.mkdir()
    wrap = [unshare, "-m", "sh", "-c", f'mount -t tmpfs none "{shared}" && exec "$@"', "sh"]
    with local_cluster(tmp_path, 1, wrap) as scheduler_file:
        client = grid.connect(scheduler_file)
        try:
            with pytest.raises(RuntimeError, match=rf"the runs need {shared}, which 1 of 1 workers cannot see"):
                grid.check_workers(client, shared)
        finally:
            client.close()


# --------------------------------------------------------------------------------------------
# The grid here, with real processes
# --------------------------------------------------------------------------------------------
def test_a_failed_job_stops_only_the_jobs_that_need_it(tmp_path, capsys):
    def job(name: str, code: str, needs: tuple = ()) -> grid.Job:
        return grid.Job(name, tmp_path / name, ["-c", code], needs)

    source = job("source", "import sys; print('broken'); sys.exit(3)")
    dependent = job("dependent", "pass", (source,))
    other = job("other", "print('fine')")
    failed = grid.run([source, dependent, other], parallel=2)
    assert failed == [source, dependent]
    assert other.finished and not source.finished and not dependent.folder.exists()
    assert "broken" in source.log.read_text()
    output = capsys.readouterr().out
    assert re.search(r"failed\s+source\s+source: exit status 3; see .*source/train.log", output)
    assert re.search(r"not run\s+dependent\s+\(needs source, which failed\)", output)
    record = json.loads((other.folder / "finished.json").read_text())
    assert record["command"][0] == sys.executable and record["wall_s"] > 0
    # the finished job is skipped the next time; the failed ones run again
    assert grid.run([source, dependent, other], parallel=2) == [source, dependent]
    assert "(finished)" in capsys.readouterr().out


def descendants(pid: int) -> list[int]:
    """``pid``'s children, their children, and so on."""
    found, frontier = [], [pid]
    while frontier:
        frontier = [child for parent in frontier for child in children(parent)]
        found += frontier
    return found


def alive(pids: list[int]) -> list[int]:
    return [p for p in pids if Path(f"/proc/{p}").exists() and "zombie" not in _state(p)]


def wait_until(condition: Callable[[], bool], timeout: float = 300.0) -> bool:
    """Poll ``condition`` until it holds (a busy machine may take long; never a fixed short budget)."""
    deadline = time.monotonic() + timeout
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.2)
    return condition()


@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupted_grid_leaves_no_job_running(tmp_path, stop):
    """Ctrl-C or SIGTERM to the runner alone: the jobs' processes, and the processes they started, are
    gone; nothing is finished."""
    job = (
        "import subprocess, sys, time; "
        "subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(121)']); time.sleep(120)"
    )
    # The runner as a terminal's foreground starts it: a suite launched in the background (`make
    # test &`, nohup) inherits SIGINT ignored, and Python then installs no KeyboardInterrupt
    # handler, so Ctrl-C could not reach the runner at all (the test failed only that way)
    code = (
        "import signal; signal.signal(signal.SIGINT, signal.default_int_handler); "
        "signal.signal(signal.SIGTERM, signal.SIG_DFL); "
        "from pathlib import Path; from sb3_bdpi.experiments import grid; "
        "grid.run([grid.Job(f'sleep {i}', Path(__import__('sys').argv[1]) / str(i), "
        f"['-c', {job!r}]) for i in range(2)], parallel=2)"
    )
    runner = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], stdout=subprocess.PIPE, text=True)

    def started() -> list[int]:
        return [p for p in descendants(runner.pid) if "time.sleep(121)" in _cmdline(p)]

    assert wait_until(lambda: len(started()) == 2 or runner.poll() is not None)
    jobs = descendants(runner.pid)
    assert len(started()) == 2, "the jobs' own children never started"
    runner.send_signal(stop)
    assert wait_until(lambda: runner.poll() is not None and not alive(jobs)), f"still running: {alive(jobs)}"
    assert runner.returncode != 0
    assert not list(tmp_path.glob("*/finished.json"))
