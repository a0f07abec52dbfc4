"""image_shift: DrQ's random shifts of the replayed frames, in training only."""

import pytest
import torch as th
from gymnasium import spaces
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
    before = images.clone()
    out = random_shift(images, 2)
    assert th.equal(images, before)  # a new tensor: the caller's batch is not moved in place
    assert out.shape == images.shape and out.dtype == dtype
    shifts = set()
    for image, moved in zip(images, out):
        matches = [(dy, dx) for dy in range(-2, 3) for dx in range(-2, 3) if th.equal(shifted_by(image, dy, dx), moved)]
        assert len(matches) == 1  # one shift moves all 6 channels (a stack of frames moves together)
        shifts.add(matches[0])
    assert len(shifts) > 10  # each image its own shift, of the 25


def test_no_shift_and_what_is_not_an_image_passes_through():
    th.manual_seed(0)
    images, vectors, table = th.rand(4, 3, 8, 8), th.rand(4, 5), th.rand(4, 2, 3)
    camera, state = spaces.Box(0, 1, (3, 8, 8)), spaces.Box(0, 1, (5,))
    assert random_shift(images, 0) is images and shift_images(vectors, 3, state) is vectors
    space = spaces.Dict({"camera": camera, "state": state, "table": spaces.Box(0, 1, (2, 3))})
    batch = shift_images({"camera": images, "state": vectors, "table": table}, 1, space)
    assert batch["state"] is vectors and batch["table"] is table  # only (C, H, W) entries move
    assert batch["camera"].shape == images.shape and not th.equal(batch["camera"], images)


def assert_shifted_copies(batch: th.Tensor, frames: th.Tensor, pad: int) -> None:
    """Each image of ``batch`` is one of ``frames`` moved by at most ``pad`` pixels, most of them moved."""
    moved = 0
    for image in batch:
        shifts = [
            (dy, dx)
            for frame in frames
            for dy in range(-pad, pad + 1)
            for dx in range(-pad, pad + 1)
            if th.allclose(shifted_by(frame, dy, dx), image)
        ]
        assert shifts  # a stored frame, moved by at most pad pixels
        moved += (0, 0) not in shifts
    assert moved >= len(batch) // 2  # 48 of 49 shifts move the frame


def test_the_actor_and_frame_critics_train_on_shifted_copies_of_the_stored_frames():
    env = FakeImageEnv(screen_height=24, screen_width=24, n_channels=3)
    model = BDPI("CnnPolicy", env, seed=0, image_shift=3, **TINY).learn(40)
    buffer = model.replay_buffer
    frames = th.as_tensor(buffer.observations[: buffer.pos, 0], dtype=th.float32) / 255  # as the networks read them
    frames = th.cat([frames, th.as_tensor(buffer.next_observations[: buffer.pos, 0], dtype=th.float32) / 255])
    seen = {"actor": [], "critics": []}
    hooks = [
        net.features_extractor.register_forward_pre_hook(lambda m, inputs, name=name: seen[name].append(inputs[0]))
        for name, net in (("actor", model.policy.actor), ("critics", model.policy.critic))
    ]
    model.train(gradient_steps=1, batch_size=8)
    for hook in hooks:
        hook.remove()
    assert_shifted_copies(seen["actor"][0], frames, 3)
    assert_shifted_copies(seen["critics"][0], frames, 3)  # Q^A(s, .)
    assert_shifted_copies(seen["critics"][1], frames, 3)  # Q(s', .), s' with its own shift
