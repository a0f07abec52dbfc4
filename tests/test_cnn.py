import numpy as np
import pytest
from stable_baselines3.common.envs import FakeImageEnv
from stable_baselines3.common.vec_env import VecTransposeImage

from sb3_bdpi import BDPI
from tests.conftest import TINY

KWARGS = {**TINY, "policy_kwargs": dict(net_arch=[8], features_extractor_kwargs=dict(features_dim=16))}


@pytest.mark.parametrize("channel_last", [True, False])
def test_cnn_auto_wrapping(channel_last):
    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=3, channel_first=not channel_last)
    model = BDPI("CnnPolicy", env, seed=0, **KWARGS)
    assert isinstance(model.get_env(), VecTransposeImage) == channel_last
    model.learn(40)
    obs = env.observation_space.sample()
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(int(action))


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
