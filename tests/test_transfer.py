import numpy as np
import pytest
import torch as th
from stable_baselines3 import A2C, DQN, PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from sb3_bdpi import BDPI, TRANSFER_SETTINGS
from sb3_bdpi.common.advisor import make_advisor
from sb3_bdpi.common.callbacks import AdvisedEvalCallback
from tests.conftest import TINY
from tests.transfer_envs import CountingEnv, HiddenGoalEnv, expected_advice, id_advisor, perfect_advisor


def _stored(buffer):
    n = buffer.buffer_size if buffer.full else buffer.pos
    return buffer.observations[:n], buffer.advice[:n]


@pytest.mark.parametrize("wrap", ["plain", "vec_normalize"])
def test_stored_advice_matches_its_state_with_two_envs_of_different_lengths(wrap):
    env = DummyVecEnv([lambda: CountingEnv(0, episode_length=3), lambda: CountingEnv(1, episode_length=5)])
    if wrap == "vec_normalize":
        env = VecNormalize(env, norm_reward=False)
    model = BDPI("MlpPolicy", env, advisor=id_advisor, seed=0, **TINY).learn(60)
    obs, advice = _stored(model.replay_buffer)  # the buffer keeps unnormalised observations
    np.testing.assert_allclose(advice, expected_advice(obs[..., 0]), rtol=1e-6)
    # episode starts (reset infos) are covered for both envs
    assert {0, 1000} <= set(obs[:, :, 0].ravel().astype(int).tolist())


def test_stored_advice_matches_its_state_after_set_env():
    model = BDPI("MlpPolicy", CountingEnv(0, episode_length=50), advisor=id_advisor, seed=0, **TINY).learn(20)
    model.set_env(CountingEnv(7, episode_length=50))  # its states are 7000, 7001, ...
    model.learn(20, reset_num_timesteps=False)
    obs, advice = _stored(model.replay_buffer)
    assert obs[20, 0, 0] == 7000  # the new env's first state, stored with its own advice
    np.testing.assert_allclose(advice, expected_advice(obs[..., 0]), rtol=1e-6)


def test_load_without_reset_continues_the_env_with_its_advice(tmp_path):
    """load(force_reset=False) + learn(reset_num_timesteps=False) goes on in the same episode: the
    advice of the state it stopped in is saved with it, so the env need not be reset for it."""
    env = DummyVecEnv([lambda: CountingEnv(0, episode_length=50)])
    advisor = "tests.transfer_envs:id_advisor"
    model = BDPI("MlpPolicy", env, advisor=advisor, seed=0, **TINY).learn(20)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    loaded = BDPI.load(tmp_path / "model", env=env, force_reset=False)
    loaded.load_replay_buffer(tmp_path / "buffer")
    loaded.learn(10, reset_num_timesteps=False)
    assert env.envs[0].unwrapped.t == 30  # the episode went on: no reset
    obs, advice = _stored(loaded.replay_buffer)
    np.testing.assert_array_equal(obs[:30, 0, 0], np.arange(30))  # states 0..29 in order
    np.testing.assert_allclose(advice, expected_advice(obs[..., 0]), rtol=1e-6)


def test_load_without_reset_restarts_the_env_where_the_saved_advice_does_not_fit(tmp_path):
    """Another number of envs, or another advisor, than the saved advice was made for: reset."""
    advisor = "tests.transfer_envs:id_advisor"
    BDPI("MlpPolicy", CountingEnv(0, episode_length=50), advisor=advisor, seed=0, **TINY).learn(20).save(tmp_path / "m")
    two_envs = DummyVecEnv([lambda: CountingEnv(0, episode_length=50), lambda: CountingEnv(1, episode_length=50)])
    BDPI.load(tmp_path / "m", env=two_envs, force_reset=False).learn(10, reset_num_timesteps=False)
    assert [env.unwrapped.t for env in two_envs.envs] == [5, 5]  # reset, then 5 steps each

    env = DummyVecEnv([lambda: CountingEnv(0, episode_length=50)])
    BDPI("MlpPolicy", env, advisor=advisor, seed=0, **TINY).learn(20).save(tmp_path / "m")
    other = "tests.transfer_envs:reversed_id_advisor"
    loaded = BDPI.load(tmp_path / "m", env=env, force_reset=False, advisor=other)
    loaded.learn(10, reset_num_timesteps=False)
    assert loaded.advisor == other and env.envs[0].unwrapped.t == 10  # reset for the new advisor's advice


