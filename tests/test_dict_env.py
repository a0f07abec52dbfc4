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
