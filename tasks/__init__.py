"""Benchmark tasks for PhysGaia-Env, shipped as ``physgaia_env.tasks``.

* :mod:`~physgaia_env.tasks.metrics` (numpy, scipy k-d tree): Trajectory Distance, outlier curves and AUOP
  over relative thresholds (:func:`score_trajectories`, :func:`oracle_score`), physical-parameter
  error (:func:`parameter_error`), PSNR and SSIM (:func:`score_images`). Every result carries
  :data:`METRIC_VERSION`.
* :mod:`~physgaia_env.tasks.perceptual`: LPIPS through the optional ``lpips`` package (:func:`score_images`
  with ``lpips_net``), with a clear error when the package or its backbone weights are missing.
* :mod:`~physgaia_env.tasks.protocols`: the named, versioned protocols (``state-context/1``,
  ``image-context/1``, ``state-observed/1``, ``image-observed/1``).
* :mod:`~physgaia_env.tasks.forecasting`: :class:`ForecastTask` (context in, forecast scored on
  the following frames only) and :func:`forecast_oracle`.
* :mod:`~physgaia_env.tasks.inference`: per-scene parameter priors, deterministic splits with an
  out-of-distribution split, :class:`InferenceTask`.
* :mod:`~physgaia_env.tasks.rollout`: ground-truth trajectories from episode files or from a
  render-free :class:`Simulator`.
* :mod:`~physgaia_env.tasks.baselines`: static / constant-velocity / constant-acceleration
  forecasters, a GNS learned simulator, prior-centre and simulation-search parameter inference.
* :mod:`~physgaia_env.tasks.prediction_files` and ``physgaia evaluate``: score prediction files.
"""

from .forecasting import ForecastContext, ForecastResult, ForecastTask, forecast_oracle
from .inference import NOT_INFERABLE, SCENE_PRIORS, SPLITS, InferenceObservation, InferenceResult, InferenceTask, episode_spec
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
from .protocols import FORECAST_PROTOCOLS, INFERENCE_PROTOCOLS, forecast_protocol, inference_protocol
from .rollout import Simulator, Trajectory

__all__ = [
    "ABSOLUTE",
    "DEFAULT_THRESHOLDS",
    "FORECAST_PROTOCOLS",
    "INFERENCE_PROTOCOLS",
    "LOG10_RELATIVE",
    "METRIC_VERSION",
    "NOT_INFERABLE",
    "PARAMETER_KINDS",
    "SCENE_PRIORS",
    "SPLITS",
    "ForecastContext",
    "ForecastResult",
    "ForecastTask",
    "ImageScore",
    "InferenceObservation",
    "InferenceResult",
    "InferenceTask",
    "Simulator",
    "Trajectory",
    "TrajectoryScore",
    "episode_spec",
    "forecast_oracle",
    "forecast_protocol",
    "inference_protocol",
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