def test_stored_advice_matches_its_state_with_images():
    env = DummyVecEnv([lambda: CountingEnv(0, 4, image=True), lambda: CountingEnv(1, 7, image=True)])
    kwargs = {**TINY, "policy_kwargs": dict(net_arch=[8], features_extractor_kwargs=dict(features_dim=16))}
    model = BDPI("CnnPolicy", env, advisor=id_advisor, seed=0, **kwargs).learn(60)
    obs, advice = _stored(model.replay_buffer)  # transposed by VecTransposeImage: (n, envs, C, H, W)
    np.testing.assert_allclose(advice, expected_advice(obs[:, :, 0, 0, 0]), rtol=1e-6)


def test_sampled_advice_is_the_advice_of_the_sampled_states():
    env = DummyVecEnv([lambda: CountingEnv(0, 3), lambda: CountingEnv(1, 5)])
    model = BDPI("MlpPolicy", env, advisor=id_advisor, seed=0, **TINY).learn(60)
    samples = model.replay_buffer.sample(64)
    np.testing.assert_allclose(samples.advice.numpy(), expected_advice(samples.observations.numpy()[:, 0]), rtol=1e-6)


def test_buffer_filled_by_hand_without_advice_stores_uniform_advice():
    """SB3's add() contract holds without an advisor; with one, advice=... goes with the transition."""
    model = BDPI("MlpPolicy", CountingEnv(0, 3), seed=0, **TINY)
    buffer = model.replay_buffer
    obs, infos = np.zeros((1, 1), dtype=np.float32), [{}]
    buffer.add(obs, obs, np.array([1]), np.array([0.5]), np.array([False]), infos)
    buffer.add(obs, obs, np.array([0]), np.array([0.5]), np.array([False]), infos, advice=np.array([[0.9, 0.1]]))
    buffer.extend(obs[None], obs[None], np.array([[1]]), np.array([[0.0]]), np.array([[True]]), [infos])
    np.testing.assert_allclose(buffer.advice[:3, 0], [[0.5, 0.5], [0.9, 0.1], [0.5, 0.5]])


def test_perfect_advisor_on_uninformative_observations_acts_right_from_the_first_step():
    model = BDPI("MlpPolicy", HiddenGoalEnv(), advisor=perfect_advisor, seed=0, **TINY).learn(100)
    rewards = model.replay_buffer.rewards[: model.replay_buffer.pos]
    assert rewards.min() == 1.0  # every executed action was right

    plain = BDPI("MlpPolicy", HiddenGoalEnv(), seed=0, **TINY).learn(100)
    assert plain.replay_buffer.rewards[: plain.replay_buffer.pos].mean() < 0.5


def test_acting_advice_off_leaves_actions_to_the_actor():
    model = BDPI("MlpPolicy", HiddenGoalEnv(), advisor=perfect_advisor, acting_advice=False, seed=0, **TINY)
    model.learn(100)
    assert model.replay_buffer.rewards[: model.replay_buffer.pos].mean() < 0.5


def test_learning_advice_alone_without_reward_teaches_the_advisors_choices():
    env = HiddenGoalEnv(n_actions=3, reward=False, observable=True)
    model = BDPI(
        "MlpPolicy",
        env,
        advisor=perfect_advisor,
        acting_advice=False,
        learning_advice=0.5,
        seed=0,
        **{**TINY, "actor_epochs": 10, "actor_learning_rate": 3e-3},
    )
    model.learn(300)
    obs = np.eye(3, dtype=np.float32)
    actions, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(actions, [0, 1, 2])
    assert model.logger.name_to_value["train/advice_agreement"] > 0.9


