"""Features extractors for training BDPI on camera images with a CPU."""

from __future__ import annotations

import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn


class PooledImageExtractor(BaseFeaturesExtractor):
    """Average-pool an image to a small thumbnail and flatten it; no parameters.

    BDPI trains every critic on its own minibatch: with the paper's 16 critics and batches of
    256, a training step encodes 4,096 images several times, which a convolutional encoder
    (NatureCNN: ~2 s per env step on 2 CPU cores) cannot do at interactive speed. A fixed,
    parameter-free thumbnail is computed once per training step for all epochs, and each
    critic is a small MLP on ``height x width x channels`` inputs (about 6x faster than
    NatureCNN at the paper's camera settings, 16 critics and batch 256, on 64x48 images).
    For the e-puck camera, how much of the view a wall or the pillar fills, and at which
    height, survives pooling; fine texture does not.

    :param observation_space: a channel-first image space (SB3 transposes channel-last images)
    :param height: thumbnail height in pixels
    :param width: thumbnail width in pixels
    """

    def __init__(self, observation_space: spaces.Box, height: int = 12, width: int = 16) -> None:
        if not is_image_space(observation_space, check_channels=False, normalized_image=False):
            raise ValueError(f"PooledImageExtractor needs an image observation space, got {observation_space}")
        if height < 1 or width < 1:
            raise ValueError(f"thumbnail height and width must be >= 1, got {height}x{width}")
        channels = observation_space.shape[0]
        super().__init__(observation_space, features_dim=channels * height * width)
        self.pool = nn.Sequential(nn.AdaptiveAvgPool2d((height, width)), nn.Flatten())

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.pool(observations)


class RobotCameraCNN(BaseFeaturesExtractor):
    """A small convolutional encoder for robot-camera frames, sized for a CPU.

    NatureCNN was made for 84x84 Atari screens (8x8 stride 4, 4x4 stride 2, 3x3 stride 1, 512
    features: ~50 ms for 256 64x48 frames forward and backward on 2 CPU cores). A small robot
    camera frame needs less: a 4x4 convolution of stride 4 (non-overlapping patches) with 16
    filters, a 3x3 one of stride 2 with 32, and a linear layer to ``features_dim`` (~17 ms
    for the same 256 frames, docs/benchmarks.md).

    :param observation_space: a channel-first image space (SB3 transposes channel-last images)
    :param features_dim: number of features
    :param normalized_image: whether the observations are already images scaled to [0, 1]
        (the policy's ``normalize_images=False`` sets it, as SB3 does for NatureCNN)
    """

    def __init__(self, observation_space: spaces.Box, features_dim: int = 64, normalized_image: bool = False) -> None:
        if not is_image_space(observation_space, check_channels=False, normalized_image=normalized_image):
            raise ValueError(
                f"RobotCameraCNN needs a uint8 image observation space (values 0-255), got {observation_space}; "
                "for images already scaled to [0, 1], pass policy_kwargs=dict(normalize_images=False)"
            )
        super().__init__(observation_space, features_dim)
        self.cnn = nn.Sequential(
            nn.Conv2d(observation_space.shape[0], 16, kernel_size=4, stride=4),
            nn.ReLU(),
            nn.Conv2d(16, 32, kernel_size=3, stride=2),
            nn.ReLU(),
            nn.Flatten(),
        )
        with th.no_grad():
            n_flat = self.cnn(th.zeros(1, *observation_space.shape)).shape[1]
        self.linear = nn.Sequential(nn.Linear(n_flat, features_dim), nn.ReLU())

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.linear(self.cnn(observations))


class CameraCombinedExtractor(BaseFeaturesExtractor):
    """SB3's ``CombinedExtractor`` with :class:`RobotCameraCNN` for the image entries of a Dict.

    Each image entry goes through its own :class:`RobotCameraCNN` (NatureCNN in SB3's version,
    about 3x the cost on robot-camera frames), every other entry is flattened, and the features
    are concatenated in the Dict's key order. For a camera robot that also reads, e.g., its
    wheel speeds (``EpuckCamera-v0`` with ``observe_wheel_speeds=True``).

    :param observation_space: a Dict space (SB3 transposes channel-last image entries)
    :param cnn_output_dim: features of each image entry
    :param normalized_image: whether the image entries are already scaled to [0, 1]
    """

    def __init__(
        self, observation_space: spaces.Dict, cnn_output_dim: int = 64, normalized_image: bool = False
    ) -> None:
        if not isinstance(observation_space, spaces.Dict):
            raise ValueError(f"CameraCombinedExtractor needs a Dict observation space, got {observation_space}")
        extractors: dict[str, nn.Module] = {}
        features_dim = 0
        for key, subspace in observation_space.spaces.items():
            if is_image_space(subspace, check_channels=False, normalized_image=normalized_image):
                extractors[key] = RobotCameraCNN(subspace, cnn_output_dim, normalized_image)
                features_dim += cnn_output_dim
            else:
                extractors[key] = nn.Flatten()
                features_dim += spaces.flatdim(subspace)
        super().__init__(observation_space, features_dim)
        self.extractors = nn.ModuleDict(extractors)

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        return th.cat([extractor(observations[key]) for key, extractor in self.extractors.items()], dim=1)
