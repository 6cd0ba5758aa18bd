"""Benchmark tasks for PhysGaia-Env, shipped as ``physgaia_env.tasks``.

:mod:`physgaia_env.tasks.metrics` holds the PhysGaia evaluation metrics (pure numpy):

* trajectory scoring against ground-truth particle trajectories: :func:`score_trajectories`
  (Trajectory Distance, outlier curves and AUOP over relative thresholds), its parts
  :func:`match_to_ground_truth`, :func:`trajectory_distance`, :func:`outlier_curve`, and
  :func:`oracle_score` for one ground truth scored against another;
* physical-parameter error: :func:`parameter_error` with the :data:`PARAMETER_KINDS` registry;
* image quality of rendered test views: :func:`psnr`, :func:`ssim`, :func:`score_images`.

Every result carries :data:`METRIC_VERSION`.
"""

from .metrics import (
    ABSOLUTE,
    DEFAULT_THRESHOLDS,
    LOG10_RELATIVE,
    METRIC_VERSION,
    PARAMETER_KINDS,
    ImageScore,
    TrajectoryScore,
    match_to_ground_truth,
    oracle_score,
    outlier_curve,
    parameter_error,
    psnr,
    score_images,
    score_trajectories,
    ssim,
    trajectory_distance,
)

__all__ = [
    "ABSOLUTE",
    "DEFAULT_THRESHOLDS",
    "LOG10_RELATIVE",
    "METRIC_VERSION",
    "PARAMETER_KINDS",
    "ImageScore",
    "TrajectoryScore",
    "match_to_ground_truth",
    "oracle_score",
    "outlier_curve",
    "parameter_error",
    "psnr",
    "score_images",
    "score_trajectories",
    "ssim",
    "trajectory_distance",
]
