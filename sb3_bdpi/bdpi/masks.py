"""Per-critic masks: which stored transitions each critic learns from (Bootstrapped DQN's masks).

Osband et al. (2016) give every transition a Bernoulli mask per head when it is stored, and a
head learns only from the transitions its mask admits: over a run the heads see different
halves of the buffer, which keeps them diverse. Here the mask of a transition is a hash of its
position in the replay buffer and of a key drawn once per model, so nothing is stored beside the
buffer and a saved model keeps its masks (a transition that later overwrites a position gets
that position's mask: the masks stay independent of what the transitions hold). With several
envs, the transitions that the envs store at one position share its masks.
"""

from __future__ import annotations

import numpy as np
import torch as th

_MIX = (np.uint64(0x9E3779B97F4A7C15), np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB))


def _splitmix64(x: np.ndarray) -> np.ndarray:
    """A well-mixed 64-bit hash of each element (SplitMix64's finaliser)."""
    with np.errstate(over="ignore"):  # wrapping arithmetic is the point
        x = x + _MIX[0]
        x = (x ^ (x >> np.uint64(30))) * _MIX[1]
        x = (x ^ (x >> np.uint64(27))) * _MIX[2]
        return x ^ (x >> np.uint64(31))


def critic_masks(positions: np.ndarray, n_critics: int, key: int) -> np.ndarray:
    """Bernoulli(1/2) masks, (n_critics, len(positions)) bool: critic i learns from the transition
    at buffer position ``positions[j]`` where ``[i, j]`` is True; the same for as long as it is stored."""
    ids = positions.astype(np.uint64)[None, :] * np.uint64(n_critics) + np.arange(n_critics, dtype=np.uint64)[:, None]
    return (_splitmix64(ids ^ np.uint64(key)) >> np.uint64(63)).astype(bool)


def masked_rows(masks: np.ndarray, batch_size: int, device: th.device | str = "cpu") -> th.Tensor:
    """Each critic's minibatch, (n_critics, batch_size) rows of the shared one drawn with
    replacement among those its mask admits (a critic that admits none, 2^-batch likely, draws
    from all of them)."""
    weights = th.as_tensor(masks, dtype=th.float32, device=device)
    weights[weights.sum(dim=1) == 0] = 1.0
    return th.multinomial(weights, batch_size, replacement=True)
