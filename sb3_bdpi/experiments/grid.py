"""Run a grid of training processes on this machine, or on a Dask distributed cluster.

A :class:`Job` is one command (``python -m sb3_bdpi.train ...``) with its own folder, in which
it leaves ``train.log`` (its output) and, once it has succeeded, ``finished.json`` (the command
and its wall time). :func:`run` runs the unfinished jobs of a grid, each as soon as the jobs it
needs have finished, and prints what is queued, running, done, failed or skipped, with the log
of each. A finished job is not run again if it was made the same way (:func:`recipe`: its
arguments, the package versions and the training code), so a grid that was interrupted, or whose
cluster was restarted, resumes where it stopped; a job found unfinished starts again from
scratch, and a finished one made differently is named (or, asked to, run again).

Without a cluster address the jobs run here, ``parallel`` at a time. With one, they are
submitted to the Dask scheduler at that address (``tcp://host:8786``, or the path of a
scheduler file): every worker runs its jobs in subprocesses of its own Python, in the same job
folders, so the folders must lie on a filesystem that the workers share with this machine at
the same path (checked before anything is submitted). A worker that dies takes its job's process
with it; Dask runs the job again on another worker.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

EVENT_TOPIC = "sb3-bdpi-grid"  # the workers' "running" events, on the Dask scheduler
CANCEL_POLL_S = 2.0  # how often a job on a worker checks whether it is still wanted


@dataclass(eq=False)
class Job:
    """One training process of a grid.

    :param name: what the progress lines call it, e.g. ``"camera_acting seed 0"``
    :param folder: its own folder (emptied before it starts); holds ``train.log`` and ``finished.json``
    :param args: the command after the Python interpreter, e.g. ``["-m", "sb3_bdpi.train", ...]``;
        the interpreter is that of the machine that runs it
    :param needs: the jobs that must have finished before it starts
    """

    name: str
    folder: Path
    args: list[str]
    needs: tuple[Job, ...] = ()

    @property
    def log(self) -> Path:
        return self.folder / "train.log"

    @property
    def finished(self) -> bool:
        return (self.folder / "finished.json").is_file()

    @property
    def key(self) -> str:
        """Its Dask key: the same for the same folder, so a resubmitted job is the same task."""
        digest = hashlib.sha1(str(self.folder.resolve()).encode()).hexdigest()[:12]
        return f"sb3-bdpi-{self.name.replace(' ', '-')}-{digest}"


class JobFailed(RuntimeError):
    """A job's process exited with an error (its log says why)."""


