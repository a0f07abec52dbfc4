"""image_shift: DrQ's random shifts of the replayed frames, in training only."""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.envs import FakeImageEnv

from sb3_bdpi import BDPI
from sb3_bdpi.common.augment import random_shift, shift_images
from tests.conftest import TINY


def shifted_by(image: th.Tensor, dy: int, dx: int) -> th.Tensor:
    """The reference: ``image`` (C, H, W) moved by (dy, dx) with its edge pixels repeated."""
    _, h, w = image.shape
    rows = (th.arange(h) + dy).clamp(0, h - 1)
    cols = (th.arange(w) + dx).clamp(0, w - 1)
    return image[:, rows][:, :, cols]


@pytest.mark.parametrize("dtype", [th.uint8, th.float32])
def test_each_image_moves_by_at_most_pad_pixels_all_channels_alike(dtype):
    th.manual_seed(0)
    images = (th.rand(64, 6, 12, 16) * 255).to(dtype)
    out = random_shift(images, 2)
    assert out.shape == images.shape and out.dtype == dtype
    shifts = set()
    for image, moved in zip(images, out):
        matches = [(dy, dx) for dy in range(-2, 3) for dx in range(-2, 3) if th.equal(shifted_by(image, dy, dx), moved)]
        assert len(matches) == 1  # one shift moves all 6 channels (a stack of frames moves together)
        shifts.add(matches[0])
    assert len(shifts) > 10  # each image its own shift, of the 25


def test_no_shift_and_vectors_pass_through():
    images, vectors = th.rand(4, 3, 8, 8), th.rand(4, 5)
    assert random_shift(images, 0) is images and shift_images(vectors, 3) is vectors
    batch = shift_images({"camera": images, "state": vectors}, 1)
    assert batch["state"] is vectors and batch["camera"].shape == images.shape
    assert not th.equal(batch["camera"], images)


def test_the_actor_trains_on_shifted_copies_and_the_stored_frames_stay():
    env = FakeImageEnv(screen_height=24, screen_width=24, n_channels=3)
    model = BDPI("CnnPolicy", env, seed=0, image_shift=3, **TINY).learn(40)
    stored = model.replay_buffer.observations[: model.replay_buffer.pos, 0].copy()
    frames = th.as_tensor(stored, dtype=th.float32) / 255  # (N, C, H, W), as the networks read them
    seen = []
    hook = model.policy.actor.features_extractor.register_forward_pre_hook(lambda m, inputs: seen.append(inputs[0]))
    model.train(gradient_steps=1, batch_size=8)
    hook.remove()
    np.testing.assert_array_equal(model.replay_buffer.observations[: model.replay_buffer.pos, 0], stored)
    batch = seen[0]
    moved = 0
    for image in batch:
        candidates = [
            (i, dy, dx)
            for i in range(len(frames))
            for dy in range(-3, 4)
            for dx in range(-3, 4)
            if th.allclose(shifted_by(frames[i], dy, dx), image)
        ]
        assert candidates  # a stored frame, moved by at most 3 pixels
        moved += all((dy, dx) != (0, 0) for _, dy, dx in candidates)
    assert moved >= len(batch) // 2  # 48 of 49 shifts move the frame
