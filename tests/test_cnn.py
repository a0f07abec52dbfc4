from copy import deepcopy

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.envs import FakeImageEnv
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize, VecTransposeImage

from sb3_bdpi import BDPI
from tests.conftest import TINY

KWARGS = {**TINY, "policy_kwargs": dict(net_arch=[8], features_extractor_kwargs=dict(features_dim=16))}


@pytest.mark.parametrize("channel_last", [True, False])
def test_cnn_auto_wrapping(tmp_path, channel_last):
    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=3, channel_first=not channel_last)
    model = BDPI("CnnPolicy", env, seed=0, **KWARGS)
    assert isinstance(model.get_env(), VecTransposeImage) == channel_last
    model.learn(40)
    obs = env.observation_space.sample()
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(int(action))
    # SB3's test_cnn and test_channel_first_env: stochastic predicts on the env's own image
    # layout, and the same prediction after save and load (without an env)
    for _ in range(10):
        assert env.action_space.contains(int(model.predict(obs, deterministic=False)[0]))
    model.save(tmp_path / "cnn_model.zip")
    loaded = BDPI.load(tmp_path / "cnn_model.zip")
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], action)


def test_images_are_normalised_and_stored_as_uint8():
    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=1)
    model = BDPI("CnnPolicy", env, seed=0, **KWARGS).learn(30)
    assert model.replay_buffer.observations.dtype == np.uint8
    assert model.policy.normalize_images


def test_cnn_critics_share_one_trained_encoder():
    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=1)
    model = BDPI("CnnPolicy", env, seed=0, **KWARGS)
    encoder = model.policy.critic.features_extractor
    before = [p.clone() for p in encoder.parameters()]
    model.learn(40)
    assert model.policy.critic_features_trainable
    assert any(not (b == a).all() for b, a in zip(before, encoder.parameters()))
    assert encoder is not model.policy.actor.features_extractor


def test_pooled_image_extractor_is_a_fixed_thumbnail():
    import torch as th

    from sb3_bdpi.common.torch_layers import PooledImageExtractor

    env = FakeImageEnv(screen_height=36, screen_width=48, n_channels=3)
    kwargs = {
        **TINY,
        "policy_kwargs": dict(
            net_arch=[8],
            features_extractor_class=PooledImageExtractor,
            features_extractor_kwargs=dict(height=6, width=8),
        ),
    }
    model = BDPI("CnnPolicy", env, seed=0, **kwargs).learn(40)
    extractor = model.policy.critic.features_extractor
    assert extractor.features_dim == 3 * 6 * 8
    assert not model.policy.critic_features_trainable and not model.policy.actor_features_trainable
    image = th.zeros(1, 3, 36, 48)
    image[:, 0, :6, :6] = 1.0  # one 6x6 pooling window of the red channel
    features = extractor(image).view(3, 6, 8)
    assert features[0, 0, 0] == 1.0 and features.sum() == 1.0


def test_pooled_image_extractor_rejects_vectors():
    import gymnasium as gym
    import pytest

    from sb3_bdpi.common.torch_layers import PooledImageExtractor

    with pytest.raises(ValueError, match="image observation space"):
        PooledImageExtractor(gym.spaces.Box(0, 1, (4,)))


def test_policy_classes_as_import_strings():
    """What a zoo YAML file can carry: classes named by 'module:attr' strings."""
    from sb3_bdpi.common.torch_layers import PooledImageExtractor

    env = FakeImageEnv(screen_height=36, screen_width=48, n_channels=3)
    policy_kwargs = dict(
        net_arch=[8],
        features_extractor_class="sb3_bdpi.common.torch_layers:PooledImageExtractor",
        activation_fn="torch.nn:ReLU",
    )
    model = BDPI("CnnPolicy", env, seed=0, **{**TINY, "policy_kwargs": policy_kwargs})
    assert isinstance(model.policy.critic.features_extractor, PooledImageExtractor)
    assert isinstance(model.policy.critic.slots[0].activation, __import__("torch").nn.ReLU)


