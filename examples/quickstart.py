"""Quickstart: run PhysGaia's JellyParty for one second and look at what the env returns.

Makes the registered env at draft quality, steps it with the zero action (the canonical
scene), saves the last ``train_0`` view as a PNG and prints the solver telemetry::

    python examples/quickstart.py --frames 24 --out out/quickstart
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import imageio.v3 as iio
import numpy as np

import physgaia_env

gym.register_envs(physgaia_env)


def main(argv=None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=24, help="env steps to run (24 = one second)")
    parser.add_argument("--out", type=Path, default=Path("out/quickstart"), help="output folder")
    args = parser.parse_args(argv)

    env = gym.make("PhysGaia/JellyParty-v0", quality="draft", width=160, height=180, observations=("rgb", "depth", "mask"))
    obs, info = env.reset(seed=0)
    print(f"{len(info['positions'])} particles, bodies {list(info['body_names'])}, cameras {list(obs['rgb'])}")
    print(f"actions: {list(env.unwrapped.action_labels)}")
    for _ in range(args.frames):
        obs, reward, terminated, truncated, info = env.step(np.zeros(env.action_space.shape, np.float32))
    env.close()

    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "jelly_party_train_0.png"
    iio.imwrite(path, obs["rgb"]["train_0"])
    print(f"frame {info['frame']} (t = {info['time_s']:.2f} s), saved {path}")
    for key, value in info["telemetry"].items():
        print(f"  {key}: {value}")
    return path


if __name__ == "__main__":
    main()
