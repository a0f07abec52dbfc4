"""Every code snippet of the README runs as written, with tiny budgets (the only edits made)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCK = re.compile(r"```(\w+)\n(.*?)```", re.DOTALL)

# The budgets a snippet states, and what the test runs instead; each must be found in the README
TINY_BUDGETS = {
    "model.learn(20_000": "model.learn(300",
    "model.learn(5_000": "model.learn(100",
    "model.learn(10_000": "model.learn(300",
    "for _ in range(500):": "for _ in range(20):",
}
# Shell lines checked elsewhere or that start a server: the paper experiment (tests/test_paper.py,
# --quick), make's targets (CI runs `make test`; tests/test_demo.py), TensorBoard's web server
NOT_RUN_HERE = ("python -m sb3_bdpi.experiments.paper", "make ", "tensorboard --logdir")
TINY_COMMANDS = {"python -m sb3_bdpi.train": " -n 300", "python -m sb3_bdpi.enjoy": " -n 50"}


def blocks(language: str) -> list[str]:
    return [code for lang, code in BLOCK.findall(README.read_text()) if lang == language]


def test_the_readme_states_the_budgets_the_test_shrinks():
    code = "\n".join(blocks("python"))
    assert [budget for budget in TINY_BUDGETS if budget not in code] == []


def shrink(code: str) -> str:
    for budget, tiny in TINY_BUDGETS.items():
        code = code.replace(budget, tiny)
    return code


@pytest.mark.parametrize("index", range(len(blocks("python"))))
def test_python_snippet_runs_as_written(index, tmp_path):
    code = shrink(blocks("python")[index])
    result = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, f"{code}\n---\n{result.stderr[-3000:]}"


def test_shell_snippets_run_as_written(tmp_path):
    lines = [line.strip() for code in blocks("bash") for line in code.splitlines() if line.strip()]
    ran = []
    for line in lines:
        if line.startswith(NOT_RUN_HERE):
            continue
        prefix = next((p for p in TINY_COMMANDS if line.startswith(p)), None)
        assert prefix is not None, f"a README command this test does not know how to run small: {line}"
        command = line.replace("python", sys.executable, 1) + TINY_COMMANDS[prefix]
        result = subprocess.run(command, shell=True, cwd=tmp_path, capture_output=True, text=True, timeout=600)
        assert result.returncode == 0, f"{command}\n---\n{result.stdout[-2000:]}\n{result.stderr[-3000:]}"
        ran.append(prefix)
    assert sorted(set(ran)) == sorted(TINY_COMMANDS)
    assert list((tmp_path / "runs").rglob("events.out.tfevents.*")), "the -tb runs folder has TensorBoard events"
