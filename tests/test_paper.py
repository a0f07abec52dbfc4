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
    for label in ("proximity, no transfer", "camera, acting time (tl 0)", "camera, both (tl 0.5)"):
        assert label in report
    assert "The paper's ranking" in report and "Wall time" in report
    assert report.index("## Deployment") < report.index("## Training")  # the result leads
    assert "Deployed alone, the camera policy learned without transfer scores" in report

    # the camera learners were advised by the same seed's proximity source
    config = (out / "runs" / "camera_acting" / "seed0" / "bdpi" / "EpuckCamera-v0_1" / "EpuckCamera-v0").glob("*.yml")
    assert any("proximity" in p.read_text() and "EpuckProximity-v0.zip" in p.read_text() for p in config)

    report_md = tmp_path / "docs" / "results.md"
    again = subprocess.run(
        [*command, "--results-md", str(report_md)], check=True, cwd=tmp_path, capture_output=True, text=True
    )
    assert again.stdout.count("(finished)") == 5  # resumable: nothing is run twice
    assert "no run left for this invocation" in report_md.read_text()

    # another budget in the same folder: the finished runs are not passed off as this command's
    other = subprocess.run(
        [*command, "--steps", "200", "--source-steps", "200"], cwd=tmp_path, capture_output=True, text=True
    )
    assert other.returncode != 0 and "running" not in other.stdout
    assert "5 finished runs were made differently" in other.stderr and "--rerun" in other.stderr
    assert "arguments: 300 -> 200" in other.stderr
    assert "![training and deployment returns](results.png)" in report_md.read_text()
    assert (report_md.parent / "results.png").stat().st_size > 10_000  # the figure travels with the report


def test_runs_start_when_what_they_need_has_finished(tmp_path):
    """Advised camera runs wait for their own seed's source only; the rest fill free slots."""
    import threading
    import time

    from sb3_bdpi.experiments import grid, paper

    events, lock = [], threading.Lock()

    def fake_execute(job, stop):
        with lock:
            events.append(("start", job.name))
        time.sleep(0.05 if job.name != "proximity seed 1" else 0.3)  # seed 1's source is slow
        job.folder.mkdir(parents=True, exist_ok=True)
        grid.finish(job, 0.0)
        with lock:
            events.append(("end", job.name))
        return 0.0

    sources = {seed: paper.Run(paper.SETTINGS[0], seed, tmp_path) for seed in range(2)}
    runs = list(sources.values()) + [
        paper.Run(setting, seed, tmp_path, needs=(sources[seed],) if setting.advised else ())
        for setting in paper.SETTINGS[1:]
        for seed in range(2)
    ]
    jobs: dict = {}
    for run in runs:
        jobs[id(run)] = paper.job(run, [], jobs)
    assert grid.run(list(jobs.values()), parallel=2, execute=fake_execute) == []
    order = {event: i for i, event in enumerate(events)}
    assert len(events) == 2 * len(runs)
    for job in jobs.values():
        for need in job.needs:
            assert order[("start", job.name)] > order[("end", need.name)]
    # Seed 0's advised runs did not wait for seed 1's slow source
    assert order[("start", "camera_acting seed 0")] < order[("end", "proximity seed 1")]
    # A second call finds everything finished and runs nothing
    events.clear()
    grid.run(list(jobs.values()), parallel=2, execute=fake_execute)
    assert events == []


def test_finished_runs_are_reused_only_when_made_the_same_way(tmp_path):
    """A finished run counts for a grid only if its recorded arguments, package versions and code
    match; otherwise the grid names it (and what differs) or, asked to, runs it again, with the
    runs that need it."""
    import json

    from sb3_bdpi.experiments import grid

    ran = []

    def fake_execute(job, stop):
        ran.append(job.name)
        job.folder.mkdir(parents=True, exist_ok=True)
        grid.finish(job, 0.0)
        return 0.0

    def jobs(source_args, camera_args):
        source = grid.Job("source", tmp_path / "source", source_args)
        return [
            source,
            grid.Job("camera", tmp_path / "camera", camera_args, needs=(source,)),
            grid.Job("other", tmp_path / "other", ["-c", "0"]),
        ]

    grid.run(jobs(["-c", "1"], ["-c", "2"]), execute=fake_execute)
    assert ran == ["source", "camera", "other"]
    ran.clear()
    grid.run(jobs(["-c", "1"], ["-c", "2"]), execute=fake_execute)
    assert ran == []  # the same recipe: reused

    with pytest.raises(grid.ChangedRuns) as refused:
        grid.run(jobs(["-c", "1", "--steps", "9"], ["-c", "2"]), execute=fake_execute)
    message = str(refused.value)
    assert "source" in message and "(none) -> --steps 9" in message
    assert "camera" in message and "it needs source, which runs again" in message
    assert "  other (" not in message and ran == []

    grid.run(jobs(["-c", "1", "--steps", "9"], ["-c", "2"]), execute=fake_execute, rerun_changed=True)
    assert ran == ["source", "camera"]

    record = tmp_path / "other" / "finished.json"  # made by another version of a package
    changed = json.loads(record.read_text())
    changed["versions"]["stable-baselines3"] = "0.0.1"
    record.write_text(json.dumps(changed))
    with pytest.raises(grid.ChangedRuns, match=r"stable-baselines3 0\.0\.1 -> "):
        grid.run(jobs(["-c", "1", "--steps", "9"], ["-c", "2"]), execute=fake_execute)
    changed["code"] = "0" * 16
    record.write_text(json.dumps({k: v for k, v in changed.items() if k != "args"}))
    with pytest.raises(grid.ChangedRuns, match="without its recipe"):
        grid.run(jobs(["-c", "1", "--steps", "9"], ["-c", "2"]), execute=fake_execute)