def _params(module):
    return deepcopy(list(module.parameters()))


def _assert_all_equal(params, module):
    for before, after in zip(params, module.parameters(), strict=True):
        assert th.equal(before, after)


def _assert_all_changed(params, module):
    for before, after in zip(params, module.parameters(), strict=True):
        assert not th.allclose(before, after)


def test_training_step_fits_q_a_only():
    """SB3's test_features_extractor_target_net for DQN: a gradient step changes the network
    being fitted and leaves the one its target comes from alone; with a learning rate of 0,
    nothing moves. For BDPI: Q^A of every critic, Q^B, and the critics' shared extractor."""
    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=1)
    kwargs = {
        **TINY,
        "buffer_size": 100,
        "learning_starts": 50,
        "learning_rate": 1e-3,
        "n_critic_iterations": 1,
        "policy_kwargs": dict(net_arch=[8], features_extractor_kwargs=dict(features_dim=8)),
    }
    model = BDPI("CnnPolicy", env, seed=0, **kwargs).learn(10)  # 10 < learning_starts: no training yet
    critic, actor = model.policy.critic, model.policy.actor
    assert critic.features_extractor is not actor.features_extractor  # the actor has its own
    a_slot = int(critic.a_slot)
    slots = [_params(slot) for slot in critic.slots]
    extractor, actor_params = _params(critic.features_extractor), _params(actor)

    model.train(gradient_steps=1, batch_size=model.batch_size)
    assert int(critic.a_slot) == 1 - a_slot  # swapped, then Q^A fitted
    _assert_all_changed(slots[1 - a_slot], critic.slots[1 - a_slot])  # Q^A of this step
    _assert_all_equal(slots[a_slot], critic.slots[a_slot])  # Q^B, the target's other half
    _assert_all_changed(extractor, critic.features_extractor)  # trained through Q^A
    _assert_all_changed(actor_params, actor)

    slots = [_params(slot) for slot in critic.slots]
    extractor, actor_params = _params(critic.features_extractor), _params(actor)
    model.lr_schedule = model.actor_lr_schedule = lambda _: 0.0
    model.train(gradient_steps=1, batch_size=model.batch_size)
    assert int(critic.a_slot) == a_slot  # the roles still swap
    for before, slot in zip(slots, critic.slots):
        _assert_all_equal(before, slot)
    _assert_all_equal(extractor, critic.features_extractor)
    _assert_all_equal(actor_params, actor)


@pytest.mark.parametrize("normalize_images", [True, False])
def test_image_like_input(normalize_images):
    """Image-shaped float observations (here normalised by VecNormalize) are refused by the
    default image extractor unless normalize_images=False, which then trains on them."""
    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=1, channel_first=True)
    vec_env = VecNormalize(DummyVecEnv([lambda: env]))
    policy_kwargs = dict(
        net_arch=[8], normalize_images=normalize_images, features_extractor_kwargs=dict(features_dim=16)
    )
    kwargs = {**TINY, "policy_kwargs": policy_kwargs, "seed": 1}
    if normalize_images:
        with pytest.raises(ValueError, match="normalize_images=False"):
            BDPI("CnnPolicy", vec_env, **kwargs).learn(64)
    else:
        model = BDPI("CnnPolicy", vec_env, **kwargs).learn(64)
        assert model._n_updates > 0 and model.replay_buffer.observations.dtype == np.float32


