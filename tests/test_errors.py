import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.envs import IdentityEnv, IdentityEnvBox, IdentityEnvMultiBinary, IdentityEnvMultiDiscrete

from sb3_bdpi import BDPI


@pytest.mark.parametrize("env", [IdentityEnvBox(), IdentityEnvMultiDiscrete(2), IdentityEnvMultiBinary(2)])
def test_non_discrete_actions_are_rejected(env):
    with pytest.raises(ValueError, match="Discrete action space"):
        BDPI("MlpPolicy", env)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(n_critics=0), "n_critics must be an integer >= 1"),
        (dict(n_critics=2.5), "n_critics must be an integer >= 1"),
        (dict(critic_epochs=0), "critic_epochs must be an integer >= 1"),
        (dict(actor_epochs=-1), "actor_epochs must be an integer >= 1"),
        (dict(n_critic_iterations=0), "n_critic_iterations must be an integer >= 1"),
        (dict(batch_size=0), "batch_size must be an integer >= 1"),
        (dict(n_steps=3), r"one-step critic targets only \(n_steps=1\), got n_steps=3"),
        (dict(critic_alpha=0.0), r"critic_alpha must be in \(0, 1\]"),
        (dict(critic_alpha=1.5), r"critic_alpha must be in \(0, 1\]"),
        (dict(actor_lambda=-0.1), r"actor_lambda must be in \(0, 1\]"),
        (dict(advantage_learning=1.0), r"advantage_learning must be in \[0, 1\), got 1.0"),
        (dict(gamma=1.2), r"gamma must be in \[0, 1\]"),
        (dict(image_shift=-1), r"image_shift must be an integer >= 0"),
        (dict(image_shift=4), r"image_shift=4 moves image observations, and Discrete\(2\) holds none"),
        (dict(actor_update="parallel"), r"actor_update must be one of \('sequential', 'joint'\)"),
        (dict(n_critics=4, policy_kwargs=dict(n_critics=8)), r"BDPI\(n_critics=...\)"),
        (dict(policy_kwargs=dict(net_arch=dict(pi=[8], vf=[8]))), "net_arch keys must be 'pi' and 'qf'"),
    ],
)
def test_bad_hyperparameters(kwargs, message):
    with pytest.raises(ValueError, match=message):
        BDPI("MlpPolicy", IdentityEnv(2), **kwargs)


def test_a_batch_larger_than_the_buffer_is_drawn_with_replacement_as_sb3_does():
    model = BDPI("MlpPolicy", IdentityEnv(2), n_critics=2, batch_size=64, buffer_size=20, learning_starts=8)
    model.learn(40)
    assert np.isfinite(model.logger.name_to_value["train/critic_loss"])
    for sampling in ("independent", "bootstrap", "masks"):
        BDPI("MlpPolicy", IdentityEnv(2), n_critics=2, batch_size=64, buffer_size=20, critic_sampling=sampling).learn(
            300
        )


def test_hyperparameters_changed_after_construction_are_checked_before_learning():
    model = BDPI("MlpPolicy", IdentityEnv(2), n_critics=2, batch_size=8, learning_starts=8)
    model.critic_epochs = 0
    with pytest.raises(ValueError, match="critic_epochs must be an integer >= 1"):
        model.learn(20)


def test_discrete_actions_must_start_at_zero():
    env = IdentityEnv(2)
    env.action_space = gym.spaces.Discrete(2, start=5)
    with pytest.raises(ValueError, match="numbered from 0"):
        BDPI("MlpPolicy", env)


def test_unknown_policy_name():
    with pytest.raises(ValueError, match="unknown"):
        BDPI("TransformerPolicy", IdentityEnv(2))


def test_dict_obs_needs_multi_input_policy():
    from stable_baselines3.common.envs import SimpleMultiObsEnv

    with pytest.raises(ValueError, match="MultiInputPolicy"):
        BDPI("MlpPolicy", SimpleMultiObsEnv())


def test_unknown_env_id():
    with pytest.raises(gym.error.Error):
        BDPI("MlpPolicy", "NoSuchEnv-v0")
