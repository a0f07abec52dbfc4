import numpy as np
import pytest
from stable_baselines3.common.envs import SimpleMultiObsEnv
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from sb3_bdpi import BDPI
from tests.conftest import TINY


@pytest.mark.parametrize("channel_last", [True, False])
def test_dict_observations(channel_last):
    env = SimpleMultiObsEnv(random_start=True, channel_last=channel_last)
    kwargs = {**TINY, "policy_kwargs": dict(net_arch=[8], features_extractor_kwargs=dict(cnn_output_dim=16))}
    model = BDPI("MultiInputPolicy", env, seed=0, **kwargs).learn(60)
    obs, _ = env.reset()
    action, _ = model.predict(obs)
    assert env.action_space.contains(int(action))


def test_dict_with_vec_normalize():
    env = VecNormalize(DummyVecEnv([lambda: SimpleMultiObsEnv(channel_last=False)] * 2), norm_obs_keys=["vec"])
    kwargs = {**TINY, "policy_kwargs": dict(net_arch=[8], features_extractor_kwargs=dict(cnn_output_dim=16))}
    model = BDPI("MultiInputPolicy", env, seed=0, **kwargs).learn(60)
    assert np.isfinite(model.logger.name_to_value["train/critic_loss"])


def test_multi_input_policy_encodes_images_with_the_robot_camera_cnn():
    from stable_baselines3.common.torch_layers import CombinedExtractor

    from sb3_bdpi.common.torch_layers import CameraCombinedExtractor, RobotCameraCNN

    env = SimpleMultiObsEnv(channel_last=False)  # a 1x64x64 image and a 5-vector
    kwargs = {**TINY, "policy_kwargs": dict(net_arch=[8], features_extractor_kwargs=dict(cnn_output_dim=16))}
    model = BDPI("MultiInputPolicy", env, seed=0, **kwargs)
    extractor = model.policy.actor.features_extractor
    assert isinstance(extractor, CameraCombinedExtractor)
    assert isinstance(extractor.extractors["img"], RobotCameraCNN)
    assert extractor.features_dim == 16 + 5
    obs = model.policy.obs_to_tensor(env.reset()[0])[0]
    assert model.policy.extract_features(obs, extractor).shape == (1, 21)  # scaled, then encoded
    # SB3's own CombinedExtractor (NatureCNN for images) stays one argument away
    nature = {**kwargs, "policy_kwargs": {**kwargs["policy_kwargs"], "features_extractor_class": CombinedExtractor}}
    assert type(BDPI("MultiInputPolicy", env, seed=0, **nature).policy.actor.features_extractor) is CombinedExtractor
    with pytest.raises(ValueError, match="needs a Dict observation space"):
        CameraCombinedExtractor(env.observation_space["img"])


def test_a_camera_robot_with_its_wheel_speeds_learns_and_deploys():
    import gymnasium as gym

    import epuck_gym  # noqa: F401  (registers the environments)

    env = gym.make("EpuckCamera-v0", observe_wheel_speeds=True, camera_width=16, camera_height=12)
    model = BDPI("MultiInputPolicy", env, seed=0, critic_obs_key="proximity", **TINY).learn(40)
    obs, _ = env.reset(seed=0)
    assert env.action_space.contains(int(model.predict(obs, deterministic=True)[0]))
    assert model.replay_buffer.observations["image"].dtype == np.uint8
