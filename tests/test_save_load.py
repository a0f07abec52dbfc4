import warnings
from collections import OrderedDict
from copy import deepcopy

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import BitFlippingEnv, FakeImageEnv, IdentityEnv
from stable_baselines3.common.logger import configure
from stable_baselines3.common.utils import get_device
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_bdpi import BDPI
from tests.conftest import TINY

SMALL_IMAGES = dict(net_arch=[8], features_extractor_kwargs=dict(features_dim=16))


def _env_and_kwargs(policy):
    """A small env for each policy, and TINY settings that fit it."""
    if policy == "CnnPolicy":
        return FakeImageEnv(screen_height=36, screen_width=36, n_channels=2), {**TINY, "policy_kwargs": SMALL_IMAGES}
    if policy == "MultiInputPolicy":  # a Dict of vectors (test_dict_env.py covers Dicts with images)
        return BitFlippingEnv(n_bits=4), TINY
    return IdentityEnv(10), TINY


def _state(model):
    return {k: v.clone() for k, v in model.policy.state_dict().items()}


def _optimizer_tensors(optimizer):
    return [t.clone() for state in optimizer.state_dict()["state"].values() for t in state.values()]


@pytest.mark.parametrize("policy", ["MlpPolicy", "CnnPolicy", "MultiInputPolicy"])
def test_save_load_round_trip(tmp_path, policy):
    if policy == "CnnPolicy":
        env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=1)
        kwargs = {**TINY, "policy_kwargs": dict(net_arch=[8], features_extractor_kwargs=dict(features_dim=16))}
    elif policy == "MultiInputPolicy":
        env, kwargs = _env_and_kwargs(policy)
    else:
        env, kwargs = IdentityEnv(3), TINY
    model = BDPI(policy, env, seed=0, n_critic_iterations=3, **{k: v for k, v in kwargs.items()})
    model.learn(60)
    model.save(tmp_path / "model.zip")
    loaded = BDPI.load(tmp_path / "model.zip", env=env)

    for key, value in _state(model).items():
        th.testing.assert_close(loaded.policy.state_dict()[key], value, msg=key)
    assert int(loaded.policy.critic.a_slot) == int(model.policy.critic.a_slot)  # A/B roles survive
    for opt in ("actor_optimizer", "critic_optimizer"):
        for a, b in zip(
            _optimizer_tensors(getattr(model.policy, opt)), _optimizer_tensors(getattr(loaded.policy, opt))
        ):
            th.testing.assert_close(a, b)
    for attr in (
        "n_critics",
        "n_critic_iterations",
        "critic_alpha",
        "actor_lambda",
        "critic_epochs",
        "actor_epochs",
        "num_timesteps",
        "_n_updates",
    ):
        assert getattr(loaded, attr) == getattr(model, attr), attr
    obs = env.observation_space.sample()
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])


def test_training_continues_exactly_after_load(tmp_path):
    """Everything the update needs is saved: the same replayed data gives the same parameters."""
    model = BDPI("MlpPolicy", IdentityEnv(3), seed=0, **TINY).learn(60)
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    loaded = BDPI.load(tmp_path / "model.zip", env=IdentityEnv(3))
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    for m in (model, loaded):
        m.set_logger(configure(folder=None, format_strings=[]))
        m._current_progress_remaining = 0.5
        m.set_random_seed(123)
        m.train(gradient_steps=3, batch_size=m.batch_size)
    for key, value in _state(model).items():
        th.testing.assert_close(loaded.policy.state_dict()[key], value, msg=key)


def test_learn_after_load_continues_counters(tmp_path):
    model = BDPI("MlpPolicy", IdentityEnv(3), seed=0, **TINY).learn(50)
    model.save(tmp_path / "model")
    loaded = BDPI.load(tmp_path / "model", env=IdentityEnv(3))
    loaded.learn(30, reset_num_timesteps=False)
    assert loaded.num_timesteps == 80
    assert loaded._n_updates > model._n_updates


def test_load_with_changed_hyperparameter(tmp_path):
    model = BDPI("MlpPolicy", IdentityEnv(3), seed=0, **TINY).learn(30)
    model.save(tmp_path / "model")
    loaded = BDPI.load(tmp_path / "model", env=IdentityEnv(3), custom_objects={"critic_epochs": 5})
    assert loaded.critic_epochs == 5


