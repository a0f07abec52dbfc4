"""Deployment evaluation: the learned policy alone, and with its advisor, during training."""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.vec_env import VecEnv, sync_envs_normalization


def evaluate_advised_policy(
    model: Any,
    env: VecEnv,
    n_eval_episodes: int = 5,
    deterministic: bool = True,
) -> tuple[list[float], list[int]]:
    """Episode returns and lengths of the advised policy pi * pi_src / (pi . pi_src).

    The advisor reads ``info[model.advisor_obs_key]`` of each state, as during training.
    ``deterministic`` takes the argmax of the shaped distribution.
    """
    n_envs = env.num_envs
    # Spread the episodes over the envs as evaluate_policy does
    targets = np.array([(n_eval_episodes + i) // n_envs for i in range(n_envs)], dtype=int)
    counts = np.zeros(n_envs, dtype=int)
    returns, lengths = [], []
    current_return, current_length = np.zeros(n_envs), np.zeros(n_envs, dtype=int)
    obs = env.reset()
    infos = list(env.unwrapped.reset_infos)
    rng = np.random.default_rng(0)
    while (counts < targets).any():
        probs = model.advised_action_probabilities(obs, infos)
        if deterministic:
            actions = probs.argmax(axis=1)
        else:
            actions = np.array([rng.choice(len(p), p=p / p.sum()) for p in probs])
        obs, rewards, dones, step_infos = env.step(actions)
        current_return += rewards
        current_length += 1
        reset_infos = env.unwrapped.reset_infos
        infos = []
        for i, done in enumerate(dones):
            infos.append(reset_infos[i] if done else step_infos[i])
            if done:
                if counts[i] < targets[i]:
                    episode = step_infos[i].get("episode")  # Monitor's unnormalised return, if any
                    returns.append(float(episode["r"]) if episode else float(current_return[i]))
                    lengths.append(int(episode["l"]) if episode else int(current_length[i]))
                    counts[i] += 1
                current_return[i], current_length[i] = 0.0, 0
    return returns, lengths


class AdvisedEvalCallback(EvalCallback):
    """:class:`~stable_baselines3.common.callbacks.EvalCallback` that also evaluates the advised policy.

    ``eval/mean_reward`` is the deployment return: the learned policy alone, through
    ``model.predict`` (no advisor). When the model has an advisor, the same evaluation is run
    with it, logged as ``eval/advised_mean_reward`` and ``eval/advised_mean_ep_length``, so
    TensorBoard shows how much of the performance still depends on the privileged sensors.
    Takes the arguments of ``EvalCallback``.
    """

    def __init__(self, eval_env: Any, *args: Any, **kwargs: Any) -> None:
        super().__init__(eval_env, *args, **kwargs)
        self.advised_results: list[tuple[int, float]] = []

    def _on_step(self) -> bool:
        evaluate_now = self.eval_freq > 0 and self.n_calls % self.eval_freq == 0
        continue_training = super()._on_step()
        if evaluate_now and getattr(self.model, "has_advisor", False):
            if self.model.get_vec_normalize_env() is not None:
                sync_envs_normalization(self.training_env, self.eval_env)
            returns, lengths = evaluate_advised_policy(
                self.model, self.eval_env, self.n_eval_episodes, self.deterministic
            )
            mean_return = float(np.mean(returns))
            self.advised_results.append((self.num_timesteps, mean_return))
            self.logger.record("eval/advised_mean_reward", mean_return)
            self.logger.record("eval/advised_mean_ep_length", float(np.mean(lengths)))
            if self.verbose >= 1:
                print(f"Eval num_timesteps={self.num_timesteps}, advised episode_reward={mean_return:.2f}")
            self.logger.dump(self.num_timesteps)
        return continue_training
