"""Seconds per frame for every scene and quality preset, simulation and rendering apart,
and the error each preset makes against ``reference``.

Per scene and preset: build the env at full resolution (640 x 720, every rig camera), reset,
then time ``--frames`` zero-action frames: ``sim`` is the world's advance (all substeps),
``render`` the multi-view rendering of the frame. ``--accuracy`` additionally runs JellyParty
for one second at each preset and reports the centroid error of every jelly against the
``reference`` preset (same seed): what the cheaper presets cost in trajectory accuracy.

    python benchmarks/bench_scenes.py [--scenes ...] [--presets draft default reference] [--frames 3] [--accuracy]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import physgaia_env

gym.register_envs(physgaia_env)


def time_scene(scene: str, quality: str, frames: int) -> dict:
    env = gym.make(f"PhysGaia/{scene}-v0", quality=quality)
    world = env.unwrapped.world
    env.reset(seed=0)
    zero = np.zeros(env.action_space.shape)
    env.step(zero)  # first step loads every kernel
    sim, render, substeps = [], [], []
    for _ in range(frames):
        t0 = time.perf_counter()
        stats = world.advance(zero)  # {family: frame statistics}
        t1 = time.perf_counter()
        env.unwrapped._observe(world.snapshot())
        t2 = time.perf_counter()
        sim.append(t1 - t0)
        render.append(t2 - t1)
        substeps.append(max(family_stats.substeps for family_stats in stats.values()))
    result = {
        "particles": world.n_particles,
        "grid": "x".join(map(str, world.family("mpm").solver.grid_shape)) if "mpm" in env.unwrapped.scene.solvers else "-",
        "substeps": float(np.mean(substeps)),
        "sim_s": float(np.mean(sim)),
        "render_s": float(np.mean(render)),
        "views": len(env.unwrapped.camera_names),
    }
    env.close()
    return result


def centroid_tracks(quality: str, seconds: float) -> np.ndarray:
    env = gym.make("PhysGaia/JellyParty-v0", quality=quality, width=16, height=18, cameras=["train_0"])
    _, info = env.reset(seed=0)
    bodies = info["body_id"]
    n_bodies = bodies.max() + 1
    tracks = []
    for _ in range(int(seconds * env.unwrapped.scene.fps)):
        *_, info = env.step(np.zeros(env.action_space.shape))
        x = info["positions"].astype(np.float64)
        tracks.append([x[bodies == b].mean(axis=0) for b in range(n_bodies)])
    env.close()
    return np.asarray(tracks)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", nargs="+", default=list(physgaia_env.SCENES))
    parser.add_argument("--presets", nargs="+", default=["draft", "default", "reference"])
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--accuracy", action="store_true")
    args = parser.parse_args()
    print(f"{'scene':<14} {'preset':<9} {'particles':>9} {'grid':>11} {'substeps':>8} {'sim s/frame':>11} {'render s/frame':>14}")
    for scene in args.scenes:
        for preset in args.presets:
            r = time_scene(scene, preset, args.frames)
            print(
                f"{scene:<14} {preset:<9} {r['particles']:>9} {r['grid']:>11} {r['substeps']:>8.0f} "
                f"{r['sim_s']:>11.3f} {r['render_s']:>10.3f} ({r['views']} views)",
                flush=True,
            )
    if args.accuracy:
        reference = centroid_tracks("reference", 1.0)
        for preset in ("draft", "default"):
            error = np.linalg.norm(centroid_tracks(preset, 1.0) - reference, axis=-1)
            print(f"JellyParty {preset:<8} centroid error vs reference after 1 s: mean {error[-1].mean() * 100:.2f} cm, max {error.max() * 100:.2f} cm")


if __name__ == "__main__":
    main()
