"""Time ``score_trajectories`` on a benchmark-sized problem (matching included).

100,000 predicted points against 100,000 ground-truth particles over 240 frames, float32 (288 MB
per set), generated with a seeded rng: ground-truth particles in a 1 m cube moving along smooth
paths, and a prediction that lists the same particles in shuffled order with 2 mm of noise and a
per-point drift that grows over time (so the outlier curves are not trivial).

Run: ``python benchmarks/bench_metrics.py [--points N] [--frames T]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from physgaia_env.tasks.metrics import score_trajectories


def make_data(n_points: int, n_frames: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Ground truth (T, N, 3) and prediction (T, N, 3), float32, in metres."""
    rng = np.random.default_rng(seed)
    start = rng.random((n_points, 3), dtype=np.float32)
    velocity = rng.normal(0.0, 0.2, (n_points, 3)).astype(np.float32)
    drift = rng.normal(0.0, 0.05, (n_points, 3)).astype(np.float32)
    noise = rng.normal(0.0, 0.002, (n_points, 3)).astype(np.float32)
    order = rng.permutation(n_points)
    gt = np.empty((n_frames, n_points, 3), dtype=np.float32)
    pred = np.empty_like(gt)
    for t in range(n_frames):
        s = np.float32(t / max(n_frames - 1, 1))
        gt[t] = start + velocity * s
        pred[t] = (gt[t] + noise + drift * s)[order]
    return pred, gt


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=100_000)
    parser.add_argument("--frames", type=int, default=240)
    args = parser.parse_args()
    pred, gt = make_data(args.points, args.frames)
    t0 = time.perf_counter()
    score = score_trajectories(pred, gt)
    elapsed = time.perf_counter() - t0
    print(f"score {args.points} pts x {args.frames} frames: {elapsed:.2f} s")
    print(f"  td_m={score.td_m:.4f} auop_mean={score.auop_mean:.2f} extent_m={score.extent_m:.3f}")
    print("  auop: " + ", ".join(f"{r:g}: {a:.2f}" for r, a in score.auop.items()))


if __name__ == "__main__":
    main()