def test_a_subset_of_settings_brings_the_source_it_needs():
    from sb3_bdpi.experiments import paper

    assert [s.name for s in paper.chosen_settings("camera_both")] == ["proximity", "camera_both"]
    assert [s.name for s in paper.chosen_settings("camera, proximity")] == ["proximity", "camera"]
    assert [s.name for s in paper.chosen_settings("camera")] == ["camera"]
    with pytest.raises(ValueError, match="unknown.*camera_bothh.*choose from proximity, camera"):
        paper.chosen_settings("camera_bothh")


def _params(command: list[str]) -> dict[str, str]:
    """The zoo command's -params, as {key: value}."""
    given = command[command.index("-params") + 1 :] if "-params" in command else []
    return dict(p.split(":", 1) for p in given)


def test_profiles_differ_in_how_the_camera_learns_and_settings_in_their_transfer_only(tmp_path):
    from sb3_bdpi.experiments import paper

    def commands(profile):
        runs = [paper.Run(s, 0, tmp_path, profile=paper.PROFILES[profile]) for s in paper.SETTINGS]
        return {r.setting.name: paper.zoo_command(r, 10, 5, 1, quick=False) for r in runs}, runs

    deploy, runs = commands("deploy")
    source = str(runs[0].log_dir / "EpuckProximity-v0.zip")  # the source's final model
    # every camera setting of the deployment profile uses its configuration at 64x48 frames
    for name in ("camera", "camera_acting", "camera_learning", "camera_both"):
        command = deploy[name]
        assert command[command.index("--conf-file") + 1] == "bdpi_camera_deploy"
        assert "--env-kwargs" not in command
    transfer = {name: _params(deploy[name]) for name in deploy if name != "proximity"}
    camera_critics = {"critic_obs_key": "None", "critic_epochs": "1"}  # every setting: critics on the frames
    alone = {"acting_advice": "False", "learning_advice": "0.0", "advisor": "None"}
    assert transfer["camera"] == {**camera_critics, **alone}
    acting = {"acting_advice": "True", "learning_advice": "0.0", "advisor": repr(source)}
    assert transfer["camera_acting"] == {**camera_critics, **acting}
    assert transfer["camera_learning"]["acting_advice"] == "False"
    both = {"acting_advice": "True", "learning_advice": "0.5", "advisor": repr(source)}
    assert transfer["camera_both"] == {**camera_critics, **both}
    assert _params(deploy["proximity"]) == {"critic_sampling": "'bootstrap'", "learning_rate": "'lin_1e-4'"}
    assert [r.label for r in runs][2:] == [
        "camera, acting time (tl 0)",
        "camera, learning time (tl 0.5)",
        "camera, both (tl 0.5)",
    ]

    # the paper's profile: each setting's own configuration (learning rate 1e-6), the paper's tl
    paper16, runs = commands("paper-16x12")
    assert paper16["camera_both"][paper16["camera_both"].index("--conf-file") + 1] == "bdpi_camera_both"
    assert _params(paper16["camera_both"])["learning_advice"] == "0.01"
    assert "camera_width:16" in paper16["camera"]
    assert runs[3].label == "camera, learning time (tl 0.03)"
    assert _params(paper16["camera_both"])["advisor"] == repr(str(runs[0].log_dir / "best_model.zip"))


def test_an_unknown_profile_is_refused_with_the_known_ones():
    result = subprocess.run(
        [sys.executable, "-m", "sb3_bdpi.experiments.paper", "--profile", "fast"], capture_output=True, text=True
    )
    assert result.returncode == 2
    assert "invalid choice: 'fast'" in result.stderr and "deploy" in result.stderr


@pytest.mark.parametrize(
    "alone, advised, verdict",
    [
        ([44.0, 45.0, 43.0], [210.0, 220.0, 215.0], "transfer gives a better camera-only robot"),
        ([44.0, 150.0, 43.0], [60.0, 220.0, 50.0], "may give a better camera-only robot, but the 95% intervals"),
        ([200.0, 210.0, 205.0], [44.0, 45.0, 43.0], "transfer does not give a better camera-only robot"),
        ([44.0], [210.0], "one seed cannot tell"),
    ],
)
def test_the_deployment_sentence_says_what_the_intervals_say(alone, advised, verdict):
    from sb3_bdpi.experiments import report

    summary = {
        "camera": {"label": "camera, no transfer", "deploy": alone},
        "camera_both": {"label": "camera, both (tl 0.5)", "deploy": advised},
        "camera_acting": {"label": "camera, acting time (tl 0)", "deploy": [0.0] * len(advised)},
    }
    sentence = report.deployment_statement(summary)
    assert verdict in sentence
    assert f"best transferred one (camera, both (tl 0.5)) {sum(advised) / len(advised):.1f}" in sentence
