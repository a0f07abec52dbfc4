"""The paper experiment's quick profile, end to end, so that the pipeline cannot rot."""

import csv
import subprocess
import sys

import pytest

pytest.importorskip("rl_zoo3")
pytest.importorskip("matplotlib")


def test_quick_profile_runs_all_five_settings_and_resumes(tmp_path):
    out = tmp_path / "quick"
    command = [sys.executable, "-m", "sb3_bdpi.experiments.paper", "--quick", "--out", str(out), "--jobs", "2"]
    subprocess.run(command, check=True, cwd=tmp_path, capture_output=True, text=True)

    with open(out / "curves.csv") as f:
        rows = list(csv.DictReader(f))
    settings = {"proximity", "camera", "camera_acting", "camera_learning", "camera_both"}
    assert {r["setting"] for r in rows if r["curve"] == "training"} == settings
    assert {r["setting"] for r in rows if r["curve"] == "deployment"} == settings
    assert (out / "paper.png").stat().st_size > 10_000
    report = (out / "results.md").read_text()
    for label in ("proximity, no transfer", "camera, acting time (tl 0)", "camera, both (tl 0.01)"):
        assert label in report
    assert "The paper's ranking" in report and "Wall time" in report

    # the camera learners were advised by the same seed's proximity source
    config = (out / "runs" / "camera_acting" / "seed0" / "bdpi" / "EpuckCamera-v0_1" / "EpuckCamera-v0").glob("*.yml")
    assert any("proximity" in p.read_text() and "best_model.zip" in p.read_text() for p in config)

    report_md = tmp_path / "docs" / "results.md"
    again = subprocess.run(
        [*command, "--results-md", str(report_md)], check=True, cwd=tmp_path, capture_output=True, text=True
    )
    assert again.stdout.count("(finished)") == 5  # resumable: nothing is run twice
    assert "![training and deployment returns](results.png)" in report_md.read_text()
    assert (report_md.parent / "results.png").stat().st_size > 10_000  # the figure travels with the report
