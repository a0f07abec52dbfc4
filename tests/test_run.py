import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import FakeImageEnv, IdentityEnv, SimpleMultiObsEnv

from sb3_bdpi import BDPI
from tests.conftest import TINY


@pytest.mark.parametrize("n_envs", [1, 2])
def test_mlp_policy_runs(n_envs):
    env = make_vec_env(lambda: IdentityEnv(4), n_envs=n_envs)
    model = BDPI("MlpPolicy", env, seed=0, **TINY).learn(100)
    assert model.num_timesteps >= 100
    assert model._n_updates > 0


def test_cnn_policy_runs():
    env = FakeImageEnv(screen_height=40, screen_width=40, n_channels=3)
    kwargs = {**TINY, "policy_kwargs": dict(net_arch=[16], features_extractor_kwargs=dict(features_dim=32))}
    BDPI("CnnPolicy", env, seed=0, **kwargs).learn(50)


def test_multi_input_policy_runs():
    BDPI("MultiInputPolicy", SimpleMultiObsEnv(random_start=False), seed=0, **TINY).learn(50)


def test_env_id_string_and_train_freq_options():
    model = BDPI("MlpPolicy", "CartPole-v1", train_freq=(1, "episode"), gradient_steps=-1, seed=0, **TINY)
    model.learn(80)
    assert model._n_updates > 0


def test_callbacks_and_progress_bar():
    class Counter(BaseCallback):
        calls = 0

        def _on_step(self) -> bool:
            Counter.calls += 1
            return Counter.calls < 30  # stops training early

    model = BDPI("MlpPolicy", IdentityEnv(3), seed=0, **TINY)
    model.learn(200, callback=Counter(), progress_bar=True)
    assert Counter.calls == 30
    assert model.num_timesteps == 30


def test_predict_deterministic_is_actor_argmax():
    model = BDPI("MlpPolicy", IdentityEnv(4), seed=0, **TINY).learn(60)
    obs = np.arange(4)
    obs_tensor, _ = model.policy.obs_to_tensor(obs)
    probs = model.policy.action_probabilities(obs_tensor).detach().numpy()
    actions, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(actions, probs.argmax(axis=1))


def test_predict_stochastic_samples_the_actor():
    model = BDPI("MlpPolicy", IdentityEnv(2), seed=0, **TINY)
    with __import__("torch").no_grad():
        # Force a known actor: pi(1|s) = 0.8 for every state
        last = model.policy.actor.logits[-1]
        last.weight.zero_()
        last.bias.copy_(__import__("torch").tensor([0.0, np.log(4.0)]))
    actions = np.array([model.predict(np.array(0))[0] for _ in range(2000)])
    assert abs(actions.mean() - 0.8) < 0.04


def test_set_env():
    model = BDPI("MlpPolicy", make_vec_env(lambda: IdentityEnv(3), n_envs=2), seed=0, **TINY).learn(30)
    new_env = make_vec_env(lambda: IdentityEnv(3), n_envs=2)
    model.set_env(new_env)
    model.learn(30, reset_num_timesteps=False)
    assert model.get_env() is new_env
    assert model.num_timesteps == 60


def test_learns_identity():
    """A promise about learning, not only running: the actor solves IdentityEnv."""
    env = IdentityEnv(3, ep_length=20)
    model = BDPI(
        "MlpPolicy",
        env,
        seed=0,
        n_critics=4,
        batch_size=32,
        learning_starts=32,
        critic_epochs=4,
        actor_epochs=4,
        learning_rate=3e-3,
        policy_kwargs=dict(net_arch=[32]),
        gamma=0.0,
    )
    model.learn(600)
    eval_env = IdentityEnv(3, ep_length=30)
    obs, _ = eval_env.reset(seed=1)
    correct = 0
    for _ in range(30):
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, *_ = eval_env.step(action)
        correct += reward
    assert correct >= 27


def test_gym_make_env():
    model = BDPI("MlpPolicy", gym.make("CartPole-v1"), seed=0, **TINY)
    model.learn(40)
