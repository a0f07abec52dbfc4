"""Save a top-down render and a camera frame of EpuckCamera-v0 as PNG files.

Usage: python benchmarks/render_frames.py [--out docs/_static]
"""

from __future__ import annotations

import argparse
import struct
import zlib
from pathlib import Path

import gymnasium as gym
import numpy as np

import epuck_gym  # noqa: F401  (registers the environments)


def write_png(path: Path, image: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 image as PNG with the standard library only."""
    h, w, _ = image.shape
    raw = b"".join(b"\x00" + image[row].tobytes() for row in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b"")
    path.write_bytes(png)


def upscale(image: np.ndarray, factor: int) -> np.ndarray:
    """Nearest-neighbour enlargement, so that a 64×48 frame is visible in the docs."""
    return np.repeat(np.repeat(image, factor, axis=0), factor, axis=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("docs/_static"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)

    env = gym.make("EpuckCamera-v0", render_mode="rgb_array")
    # Start facing the pillar from the lower left, then drive a few steps so the rays show.
    obs, _ = env.reset(seed=0, options={"pose": (-0.3, -0.25, 0.6)})
    for action in (3, 3, 3, 0, 0, 0, 0, 0):
        obs, *_ = env.step(action)
    write_png(args.out / "epuck_topdown.png", env.render())
    write_png(args.out / "epuck_camera.png", upscale(obs, 4))
    env.close()
    print(f"wrote {args.out / 'epuck_topdown.png'} and {args.out / 'epuck_camera.png'}")


if __name__ == "__main__":
    main()