def test_predict_never_consults_the_advisor():
    calls = []

    def advisor(x):
        calls.append(len(x))
        return perfect_advisor(x)

    model = BDPI("MlpPolicy", HiddenGoalEnv(), advisor=advisor, seed=0, **TINY).learn(30)
    n_calls = len(calls)
    model.predict(np.zeros((5, 4), np.float32))
    model.predict(np.zeros(4, np.float32), deterministic=True)
    assert len(calls) == n_calls


def test_paper_settings():
    assert TRANSFER_SETTINGS == {
        "acting": dict(acting_advice=True, learning_advice=0.0),
        "learning": dict(acting_advice=False, learning_advice=0.03),
        "both": dict(acting_advice=True, learning_advice=0.01),
    }


# ----------------------------------------------------------------------------------------------
# Advisor sources
# ----------------------------------------------------------------------------------------------
def _source_zip(tmp_path, algo, **kwargs):
    model = algo("MlpPolicy", HiddenGoalEnv(observable=True), seed=0, **kwargs)
    path = tmp_path / f"{algo.__name__.lower()}_source.zip"
    model.save(path)
    return model, str(path)


@pytest.mark.parametrize("algo", [BDPI, PPO, A2C])
def test_distribution_sources_give_their_probabilities(tmp_path, algo):
    kwargs = TINY if algo is BDPI else {}
    model, path = _source_zip(tmp_path, algo, **kwargs)
    obs = np.eye(4, dtype=np.float32)
    obs_tensor, _ = model.policy.obs_to_tensor(obs)
    with th.no_grad():
        if algo is BDPI:
            expected = model.policy.action_probabilities(obs_tensor).numpy()
        else:
            expected = model.policy.get_distribution(obs_tensor).distribution.probs.numpy()
    for source in (model, model.policy, path, {"path": path}):
        np.testing.assert_allclose(make_advisor(source)(obs), expected, rtol=1e-5, atol=1e-7)


def test_dqn_source_greedy_and_boltzmann(tmp_path):
    model, path = _source_zip(tmp_path, DQN, learning_starts=0)
    obs = np.eye(4, dtype=np.float32)
    with th.no_grad():
        q = model.q_net(model.policy.obs_to_tensor(obs)[0]).numpy()
    np.testing.assert_array_equal(make_advisor(path)(obs), np.eye(4)[q.argmax(axis=1)])
    boltzmann = make_advisor({"path": path, "temperature": 0.5})(obs)
    expected = np.exp(q / 0.5) / np.exp(q / 0.5).sum(axis=1, keepdims=True)
    np.testing.assert_allclose(boltzmann, expected, rtol=1e-5)


def test_qrdqn_source(tmp_path):
    sb3_contrib = pytest.importorskip("sb3_contrib")
    model, path = _source_zip(tmp_path, sb3_contrib.QRDQN, learning_starts=0)
    obs = np.eye(4, dtype=np.float32)
    with th.no_grad():
        q = model.policy.quantile_net(model.policy.obs_to_tensor(obs)[0]).mean(dim=1).numpy()
    np.testing.assert_array_equal(make_advisor(path)(obs), np.eye(4)[q.argmax(axis=1)])


def test_epuck_controller_as_spec():
    from epuck_gym import BraitenbergController

    proximity = np.random.default_rng(0).uniform(0, 1, (6, 8)).astype(np.float32)
    expected = BraitenbergController(start=0.2, full=0.4)(proximity)
    spec = {"callable": "epuck_gym:BraitenbergController", "kwargs": {"start": 0.2, "full": 0.4}}
    np.testing.assert_allclose(make_advisor(spec)(proximity), expected)
    np.testing.assert_allclose(
        make_advisor("epuck_gym:BraitenbergController")(proximity), BraitenbergController()(proximity)
    )