# --------------------------------------------------------------------------------------------
# One job
# --------------------------------------------------------------------------------------------
def execute(job: Job, stop: Callable[[], bool] | None = None) -> float:
    """Run one job in a subprocess, from scratch; return its wall time in seconds.

    :param stop: polled every few seconds while it runs; when it returns True the process is
        killed and :class:`JobFailed` raised (a cluster job whose result nobody wants any more)
    """
    if job.folder.exists():
        shutil.rmtree(job.folder)
    job.folder.mkdir(parents=True)
    command = [sys.executable, *job.args]
    start = time.perf_counter()
    with open(job.log, "w") as log:
        # A session of its own: the job and whatever it starts are one process group, stopped as one
        supervised = [sys.executable, "-m", "sb3_bdpi.experiments.supervise", str(os.getpid()), *command]
        process = subprocess.Popen(supervised, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            while True:
                try:
                    returncode = process.wait(timeout=CANCEL_POLL_S if stop else None)
                    break
                except subprocess.TimeoutExpired:
                    if stop is not None and stop():
                        _stop_group(process)
                        raise JobFailed(f"{job.name}: cancelled") from None
        finally:
            if process.poll() is None:  # interrupted here: leave nothing behind
                _stop_group(process)
    if returncode != 0:
        raise JobFailed(f"{job.name}: exit status {returncode}; see {job.log}")
    wall = time.perf_counter() - start
    finish(job, wall)
    return wall


def finish(job: Job, wall_s: float) -> None:
    """Mark ``job`` finished: ``finished.json`` with its recipe (what a rerun must match to reuse it)."""
    record = {"command": [sys.executable, *job.args], "wall_s": wall_s, "host": socket.gethostname(), **recipe(job)}
    partial = job.folder / "finished.json.tmp"
    partial.write_text(json.dumps(record, indent=1))
    partial.replace(job.folder / "finished.json")  # atomic: a job is finished or not


# --------------------------------------------------------------------------------------------
# What a finished job was made with: reused only by a job made the same way
# --------------------------------------------------------------------------------------------
VERSIONED = ("sb3-bdpi", "stable-baselines3", "rl-zoo3", "gymnasium", "pybullet", "torch")
# Their .py, .cpp and .yml files: the training code (the shipped hyperparameters are a package of
# their own in an editable install, outside sb3_bdpi's folder)
CODE_PACKAGES = ("sb3_bdpi", "sb3_bdpi.hyperparams", "epuck_gym")


def recipe(job: Job) -> dict[str, Any]:
    """What counts for reusing a finished job: its arguments (the command after the interpreter),
    the versions of the packages it trains with, and a fingerprint of the training code (a change
    to any source file of ``sb3_bdpi`` or ``epuck_gym``, hyperparameter files included)."""
    return {"args": list(job.args), "versions": _versions(), "code": _code_fingerprint()}


def differences(job: Job) -> list[str]:
    """How the finished ``job``'s record differs from what it would be made with now (empty: reusable)."""
    try:
        record = json.loads((job.folder / "finished.json").read_text())
    except (OSError, ValueError):
        return ["its finished.json cannot be read"]
    if "args" not in record:
        return ["it was recorded without its recipe (by an older sb3-bdpi)"]
    now, found = recipe(job), []
    if record["args"] != now["args"]:
        found.append(f"arguments: {_argument_change(record['args'], now['args'])}")
    for package in VERSIONED:
        before, after = record.get("versions", {}).get(package), now["versions"][package]
        if before != after:
            found.append(f"{package} {before} -> {after}")
    if record.get("code") != now["code"]:
        found.append("the training code (sb3_bdpi or epuck_gym sources) changed")
    return found


def _argument_change(before: list[str], after: list[str]) -> str:
    removed = [a for a in before if a not in after]
    added = [a for a in after if a not in before]
    return f"{' '.join(removed) or '(none)'} -> {' '.join(added) or '(none)'}" if removed or added else "reordered"


def _versions() -> dict[str, str | None]:
    from importlib.metadata import PackageNotFoundError, version

    found: dict[str, str | None] = {}
    for package in VERSIONED:
        try:
            found[package] = version(package)
        except PackageNotFoundError:
            found[package] = None
    return found


_fingerprint: str | None = None


def _code_fingerprint() -> str:
    global _fingerprint
    if _fingerprint is None:
        import importlib.util

        digest = hashlib.sha256()
        for package in CODE_PACKAGES:
            spec = importlib.util.find_spec(package)
            for location in (spec.submodule_search_locations or []) if spec else []:
                root = Path(location)
                for path in sorted(p for p in root.rglob("*") if p.suffix in (".py", ".cpp", ".yml")):
                    digest.update(f"{package}/{path.relative_to(root).as_posix()}\0".encode())
                    digest.update(path.read_bytes())
        _fingerprint = digest.hexdigest()[:16]
    return _fingerprint


class ChangedRuns(RuntimeError):
    """Finished jobs whose recipe differs from the grid's: reusing them would mix two experiments."""


def _stop_group(process: subprocess.Popen) -> None:
    """Kill a job's whole process group (the job and the processes it started), then reap it."""
    try:
        os.killpg(process.pid, signal.SIGKILL)
    except ProcessLookupError:  # already gone
        pass
    process.wait()


# --------------------------------------------------------------------------------------------
# Progress
# --------------------------------------------------------------------------------------------
class Progress:
    """Prints one line per change: ``<status> <job> <detail> [done d/n]``."""

    def __init__(self, jobs: list[Job], out: Any = None) -> None:
        self.total = len(jobs)
        self.done = sum(job.finished for job in jobs)
        self.failed: list[Job] = []
        self.out = out
        self._lock = threading.Lock()

    def __call__(self, status: str, job: Job, detail: str = "") -> None:
        with self._lock:
            if status == "done":
                self.done += 1
            elif status in ("failed", "not run"):
                self.failed.append(job)
            counts = f"[done {self.done}/{self.total}" + (f", failed {len(self.failed)}]" if self.failed else "]")
            print(f"{status:<8} {job.name:<24} {detail}  {counts}".rstrip(), file=self.out or sys.stdout, flush=True)


# --------------------------------------------------------------------------------------------
# The grid
# --------------------------------------------------------------------------------------------
def run(
    jobs: list[Job],
    parallel: int = 1,
    cluster: str | None = None,
    shared: Path | list[Path] | None = None,
    execute: Callable[[Job, Callable[[], bool]], float] = execute,
    rerun_changed: bool = False,
) -> list[Job]:
    """Run the unfinished jobs, here (``parallel`` at a time) or on the Dask cluster at ``cluster``.

    A finished job is reused only if its recorded recipe (:func:`recipe`: arguments, package
    versions, training code) is what it would be made with now, and the jobs it needs are reused
    too. Otherwise :class:`ChangedRuns` names them and what differs, unless ``rerun_changed``,
    which runs them again.

    :param shared: with a cluster, the folders that every worker must see at the same path
        (default: the jobs' common parent folder)
    :param execute: what runs one job here, given the job and a function that says when to stop
        (tests replace it)
    :return: the jobs that failed or could not run because a job they need failed
    """
    _check_finished(jobs, rerun_changed)
    progress = Progress(jobs)
    for job in jobs:
        if job.finished:
            print(f"{'skipped':<8} {job.name:<24} (finished)  {job.folder}", flush=True)
    pending = [job for job in jobs if not job.finished]
    unknown = {need.name for job in pending for need in job.needs if not need.finished and need not in pending}
    if unknown:
        raise ValueError(f"jobs need jobs that are neither finished nor in the grid: {sorted(unknown)}")
    if cluster is None:
        _run_here(pending, parallel, progress, execute)
    else:
        folders = [shared] if isinstance(shared, Path) else list(shared or [_common_parent(jobs)])
        _run_on_cluster(pending, cluster, folders, progress)
    return progress.failed


def _check_finished(jobs: list[Job], rerun_changed: bool) -> None:
    """Find finished jobs that cannot be reused; rerun them (``rerun_changed``) or raise :class:`ChangedRuns`."""
    stale: dict[Job, list[str]] = {}
    for job in _in_dependency_order(jobs):
        if not job.finished:
            continue
        found = differences(job)
        found += [f"it needs {need.name}, which runs again" for need in job.needs if need in stale or not need.finished]
        if found:
            stale[job] = found
    if not stale:
        return
    if not rerun_changed:
        lines = "\n".join(f"  {job.name} ({job.folder}): {'; '.join(found)}" for job, found in stale.items())
        raise ChangedRuns(
            f"{len(stale)} finished runs were made differently from what this command would make:\n{lines}\n"
            "Rerun them with --rerun (their folders are replaced), or give another --out to keep them."
        )
    for job in stale:
        (job.folder / "finished.json").unlink()


def _run_here(
    pending: list[Job], parallel: int, progress: Progress, execute: Callable[[Job, Callable[[], bool]], float]
) -> None:
    for job in pending:
        progress("queued", job, _needs_text(job, pending))
    stopping = threading.Event()  # set when this is interrupted: the running jobs' processes are killed
    with ThreadPoolExecutor(max_workers=parallel) as pool:  # each job is its own process
        try:
            _schedule_here(pending, parallel, progress, execute, pool, stopping.is_set)
        except BaseException:
            stopping.set()
            raise


def _schedule_here(
    pending: list[Job],
    parallel: int,
    progress: Progress,
    execute: Callable[[Job, Callable[[], bool]], float],
    pool: ThreadPoolExecutor,
    stop: Callable[[], bool],
) -> None:
    """Start each job once those it needs have finished, ``parallel`` at a time, until none is left."""
    running: dict = {}
    while pending or running:
        for job in [j for j in pending if any(need in progress.failed for need in j.needs)]:
            pending.remove(job)
            failed = [need.name for need in job.needs if need in progress.failed]
            progress("not run", job, f"(needs {', '.join(failed)}, which failed)")
        ready = [job for job in pending if all(need.finished for need in job.needs)]
        for job in ready[: parallel - len(running)]:
            pending.remove(job)
            progress("running", job, f"log {job.log}")
            running[pool.submit(execute, job, stop)] = job
        if not running:
            if pending:  # what is left waits on jobs that can never finish
                raise RuntimeError(f"{len(pending)} jobs wait for jobs that did not finish")
            break
        done, _ = wait(running, return_when=FIRST_COMPLETED)
        for future in done:
            job = running.pop(future)
            if future.exception() is None:
                progress("done", job, f"in {future.result():.0f} s")
            else:
                progress("failed", job, f"{future.exception()} (log {job.log})")


def _needs_text(job: Job, pending: Iterable[Job]) -> str:
    waits = [need.name for need in job.needs if need in pending]
    return f"(after {', '.join(waits)})" if waits else ""


def _common_parent(jobs: list[Job]) -> Path:
    return Path(os.path.commonpath([str(job.folder.resolve()) for job in jobs]))


# --------------------------------------------------------------------------------------------
# On a Dask cluster
# --------------------------------------------------------------------------------------------
def connect(address: str) -> Any:
    """A Dask client of the scheduler at ``address`` (``tcp://host:port`` or a scheduler file)."""
    try:
        from distributed import Client
    except ImportError as error:
        raise ImportError('a cluster needs Dask distributed: pip install "sb3-bdpi[cluster]"') from error
    if os.path.isfile(address):
        return Client(scheduler_file=address, timeout="30s")
    return Client(address, timeout="30s")


def check_workers(client: Any, shared: Path | list[Path]) -> dict[str, dict]:
    """Check that every worker sees the ``shared`` folders (at the same paths) and has sb3_bdpi.

    :return: per worker address, what it reported (host, Python, sb3_bdpi's version)
    :raises RuntimeError: no worker, or workers that cannot see a folder or lack sb3_bdpi
    """
    folders = [shared] if isinstance(shared, Path) else shared
    try:
        client.wait_for_workers(1, timeout=60)
    except TimeoutError as error:
        raise RuntimeError(f"no worker joined the scheduler {client.scheduler.address} in 60 s") from error
    token = uuid.uuid4().hex
    probes = []
    for folder in folders:
        folder.mkdir(parents=True, exist_ok=True)
        probes.append(folder / f".sb3-bdpi-probe-{token}")
        probes[-1].write_text(token)
    try:
        facts = client.run(_worker_facts, [str(probe) for probe in probes])
    finally:
        for probe in probes:
            probe.unlink()
    for folder, probe in zip(folders, probes):
        blind = [address for address, fact in facts.items() if fact["probes"].get(str(probe)) != token]
        if blind:
            where = ", ".join(f"{address} on {facts[address]['host']}" for address in blind)
            raise RuntimeError(
                f"the runs need {folder}, which {len(blind)} of {len(facts)} workers cannot see ({where}): "
                "the workers need a filesystem shared with this machine, mounted at the same path "
                "(give --out a folder on it)"
            )
    missing = [address for address, fact in facts.items() if fact["sb3_bdpi"] is None]
    if missing:
        raise RuntimeError(f"workers without sb3_bdpi installed: {', '.join(missing)}")
    return facts


def _worker_facts(probes: list[str]) -> dict:
    """Runs on every worker: what :func:`check_workers` checks."""
    seen: dict[str, str | None] = {}
    for probe in probes:
        try:
            seen[probe] = Path(probe).read_text()
        except OSError:
            seen[probe] = None
    try:
        from importlib.metadata import version

        sb3_bdpi: str | None = version("sb3-bdpi")
    except Exception:
        sb3_bdpi = None
    return {"host": socket.gethostname(), "python": sys.executable, "sb3_bdpi": sb3_bdpi, "probes": seen}


def _run_on_cluster(pending: list[Job], address: str, shared: list[Path], progress: Progress) -> None:
    from distributed import as_completed

    client = connect(address)
    try:
        facts = check_workers(client, shared)
        hosts = sorted({fact["host"] for fact in facts.values()})
        dashboard = f"; dashboard {client.dashboard_link}" if "dashboard" in client.scheduler_info()["services"] else ""
        print(f"cluster  {address}: {len(facts)} workers on {', '.join(hosts)}{dashboard}", flush=True)
        if not pending:
            return
        by_key = {job.key: job for job in pending}
        attempts: dict[str, int] = {}

        def on_event(event: tuple[float, dict]) -> None:
            message = event[1]
            job = by_key.get(message.get("key"))
            if job is None:  # another grid on the same cluster
                return
            attempts[job.key] = attempts.get(job.key, 0) + 1
            again = f" (attempt {attempts[job.key]})" if attempts[job.key] > 1 else ""
            progress("running", job, f"on {message['worker']} ({message['host']}){again}, log {job.log}")

        client.subscribe_topic(EVENT_TOPIC, on_event)
        futures: dict[Job, Any] = {}
        for job in _in_dependency_order(pending):  # a future is submitted after those it needs
            progress("queued", job, _needs_text(job, pending))
            needs = [futures[need] for need in job.needs if need in futures]
            futures[job] = client.submit(
                _run_on_worker, job.name, str(job.folder), job.args, *needs, key=job.key, pure=False
            )
        try:
            for future in as_completed(list(futures.values())):
                job = by_key[future.key]
                if future.status == "finished":
                    progress("done", job, f"in {future.result():.0f} s")
                elif future.status == "cancelled":  # by another client of the scheduler
                    progress("failed", job, "cancelled on the cluster")
                elif any(need in progress.failed for need in job.needs):
                    failed = [need.name for need in job.needs if need in progress.failed]
                    progress("not run", job, f"(needs {', '.join(failed)}, which failed)")
                else:
                    progress("failed", job, f"{future.exception()} (log {job.log})")
        except BaseException:
            client.cancel(list(futures.values()))  # the workers stop these jobs' processes
            raise
        finally:
            client.unsubscribe_topic(EVENT_TOPIC)
    finally:
        client.close()


def _in_dependency_order(jobs: list[Job]) -> list[Job]:
    ordered: list[Job] = []
    placed: set[int] = set()

    def place(job: Job) -> None:
        if id(job) in placed:
            return
        for need in job.needs:
            if need in jobs:
                place(need)
        placed.add(id(job))
        ordered.append(job)

    for job in jobs:
        place(job)
    return ordered


def _run_on_worker(name: str, folder: str, args: list[str], *needed: float) -> float:
    """The Dask task of one job: runs on a worker, once the jobs it needs have returned."""
    from distributed import get_worker

    worker = get_worker()
    key = worker.get_current_task()
    job = Job(name, Path(folder), list(args))
    if job.finished:  # finished by an earlier submission, e.g. before the cluster restarted
        return float(json.loads((job.folder / "finished.json").read_text())["wall_s"])
    worker.log_event(EVENT_TOPIC, {"key": key, "worker": worker.address, "host": socket.gethostname()})

    def unwanted() -> bool:  # released while running: no client waits for it any more
        try:  # the worker's state machine: not a public API, so a change of it only loses this check
            task = worker.state.tasks.get(key)
        except AttributeError:
            return False
        return task is None or task.state == "cancelled"

    return execute(job, stop=unwanted)
