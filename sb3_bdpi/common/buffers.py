"""Replay buffers that keep, with each transition, the advice pi_src(s) for its state s.

Learning-time transfer needs the advisor's probabilities for the *replayed* states. They are
computed once, when the state is acted in (the advisor is fixed), and stored next to the
transition at the same (position, env) index, so they stay aligned across episode boundaries
and vectorized envs, and are saved with ``save_replay_buffer``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.vec_env import VecNormalize


class _AdviceStorage:
    """Mixin for SB3 replay buffers: one advice row (n_actions) per stored transition."""

    advice: np.ndarray

    def _init_advice(self) -> None:
        n_actions = int(self.action_space.n)  # type: ignore[attr-defined]
        self.advice = np.zeros((self.buffer_size, self.n_envs, n_actions), dtype=np.float32)  # type: ignore[attr-defined]
        self._staged_advice: np.ndarray | None = None
        self._sampled_advice: np.ndarray | None = None

    def stage_advice(self, advice: np.ndarray) -> None:
        """Give the advice of the states acted in, (n_envs, n_actions), for the next ``add``."""
        self._staged_advice = np.array(advice, dtype=np.float32)

    def add(self, *args: Any, **kwargs: Any) -> None:
        if self._staged_advice is None:
            raise RuntimeError("stage_advice() must be called before each add(): the advice of the state acted in")
        self.advice[self.pos] = self._staged_advice  # type: ignore[attr-defined]
        self._staged_advice = None
        super().add(*args, **kwargs)  # type: ignore[misc]

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> Any:
        # SB3 draws the env index of each sample as its first random call: draw the same
        # indices here, then let SB3 draw them again from the same generator state.
        state = np.random.get_state()
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))  # type: ignore[attr-defined]
        np.random.set_state(state)
        self._sampled_advice = self.advice[batch_inds, env_indices]
        return super()._get_samples(batch_inds, env)  # type: ignore[misc]

    def to_torch(self, array: np.ndarray, copy: bool = True) -> th.Tensor:
        # Every array sampling converts is a fresh result of fancy indexing: SB3's extra copy
        # would only double the cost (4x for 4,096 camera frames per training step).
        return th.as_tensor(array, device=self.device)  # type: ignore[attr-defined]

    def sample_with_advice(self, batch_size: int, env: VecNormalize | None = None) -> tuple[Any, th.Tensor]:
        """Sample transitions, and the advice stored for each of their states: (batch_size, n_actions)."""
        samples = self.sample(batch_size, env=env)  # type: ignore[attr-defined]
        return samples, self.to_torch(self._sampled_advice)  # type: ignore[attr-defined]


class AdvisedReplayBuffer(_AdviceStorage, ReplayBuffer):
    """:class:`~stable_baselines3.common.buffers.ReplayBuffer` that also stores the advice of each state."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._init_advice()


class AdvisedDictReplayBuffer(_AdviceStorage, DictReplayBuffer):
    """:class:`~stable_baselines3.common.buffers.DictReplayBuffer` that also stores the advice of each state."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._init_advice()