def test_transfer_on_the_epuck_camera_env():
    import gymnasium as gym

    import epuck_gym  # noqa: F401

    env = gym.make("EpuckCamera-v0")
    kwargs = {**TINY, "policy_kwargs": dict(net_arch=[8], features_extractor_kwargs=dict(features_dim=16))}
    model = BDPI("CnnPolicy", env, advisor="epuck_gym:BraitenbergController", learning_advice=0.01, seed=0, **kwargs)
    model.learn(40)
    assert 0.0 <= model.logger.name_to_value["train/advice_agreement"] <= 1.0
    env.close()


def test_wheel_speed_source_advises_a_camera_learner_through_its_info_entry(tmp_path):
    import gymnasium as gym

    import epuck_gym  # noqa: F401

    source = BDPI("MlpPolicy", gym.make("EpuckProximity-v0", observe_wheel_speeds=True), seed=0, **TINY)
    source.save(tmp_path / "wheels.zip")
    camera = gym.make("EpuckCamera-v0", camera_width=16, camera_height=12)
    kwargs = {**TINY, "policy_kwargs": dict(net_arch=[8], features_extractor_kwargs=dict(features_dim=16))}
    fed_proximity = r"observes vectors of shape \(10,\), it was fed shape \(8,\).*advisor_obs_key"
    with pytest.raises(ValueError, match=fed_proximity):
        BDPI("CnnPolicy", camera, advisor=str(tmp_path / "wheels.zip"), **kwargs).learn(5)
    model = BDPI(
        "CnnPolicy", camera, advisor=str(tmp_path / "wheels.zip"), advisor_obs_key="proximity_and_wheels", **kwargs
    )
    model.learn(5)
    _, info = camera.reset(seed=1)
    for _ in range(3):
        _, _, _, _, info = camera.step(3)  # moving: the wheel speeds are not zero
    obs_tensor, _ = source.policy.obs_to_tensor(info["proximity_and_wheels"][None])
    expected = source.policy.action_probabilities(obs_tensor).detach().numpy()
    np.testing.assert_allclose(model.advice([info]), expected, rtol=1e-5)
    camera.close()


def test_frame_stacked_source_advises_a_camera_learner_through_the_info_history(tmp_path):
    import gymnasium as gym
    from stable_baselines3.common.vec_env import VecFrameStack

    import epuck_gym  # noqa: F401

    stacked = VecFrameStack(DummyVecEnv([lambda: gym.make("EpuckProximity-v0")]), 4)  # the zoo's frame_stack: 4
    source = BDPI("MlpPolicy", stacked, seed=0, **TINY)
    source.save(tmp_path / "stacked.zip")
    camera = gym.make("EpuckCamera-v0", camera_width=16, camera_height=12, info_history=4)
    kwargs = {**TINY, "policy_kwargs": dict(net_arch=[8], features_extractor_kwargs=dict(features_dim=16))}
    model = BDPI(
        "CnnPolicy", camera, advisor=str(tmp_path / "stacked.zip"), advisor_obs_key="proximity_history", **kwargs
    )
    model.learn(20)
    _, info = camera.reset(seed=0, options={"pose": (0.0, -0.38, -1.2)})  # facing a wall
    for _ in range(3):
        _, _, _, _, info = camera.step(3)
    assert info["proximity_history"].any()
    obs_tensor, _ = source.policy.obs_to_tensor(info["proximity_history"][None])
    expected = source.policy.action_probabilities(obs_tensor).detach().numpy()
    np.testing.assert_allclose(model.advice([info]), expected, rtol=1e-5)
    camera.close()


