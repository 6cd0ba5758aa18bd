"""Dataset figures: disk bytes per frame per camera at 640 x 720, and window-dataset read throughput.

1. Storage: records ``--frames`` frames of ``--scene`` at 640 x 720 with rgb, depth and mask for
   the whole rig through `RecordEpisode` (gzip level 4, one chunk per frame) and reports the
   stored bytes per frame per camera of each image kind, and the particle bytes per frame.
2. Throughput: generates ``--episodes`` episodes of ``--window-episode-frames`` frames (tiny
   images: the window dataset reads particles only), then iterates a `TrajectoryWindowDataset`
   (5 input frames, 1 output frame, ``--particles`` particles, noise on) through a DataLoader
   with 2 workers (and 0 for reference) for ``--epochs`` epochs with persistent workers; the
   first epoch is warm-up, the figure is the median samples per second of the others.

    python benchmarks/bench_data.py [--scene JellyParty] [--quality draft] [--frames 4]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

FULL_WIDTH, FULL_HEIGHT = 640, 720


def storage_figures(scene: str, quality: str, frames: int, folder: Path) -> dict:
    from physgaia_env.env import PhysGaiaEnv
    from physgaia_env.wrappers.recording import RecordEpisode

    env = PhysGaiaEnv(scene, quality=quality, width=FULL_WIDTH, height=FULL_HEIGHT, observations=("rgb", "depth", "mask"))
    recorder = RecordEpisode(env, folder)
    start = time.perf_counter()
    recorder.reset(seed=0)
    for _ in range(frames - 1):
        recorder.step(np.zeros(recorder.action_space.shape))
    path = recorder.finish()
    seconds = time.perf_counter() - start
    figures = {"seconds_per_frame": seconds / frames, "file_bytes": path.stat().st_size}
    with h5py.File(path) as f:
        for kind in ("rgb", "depth", "mask"):
            datasets = list(f[f"images/{kind}"].values())
            stored = sum(d.id.get_storage_size() for d in datasets)
            figures[kind] = stored / (frames * len(datasets))
            figures[f"{kind}_raw"] = datasets[0][0].nbytes
        figures["particles"] = f["particles/positions"].id.get_storage_size() / frames
        figures["particles_raw"] = f["particles/positions"][0].nbytes
        figures["n_particles"] = f.attrs["n_particles"]
        figures["cameras"] = len(f["images/rgb"])
    return figures


def throughput(paths, particles: int, epochs: int, batch_size: int, workers: int) -> float:
    import torch
    from torch.utils.data import DataLoader

    from physgaia_env.data.torch_datasets import TrajectoryWindowDataset

    dataset = TrajectoryWindowDataset(paths, input_frames=5, output_frames=1, particles=particles, noise_std_m=3e-4)
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=True, num_workers=workers, persistent_workers=workers > 0,
                        generator=torch.Generator().manual_seed(0))
    rates = []
    for epoch in range(epochs):
        dataset.set_epoch(epoch)
        start = time.perf_counter()
        samples = sum(len(batch["positions"]) for batch in loader)
        rates.append(samples / (time.perf_counter() - start))
    return statistics.median(rates[1:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="JellyParty")
    parser.add_argument("--quality", default="draft")
    parser.add_argument("--frames", type=int, default=4, help="frames recorded at 640 x 720 (default: %(default)s)")
    parser.add_argument("--episodes", type=int, default=2, help="episodes for the throughput figure (default: %(default)s)")
    parser.add_argument("--window-episode-frames", type=int, default=48, help="frames per throughput episode (default: %(default)s)")
    parser.add_argument("--particles", type=int, default=1024, help="particles per window (default: %(default)s)")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--epochs", type=int, default=4)
    args = parser.parse_args()

    from physgaia_env.data import generate

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        storage = storage_figures(args.scene, args.quality, args.frames, tmp / "storage")
        paths = generate(args.scene, episodes=args.episodes, out=tmp / "windows", quality=args.quality, width=32, height=36,
                         cameras=("train_0",), frames=args.window_episode_frames, workers=0, progress=False)
        rates = {workers: throughput(paths, args.particles, args.epochs, args.batch_size, workers) for workers in (0, 2)}

    print(f"## Storage: {args.scene}, quality {args.quality}, {FULL_WIDTH} x {FULL_HEIGHT}, {storage['cameras']} cameras, "
          f"{args.frames} frames ({storage['seconds_per_frame']:.2f} s per recorded frame)")
    print("| data | bytes per frame per camera | raw | ratio |")
    print("|---|---|---|---|")
    for kind in ("rgb", "depth", "mask"):
        print(f"| {kind} | {storage[kind]:,.0f} | {storage[kind + '_raw']:,} | {storage[kind + '_raw'] / storage[kind]:.1f}x |")
    print(f"| particle positions ({storage['n_particles']} particles, per frame) | {storage['particles']:,.0f} | "
          f"{storage['particles_raw']:,} | {storage['particles_raw'] / storage['particles']:.1f}x |")
    print()
    print(f"## TrajectoryWindowDataset: 5 in, 1 out, {args.particles} particles, batch {args.batch_size}, "
          f"{args.episodes} episodes x {args.window_episode_frames} frames")
    print("| DataLoader workers | samples per second |")
    print("|---|---|")
    for workers, rate in rates.items():
        print(f"| {workers} | {rate:,.0f} |")


if __name__ == "__main__":
    main()
