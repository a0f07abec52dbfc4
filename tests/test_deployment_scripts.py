"""The scripts that measure deployment (benchmarks/deployed_actions.py, imitation_ceiling.py, dagger.py)."""

import csv
import functools
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack

import epuck_gym  # noqa: F401  (registers the environments)
from sb3_bdpi import BDPI

BENCHMARKS = Path(__file__).parents[1] / "benchmarks"


def run(script: str, *args: str) -> str:
    command = [sys.executable, str(BENCHMARKS / script), *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=600, check=True).stdout


def test_deployed_actions_measures_a_model_beside_its_baselines(tmp_path):
    env = gym.make("EpuckCamera-v0", camera_width=16, camera_height=12)
    BDPI("CnnPolicy", env, n_critics=4, seed=0).save(tmp_path / "camera.zip")
    wheels = gym.make("EpuckProximity-v0", observe_wheel_speeds=True)
    BDPI("MlpPolicy", wheels, n_critics=2, seed=0).save(tmp_path / "wheels.zip")
    stacked = VecFrameStack(DummyVecEnv([lambda: gym.make("EpuckCamera-v0", camera_width=16, camera_height=12)]), 4)
    BDPI("CnnPolicy", stacked, n_critics=2, seed=0).save(tmp_path / "stacked.zip")
    for name, kwargs in (("stacked proximity", {}), ("stacked wheels", {"observe_wheel_speeds": True})):
        proximity = VecFrameStack(DummyVecEnv([lambda kwargs=kwargs: gym.make("EpuckProximity-v0", **kwargs)]), 4)
        BDPI("MlpPolicy", proximity, n_critics=2, seed=0).save(tmp_path / f"{name}.zip")
    odometry = VecFrameStack(DummyVecEnv([lambda: gym.make("EpuckCamera-v0", observe_wheel_speeds=True)]), 2)
    BDPI("MultiInputPolicy", odometry, n_critics=2, seed=0).save(tmp_path / "camera wheels.zip")
    out = tmp_path / "deployed.csv"
    run(
        "deployed_actions.py",
        f"untrained={tmp_path / 'camera.zip'}",
        f"wheels={tmp_path / 'wheels.zip'}",
        f"stacked={tmp_path / 'stacked.zip'}",
        f"stacked proximity={tmp_path / 'stacked proximity.zip'}",
        f"stacked wheels={tmp_path / 'stacked wheels.zip'}",
        f"camera wheels={tmp_path / 'camera wheels.zip'}",
        "--poses",
        "2",
        "--steps",
        "50",
        "--csv",
        str(out),
    )
    rows = {row["model"]: row for row in csv.DictReader(out.open())}
    controller = {"BraitenbergController (sampled)", "BraitenbergController (greedy)", "WheelAwareController"}
    models = {"untrained", "wheels", "stacked", "stacked proximity", "stacked wheels", "camera wheels"}
    assert set(rows) == {*controller, "always accelerate both", *models}
    assert rows["stacked"]["env"] == "EpuckCamera-v0 16x12, 4 frames stacked"
    assert rows["stacked proximity"]["env"] == "EpuckProximity-v0, 4 frames stacked"
    assert rows["stacked wheels"]["env"] == "EpuckProximity-v0 + wheel speeds, 4 frames stacked"
    assert rows["camera wheels"]["env"] == "EpuckCamera-v0 64x48 + wheel speeds, 2 frames stacked"
    assert rows["wheels"]["env"] == "EpuckProximity-v0 + wheel speeds"  # run on the observation it was made for
    model = rows["untrained"]
    assert model["env"] == "EpuckCamera-v0 16x12"  # the frame size the model was made for
    shares = [float(model[name]) for name in epuck_gym.ACTION_NAMES]
    assert sum(shares) == pytest.approx(1.0)
    assert float(model["turns or brakes"]) == pytest.approx(1.0 - float(model["accelerate both"]))
    assert 0.25 <= float(model["critics agree"]) <= 1.0  # 4 critics: at least one in four agree
    assert 0.0 <= float(model["critics forward"]) <= 1.0
    greedy = rows["BraitenbergController (greedy)"]  # its own actions in the probe states, for scale
    assert float(greedy["agrees"]) == 1.0
    assert float(greedy["turns or brakes"]) == pytest.approx(1.0 - float(greedy["accelerate both"]))
    assert float(rows["always accelerate both"]["return"]) >= float(rows["always accelerate both"]["min"])
    assert float(rows["always accelerate both"]["forward per episode"]) == 500  # every step of every episode
    for row in rows.values():  # the return's two terms: +1 per forward action, -1 per step near a wall
        forward, penalty = float(row["forward per episode"]), float(row["penalty steps per episode"])
        assert 0 <= penalty <= 500 and forward - penalty == pytest.approx(float(row["return"]))
    per_pose = [float(r) for r in model["per pose"].split()]  # one return per pose, in the CSV
    assert len(per_pose) == 2 and np.mean(per_pose) == pytest.approx(float(model["return"]), abs=0.5)


