"""Cost of per-camera point tracks (`point_tracks=`): projection and visibility per camera and
frame, and the depth render they need when depth is not an observation.

    python benchmarks/bench_tracks.py [--scene JellyParty] [--quality default] [--repeats 5]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import physgaia_env

gym.register_envs(physgaia_env)


def median_seconds(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="JellyParty")
    parser.add_argument("--quality", default="default")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    for count in ("all", 1024):
        env = gym.make(f"PhysGaia/{args.scene}-v0", quality=args.quality, point_tracks=count)
        env.reset(seed=0)
        base = env.unwrapped
        for _ in range(12):  # let the bodies move into view and contact
            env.step(np.zeros(env.action_space.shape))
        snap = base.world.snapshot()
        cameras = base._cameras(base.camera_names)
        n_cams = len(cameras)
        tracks = median_seconds(lambda: base._tracks(snap), args.repeats)
        rgb = median_seconds(lambda: base.renderer.render(snap, cameras, ("rgb",)), args.repeats)
        rgb_depth = median_seconds(lambda: base.renderer.render(snap, cameras, ("rgb", "depth")), args.repeats)
        points = len(base._track_ids[base.camera_names[0]])
        print(f"{args.scene} {args.quality}, {points} tracked points per camera, {n_cams} cameras at "
              f"{base.width}x{base.height}: tracks {1e3 * tracks / n_cams:.2f} ms per camera; "
              f"render rgb {1e3 * rgb / n_cams:.1f} ms, rgb+depth {1e3 * rgb_depth / n_cams:.1f} ms per camera")
        env.close()


if __name__ == "__main__":
    main()