def test_cnn_policy_defaults_to_the_small_encoder_and_one_shared_minibatch(tmp_path):
    """CnnPolicy's defaults are the fast camera step: RobotCameraCNN, and the critics on
    bootstrap resamples of one minibatch; vector policies keep the papers' independent
    minibatches; an explicit choice wins, and a saved model keeps what it trained with."""
    from stable_baselines3.common.torch_layers import NatureCNN

    from sb3_bdpi.common.torch_layers import RobotCameraCNN

    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=3)
    model = BDPI("CnnPolicy", env, seed=0, **KWARGS)
    assert isinstance(model.policy.critic.features_extractor, RobotCameraCNN)
    assert isinstance(model.policy.actor.features_extractor, RobotCameraCNN)
    assert model.critic_sampling == "bootstrap"
    model.save(tmp_path / "cnn.zip")
    assert BDPI.load(tmp_path / "cnn.zip").critic_sampling == "bootstrap"
    assert BDPI("MlpPolicy", "CartPole-v1", **TINY).critic_sampling == "independent"
    explicit = BDPI("CnnPolicy", env, critic_sampling="independent", **KWARGS)
    assert explicit.critic_sampling == "independent"
    nature = BDPI("CnnPolicy", env, **{**TINY, "policy_kwargs": dict(features_extractor_class=NatureCNN)})
    assert isinstance(nature.policy.critic.features_extractor, NatureCNN)


SHARED = {**KWARGS, "policy_kwargs": {**KWARGS["policy_kwargs"], "share_features_extractor": True}}


@pytest.mark.parametrize("shared, encodings", [(True, 2), (False, 4)])
def test_encoder_runs_per_training_step(shared, encodings):
    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=1)
    kwargs = {**(SHARED if shared else KWARGS), "critic_epochs": 1, "actor_epochs": 1}
    model = BDPI("CnnPolicy", env, seed=0, **kwargs).learn(40)
    policy = model.policy
    assert (policy.critic.features_extractor is policy.actor.features_extractor) == shared
    calls = []
    for extractor in {policy.actor.features_extractor, policy.critic.features_extractor}:
        extractor.register_forward_hook(lambda *_: calls.append(1))
    model.train(gradient_steps=1, batch_size=8)
    # shared: s once for the actor and the critics, s' once; else the critics' s, s', s again
    # (after their fit) and the actor's s
    assert len(calls) == encodings


def test_shared_encoder_is_not_in_the_critics_optimizer():
    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=1)
    policy = BDPI("CnnPolicy", env, seed=0, **SHARED).policy
    encoder = {id(p) for p in policy.actor.features_extractor.parameters()}
    critic_params = {id(p) for group in policy.critic_optimizer.param_groups for p in group["params"]}
    actor_params = {id(p) for group in policy.actor_optimizer.param_groups for p in group["params"]}
    assert critic_params and not encoder & critic_params and encoder <= actor_params


def test_shared_encoder_is_trained_by_the_actor_only():
    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=1)
    model = BDPI("CnnPolicy", env, seed=0, **SHARED).learn(40)
    policy = model.policy
    encoder = policy.actor.features_extractor
    before = [p.detach().clone() for p in encoder.parameters()]
    critics_before = [p.detach().clone() for p in policy.critic.q_a.parameters()]
    for group in policy.actor_optimizer.param_groups:
        group["lr"] = 0.0
    model.actor_lr_schedule = lambda _: 0.0  # the actor does not move: neither may the encoder
    model.train(gradient_steps=2, batch_size=8)
    assert all(th.equal(b, a) for b, a in zip(before, encoder.parameters()))
    assert any(not th.equal(b, a) for b, a in zip(critics_before, policy.critic.slots.parameters()))


def test_shared_encoder_survives_save_and_load(tmp_path):
    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=3)
    model = BDPI("CnnPolicy", env, seed=0, **SHARED).learn(40)
    obs = np.stack([env.observation_space.sample() for _ in range(5)])
    actions, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "shared.zip")
    loaded = BDPI.load(tmp_path / "shared.zip")
    assert loaded.policy.share_features_extractor
    assert loaded.policy.critic.features_extractor is loaded.policy.actor.features_extractor
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], actions)
    loaded.set_env(env)
    loaded.learn(20, reset_num_timesteps=False)  # the restored optimizers still fit their parameters