def test_actor_update_is_saved_and_older_models_keep_the_joint_update(tmp_path):
    import json
    import zipfile

    assert BDPI("MlpPolicy", IdentityEnv(3), **TINY).actor_update == "joint"  # the default, by measurement
    model = BDPI("MlpPolicy", IdentityEnv(3), seed=0, actor_update="sequential", **TINY).learn(30)
    model.save(tmp_path / "model")
    assert BDPI.load(tmp_path / "model").actor_update == "sequential"
    # a model saved before actor_update existed was trained with the joint update, the default
    with zipfile.ZipFile(tmp_path / "model.zip") as source, zipfile.ZipFile(tmp_path / "old.zip", "w") as old:
        for item in source.infolist():
            content = source.read(item.filename)
            if item.filename == "data":
                data = json.loads(content)
                del data["actor_update"]
                content = json.dumps(data).encode()
            old.writestr(item, content)
    assert BDPI.load(tmp_path / "old.zip").actor_update == "joint"


# ----------------------------------------------------------------------------------------------
# What Stable-Baselines3's tests/test_save_load.py checks for DQN, checked for BDPI
# ----------------------------------------------------------------------------------------------
def _observations(env, n=10):
    """A batch of observations a VecEnv gives under random actions (a dict of batches for Dict spaces)."""
    env.reset()
    steps = [env.step([env.action_space.sample()])[0] for _ in range(n)]
    if isinstance(steps[0], dict):
        return {key: np.concatenate([obs[key] for obs in steps]) for key in steps[0]}
    return np.concatenate(steps)


def test_policy_state_dict_holds_only_float_tensors():
    """Code written for SB3 treats every state-dict entry as a float tensor (th.rand_like, ...)."""
    model = BDPI("MlpPolicy", IdentityEnv(3), seed=0, **TINY)
    for key, value in model.policy.state_dict().items():
        assert value.is_floating_point(), f"{key} is {value.dtype}"


def test_get_set_parameters_and_load_on_every_device(tmp_path):
    env = DummyVecEnv([lambda: IdentityEnv(10)])
    model = BDPI("MlpPolicy", env, seed=0, learning_rate=1e-3, **TINY).learn(128)
    observations = _observations(env)
    original = deepcopy(model.get_parameters())
    assert set(original) == {"policy", "policy.actor_optimizer", "policy.critic_optimizer"}

    # Names of objects that do not exist, or missing objects, or missing tensors are refused
    invalid = {**deepcopy(original), "I_should_not_be_a_valid_object": "and_I_am_an_invalid_tensor"}
    for exact_match in (True, False):
        with pytest.raises(ValueError):
            model.set_parameters(invalid, exact_match=exact_match)
    with pytest.raises(ValueError):
        model.set_parameters(dict(list(original.items())[:-1]), exact_match=True)
    with pytest.raises(RuntimeError):  # PyTorch's strict load_state_dict
        model.set_parameters({name: OrderedDict(list(p.items())[:-1]) for name, p in original.items()})

    # Every entry of every module but the last is replaced by random values, as SB3 does it
    randomized = {
        name: p if "optim" in name else OrderedDict((k, th.rand_like(v)) for k, v in list(p.items())[:-1])
        for name, p in original.items()
    }
    model.set_parameters(randomized, exact_match=False)
    params = model.get_parameters()
    for name, state in original.items():
        if "optim" in name:
            continue
        last = list(state)[-1]
        for key, value in state.items():
            changed = not th.allclose(value, params[name][key])
            assert changed == (key != last), key
    actions, _ = model.predict(observations, deterministic=True)
    model.save(tmp_path / "model.zip")
    del model

    for device in ("auto", "cpu", "cuda"):  # "cuda" is the CPU where there is no GPU
        loaded = BDPI.load(tmp_path / "model.zip", env=env, device=device)
        assert loaded.device.type == loaded.policy.device.type == get_device(device).type
        loaded_params = loaded.get_parameters()
        for key, value in params["policy"].items():
            assert loaded_params["policy"][key].device.type == get_device(device).type
            assert th.allclose(value.cpu(), loaded_params["policy"][key].cpu()), key
        np.testing.assert_array_equal(loaded.predict(observations, deterministic=True)[0], actions)
        loaded.learn(128)  # training goes on
        assert loaded._n_updates > 0

    # A model whose policy was compiled saves and loads (SB3 GH#2137)
    compiled = BDPI.load(tmp_path / "model.zip")
    compiled.policy = th.compile(compiled.policy)
    compiled.save(tmp_path / "compiled.zip")
    reloaded = BDPI.load(tmp_path / "compiled.zip")
    for key, value in params["policy"].items():
        assert th.allclose(value, reloaded.policy.state_dict()[key]), key