# ----------------------------------------------------------------------------------------------
# Save / load
# ----------------------------------------------------------------------------------------------
def test_spec_advisors_come_back_after_load(tmp_path):
    _, path = _source_zip(tmp_path, PPO)
    for spec in (path, {"path": path}, "tests.transfer_envs:perfect_advisor"):
        model = BDPI("MlpPolicy", HiddenGoalEnv(), advisor=spec, learning_advice=0.03, seed=0, **TINY).learn(30)
        model.save(tmp_path / "advised")
        loaded = BDPI.load(tmp_path / "advised", env=HiddenGoalEnv())
        assert loaded.advisor == spec and loaded.learning_advice == 0.03
        infos = [{"proximity": np.eye(4, dtype=np.float32)[i]} for i in range(4)]
        np.testing.assert_allclose(loaded.advice(infos), model.advice(infos))
        loaded.learn(30, reset_num_timesteps=False)


def test_a_relative_advisor_path_means_the_same_file_wherever_the_model_is_loaded(tmp_path, monkeypatch):
    lab, elsewhere = tmp_path / "lab", tmp_path / "elsewhere"
    lab.mkdir(), elsewhere.mkdir()
    for directory, seed in ((lab, 0), (elsewhere, 1)):  # two different policies, both named src.zip
        PPO("MlpPolicy", HiddenGoalEnv(observable=True), seed=seed).save(directory / "src.zip")
    infos = [{"proximity": np.eye(4, dtype=np.float32)[i]} for i in range(4)]
    for spec in ("src.zip", {"path": "src.zip"}):
        monkeypatch.chdir(lab)
        model = BDPI("MlpPolicy", HiddenGoalEnv(), advisor=spec, seed=0, **TINY).learn(30)
        model.save("model")
        monkeypatch.chdir(elsewhere)
        loaded = BDPI.load(lab / "model", env=HiddenGoalEnv())
        np.testing.assert_allclose(loaded.advice(infos), model.advice(infos))
        assert not np.allclose(make_advisor(spec)(np.eye(4, dtype=np.float32)), model.advice(infos))
    (lab / "src.zip").unlink()
    with pytest.warns(UserWarning, match=str(lab / "src.zip")):
        loaded = BDPI.load(lab / "model", env=HiddenGoalEnv())
    assert loaded.advisor is None and str(lab / "src.zip") in loaded.unsaved_advisor


@pytest.mark.parametrize("source", ["callable", "model"])
def test_object_advisor_absence_is_stated_and_it_can_be_reattached(tmp_path, source):
    advisor = perfect_advisor if source == "callable" else PPO("MlpPolicy", HiddenGoalEnv())
    model = BDPI("MlpPolicy", HiddenGoalEnv(), advisor=advisor, seed=0, **TINY).learn(30)
    model.save(tmp_path / "advised")
    model.save_replay_buffer(tmp_path / "buffer")
    loaded = BDPI.load(tmp_path / "advised", env=HiddenGoalEnv())
    assert loaded.advisor is None and "object" in loaded.unsaved_advisor
    with pytest.raises(ValueError, match="set_advisor"):
        loaded.learn(10)
    loaded.set_advisor(advisor)
    loaded.load_replay_buffer(tmp_path / "buffer")
    np.testing.assert_array_equal(loaded.replay_buffer.advice, model.replay_buffer.advice)
    loaded.learn(30, reset_num_timesteps=False)
    # or re-attach it in load(), or go on without advice
    assert BDPI.load(tmp_path / "advised", env=HiddenGoalEnv(), advisor=advisor).learn(10)
    other = BDPI.load(tmp_path / "advised", env=HiddenGoalEnv())
    other.set_advisor(None)
    other.learn(10)


# ----------------------------------------------------------------------------------------------
# Deployment evaluation and logging
# ----------------------------------------------------------------------------------------------
def test_eval_callback_logs_policy_alone_and_advised(tmp_path):
    eval_env = make_vec_env(HiddenGoalEnv, n_envs=1)
    callback = AdvisedEvalCallback(eval_env, eval_freq=50, n_eval_episodes=2, verbose=0)
    model = BDPI("MlpPolicy", HiddenGoalEnv(), advisor=perfect_advisor, seed=0, **TINY)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(100, callback=callback)
    assert callback.advised_results and all(r == 20.0 for _, r in callback.advised_results)  # perfect advice
    assert callback.last_mean_reward < 20.0  # the blind policy alone cannot
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    assert {"eval/mean_reward", "eval/advised_mean_reward", "train/advice_agreement"} <= set(header)


