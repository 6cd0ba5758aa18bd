"""Render the README gallery: for every scene, two views at a few moments of the episode.

    python examples/render_gallery.py --out docs/images [--quality default] [--frames 0 12 36]
"""

from __future__ import annotations

import argparse
import os
import pathlib

import gymnasium as gym
import imageio.v3 as iio
import numpy as np

import physgaia_env

gym.register_envs(physgaia_env)


def gallery(scene: str, quality: str, frames: list[int], cameras: list[str], width: int, height: int) -> np.ndarray:
    env = gym.make(f"PhysGaia/{scene}-v0", quality=quality, width=width, height=height, cameras=cameras)
    obs, _ = env.reset(seed=0)
    tiles = []
    for frame in range(max(frames) + 1):
        if frame in frames:
            tiles.append(np.concatenate([obs["rgb"][c] for c in cameras], axis=0))
        if frame < max(frames):
            obs, *_ = env.step(np.zeros(env.action_space.shape))
    env.close()
    return np.concatenate(tiles, axis=1)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/images")
    parser.add_argument("--quality", default="default")
    parser.add_argument("--frames", type=int, nargs="+", default=[0, 12, 36])
    parser.add_argument("--scenes", nargs="+", default=list(physgaia_env.SCENES))
    parser.add_argument("--width", type=int, default=240)
    parser.add_argument("--height", type=int, default=270)
    args = parser.parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for scene in args.scenes:
        image = gallery(scene, args.quality, args.frames, ["train_0", "test_1"], args.width, args.height)
        target = out / f"{scene}.png"
        partial = out / f".{scene}.png.partial"
        iio.imwrite(partial, image, extension=".png")
        os.replace(partial, target)
        print(target)


if __name__ == "__main__":
    main()