def test_set_env_follows_force_reset(tmp_path):
    env, env2 = DummyVecEnv([lambda: IdentityEnv(10)]), DummyVecEnv([lambda: IdentityEnv(10)])
    single_env, two_envs = IdentityEnv(10), DummyVecEnv([lambda: IdentityEnv(10)] * 2)
    model = BDPI("MlpPolicy", env, seed=0, train_freq=4, **TINY).learn(64)

    model.set_env(env2, force_reset=True)
    assert model._last_obs is None
    model.learn(64, reset_num_timesteps=True)
    assert model.num_timesteps == 64
    model.set_env(single_env)  # wrapped in a DummyVecEnv
    model.learn(64)
    with pytest.raises(AssertionError):  # the number of envs must stay the same
        model.set_env(two_envs)

    model.set_env(model.get_env(), force_reset=False)  # the same env, not reset
    assert model._last_obs is not None
    model.learn(64, reset_num_timesteps=False)
    assert model.num_timesteps == 2 * 64

    current_env = model.get_env()
    model.save(tmp_path / "model.zip")
    loaded = BDPI.load(tmp_path / "model.zip", env=current_env, force_reset=False)
    assert loaded._last_obs is not None  # the env goes on where it was
    loaded.learn(64, reset_num_timesteps=False)
    assert loaded.num_timesteps == 3 * 64

    loaded = BDPI.load(tmp_path / "model.zip", env=single_env, force_reset=True)
    assert loaded._last_obs is None  # another env: reset, but the step count goes on
    loaded.learn(64, reset_num_timesteps=False)
    assert loaded.num_timesteps == 3 * 64

    loaded = BDPI.load(tmp_path / "model.zip", env=two_envs)  # another number of envs
    loaded.learn(64)
    assert loaded.n_envs == 2 and loaded.num_timesteps == 64


def test_exclude_include_saved_params(tmp_path):
    model = BDPI("MlpPolicy", IdentityEnv(10), verbose=2, **TINY)
    model.save(tmp_path / "model", exclude=["verbose"])
    assert BDPI.load(tmp_path / "model.zip").verbose != 2

    model.verbose = 2
    model.save(tmp_path / "model", exclude=["verbose"], include=["verbose"])
    custom_objects = dict(learning_rate=2e-5, dummy=1.0)
    loaded = BDPI.load(tmp_path / "model.zip", custom_objects=custom_objects, print_system_info=True)
    assert loaded.verbose == 2
    assert loaded.learning_rate == custom_objects["learning_rate"]
    assert not hasattr(loaded, "dummy")  # only attributes the model has are replaced


def test_load_cnn_model_with_env_and_continue(tmp_path):
    env, kwargs = _env_and_kwargs("CnnPolicy")
    BDPI("CnnPolicy", env, seed=0, **kwargs).learn(40).save(tmp_path / "model")
    loaded = BDPI.load(tmp_path / "model.zip", env=env, **kwargs).learn(40)
    assert loaded.num_timesteps == 40 and loaded._n_updates > 0


