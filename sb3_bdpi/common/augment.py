"""Random shifts of image observations in training (DrQ's augmentation, Kostrikov et al., 2020).

Each replayed frame is moved by a few pixels (edges replicated) before the networks read it, a
new shift every time it is sampled. A camera actor fitted on the frames of a few dozen
episodes can otherwise key on exact pixel positions of the states it has seen.
"""

from __future__ import annotations

from typing import Any

import torch as th
from gymnasium import spaces


def random_shift(images: th.Tensor, pad: int) -> th.Tensor:
    """``(B, C, H, W)`` images (any dtype: the stored uint8 frames move 3x faster than floats),
    each moved by its own integer shift in ``[-pad, pad]`` along both axes, edge pixels repeated;
    all channels of one image alike, so a stack of frames moves together."""
    if pad == 0:
        return images
    n, channels, height, width = images.shape
    dy, dx = th.randint(-pad, pad + 1, (2, n, 1), device=images.device)
    rows = (th.arange(height, device=images.device) + dy).clamp_(0, height - 1)  # (B, H)
    cols = (th.arange(width, device=images.device) + dx).clamp_(0, width - 1)  # (B, W)
    # One gather over each image's H*W pixels: 3x faster than padding and slicing
    pixels = (rows[:, :, None] * width + cols[:, None, :]).view(n, 1, height * width)
    return images.flatten(2).gather(2, pixels.expand(n, channels, -1)).view(n, channels, height, width)


def is_image(space: spaces.Space) -> bool:
    """Whether observations of ``space`` are images to shift: a Box of (C, H, W), any dtype."""
    return isinstance(space, spaces.Box) and len(space.shape) == 3


def holds_images(space: spaces.Space) -> bool:
    """Whether an observation space is an image, or a Dict with one."""
    if isinstance(space, spaces.Dict):
        return any(is_image(sub) for sub in space.spaces.values())
    return is_image(space)


def shift_images(obs: Any, pad: int, space: spaces.Space) -> Any:
    """:func:`random_shift` on every image of an observation batch of ``space``: the tensor itself
    if the space is an image, else a Dict's image entries; the rest passes through."""
    if pad == 0:
        return obs
    if isinstance(space, spaces.Dict):
        return {key: shift_images(value, pad, space[key]) for key, value in obs.items()}
    return random_shift(obs, pad) if is_image(space) else obs
