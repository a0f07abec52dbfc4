"""Training on CPU keeps freed memory for reuse (no page faults per step), unless told not to."""

import os
import platform
import subprocess
import sys

import pytest

from sb3_bdpi.common import memory

glibc = pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")

# Large blocks allocated and freed in turn, as a training step does; prints the page faults
_CHURN = """
import resource, sys
import torch as th
from sb3_bdpi.common import memory
memory.keep_freed_memory()
def step():
    # 40 MB each: above glibc's largest default mmap threshold (32 MiB), so by default every
    # such block is mapped afresh and faulted in page by page
    blocks = [th.ones(10_000_000 + i) for i in range(2)]
for _ in range(3):
    step()  # warm-up
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    step()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before, memory.mmap_threshold)
"""


def _page_faults(keep: str) -> tuple[int, int | None]:
    env = {**os.environ, "SB3_BDPI_KEEP_FREED_MEMORY": keep}
    out = subprocess.run([sys.executable, "-c", _CHURN], capture_output=True, text=True, env=env, check=True)
    faults, threshold = out.stdout.split()
    return int(faults), None if threshold == "None" else int(threshold)


@glibc
def test_freed_blocks_are_reused_without_page_faults():
    (kept, threshold), (returned, _) = _page_faults("1"), _page_faults("0")
    if threshold is None or threshold < 64 * 2**20:
        pytest.skip(f"this glibc takes an mmap threshold of {threshold}, too low for 40 MB blocks")
    assert kept < 20, kept  # the same heap block every time
    assert returned > 20 * 2 * 9_000, returned  # ~9,800 pages per block, faulted in every time


@glibc
def test_switched_off_by_the_environment(monkeypatch):
    monkeypatch.setenv("SB3_BDPI_KEEP_FREED_MEMORY", "0")
    monkeypatch.setattr(memory, "_applied", None)
    assert memory.keep_freed_memory() is False


def test_learning_on_cpu_raises_the_thresholds(monkeypatch):
    from sb3_bdpi import BDPI

    calls = []
    monkeypatch.setattr(memory, "_applied", None)
    monkeypatch.setattr(memory, "_raise_thresholds", lambda: calls.append(1) or True)
    model = BDPI(
        "MlpPolicy", "CartPole-v1", n_critics=2, critic_epochs=1, actor_epochs=1, learning_starts=8, batch_size=8
    )
    model.learn(10)
    model.learn(10)
    assert calls == [1]  # once per process
