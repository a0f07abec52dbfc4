"""The imitation ceiling: BDPI's camera actor trained by supervised learning to match the advisor.

Usage: python benchmarks/imitation_ceiling.py --out imitation.zip [--steps 15000] [--epochs 10] [--seed 0]
                                          [--random-share 0.1] [--camera-fov 56] [--frame-stack 4]
then:  python benchmarks/deployed_actions.py imitation.zip

What transfer could give at best if the camera actor only copied its advisor: the frames an
advised run sees (here the camera room driven by the scripted BraitenbergController, sampled,
i.e. what acting-time advice does when the advisor is the controller), each labelled with the
controller's action probabilities computed from ``info["proximity"]``. The network is the actor
of ``BDPI("CnnPolicy", ..., policy_kwargs=POLICY_KWARGS)``, the shape the camera runs train,
fitted by cross-entropy to those probabilities with Adam. The result is saved as an ordinary
BDPI zip (critics untrained: ``predict`` only uses the actor), so ``deployed_actions.py``
evaluates it exactly as it evaluates the RL runs. ``--frame-stack N`` gives the actor the last N
frames, as the zoo's ``frame_stack`` gives them to the deployment profile's (its 4), so that the
imitation sees what the RL student sees. Prints held-out accuracy (the controller's
most likely action, on the last 20% of the frames, which come from later episodes) against
"always accelerate both". ``--teacher wheel-aware``: the WheelAwareController (reading
``info["proximity_and_wheels"]``) instead, labels and driving; ``--wheel-speeds``: the student
also observes its wheel speeds (``EpuckCamera-v0`` with ``observe_wheel_speeds=True``, a Dict for
``MultiInputPolicy``), as the RL runs with ``--env-kwargs observe_wheel_speeds:True`` do.
"""

from __future__ import annotations

# isort: off
import sb3_bdpi  # noqa: F401  (before torch: sets OMP_WAIT_POLICY=PASSIVE for runs that share the cores)
from sb3_bdpi import BDPI
from sb3_bdpi.common.torch_layers import CameraCombinedExtractor, RobotCameraCNN
from sb3_bdpi.common.wrappers import StackedFrames

# isort: on
import argparse
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th

import epuck_gym
from epuck_gym import ACTION_NAMES, controller_states

POLICY_KWARGS = dict(net_arch=[100], features_extractor_class=RobotCameraCNN)
FORWARD = ACTION_NAMES.index("accelerate both")
# The teachers: a controller and the info entry it reads (the advisor and advisor_obs_key of the RL runs)
TEACHERS = {
    "braitenberg": (epuck_gym.BraitenbergController, "proximity"),
    "wheel-aware": (epuck_gym.WheelAwareController, "proximity_and_wheels"),
}


def camera_env(frame_stack: int = 1, **env_kwargs) -> gym.Env:
    """The camera room as the student observes it: its last ``frame_stack`` frames (as the zoo's
    ``frame_stack`` stacks them; ``StackedFrames`` deploys them the same way)."""
    env = gym.make("EpuckCamera-v0", **env_kwargs)
    return StackedFrames(env, frame_stack) if frame_stack > 1 else env


def advised_frames(
    steps: int, seed: int, random_share: float = 0.0, frame_stack: int = 1, teacher: str = "braitenberg", **env_kwargs
) -> tuple[np.ndarray | dict[str, np.ndarray], np.ndarray]:
    """Camera frames of teacher-driven episodes and the teacher's probabilities there."""
    controller_class, key = TEACHERS[teacher]
    controller = controller_class()
    env = camera_env(frame_stack, **env_kwargs)
    try:
        frames, readings = controller_states(
            env, steps, seed, random_share, info_key=key, controller=controller, controller_key=key
        )
    finally:
        env.close()
    return frames, controller(readings)


def camera_actor(seed: int, frame_stack: int = 1, **env_kwargs) -> BDPI:
    """A BDPI camera model of the RL runs' shape, whose actor imitation trains (a Dict observation
    with the wheel speeds: MultiInputPolicy, RobotCameraCNN for the frames)."""
    env = camera_env(frame_stack, **env_kwargs)
    if isinstance(env.observation_space, gym.spaces.Dict):
        kwargs = POLICY_KWARGS | dict(features_extractor_class=CameraCombinedExtractor)
        return BDPI("MultiInputPolicy", env, policy_kwargs=kwargs, seed=seed, device="cpu")
    return BDPI("CnnPolicy", env, policy_kwargs=POLICY_KWARGS, seed=seed, device="cpu")


