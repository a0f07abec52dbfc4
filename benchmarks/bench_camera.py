"""BDPI training throughput on the e-puck camera at the seed paper's camera settings.

    python benchmarks/bench_camera.py [--steps 40]

16 critics, minibatches of 256, 1 critic and 1 actor epoch, CnnPolicy on 48x64 RGB frames,
with the NatureCNN encoder (the paper's kind of network); with RobotCameraCNN (a small encoder
for robot-camera frames), the critics' minibatches independent (the paper's); CnnPolicy's
defaults (RobotCameraCNN, and the critics on bootstrap resamples of one shared minibatch:
each distinct frame encoded once); the same with one encoder for actor and critics
(``share_features_extractor=True``); both on the last 4 frames (``VecFrameStack``, the
deployment profile's input); on 4 frames with privileged critics (``critic_obs_key="proximity"``:
the critics an MLP on the proximity readings), with 1 and with 20 critic epochs (the deployment
profile), and that with per-critic masks (``critic_sampling="masks"``) or with random shifts of
the replayed frames (``image_shift=4``); with the
parameter-free PooledImageExtractor (a 12x16 thumbnail of the 64x48 frame); and with a 16x12
camera whose pixels are the features (the experiment's CPU profile).
The bare env step rate (64x48) is printed as the baseline, and each rate as a fraction of it.
"""

# isort: off
import sb3_bdpi  # noqa: F401  (first: it makes idle OpenMP threads sleep, which must be set before torch loads)

# isort: on
import argparse
import time
import warnings

import gymnasium as gym
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.torch_layers import FlattenExtractor, NatureCNN
from stable_baselines3.common.vec_env import VecFrameStack

import epuck_gym  # noqa: F401  (registers the environments)
from sb3_bdpi import BDPI
from sb3_bdpi.common.torch_layers import PooledImageExtractor, RobotCameraCNN

PAPER_CAMERA = dict(n_critics=16, batch_size=256, critic_epochs=1, actor_epochs=1, learning_rate=1e-6)
SMALL_CNN = dict(net_arch=[100], features_extractor_class=RobotCameraCNN)
# (camera resolution width x height, policy_kwargs, BDPI kwargs, frames stacked)
INDEPENDENT = dict(critic_sampling="independent")
SHARED = dict(net_arch=[100], share_features_extractor=True)
PRIVILEGED = dict(critic_obs_key="proximity")
ENCODERS = {
    "NatureCNN": ((64, 48), dict(net_arch=[100], features_extractor_class=NatureCNN), INDEPENDENT, 1),
    "RobotCameraCNN": ((64, 48), SMALL_CNN, INDEPENDENT, 1),
    "CnnPolicy default (RobotCameraCNN, bootstrap)": ((64, 48), dict(net_arch=[100]), {}, 1),
    "CnnPolicy, one shared encoder": ((64, 48), SHARED, {}, 1),
    # The deployment profile's input: the last 4 frames (VecFrameStack, the zoo's frame_stack: 4)
    "CnnPolicy default, 4 stacked frames": ((64, 48), dict(net_arch=[100]), {}, 4),
    "CnnPolicy, 4 stacked frames, one shared encoder": ((64, 48), SHARED, {}, 4),
    # Privileged critics (critic_obs_key): an MLP on the 8 proximity readings instead of a CNN;
    # with the paper's proximity epochs (20) for them, the deployment profile's step
    "CnnPolicy, 4 stacked frames, privileged critics": ((64, 48), dict(net_arch=[100]), PRIVILEGED, 4),
    "CnnPolicy, 4 stacked frames, privileged critics, 20 epochs": (
        (64, 48),
        dict(net_arch=[100]),
        dict(PRIVILEGED, critic_epochs=20),
        4,
    ),
    # The same with per-critic masks (critic_sampling="masks") instead of bootstrap resamples
    "CnnPolicy, 4 stacked frames, privileged critics, 20 epochs, masks": (
        (64, 48),
        dict(net_arch=[100]),
        dict(PRIVILEGED, critic_epochs=20, critic_sampling="masks"),
        4,
    ),
    # The same with DrQ's random shifts of the replayed frames (image_shift), up to 4 pixels
    "CnnPolicy, 4 stacked frames, privileged critics, 20 epochs, image_shift 4": (
        (64, 48),
        dict(net_arch=[100]),
        dict(PRIVILEGED, critic_epochs=20, image_shift=4),
        4,
    ),
    "PooledImageExtractor 12x16": ((64, 48), dict(SMALL_CNN, features_extractor_class=PooledImageExtractor), {}, 1),
    "16x12 camera, flattened": ((16, 12), dict(net_arch=[100], features_extractor_class=FlattenExtractor), {}, 1),
}


def env_steps_per_second(n: int = 2000) -> float:
    env = gym.make("EpuckCamera-v0")
    env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(n):
        env.step(env.action_space.sample())
    env.close()
    return n / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=40, help="timed env steps per encoder")
    parser.add_argument("--encoders", nargs="+", default=list(ENCODERS), choices=list(ENCODERS), metavar="NAME")
    args = parser.parse_args()
    warnings.filterwarnings("ignore")
    print(f"torch {th.__version__}, {th.get_num_threads()} threads")
    print(f"{'variant':<52}{'env steps/s':>12}{'/ env alone':>12}")
    alone = env_steps_per_second()
    print(f"{'env alone (random actions)':<52}{alone:>12.0f}")
    for name in args.encoders:
        (width, height), policy_kwargs, kwargs, n_stack = ENCODERS[name]
        env = make_vec_env("EpuckCamera-v0", env_kwargs=dict(camera_width=width, camera_height=height))
        env = VecFrameStack(env, n_stack) if n_stack > 1 else env
        settings = {**PAPER_CAMERA, **kwargs}
        model = BDPI("CnnPolicy", env, buffer_size=5000, policy_kwargs=policy_kwargs, seed=0, **settings)
        model.learn(model.learning_starts + 10)  # fill the buffer past learning_starts
        start = time.perf_counter()
        model.learn(args.steps, reset_num_timesteps=False)
        rate = args.steps / (time.perf_counter() - start)
        print(f"{'BDPI, ' + name:<52}{rate:>12.2f}{'1/' + format(alone / rate, '.0f'):>12}", flush=True)


if __name__ == "__main__":
    main()
