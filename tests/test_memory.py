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
from sb3_bdpi.common.memory import keep_freed_memory
print(keep_freed_memory(), file=sys.stderr)
def step():
    blocks = [th.ones(400_000 + i) for i in range(4)]  # 1.6 MB each, freed together
for _ in range(5):
    step()  # warm-up
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(50):
    step()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _page_faults(keep: str) -> int:
    env = {**os.environ, "SB3_BDPI_KEEP_FREED_MEMORY": keep}
    out = subprocess.run([sys.executable, "-c", _CHURN], capture_output=True, text=True, env=env, check=True)
    return int(out.stdout.strip())


@glibc
def test_freed_blocks_are_reused_without_page_faults():
    kept, returned = _page_faults("1"), _page_faults("0")
    assert kept < 20, kept  # the same heap block every time
    assert returned > 50 * 390, returned  # glibc returned the heap's top: faulted in again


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
