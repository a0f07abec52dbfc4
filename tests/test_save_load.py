import numpy as np
import pytest
import torch as th
from stable_baselines3.common.envs import FakeImageEnv, IdentityEnv
from stable_baselines3.common.logger import configure

from sb3_bdpi import BDPI
from tests.conftest import TINY


def _state(model):
    return {k: v.clone() for k, v in model.policy.state_dict().items()}


def _optimizer_tensors(optimizer):
    return [t.clone() for state in optimizer.state_dict()["state"].values() for t in state.values()]


@pytest.mark.parametrize("policy", ["MlpPolicy", "CnnPolicy"])
def test_save_load_round_trip(tmp_path, policy):
    if policy == "CnnPolicy":
        env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=1)
        kwargs = {**TINY, "policy_kwargs": dict(net_arch=[8], features_extractor_kwargs=dict(features_dim=16))}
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

    model = BDPI("MlpPolicy", IdentityEnv(3), seed=0, **TINY).learn(30)
    assert model.actor_update == "sequential"  # the paper's rule, by default
    model.save(tmp_path / "model")
    assert BDPI.load(tmp_path / "model").actor_update == "sequential"
    # a model saved before actor_update existed was trained with the joint update
    with zipfile.ZipFile(tmp_path / "model.zip") as source, zipfile.ZipFile(tmp_path / "old.zip", "w") as old:
        for item in source.infolist():
            content = source.read(item.filename)
            if item.filename == "data":
                data = json.loads(content)
                del data["actor_update"]
                content = json.dumps(data).encode()
            old.writestr(item, content)
    assert BDPI.load(tmp_path / "old.zip").actor_update == "joint"
