"""Time ``score_trajectories`` (matching included) on benchmark-sized problems of five kinds.

100,000 predicted points against 100,000 ground-truth particles over 240 frames by default, float32
(288 MB per set), generated with a seeded rng. The ground truth moves along smooth paths; each
case builds the prediction from it differently, so that the nearest-neighbour match meets the
situations real submissions create:

* ``matched``: the same particles in shuffled order, 2 mm of noise and a per-point drift that
  grows over time (so the outlier curves are not trivial);
* ``clustered``: as ``matched``, but the ground truth starts in 20 tight clusters (1 mm spread)
  inside the 1 m cube, as in a settled pile;
* ``spread``: the prediction is the matched one scaled 3x about the cloud's centre (a 4DGS
  model's Gaussians spread wider than the object);
* ``far-off``: the matched prediction shifted by 5 m (a wrong world frame);
* ``mm-units``: the matched prediction in millimetres instead of metres.

Each case must finish within ``--target-s`` (10 s); the script exits with status 1 otherwise.

Run: ``python benchmarks/bench_metrics.py [--points N] [--frames T] [--cases matched,spread]``.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from physgaia_env.tasks.metrics import match_to_ground_truth, score_trajectories

CASES = ("matched", "clustered", "spread", "far-off", "mm-units")


def make_data(case: str, n_points: int, n_frames: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Prediction (T, N, 3) and ground truth (T, N, 3) of one case, float32, in metres."""
    rng = np.random.default_rng(seed)
    if case == "clustered":
        centres = rng.random((20, 3), dtype=np.float32)
        start = centres[rng.integers(0, 20, n_points)] + rng.normal(0.0, 0.001, (n_points, 3)).astype(np.float32)
    else:
        start = rng.random((n_points, 3), dtype=np.float32)
    velocity = rng.normal(0.0, 0.2, (n_points, 3)).astype(np.float32)
    drift = rng.normal(0.0, 0.05, (n_points, 3)).astype(np.float32)
    noise = rng.normal(0.0, 0.002, (n_points, 3)).astype(np.float32)
    order = rng.permutation(n_points)
    centre = start.mean(axis=0)
    gt = np.empty((n_frames, n_points, 3), dtype=np.float32)
    pred = np.empty_like(gt)
    for t in range(n_frames):
        s = np.float32(t / max(n_frames - 1, 1))
        gt[t] = start + velocity * s
        p = (gt[t] + noise + drift * s)[order]
        if case == "spread":
            p = centre + 3.0 * (p - centre)
        elif case == "far-off":
            p = p + np.float32(5.0)
        elif case == "mm-units":
            p = p * np.float32(1000.0)
        pred[t] = p
    return pred, gt


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=100_000)
    parser.add_argument("--frames", type=int, default=240)
    parser.add_argument("--cases", default=",".join(CASES), help="comma-separated subset of " + ", ".join(CASES))
    parser.add_argument("--target-s", type=float, default=10.0, help="time limit per case (default: %(default)s s)")
    args = parser.parse_args()
    cases = args.cases.split(",")
    unknown = sorted(set(cases) - set(CASES))
    if unknown:
        parser.error(f"unknown cases {unknown}; choose from {', '.join(CASES)}")
    print(f"{args.points} predicted x {args.points} ground-truth points x {args.frames} frames, float32")
    slow = []
    for case in cases:
        pred, gt = make_data(case, args.points, args.frames)
        t0 = time.perf_counter()
        match_to_ground_truth(pred[0], gt[0])
        match_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        score = score_trajectories(pred, gt)
        elapsed = time.perf_counter() - t0
        if elapsed > args.target_s:
            slow.append(case)
        print(f"{case:>10}: score {elapsed:6.2f} s (match alone {match_s:5.2f} s)  td_m={score.td_m:.4g} "
              f"auop_mean={score.auop_mean:.2f}")
        del pred, gt
    if slow:
        print(f"over the {args.target_s:g} s target: {', '.join(slow)}")
        return 1
    print(f"every case within the {args.target_s:g} s target")
    return 0


if __name__ == "__main__":
    sys.exit(main())
