import numpy as np
import torch as th
from stable_baselines3.common.envs import IdentityEnv

from sb3_bdpi import BDPI
from tests.conftest import TINY


def _run(seed):
    model = BDPI("MlpPolicy", "CartPole-v1", seed=seed, **TINY)
    model.learn(120)
    obs = np.zeros((5, 4), dtype=np.float32)
    return model, model.predict(obs)[0]


def test_same_seed_same_model():
    (a, actions_a), (b, actions_b) = _run(3), _run(3)
    for (key, pa), pb in zip(a.policy.state_dict().items(), b.policy.state_dict().values()):
        assert th.equal(pa, pb), key
    np.testing.assert_array_equal(actions_a, actions_b)
    np.testing.assert_array_equal(a.replay_buffer.actions, b.replay_buffer.actions)


def test_different_seed_different_model():
    (a, _), (b, _) = _run(3), _run(4)
    assert not th.equal(a.policy.actor.logits[0].weight, b.policy.actor.logits[0].weight)


def test_critics_start_different():
    """Bootstrapping needs diverse critics: each member has its own initial weights."""
    model = BDPI("MlpPolicy", IdentityEnv(3), seed=0, **TINY)
    w = model.policy.critic.slots[0].layers[0].weight
    assert not th.equal(w[0], w[1])
    assert not th.equal(model.policy.critic.slots[0].layers[0].weight, model.policy.critic.slots[1].layers[0].weight)


def _train_then_act(seed):
    """SB3's test_deterministic_training_common: train, then act stochastically on the model's env."""
    model = BDPI("MlpPolicy", "CartPole-v1", seed=seed, **TINY).learn(200)
    env = model.get_env()
    obs = env.reset()
    actions, rewards = [], []
    for _ in range(100):
        action, _ = model.predict(obs, deterministic=False)
        obs, reward, _, _ = env.step(action)
        actions.append(action)
        rewards.append(reward)
    return np.concatenate(actions), np.concatenate(rewards)


def test_deterministic_training_and_acting():
    (actions_a, rewards_a), (actions_b, rewards_b) = _train_then_act(0), _train_then_act(0)
    np.testing.assert_array_equal(actions_a, actions_b)
    np.testing.assert_array_equal(rewards_a, rewards_b)
    assert 0 < actions_a.sum() < len(actions_a)  # stochastic actions: both actions occur
