"""What Stable-Baselines3's tests/test_callbacks.py checks for DQN (and for any off-policy
algorithm), checked for BDPI."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import (
    BaseCallback,
    CallbackList,
    CheckpointCallback,
    EvalCallback,
    EveryNTimesteps,
    LogEveryNTimesteps,
    StopTrainingOnMaxEpisodes,
    StopTrainingOnNoModelImprovement,
    StopTrainingOnRewardThreshold,
)
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import BitFlippingEnv, IdentityEnv
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from sb3_bdpi import BDPI
from tests.conftest import TINY


def test_callbacks(tmp_path):
    log_folder = tmp_path / "logs" / "callbacks"
    model = BDPI("MlpPolicy", "CartPole-v1", seed=0, train_freq=8, **{**TINY, "learning_starts": 80})

    checkpoint = CheckpointCallback(save_freq=16, save_path=log_folder)
    # Any CartPole return reaches -1200: training stops at the first evaluation
    stop_on_best = StopTrainingOnRewardThreshold(reward_threshold=-1200, verbose=1)
    no_improvement = StopTrainingOnNoModelImprovement(max_no_improvement_evals=2, min_evals=1, verbose=1)
    evaluation = EvalCallback(
        gym.make("CartPole-v1"),
        callback_on_new_best=stop_on_best,
        callback_after_eval=no_improvement,
        best_model_save_path=log_folder,
        log_path=log_folder,
        eval_freq=32,
        n_eval_episodes=2,
        warn=False,
    )
    checkpoint_on_event = CheckpointCallback(save_freq=1, save_path=log_folder, name_prefix="event")
    on_event = EveryNTimesteps(n_steps=16, callback=checkpoint_on_event)
    log_callback = LogEveryNTimesteps(n_steps=8)
    max_episodes = StopTrainingOnMaxEpisodes(max_episodes=100, verbose=1)
    callback = CallbackList([checkpoint, evaluation, on_event, log_callback, max_episodes])
    model.learn(128, callback=callback)

    assert model.num_timesteps == 32  # stopped by the reward threshold
    assert evaluation.n_calls == 32 and np.isfinite(evaluation.best_mean_reward)
    for name in ("best_model.zip", "evaluations.npz", "rl_model_16_steps.zip", "rl_model_32_steps.zip"):
        assert (log_folder / name).exists(), name
    assert (log_folder / "event_16_steps.zip").exists() and (log_folder / "event_32_steps.zip").exists()
    BDPI.load(log_folder / "best_model.zip")
    # The callbacks see the training loop's locals, and their counters are the model's
    assert model.env.observation_space.contains(callback.locals["new_obs"][0])
    assert checkpoint.locals["new_obs"] is callback.locals["new_obs"]
    assert on_event.locals["new_obs"] is callback.locals["new_obs"]
    assert checkpoint_on_event.locals["new_obs"] is callback.locals["new_obs"]
    assert on_event.num_timesteps == on_event.n_calls == model.num_timesteps

    model.learn(64, callback=None)
    # A list becomes a CallbackList; with a progress bar
    model.learn(64, callback=[checkpoint, evaluation], progress_bar=True)
    # The old way: a function of (locals, globals)
    model.learn(64, callback=lambda _locals, _globals: True)
    assert model.num_timesteps == 64


def test_stop_on_max_episodes_with_several_envs():
    """SB3 checks this for A2C and PPO only; BDPI supports several envs, so it holds too."""
    n_envs, episode_length = 2, 20
    envs = make_vec_env(lambda: IdentityEnv(3, ep_length=episode_length), n_envs=n_envs, seed=0)
    model = BDPI("MlpPolicy", envs, seed=0, **TINY)
    stop = StopTrainingOnMaxEpisodes(max_episodes=1, verbose=1)
    model.learn(500, callback=CallbackList([stop]))
    assert stop.n_episodes // n_envs == 1
    assert model.num_timesteps // n_envs == episode_length


def test_eval_callback_vec_env():
    """EvalCallback on a vectorized eval env (one action: every episode returns 100)."""
    eval_env = DummyVecEnv([lambda: IdentityEnv()] * 3)
    evaluation = EvalCallback(eval_env, eval_freq=100, warn=False)
    model = BDPI("MlpPolicy", IdentityEnv(), seed=0, **TINY)
    model.learn(300, callback=evaluation)
    assert evaluation.last_mean_reward == 100.0


class AlwaysFailCallback(BaseCallback):
    def __init__(self, callback_false_value, verbose=0):
        super().__init__(verbose)
        self.callback_false_value = callback_false_value

    def _on_step(self) -> bool:
        return self.callback_false_value


@pytest.mark.parametrize("callback_false_value", [False, np.bool_(0), th.tensor(0, dtype=th.bool)])
def test_callbacks_can_cancel_runs(callback_false_value):
    assert not callback_false_value
    # SB3's smallest off-policy settings: a buffer of one transition, trained from the first step
    model = BDPI("MlpPolicy", "CartPole-v1", **{**TINY, "learning_starts": 1, "buffer_size": 1, "batch_size": 1})
    always_fail = AlwaysFailCallback(callback_false_value)
    model.learn(10, callback=always_fail)
    assert always_fail.n_calls == 1


def test_eval_success_logging(tmp_path):
    """EvalCallback collects `is_success` from the eval env's infos (SB3 trains DQN with a
    HerReplayBuffer here; BDPI stores advice with each transition and takes no HER buffer)."""
    n_bits, n_envs = 2, 2
    eval_env = DummyVecEnv([lambda: BitFlippingEnv(n_bits=n_bits)] * n_envs)
    evaluation = EvalCallback(eval_env, eval_freq=100, n_eval_episodes=4, log_path=tmp_path, warn=False)
    model = BDPI("MultiInputPolicy", BitFlippingEnv(n_bits=n_bits), seed=0, **TINY)
    model.learn(200, callback=evaluation)
    assert len(evaluation._is_success_buffer) > 0
    assert set(np.unique(evaluation._is_success_buffer)) <= {0.0, 1.0}
    assert "successes" in np.load(tmp_path / "evaluations.npz")


def test_eval_callback_logs_are_written_with_the_correct_timestep(tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = BDPI("MlpPolicy", "CartPole-v1", tensorboard_log=str(tmp_path), seed=1, **TINY)
    eval_freq = 101
    evaluation = EvalCallback(gym.make("CartPole-v1"), eval_freq=eval_freq, n_eval_episodes=2, warn=False)
    model.learn(330, callback=evaluation)

    events = EventAccumulator(str(tmp_path / "BDPI_1"))
    events.Reload()
    steps = [event.step for event in events.Scalars("eval/mean_reward")]
    assert steps == [101, 202, 303]


def test_eval_friendly_error():
    train_env = VecNormalize(DummyVecEnv([lambda: gym.make("CartPole-v1")]))
    eval_env = VecNormalize(DummyVecEnv([lambda: gym.make("CartPole-v1")]), training=False, norm_reward=False)
    train_env.reset()
    original_obs = train_env.get_original_obs()
    model = BDPI("MlpPolicy", train_env, seed=0, **TINY)
    model.learn(100, callback=EvalCallback(eval_env, eval_freq=100, n_eval_episodes=2, warn=False))
    # The eval env's normalization follows the training env's
    np.testing.assert_allclose(train_env.normalize_obs(original_obs), eval_env.normalize_obs(original_obs))

    wrong_eval_env = gym.make("CartPole-v1")  # not normalized
    with pytest.warns(Warning), pytest.raises(AssertionError):
        model.learn(100, callback=EvalCallback(wrong_eval_env, eval_freq=100, warn=False))


def test_checkpoint_additional_info(tmp_path):
    """Checkpoints can carry the replay buffer (with its advice) and the VecNormalize statistics."""
    dummy_vec_env = DummyVecEnv([lambda: gym.make("CartPole-v1")])
    env = VecNormalize(dummy_vec_env)
    checkpoint_dir = tmp_path / "checkpoints"
    checkpoint = CheckpointCallback(
        save_freq=200, save_path=checkpoint_dir, save_replay_buffer=True, save_vecnormalize=True, verbose=2
    )
    model = BDPI("MlpPolicy", env, seed=0, **{**TINY, "learning_starts": 100, "buffer_size": 500})
    model.learn(200, callback=checkpoint)

    for name in (
        "rl_model_200_steps.zip",
        "rl_model_replay_buffer_200_steps.pkl",
        "rl_model_vecnormalize_200_steps.pkl",
    ):
        assert (checkpoint_dir / name).exists(), name
    loaded = BDPI.load(checkpoint_dir / "rl_model_200_steps.zip")
    loaded.load_replay_buffer(checkpoint_dir / "rl_model_replay_buffer_200_steps.pkl")
    size = loaded.replay_buffer.size()  # saved in step 200, before its transition was stored
    assert size == 199
    np.testing.assert_array_equal(loaded.replay_buffer.observations[:size], model.replay_buffer.observations[:size])
    np.testing.assert_array_equal(loaded.replay_buffer.advice[:size], model.replay_buffer.advice[:size])
    VecNormalize.load(checkpoint_dir / "rl_model_vecnormalize_200_steps.pkl", dummy_vec_env)


def test_eval_callback_chaining(tmp_path):
    class ParentIsEvalCallback(BaseCallback):
        calls = 0

        def _on_step(self):
            assert isinstance(self.parent, EvalCallback)
            assert hasattr(self.parent, "best_mean_reward")
            ParentIsEvalCallback.calls += 1
            return True

    evaluation = EvalCallback(
        gym.make("CartPole-v1"),
        best_model_save_path=tmp_path,
        log_path=tmp_path,
        eval_freq=32,
        n_eval_episodes=2,
        deterministic=True,
        callback_on_new_best=CallbackList(
            [ParentIsEvalCallback(), StopTrainingOnRewardThreshold(reward_threshold=-200, verbose=1)]
        ),
        callback_after_eval=CallbackList([ParentIsEvalCallback()]),
        warn=False,
    )
    model = BDPI("MlpPolicy", "CartPole-v1", seed=0, **TINY)
    model.learn(64, callback=evaluation)
    assert ParentIsEvalCallback.calls >= 1
    assert model.num_timesteps == 32  # the threshold stopped training
