"""A top-down GIF of deployed camera policies side by side, recorded with ``sb3_bdpi.record_video``.

Usage:
    python benchmarks/deployment_gif.py --out docs/_static/deployed_camera.gif \
        "student=runs/both_s0" "teacher=controller" "without transfer=runs/none_s0" [--steps 300] [--seed 1003]

Each ``LABEL=FOLDER`` is a zoo log folder (``-f`` of the training run, holding
``bdpi/EpuckCamera-v0_1/``). Every policy is recorded by the project's ``record_video`` with
``--deterministic`` from the same start pose (``--seed``), alone: ``predict`` never asks the
advisor. ``LABEL=controller`` records the scripted teacher instead (greedy, reading the
proximity sensors of ``info``) on the same env and pose. The videos are then put side by side
under their labels, every third frame, as a GIF.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import imageio.v3 as iio
import numpy as np
from PIL import Image, ImageDraw

FRAME_STRIDE = 3  # 10 of the env's 30 frames per second: small file, smooth enough
CAPTION_HEIGHT = 18


def record(folder: Path, steps: int, seed: int, video_folder: Path) -> np.ndarray:
    """The frames of one deployed episode, recorded by sb3_bdpi.record_video."""
    command = [sys.executable, "-m", "sb3_bdpi.record_video", "--algo", "bdpi", "--env", "EpuckCamera-v0"]
    command += ["-f", str(folder), "--exp-id", "1", "-n", str(steps), "--deterministic"]
    command += ["--seed", str(seed), "-o", str(video_folder)]
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    (video,) = video_folder.glob("*.mp4")
    return iio.imread(video)


def record_controller(steps: int, seed: int) -> np.ndarray:
    """The frames of the scripted teacher's episode (greedy) from the same pose, as the env renders them."""
    import gymnasium as gym

    import epuck_gym

    env = gym.make("EpuckCamera-v0", render_mode="rgb_array")
    controller = epuck_gym.BraitenbergController()
    _, info = env.reset(seed=seed)
    frames = [env.render()]
    for _ in range(steps):
        action = int(np.argmax(controller(info["proximity"][None])[0]))
        _, _, terminated, truncated, info = env.step(action)
        frames.append(env.render())
        if terminated or truncated:
            break
    env.close()
    return np.stack(frames)


def captioned(frame: np.ndarray, label: str) -> np.ndarray:
    image = Image.new("RGB", (frame.shape[1], frame.shape[0] + CAPTION_HEIGHT), "white")
    image.paste(Image.fromarray(frame), (0, CAPTION_HEIGHT))
    ImageDraw.Draw(image).text((4, 3), label, fill="black")
    return np.asarray(image)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", help="LABEL=FOLDER, a zoo log folder per policy")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--seed", type=int, default=1003, help="env seed of the start pose")
    args = parser.parse_args()
    columns = []
    for spec in args.runs:
        label, sep, folder = spec.partition("=")
        if sep and folder == "controller":
            frames = record_controller(args.steps, args.seed)
        elif not sep or not Path(folder).is_dir():
            raise SystemExit(
                f"expected LABEL=FOLDER with an existing zoo log folder (or LABEL=controller), got {spec!r}"
            )
        else:
            with tempfile.TemporaryDirectory() as tmp:
                frames = record(Path(folder), args.steps, args.seed, Path(tmp))
        columns.append([captioned(f, label) for f in frames[::FRAME_STRIDE]])
    n = min(len(c) for c in columns)
    gif = [np.concatenate([c[i] for c in columns], axis=1) for i in range(n)]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(args.out, gif, duration=1000 * FRAME_STRIDE / 30, loop=0)
    print(f"wrote {args.out}: {n} frames, {args.out.stat().st_size / 1e6:.1f} MB")


if __name__ == "__main__":
    main()
