"""The README's main job, `make demo`, runs and ends with the deployment comparison."""

import subprocess
import sys
from pathlib import Path

from sb3_bdpi import BDPI

DEMO = Path(__file__).parents[1] / "examples" / "transfer_demo.py"


def test_demo_trains_both_and_compares_them_deployed(tmp_path):
    out = tmp_path / "camera.zip"
    command = [sys.executable, str(DEMO), "--steps", "300", "--poses", "1", "--tensorboard-log", ""]
    result = subprocess.run([*command, "--out", str(out)], capture_output=True, text=True, timeout=600, check=True)
    lines = result.stdout.splitlines()
    assert any("[with transfer]" in line and "300 steps" in line for line in lines)  # progress is shown
    assert any("[without transfer]" in line for line in lines)
    last = lines[-5:]
    for name in ("with transfer", "teacher", "without transfer", "always forward"):
        assert any(line.strip().startswith(name) and "mean return" in line for line in last), result.stdout
    assert BDPI.load(out).has_advisor  # the saved policy knows its advisor, and deploys without it