def test_deployed_actions_names_what_it_expected(tmp_path):
    command = [sys.executable, str(BENCHMARKS / "deployed_actions.py"), str(tmp_path)]
    result = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert result.returncode != 0 and "no final models under" in result.stderr


def test_deployed_actions_runs_models_on_the_env_arguments_they_were_trained_with(tmp_path):
    wide = gym.make("EpuckCamera-v0", camera_width=16, camera_height=12, camera_fov=120)
    BDPI("CnnPolicy", wide, n_critics=2, seed=0).save(tmp_path / "wide.zip")
    out = tmp_path / "wide.csv"
    args = ["--poses", "1", "--steps", "20", "--csv", str(out)]
    run("deployed_actions.py", f"wide={tmp_path / 'wide.zip'}", *args, "--env-kwargs", "camera_fov:120")
    rows = {row["model"]: row for row in csv.DictReader(out.open())}
    assert rows["wide"]["env"] == rows["always accelerate both"]["env"] == "EpuckCamera-v0 16x12, camera_fov 120"
    command = [sys.executable, str(BENCHMARKS / "deployed_actions.py"), str(tmp_path / "wide.zip"), "--env-kwargs"]
    for entry, complaint in (("camera_fov=120", "KEY:VALUE"), ("camera_fov:wide", "not a Python literal")):
        result = subprocess.run([*command, entry], capture_output=True, text=True, timeout=120)
        assert result.returncode != 0 and complaint in result.stderr


def test_imitation_ceiling_saves_a_deployable_bdpi(tmp_path):
    out = tmp_path / "imitation.zip"
    stdout = run("imitation_ceiling.py", "--out", str(out), "--steps", "200", "--epochs", "1")
    assert "held-out accuracy" in stdout
    model = BDPI.load(out)
    frame = gym.make("EpuckCamera-v0").reset(seed=0)[0]
    assert model.action_space.contains(int(model.predict(frame, deterministic=True)[0]))


def test_dagger_labels_the_students_own_frames_and_saves_a_deployable_bdpi(tmp_path):
    out = tmp_path / "dagger.zip"
    stdout = run(
        "dagger.py", "--out", str(out), "--steps", "200", "--rounds", "2", "--epochs", "1", "--camera-fov", "120"
    )
    assert "round 2/2: 200 labelled frames" in stdout and "DAgger: 200 env steps" in stdout
    model = BDPI.load(out)
    frame = gym.make("EpuckCamera-v0").reset(seed=0)[0]
    assert model.action_space.contains(int(model.predict(frame, deterministic=True)[0]))