# ----------------------------------------------------------------------------------------------
# Bad input
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "advisor, message",
    [
        (lambda x: np.ones((len(x), 4, 1)), "shape"),
        (lambda x: np.ones((len(x), 3)), "probabilities for 3 actions, the env has 4"),
        (lambda x: np.full((len(x), 4), np.nan), "non-finite"),
        (lambda x: -np.ones((len(x), 4)), "negative"),
        (lambda x: np.zeros((len(x), 4)), "all-zero"),
    ],
)
def test_bad_advisor_output(advisor, message):
    with pytest.raises(ValueError, match=message):
        BDPI("MlpPolicy", HiddenGoalEnv(), advisor=advisor, **TINY).learn(5)


def test_unnormalised_advice_is_normalised():
    model = BDPI("MlpPolicy", HiddenGoalEnv(), advisor=lambda x: 3.0 * np.asarray(x) + 1.0, **TINY)
    advice = model.advice([{"proximity": np.eye(4, dtype=np.float32)[1]}])
    np.testing.assert_allclose(advice, [[1 / 7, 4 / 7, 1 / 7, 1 / 7]], rtol=1e-6)


def test_missing_info_key_names_the_key_and_the_keys_present():
    model = BDPI("MlpPolicy", CountingEnv(), advisor=id_advisor, advisor_obs_key="lidar", **TINY)
    with pytest.raises(KeyError, match=r"info\['lidar'\].*keys present: \['other', 'proximity'\]"):
        model.learn(5)


def test_advisor_for_another_number_of_actions(tmp_path):
    _, path = _source_zip(tmp_path, PPO)  # 4 actions
    with pytest.raises(ValueError, match="advisor has 4 actions, the env has 2"):
        BDPI("MlpPolicy", CountingEnv(), advisor=path, **TINY)


@pytest.mark.parametrize(
    "advisor, error, message",
    [
        ("no_such_module:thing", ValueError, "cannot import"),
        ("tests.transfer_envs:nothing", ValueError, "has no attribute"),
        ("not a spec", ValueError, "neither a path"),
        ("missing.zip", FileNotFoundError, "does not exist"),
        ({"path": "a.zip", "callable": "b:c"}, ValueError, "exactly one of"),
        (42, TypeError, "advisor must be"),
    ],
)
def test_bad_advisor_specs(advisor, error, message):
    with pytest.raises(error, match=message):
        BDPI("MlpPolicy", HiddenGoalEnv(), advisor=advisor, **TINY)


def test_learning_advice_without_an_advisor_is_flagged():
    with pytest.warns(UserWarning, match="no effect without an advisor"):
        BDPI("MlpPolicy", HiddenGoalEnv(), learning_advice=0.1)


def test_learning_advice_range():
    with pytest.raises(ValueError, match="learning_advice"):
        BDPI("MlpPolicy", HiddenGoalEnv(), learning_advice=1.5)


def test_deployed_model_loads_without_its_lab_advisor(tmp_path):
    _, path = _source_zip(tmp_path, PPO)
    model = BDPI("MlpPolicy", HiddenGoalEnv(), advisor=path, seed=0, **TINY).learn(30)
    model.save(tmp_path / "camera")
    (tmp_path / "ppo_source.zip").unlink()  # the robot in the field has no advisor
    with pytest.warns(UserWarning, match="could not be restored"):
        deployed = BDPI.load(tmp_path / "camera")
    obs = np.zeros((3, 4), np.float32)
    np.testing.assert_array_equal(
        deployed.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0]
    )
    assert "not restored" in deployed.unsaved_advisor
    with pytest.raises(ValueError, match="set_advisor"):
        deployed.set_env(make_vec_env(HiddenGoalEnv)) or deployed.learn(5)
