"""Seconds per frame for every scene and quality preset, simulation and rendering apart,
and the error each preset makes against ``reference``.

Per scene and preset: build the env at full resolution (640 x 720, every rig camera), reset,
simulate ``--start`` frames untimed (e.g. 36 for the Lucy and Basin, whose contacts begin after
a second), then time ``--frames`` zero-action frames: ``sim`` is the world's advance (all substeps),
``render`` the multi-view rendering of the frame. ``--accuracy`` additionally runs JellyParty
for one second at each preset and reports the centroid error of every jelly against the
``reference`` preset (same seed): what the cheaper presets cost in trajectory accuracy.
``--cloth-accuracy`` does the same for the textile scenes: each preset's cloth vertices are
matched to the reference's at rest (nearest rest position: the meshes differ in resolution) and
scored by Trajectory Distance over one second, next to the mean edge strain each preset leaves.

    python benchmarks/bench_scenes.py [--scenes ...] [--presets draft default reference] [--frames 3] [--accuracy]
    python benchmarks/bench_scenes.py --scenes --cloth-accuracy [--cloth-scenes SingleFlag ...] [--seconds 1]   # accuracy only
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import physgaia_env

gym.register_envs(physgaia_env)


def time_scene(scene: str, quality: str, frames: int, start: int = 1) -> dict:
    env = gym.make(f"PhysGaia/{scene}-v0", quality=quality)
    world = env.unwrapped.world
    env.reset(seed=0)
    zero = np.zeros(env.action_space.shape)
    env.step(zero)  # first step loads every kernel
    for _ in range(start - 1):  # untimed: reach the part of the episode to time (contacts, a settled pile)
        world.advance(zero)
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


CLOTH_SCENES = ("Flags", "SingleFlag", "Tube", "Lucy", "Basin")


def cloth_run(scene: str, quality: str, seconds: float) -> tuple[np.ndarray, float, float]:
    """(cloth vertex tracks (T, V, 3) including frame 0, mean edge strain over the run, seconds per frame)."""
    from physgaia_env.quality import get_preset
    from physgaia_env.runtime import ensure_taichi
    from physgaia_env.scenes import load_scene
    from physgaia_env.snapshot import POINT_CLOTH_VERTEX
    from physgaia_env.world import World

    ensure_taichi(None)
    base = load_scene(scene)
    world = World(base, get_preset(quality))
    world.reset(base, 0)
    zero = np.zeros(base.action_size)
    snap = world.snapshot()
    rows = snap.kinds == POINT_CLOTH_VERTEX
    tracks, strains = [snap.positions_m[rows]], []
    start = time.perf_counter()
    for _ in range(int(round(seconds * base.fps))):
        stats = world.advance(zero)["xpbd"]
        strains.append(stats.mean_strain)
        tracks.append(world.snapshot().positions_m[rows])
    per_frame = (time.perf_counter() - start) / len(strains)
    return np.asarray(tracks), float(np.mean(strains)), per_frame


def cloth_accuracy(scenes, seconds: float) -> None:
    from physgaia_env.tasks.metrics import match_to_ground_truth, trajectory_distance

    print(f"{'scene':<11} {'preset':<9} {'vertices':>8} {'s/frame':>8} {'mean strain':>11} {'TD vs ref (cm)':>14} {'extent (m)':>10}")
    for scene in scenes:
        reference, ref_strain, ref_cost = cloth_run(scene, "reference", seconds)
        extent = float(np.linalg.norm(np.ptp(reference[0], axis=0)))
        for preset in ("draft", "default"):
            tracks, strain, cost = cloth_run(scene, preset, seconds)
            match = match_to_ground_truth(tracks[0], reference[0])  # same material point: nearest at rest
            td = trajectory_distance(tracks[1:], reference[1:], match=match)
            print(f"{scene:<11} {preset:<9} {tracks.shape[1]:>8} {cost:>8.3f} {100 * strain:>10.3f}% {100 * td:>14.2f} {extent:>10.2f}", flush=True)
        print(f"{scene:<11} {'reference':<9} {reference.shape[1]:>8} {ref_cost:>8.3f} {100 * ref_strain:>10.3f}% {0.0:>14.2f} {extent:>10.2f}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", nargs="*", default=list(physgaia_env.SCENES))
    parser.add_argument("--presets", nargs="+", default=["draft", "default", "reference"])
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--start", type=int, default=1, help="frames simulated (untimed) before the timed ones")
    parser.add_argument("--accuracy", action="store_true")
    parser.add_argument("--cloth-accuracy", action="store_true")
    parser.add_argument("--cloth-scenes", nargs="+", default=list(CLOTH_SCENES))
    parser.add_argument("--seconds", type=float, default=1.0, help="simulated time of the cloth accuracy runs")
    args = parser.parse_args()
    print(f"{'scene':<14} {'preset':<9} {'particles':>9} {'grid':>11} {'substeps':>8} {'sim s/frame':>11} {'render s/frame':>14}")
    for scene in args.scenes:
        for preset in args.presets:
            r = time_scene(scene, preset, args.frames, args.start)
            print(
                f"{scene:<14} {preset:<9} {r['particles']:>9} {r['grid']:>11} {r['substeps']:>8.0f} "
                f"{r['sim_s']:>11.3f} {r['render_s']:>10.3f} ({r['views']} views)",
                flush=True,
            )
    if args.cloth_accuracy:
        cloth_accuracy(args.cloth_scenes, args.seconds)
    if args.accuracy:
        reference = centroid_tracks("reference", 1.0)
        for preset in ("draft", "default"):
            error = np.linalg.norm(centroid_tracks(preset, 1.0) - reference, axis=-1)
            print(f"JellyParty {preset:<8} centroid error vs reference after 1 s: mean {error[-1].mean() * 100:.2f} cm, max {error.max() * 100:.2f} cm")


if __name__ == "__main__":
    main()