def test_imitations_see_the_frames_the_deployment_profile_stacks(tmp_path):
    """--frame-stack N: the student observes its last N frames (the zoo's frame_stack), while the
    teacher and, in DAgger's later rounds, the student itself drive; deployed_actions.py deploys it
    on the same stack."""
    out = tmp_path / "dagger2.zip"
    stdout = run(
        "dagger.py", "--out", str(out), "--steps", "200", "--rounds", "2", "--epochs", "1", "--frame-stack", "2"
    )
    assert "round 2/2: 200 labelled frames" in stdout
    model = BDPI.load(out)
    assert model.observation_space.shape == (6, 48, 64)  # 2 RGB frames, channel-first as SB3 saves them
    csv_path = tmp_path / "deployed.csv"
    deploy = ("deployed_actions.py", f"dagger2={out}", "--poses", "1", "--steps", "50", "--no-baselines")
    run(*deploy, "--csv", str(csv_path))
    with open(csv_path) as f:
        rows = {row["model"]: row for row in csv.DictReader(f)}
    assert set(rows) == {"dagger2"}  # --no-baselines: the model alone
    assert rows["dagger2"]["env"] == "EpuckCamera-v0 64x48, 2 frames stacked"
    result = subprocess.run(
        [
            sys.executable,
            str(BENCHMARKS / "imitation_ceiling.py"),
            "--out",
            str(tmp_path / "x.zip"),
            "--frame-stack",
            "0",
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode != 0 and "--frame-stack: must be an integer >= 1, got '0'" in result.stderr


def test_imitations_of_the_wheel_aware_teacher_by_a_camera_that_reads_its_wheels(tmp_path):
    """--teacher wheel-aware --wheel-speeds: the WheelAwareController drives and labels, the student
    observes frames and wheel speeds (a Dict, MultiInputPolicy), and deploys on them."""
    imitation = benchmark_module("imitation_ceiling")
    frames, advice = imitation.advised_frames(60, 3, 0.0, 1, "wheel-aware", observe_wheel_speeds=True)
    assert frames["image"].shape == (60, 48, 64, 3) and frames["wheel_speeds"].shape == (60, 2)
    assert set(np.unique(advice)) == {0.0, 1.0}  # one action per state: the teacher is deterministic
    # The teacher drives (no random actions): each observed wheel change is its labelled action's
    deltas = {0: (0, 0), 1: (0.25, 0), 2: (0, 0.25), 3: (0.25, 0.25), 4: (-0.25, -0.25)}
    expected = np.clip(frames["wheel_speeds"][:-1] + [deltas[a] for a in advice[:-1].argmax(axis=1)], -1, 1)
    np.testing.assert_allclose(frames["wheel_speeds"][1:], expected, atol=1e-6)
    out = tmp_path / "dagger_wheels.zip"
    flags = ("--teacher", "wheel-aware", "--wheel-speeds", "--frame-stack", "2")
    stdout = run("dagger.py", "--out", str(out), "--steps", "100", "--rounds", "2", "--epochs", "1", *flags)
    assert "round 2/2: 100 labelled frames" in stdout and "DAgger: 100 env steps" in stdout
    assert BDPI.load(out).observation_space["wheel_speeds"].shape == (4,)
    csv_path = tmp_path / "deployed.csv"
    run(
        "deployed_actions.py",
        f"dagger={out}",
        "--poses",
        "1",
        "--steps",
        "50",
        "--no-baselines",
        "--csv",
        str(csv_path),
    )
    rows = list(csv.DictReader(csv_path.open()))
    assert [row["env"] for row in rows] == ["EpuckCamera-v0 64x48 + wheel speeds, 2 frames stacked"]


def benchmark_module(name: str):
    import importlib.util

    if str(BENCHMARKS) not in sys.path:  # as running the script does: its siblings import by name
        sys.path.insert(0, str(BENCHMARKS))
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_critics_forward_reads_the_critics_greedy_action():
    deployed_actions = benchmark_module("deployed_actions")
    env = gym.make("EpuckCamera-v0", camera_width=16, camera_height=12)
    model = BDPI("CnnPolicy", env, n_critics=4, seed=0)
    frames = np.stack([env.reset(seed=seed)[0] for seed in range(3)])
    for slot in model.policy.critic.slots:  # every Q^A and Q^B prefers one action everywhere
        with th.no_grad():
            slot.layers[-1].bias[:, deployed_actions.FORWARD] += 1e3
    assert deployed_actions.critics_columns(model, frames) == {"critics agree": 1.0, "critics forward": 1.0}
    with th.no_grad():
        model.policy.critic.q_a.layers[-1].bias[:, deployed_actions.FORWARD] -= 2e3  # now it is the worst
    assert deployed_actions.critics_columns(model, frames)["critics forward"] == 0.0


def privileged_camera_model(critic_obs_key: str):
    """deployed_actions, a small camera BDPI whose critics read ``critic_obs_key``, and probe states."""
    deployed_actions = benchmark_module("deployed_actions")
    env = gym.make("EpuckCamera-v0", camera_width=16, camera_height=12)
    model = BDPI("CnnPolicy", env, n_critics=2, critic_obs_key=critic_obs_key, seed=0)
    frames, entries = deployed_actions.probe_states(
        "EpuckCamera-v0", (("camera_height", 12), ("camera_width", 16)), 300, 0
    )
    return deployed_actions, model, frames, entries


def test_critics_forward_feeds_privileged_critics_the_proximity_readings():
    deployed_actions, model, frames, entries = privileged_camera_model("proximity")
    proximity = entries["proximity"]
    assert model.policy.critic.features_extractor.features_dim == proximity.shape[1]  # the 8 readings, not frames
    with th.no_grad():
        model.policy.critic.q_a.layers[-1].bias[:, deployed_actions.FORWARD] += 1e3
    assert deployed_actions.critics_columns(model, frames, entries)["critics forward"] == 1.0
    hidden, out = model.policy.critic.q_a.layers
    with th.no_grad():  # Q(forward) = 1 - 10 tanh(100 x front-right reading): forward only where it reads nothing
        for layer in (hidden, out):
            layer.weight.zero_(), layer.bias.zero_()
        hidden.weight[:, 0, 0] = 100.0
        out.weight[:, deployed_actions.FORWARD, 0] = -10.0
        out.bias[:, deployed_actions.FORWARD] = 1.0
    near = proximity[:, 0] > 0.1
    assert near.any() and (proximity[:, 0] == 0).any()
    shares = deployed_actions.critics_columns(model, frames, entries, near)
    assert shares["critics forward near walls"] == 0.0 < shares["critics forward"]


def test_critics_that_read_the_wheel_speeds_get_them_in_the_probe_states():
    deployed_actions, model, frames, entries = privileged_camera_model("proximity_and_wheels")
    wheels = entries["proximity_and_wheels"][:, deployed_actions.N_RAYS :]
    np.testing.assert_array_equal(entries["proximity_and_wheels"][:, : deployed_actions.N_RAYS], entries["proximity"])
    hidden, out = model.policy.critic.q_a.layers
    with th.no_grad():  # Q(forward) = 1 - 10 tanh(100 x left wheel speed): forward where that wheel stands or backs
        for layer in (hidden, out):
            layer.weight.zero_(), layer.bias.zero_()
        hidden.weight[:, 0, deployed_actions.N_RAYS] = 100.0
        out.weight[:, deployed_actions.FORWARD, 0] = -10.0
        out.bias[:, deployed_actions.FORWARD] = 1.0
    forward = 1 - 10 * np.tanh(100 * wheels[:, 0]) > 0  # where this critic prefers "accelerate both"
    assert forward.any() and not forward.all()
    shares = deployed_actions.critics_columns(model, frames, entries)
    assert shares["critics forward"] == pytest.approx(float(np.mean(forward)))


def test_the_gif_records_the_teacher_from_the_same_pose_as_the_env_renders_it():
    frames = benchmark_module("deployment_gif").record_controller(steps=4, seed=1003)
    env = gym.make("EpuckCamera-v0", render_mode="rgb_array")
    env.reset(seed=1003)
    assert frames.shape == (5, *env.render().shape)
    np.testing.assert_array_equal(frames[0], env.render())
    assert (frames[-1] != frames[0]).any()  # the robot moved


def test_probe_frames_are_stacked_as_the_zoo_stacks_them():
    """Probe states of a stacked model: each frame with its episode's previous ones, oldest first."""
    deployed_actions = benchmark_module("deployed_actions")
    probe = np.arange(5)[:, None, None, None] * np.ones((5, 2, 2, 3), np.uint8)
    stacked = deployed_actions.stack_probe_frames(probe, 3)
    assert stacked.shape == (5, 2, 2, 9) and stacked[0, 0, 0].tolist() == [0] * 9
    assert stacked[4, 0, 0].tolist() == [2, 2, 2, 3, 3, 3, 4, 4, 4]


def test_deployment_table_groups_seeds_over_files_and_keeps_one_pose_set(tmp_path):
    header = "poses,model,env,return,min,turns or brakes,agrees,critics agree,per pose\n"
    (tmp_path / "a.csv").write_text(
        header
        + "fixed 1000-1009,student seed 0,camera,100.0,-5,0.3,0.6,1.0,-5 205\n"
        + "fixed 1000-1009,student seed 1,camera,200.0,190,0.3,0.6,1.0,190 210\n"
        + "selection 2000-2009,student seed 0,camera,900.0,900,0.3,0.6,1.0,900 900\n"
        + "fixed 1000-1009,teacher,camera,250.0,240,,,,240 260\n"
    )
    (tmp_path / "b.csv").write_text(  # no poses column: kept whatever --poses says
        "model,env,return,min,turns or brakes,agrees,critics agree,per pose\n"
        + "DAgger seed 0,camera,50.0,40,0.1,0.2,0.3,40 60\nteacher,camera,250.0,240,,,,240 260\n"
    )
    command = [
        sys.executable,
        str(BENCHMARKS / "deployment_table.py"),
        str(tmp_path / "a.csv"),
        str(tmp_path / "b.csv"),
    ]
    table = subprocess.run([*command, "--poses", "fixed"], capture_output=True, text=True, check=True).stdout
    student = next(line for line in table.splitlines() if line.startswith("| student |"))
    assert "| 2 |" in student and "150.00 ±" in student and "1 of 4" in student  # the selection row left out
    assert sum(line.startswith("| teacher |") for line in table.splitlines()) == 2  # once, and its per-pose row
    assert any(line.startswith("| DAgger | 1 |") for line in table.splitlines())


def test_turn_rollouts_replay_the_same_state_and_ask_the_critics_that_read_it():
    turn_rollouts = benchmark_module("turn_rollouts")
    env = gym.make("EpuckProximity-v0")
    controller = epuck_gym.BraitenbergController()
    actions, greedy, infos = turn_rollouts.probe_episode(env, controller, seed=3, rng=np.random.default_rng(0))
    turns = np.asarray(greedy) != turn_rollouts.ACCELERATE_BOTH
    assert len(actions) == len(infos) == 500 and turns.any() and not turns.all()
    t = int(np.flatnonzero(turns)[0])
    first = turn_rollouts.branch_return(env, controller, 3, actions[:t], turn_rollouts.ACCELERATE_BOTH, 20)
    again = turn_rollouts.branch_return(env, controller, 3, actions[:t], turn_rollouts.ACCELERATE_BOTH, 20)
    assert first == again  # a seeded reset and the same actions reach the same state
    _, info = env.reset(seed=3)
    for action in actions[:t]:
        _, _, _, _, info = env.step(action)
    np.testing.assert_array_equal(info["proximity_and_wheels"], infos[t]["proximity_and_wheels"])  # the recorded state
    source = BDPI("MlpPolicy", env, n_critics=2, seed=0)
    assert turn_rollouts.critics_input(source) == "proximity"  # a proximity model's critics read the readings
    with th.no_grad():
        source.policy.critic.q_a.layers[-1].bias[:, turn_rollouts.ACCELERATE_BOTH] += 1e3
    states = {"proximity": np.zeros((4, 8), np.float32)}
    assert turn_rollouts.critics_press_on(source, states).all()


def test_fitted_controller_q_reads_the_entry_and_is_seeded():
    turn_rollouts = benchmark_module("turn_rollouts")
    fit = functools.partial(turn_rollouts.fit_controller_q, "state", steps=300, iterations=3)
    q, again, other = fit(seed=0), fit(seed=0), fit(seed=1)
    states = th.zeros(2, 14)  # info["state"]: 14 numbers
    with th.no_grad():
        assert q(states).shape == (2, 5)
        th.testing.assert_close(q(states), again(states))  # same seed, same transitions and fit
        assert not th.allclose(q(states), other(states))


def test_n_step_targets_stay_inside_their_episode():
    turn_rollouts = benchmark_module("turn_rollouts")
    rewards, last = np.arange(1.0, 7.0), np.array([0, 0, 1, 0, 0, 1], dtype=bool)  # two episodes of 3
    summed, bootstrap, discount = turn_rollouts.n_step_returns(rewards, last, n_step=2)
    g = turn_rollouts.GAMMA
    np.testing.assert_allclose(summed, [1 + 2 * g, 2 + 3 * g, 3, 4 + 5 * g, 5 + 6 * g, 6])
    np.testing.assert_array_equal(bootstrap, [1, 2, 2, 4, 5, 5])  # never the next episode's states
    np.testing.assert_allclose(discount, [g**2, g**2, g, g**2, g**2, g])
    one_step = turn_rollouts.n_step_returns(rewards, last, n_step=1)  # the plain fitted-Q target
    np.testing.assert_allclose(one_step[0], rewards)
    np.testing.assert_array_equal(one_step[1], np.arange(6))


def test_stochastic_deployment_samples_the_actor_reproducibly(tmp_path):
    env = gym.make("EpuckCamera-v0", camera_width=16, camera_height=12)
    BDPI("CnnPolicy", env, n_critics=2, seed=0).save(tmp_path / "camera.zip")  # untrained: a spread-out actor
    zip_path, sampled, greedy = tmp_path / "camera.zip", tmp_path / "sampled.csv", tmp_path / "greedy.csv"
    common = ("--poses", "2", "--steps", "20")
    run("deployed_actions.py", f"a={zip_path}", f"b={zip_path}", *common, "--stochastic", "--csv", str(sampled))
    run("deployed_actions.py", f"a={zip_path}", *common, "--csv", str(greedy))
    sampled_rows = {row["model"]: row["per pose"] for row in csv.DictReader(sampled.open())}
    greedy_rows = {row["model"]: row["per pose"] for row in csv.DictReader(greedy.open())}
    assert sampled_rows["a"] == sampled_rows["b"]  # each model's samples start from the same seed
    assert sampled_rows["a"] != greedy_rows["a"]  # and they are samples, not the greedy action


def test_predictable_tells_a_learnable_label_from_a_coin():
    turn_rollouts = benchmark_module("turn_rollouts")
    rng = np.random.default_rng(0)
    states = rng.normal(size=(200, 4)).astype(np.float32)
    learnable = turn_rollouts.predictable(states, states[:, 0] > 0.3, steps=300)  # a function of the state
    coin = turn_rollouts.predictable(states, rng.random(200) < 0.6, steps=300)  # independent of it
    assert learnable["MLP classifier"] > 0.85 and learnable["nearest neighbour"] > 0.75
    assert learnable["MLP classifier"] > learnable["majority"] + 0.15
    assert coin["MLP classifier"] < coin["majority"] + 0.1 and coin["nearest neighbour"] < coin["majority"] + 0.1


def test_actor_averages_leave_the_run_alone_and_save_each_average(tmp_path):
    averages_module = benchmark_module("actor_averages")

    def train(callback=None) -> BDPI:
        env = gym.make("EpuckProximity-v0")
        model = BDPI("MlpPolicy", env, n_critics=2, learning_starts=20, critic_epochs=2, actor_epochs=2, seed=0)
        return model.learn(60, callback=callback)

    start = BDPI("MlpPolicy", gym.make("EpuckProximity-v0"), n_critics=2, seed=0).policy.actor.state_dict()
    plain = train()
    averaged = train(averages_module.ActorAverages([1.0, 0.01], str(tmp_path)))
    for name, value in plain.policy.state_dict().items():  # the run trains as it would without it
        assert th.equal(value, averaged.policy.state_dict()[name]), name
    last = BDPI.load(tmp_path / "actor_average_1.zip").policy
    slow = BDPI.load(tmp_path / "actor_average_0.01.zip").policy
    trained = 0
    for name, value in plain.policy.actor.state_dict().items():
        assert th.equal(last.actor.state_dict()[name], value)  # tau 1: the final actor itself
        moved, travelled = (slow.actor.state_dict()[name] - start[name]).norm(), (value - start[name]).norm()
        if travelled > 0:  # (input weights of readings that stayed 0 get no gradient)
            trained += 1
            assert 0 < moved < 0.5 * travelled  # tau 0.01 over 40 updates: most of the way still to go
    assert trained >= 2
    for name, value in plain.policy.critic.state_dict().items():
        assert th.equal(slow.critic.state_dict()[name], value)  # only the actor is averaged
    with pytest.raises(ValueError, match="taus"):
        averages_module.ActorAverages([0.0], str(tmp_path))


def test_trace_pose_summarises_a_deployed_episode(tmp_path):
    trace_pose = benchmark_module("trace_pose")
    # Four steps: forward where the advice allows it, then braking twice against it at a wall,
    # then forward at the wall (+1 - 1 = 0: a penalty step too)
    pi = np.array([[0, 0, 0, 0.9, 0.1], [0, 0, 0, 0.5, 0.5], [0, 0, 0, 0.45, 0.55], [0, 0, 0, 0.6, 0.4]])
    advice = np.array([[0, 0, 0, 1, 0], [0, 0.3, 0, 0, 0.7], [0, 1, 0, 0, 0], [0, 1, 0, 0, 0]], dtype=float)
    votes = np.array([[0, 0, 0, 2, 0], [2, 0, 0, 0, 0], [0, 0, 0, 2, 0], [0, 0, 0, 2, 0]])
    trace = trace_pose.Trace(np.array([3, 4, 4, 3]), np.array([1.0, -1.0, -1.0, 0.0]), pi, advice, votes)
    summary = trace.summary()
    assert summary["return"] == -1.0 and summary["penalty steps"] == 3
    assert summary["taken against the advice (its probability 0)"] == pytest.approx(2 / 4)
    assert summary["median top-two gap of pi in penalty steps"] == pytest.approx(0.1)  # 0, 0.1, 0.2
    assert summary["critics' votes"] == "stay 0.25, both+ 0.75"
    # The script deploys a saved model on its own frames and prints that summary per pose
    env = gym.make("EpuckCamera-v0", camera_width=16, camera_height=12)
    BDPI("CnnPolicy", env, n_critics=2, seed=0).save(tmp_path / "camera.zip")
    stdout = run("trace_pose.py", str(tmp_path / "camera.zip"), "--pose-seed", "1000", "1001", "--every", "250")
    assert stdout.count("- penalty steps:") == 2 and "start pose of env seed 1001" in stdout
    assert "\n250 | " in stdout  # the steps asked for