def test_hyperparameters_survive_save_load(tmp_path):
    """SB3's DQN test_dqn_target_update_interval, for BDPI's own hyperparameters."""
    settings = dict(
        n_critics=5,
        n_critic_iterations=2,
        critic_alpha=0.3,
        advantage_learning=0.4,
        actor_lambda=0.1,
        critic_epochs=3,
        actor_epochs=4,
        actor_learning_rate=3e-3,
        actor_update="joint",
    )
    model = BDPI("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2), batch_size=8, **settings)
    model.save(tmp_path / "model")
    loaded = BDPI.load(tmp_path / "model")
    for name, value in settings.items():
        assert getattr(loaded, name) == value, name
    assert loaded.policy.n_critics == 5


def _assert_same_transitions(old, new):
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts", "advice"):
        np.testing.assert_array_equal(getattr(old, name), getattr(new, name), err_msg=name)


def test_save_load_replay_buffer(tmp_path):
    path = tmp_path / "logs" / "replay_buffer.pkl"
    path.parent.mkdir(parents=True)
    env = IdentityEnv(10)
    model = BDPI("MlpPolicy", env, seed=0, **{**TINY, "buffer_size": 1000, "learning_starts": 100}).learn(150)
    old = deepcopy(model.replay_buffer)
    model.save_replay_buffer(path)
    model.replay_buffer = None
    for device in ("cpu", "cuda"):  # the loaded buffer takes the model's device
        model.device = th.device(device)
        model.load_replay_buffer(path)
        assert model.replay_buffer.device.type == device
    model.device = th.device("cpu")
    model.load_replay_buffer(path)
    _assert_same_transitions(old, model.replay_buffer)

    # extend() with the saved transitions, as SB3 does it: no advice is given, none is needed
    infos = [[{"TimeLimit.truncated": truncated}] for truncated in old.timeouts]
    model.replay_buffer.extend(old.observations, old.observations, old.actions, old.rewards, old.dones, infos)
    assert model.replay_buffer.full and model.replay_buffer.pos == old.pos  # 1,000 rows from pos 150
    np.testing.assert_array_equal(model.replay_buffer.observations, np.roll(old.observations, old.pos, axis=0))
    np.testing.assert_array_equal(model.replay_buffer.actions, np.roll(old.actions, old.pos, axis=0))
    np.testing.assert_allclose(model.replay_buffer.advice, 1.0 / env.action_space.n)  # uniform: no advisor
    model.learn(20, reset_num_timesteps=False)  # and training samples from it


@pytest.mark.parametrize("policy", ["MlpPolicy", "MultiInputPolicy"])
def test_replay_buffer_filled_by_hand(policy):
    """Demonstrations added with SB3's ReplayBuffer.add() and no advisor train the model."""
    env, kwargs = _env_and_kwargs(policy)
    model = BDPI(policy, env, seed=0, **kwargs)
    model.set_logger(configure(folder=None, format_strings=[]))
    vec_env, buffer = model.get_env(), model.replay_buffer
    n_actions = int(env.action_space.n)
    obs = vec_env.reset()
    for _ in range(40):
        action = np.array([env.action_space.sample()])
        new_obs, reward, done, infos = vec_env.step(action)
        buffer.add(obs, new_obs, action, reward, done, infos)
        obs = new_obs
    assert buffer.size() == 40
    np.testing.assert_allclose(buffer.advice[:40], 1.0 / n_actions)  # uniform advice: plain BDPI

    before = _state(model)
    model.train(gradient_steps=2, batch_size=model.batch_size)
    assert any(not th.equal(before[k], v) for k, v in model.policy.state_dict().items())

    # With an advisor, the advice of the state acted in goes with the transition
    advice = np.full((1, n_actions), 0.5 / (n_actions - 1), dtype=np.float32)
    advice[0, 0] = 0.5
    buffer.add(obs, obs, np.array([0]), np.zeros(1), np.zeros(1), [{}], advice=advice)
    np.testing.assert_allclose(buffer.advice[40], advice)


@pytest.mark.parametrize("optimize_memory_usage", [False, True])
def test_warn_buffer(recwarn, optimize_memory_usage):
    """Only a memory-efficient buffer warns, and only when learn() starts a new run on it."""
    warnings.filterwarnings("ignore", category=DeprecationWarning)
    model = BDPI(
        "MlpPolicy",
        IdentityEnv(10),
        optimize_memory_usage=optimize_memory_usage,
        replay_buffer_kwargs=dict(handle_timeout_termination=not optimize_memory_usage),
        **{**TINY, "buffer_size": 100, "learning_starts": 10},
    )
    model.learn(50)
    model.learn(50, reset_num_timesteps=False)
    assert [str(w.message) for w in recwarn] == []
    model.learn(50)
    if optimize_memory_usage:
        assert len(recwarn) == 1
        assert "The last trajectory in the replay buffer will be truncated" in str(recwarn.pop(UserWarning).message)
    else:
        assert len(recwarn) == 0


@pytest.mark.parametrize("policy", ["MlpPolicy", "CnnPolicy", "MultiInputPolicy"])
def test_save_load_policy(tmp_path, policy):
    """The policy alone (BDPIPolicy.save/load) keeps every parameter and its predictions."""
    env, kwargs = _env_and_kwargs(policy)
    vec_env = DummyVecEnv([lambda: env])
    model = BDPI(policy, vec_env, seed=0, **kwargs).learn(64)
    observations = _observations(vec_env)
    policy_object, policy_class = model.policy, type(model.policy)

    params = deepcopy(policy_object.state_dict())
    policy_object.load_state_dict({name: th.rand_like(value) for name, value in params.items()})
    new_params = policy_object.state_dict()
    for name in params:
        assert not th.allclose(params[name], new_params[name]), name
    actions, _ = policy_object.predict(observations, deterministic=True)

    policy_object.save(tmp_path / "policy.pkl")
    loaded = policy_class.load(tmp_path / "policy.pkl")
    for name, value in new_params.items():
        assert th.allclose(value, loaded.state_dict()[name]), name
    np.testing.assert_array_equal(loaded.predict(observations, deterministic=True)[0], actions)


def test_discrete_action_space_survives_load(tmp_path):
    """A saved model can be loaded without its env, and knows its spaces."""
    model = BDPI("MlpPolicy", gym.make("CartPole-v1"), **TINY)
    model.save(tmp_path / "model")
    loaded = BDPI.load(tmp_path / "model")
    assert loaded.action_space == model.action_space and loaded.observation_space == model.observation_space
