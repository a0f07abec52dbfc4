"""Replay buffers that keep, with each transition, the advice pi_src(s) for its state s.

Learning-time transfer needs the advisor's probabilities for the *replayed* states. They are
computed once, when the state is acted in (the advisor is fixed), and stored next to the
transition at the same (position, env) index, so they stay aligned across episode boundaries
and vectorized envs, and are saved with ``save_replay_buffer``.

With privileged critics (``BDPI(critic_obs_key=...)``, :mod:`sb3_bdpi.common.privileged`) the
buffer also keeps the ``info`` entry the critics read, of s and of s', at the same index
(:meth:`~_AdviceStorage.keep_critic_observations`, then ``stage_critic_observations()``).

``add()`` keeps SB3's contract: without advice (no advisor, a buffer filled by hand) the advice
stored is uniform, which changes nothing in BDPI's update. With an advisor, pass
``add(..., advice=...)``, or ``stage_advice()`` before SB3's own ``add()`` call (what BDPI does
while it collects). ``sample()`` returns SB3's samples with an ``advice`` field.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch as th
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.type_aliases import TensorDict
from stable_baselines3.common.vec_env import VecNormalize


class AdvisedReplayBufferSamples(NamedTuple):
    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor
    advice: th.Tensor  # pi_src of each sampled state, (batch, n_actions)
    critic_observations: th.Tensor | None = None  # what privileged critics read of s, and of s'
    next_critic_observations: th.Tensor | None = None


class AdvisedDictReplayBufferSamples(NamedTuple):
    observations: TensorDict
    actions: th.Tensor
    next_observations: TensorDict
    dones: th.Tensor
    rewards: th.Tensor
    advice: th.Tensor
    critic_observations: th.Tensor | None = None
    next_critic_observations: th.Tensor | None = None


class _AdviceStorage:
    """Mixin for SB3 replay buffers: one advice row (n_actions) per stored transition."""

    advice: np.ndarray

    def _init_advice(self) -> None:
        n_actions = int(self.action_space.n)  # type: ignore[attr-defined]
        self.advice = np.zeros((self.buffer_size, self.n_envs, n_actions), dtype=np.float32)  # type: ignore[attr-defined]
        self._staged_advice: np.ndarray | None = None
        self.critic_observations: np.ndarray | None = None  # (buffer_size, n_envs, ...) with privileged critics
        self.next_critic_observations: np.ndarray | None = None
        self._staged_critic_observations: tuple[np.ndarray, np.ndarray] | None = None

    def keep_critic_observations(self, shape: tuple[int, ...]) -> None:
        """Store, from now on, what privileged critics read of each transition's s and s'."""
        size = (self.buffer_size, self.n_envs, *shape)  # type: ignore[attr-defined]
        self.critic_observations = np.zeros(size, dtype=np.float32)
        self.next_critic_observations = np.zeros(size, dtype=np.float32)

    def stage_critic_observations(self, acted_in: np.ndarray, reached: np.ndarray) -> None:
        """Give what the critics read of the states acted in and reached, (n_envs, ...), for the
        next ``add()``."""
        self._staged_critic_observations = (acted_in, reached)

    @property
    def n_actions(self) -> int:
        return self.advice.shape[-1]

    def stage_advice(self, advice: np.ndarray) -> None:
        """Give the advice of the states acted in, (n_envs, n_actions), for the next ``add()``
        called without ``advice`` (SB3's collection loop calls ``add()`` itself)."""
        self._staged_advice = np.array(advice, dtype=np.float32)

    def add(
        self,
        obs: Any,
        next_obs: Any,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
        advice: np.ndarray | None = None,
    ) -> None:
        """SB3's ``add()``; ``advice``: pi_src of the states ``obs``, (n_envs, n_actions), or None
        (the advice staged by :meth:`stage_advice`, else uniform)."""
        self._store_advice(advice)
        self._store_critic_observations()
        super().add(obs, next_obs, action, reward, done, infos)  # type: ignore[misc]

    def _store_critic_observations(self) -> None:
        if self.critic_observations is None:
            return
        if self._staged_critic_observations is None:
            raise ValueError(
                "this buffer keeps what privileged critics read (critic_obs_key): stage it with "
                "stage_critic_observations() before each add()"
            )
        (acted_in, reached), self._staged_critic_observations = self._staged_critic_observations, None
        self.critic_observations[self.pos] = acted_in  # type: ignore[attr-defined]
        self.next_critic_observations[self.pos] = reached  # type: ignore[attr-defined,index]

    def _critic_samples(self, rows: tuple[np.ndarray, np.ndarray]) -> dict[str, th.Tensor]:
        if self.critic_observations is None:
            return {}
        return {
            "critic_observations": self.to_torch(self.critic_observations[rows]),
            "next_critic_observations": self.to_torch(self.next_critic_observations[rows]),  # type: ignore[index]
        }

    def _store_advice(self, advice: np.ndarray | None) -> None:
        if advice is None:
            advice, self._staged_advice = self._staged_advice, None
        if advice is None:  # no advisor: uniform advice, which leaves BDPI's update unchanged
            self.advice[self.pos] = 1.0 / self.n_actions  # type: ignore[attr-defined]
            return
        advice = np.asarray(advice, dtype=np.float32).reshape(self.n_envs, self.n_actions)  # type: ignore[attr-defined]
        self.advice[self.pos] = advice  # type: ignore[attr-defined]

    def sample_with_positions(self, batch_size: int, env: VecNormalize | None = None) -> tuple[Any, np.ndarray]:
        """``sample()``, and the buffer position of each sampled transition (per-critic masks
        are keyed by it). The positions are drawn as SB3's ``sample()`` draws them."""
        if self.optimize_memory_usage and self.full:  # type: ignore[attr-defined]
            # SB3 skips self.pos, whose next observation is not stored yet
            inds = (np.random.randint(1, self.buffer_size, size=batch_size) + self.pos) % self.buffer_size  # type: ignore[attr-defined]
        else:
            upper_bound = self.buffer_size if self.full else self.pos  # type: ignore[attr-defined]
            inds = np.random.randint(0, upper_bound, size=batch_size)
        return self._get_samples(inds, env=env), inds  # type: ignore[attr-defined]

    def _sample_rows(self, batch_inds: np.ndarray) -> np.ndarray:
        # The env of each sample, drawn as SB3 draws it, so that seeded runs sample the same rows
        return np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))  # type: ignore[attr-defined]

    def _dones(self, rows: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        # Time-limit truncations (timeouts) bootstrap: only true terminations are done
        return (self.dones[rows] * (1 - self.timeouts[rows])).reshape(-1, 1)  # type: ignore[attr-defined]

    def to_torch(self, array: np.ndarray, copy: bool = True) -> th.Tensor:
        # Every array sampling converts is a fresh result of fancy indexing: SB3's extra copy
        # would only double the cost (4x for 4,096 camera frames per training step).
        return th.as_tensor(array, device=self.device)  # type: ignore[attr-defined]


class AdvisedReplayBuffer(_AdviceStorage, ReplayBuffer):
    """:class:`~stable_baselines3.common.buffers.ReplayBuffer` that also stores the advice of each state."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._init_advice()

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> AdvisedReplayBufferSamples:  # type: ignore[override]
        rows = (batch_inds, self._sample_rows(batch_inds))
        if self.optimize_memory_usage:
            next_obs = self.observations[(batch_inds + 1) % self.buffer_size, rows[1]]
        else:
            next_obs = self.next_observations[rows]
        data = (
            self._normalize_obs(self.observations[rows], env),
            self.actions[rows],
            self._normalize_obs(next_obs, env),
            self._dones(rows),
            self._normalize_reward(self.rewards[rows].reshape(-1, 1), env),
            self.advice[rows],
        )
        samples = (self.to_torch(array) for array in data)
        return AdvisedReplayBufferSamples(*samples, **self._critic_samples(rows))  # type: ignore[arg-type]


class AdvisedDictReplayBuffer(_AdviceStorage, DictReplayBuffer):
    """:class:`~stable_baselines3.common.buffers.DictReplayBuffer` that also stores the advice of each state."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._init_advice()

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> AdvisedDictReplayBufferSamples:  # type: ignore[override]
        rows = (batch_inds, self._sample_rows(batch_inds))

        def observations(stored: dict[str, np.ndarray]) -> TensorDict:
            normalized = self._normalize_obs({key: obs[rows] for key, obs in stored.items()}, env)
            return {key: self.to_torch(obs) for key, obs in normalized.items()}  # type: ignore[union-attr]

        return AdvisedDictReplayBufferSamples(
            observations=observations(self.observations),
            actions=self.to_torch(self.actions[rows]),
            next_observations=observations(self.next_observations),
            dones=self.to_torch(self._dones(rows)),
            rewards=self.to_torch(self._normalize_reward(self.rewards[rows].reshape(-1, 1), env)),
            advice=self.to_torch(self.advice[rows]),
            **self._critic_samples(rows),
        )