def add_camera_fov_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--camera-fov",
        type=float,
        help="the camera's horizontal field of view in degrees (default: the env's, the real e-puck's 56); "
        "deploy with deployed_actions.py --env-kwargs camera_fov:VALUE",
    )


def add_teacher_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--teacher", choices=sorted(TEACHERS), default="braitenberg", help="the scripted teacher (default braitenberg)"
    )
    parser.add_argument(
        "--wheel-speeds",
        action="store_true",
        help="the student also observes its wheel speeds (EpuckCamera-v0 observe_wheel_speeds=True)",
    )


def add_frame_stack_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--frame-stack",
        type=_positive_int,
        default=1,
        help="how many of the last frames the student sees (default 1; the deployment profile's: 4)",
    )


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return value


def camera_kwargs(args: argparse.Namespace) -> dict:
    fov = {} if args.camera_fov is None else {"camera_fov": args.camera_fov}
    return fov | ({"observe_wheel_speeds": True} if args.wheel_speeds else {})


def as_policy_input(frames: np.ndarray | dict[str, np.ndarray]) -> th.Tensor | dict[str, th.Tensor]:
    """HWC frames as SB3's VecTransposeImage gives them to the policy, CHW (a Dict's other entries as they are)."""
    if isinstance(frames, dict):
        return {
            key: as_policy_input(entry) if entry.ndim == 4 else th.as_tensor(entry) for key, entry in frames.items()
        }
    return th.as_tensor(frames).permute(0, 3, 1, 2)


def rows_of(obs: th.Tensor | dict[str, th.Tensor], rows: th.Tensor | slice) -> th.Tensor | dict[str, th.Tensor]:
    return {key: entry[rows] for key, entry in obs.items()} if isinstance(obs, dict) else obs[rows]


def fit_to_advice(
    model: BDPI,
    frames: np.ndarray,
    advice: np.ndarray,
    epochs: int,
    batch_size: int = 256,
    learning_rate: float = 1e-3,
    seed: int = 0,
    held_out: float = 0.2,
    optimizer: th.optim.Optimizer | None = None,
) -> th.optim.Optimizer:
    """Cross-entropy of the actor to the advice on the first ``1 - held_out`` of the frames; prints
    each epoch's held-out accuracy (the advice's most likely action). Returns the optimizer, to go on."""
    policy = model.policy
    split = int((1.0 - held_out) * len(advice))
    obs = as_policy_input(frames)
    target = th.as_tensor(advice)
    optimizer = optimizer or th.optim.Adam(policy.actor.parameters(), lr=learning_rate)
    generator = th.Generator().manual_seed(seed)
    for epoch in range(epochs):
        for batch in th.randperm(split, generator=generator).split(batch_size):
            pi = policy.action_probabilities(rows_of(obs, batch))
            loss = -(target[batch] * pi.clamp_min(1e-8).log()).sum(dim=1).mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
        if split < len(advice):
            with th.no_grad():
                greedy = policy.action_probabilities(rows_of(obs, slice(split, None))).argmax(dim=1)
            accuracy = float((greedy == target[split:].argmax(dim=1)).float().mean())
            print(f"epoch {epoch + 1}: loss {loss.item():.3f}, held-out accuracy {accuracy:.3f}", flush=True)
    return optimizer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="where to save the BDPI zip")
    parser.add_argument("--steps", type=int, default=15_000, help="advised frames (the RL runs' budget)")
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--learning-rate", type=float, default=1e-3)
    parser.add_argument(
        "--random-share", type=float, default=0.0, help="share of uniformly random actions while the controller drives"
    )
    parser.add_argument("--seed", type=int, default=0)
    add_camera_fov_argument(parser)
    add_frame_stack_argument(parser)
    add_teacher_arguments(parser)
    args = parser.parse_args()
    t0 = time.perf_counter()
    camera = camera_kwargs(args)
    frames, advice = advised_frames(args.steps, args.seed, args.random_share, args.frame_stack, args.teacher, **camera)
    print(f"{len(advice)} advised frames in {time.perf_counter() - t0:.0f} s", flush=True)
    model = camera_actor(args.seed, args.frame_stack, **camera)
    t0 = time.perf_counter()
    fit_to_advice(model, frames, advice, args.epochs, args.batch_size, args.learning_rate, args.seed)
    split = int(0.8 * len(advice))
    forward = float((advice[split:].argmax(axis=1) == FORWARD).mean())
    print(f"trained in {time.perf_counter() - t0:.0f} s; 'always accelerate both' held-out accuracy {forward:.3f}")
    model.save(args.out)
    print(f"saved {args.out}")


if __name__ == "__main__":
    main()
