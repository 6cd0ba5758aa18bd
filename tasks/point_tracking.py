"""TAP-Vid point-tracking metrics, written from their published definitions.

Doersch et al. 2022, "TAP-Vid: A Benchmark for Tracking Any Point in a Video", section 4. Per
video, for N query points over T frames, with ground-truth positions ``gt`` (N, T, 2) pixels and
occlusion ``gt_occluded`` (N, T), a prediction ``pred`` (N, T, 2) with ``pred_occluded`` (N, T),
and each point's query frame q_n:

* evaluated entries: frames t > q_n (query mode ``"first"``, the query is the first visible
  frame) or every t != q_n (``"strided"``); the query frame itself is never scored;
* occlusion accuracy: the fraction of evaluated entries whose occlusion flag is predicted right;
* for each threshold d in 1, 2, 4, 8, 16 px, ``within_d`` = |pred - gt| < d (strictly), and

  - position accuracy ``pts_within_d``: among evaluated entries where the point is visible, the
    fraction within d (the predicted occlusion is ignored);
  - Jaccard_d = TP / (TP + FP + FN) = TP / (visible entries + FP), with TP the visible entries
    predicted visible and within d, FP the entries predicted visible that are occluded or not
    within d;

* ``average_pts_within_thresh`` (delta^x_avg) and ``average_jaccard`` (AJ): means over the five
  thresholds.

Metrics are computed per video, then averaged over videos (here: cameras and episodes), as in
TAP-Vid. In a growing point set (liquid emitters, smoke tracers) a track's row that is not alive
is occluded in the ground truth (`physgaia_env.render.tracks`): such a point is queried at its
first visible frame after its birth, and a prediction that calls it visible where it does not
exist is a false positive. The thresholds are in pixels of the images scored: TAP-Vid resizes videos to 256 x 256
first, and `score_point_tracks` rescales both tracks the same way (``resize_to``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

THRESHOLDS_PX = (1, 2, 4, 8, 16)
QUERY_MODES = ("first", "strided")


def tapvid_metrics(
    gt: np.ndarray,
    gt_occluded: np.ndarray,
    pred: np.ndarray,
    pred_occluded: np.ndarray,
    query_frames: np.ndarray,
    query_mode: str = "first",
) -> dict[str, float]:
    """TAP-Vid metrics of one video (see the module docstring); values in [0, 1]."""
    gt = np.asarray(gt, np.float64)
    pred = np.asarray(pred, np.float64)
    gt_occluded = _flags(gt_occluded, "gt_occluded")
    pred_occluded = _flags(pred_occluded, "pred_occluded")
    if gt.ndim != 3 or gt.shape[2] != 2:
        raise ValueError(f"gt must have shape (N, T, 2) in pixels, got {gt.shape}")
    n, t, _ = gt.shape
    for name, array, shape in (("pred", pred, (n, t, 2)), ("gt_occluded", gt_occluded, (n, t)), ("pred_occluded", pred_occluded, (n, t))):
        if array.shape != shape:
            raise ValueError(f"{name} must have shape {shape} to match gt, got {array.shape}")
    if query_mode not in QUERY_MODES:
        raise ValueError(f"query_mode must be one of {QUERY_MODES}, got {query_mode!r}")
    query_frames = np.asarray(query_frames)
    if query_frames.shape != (n,) or query_frames.dtype.kind not in "iu" or (query_frames.min(initial=0) < 0) or (query_frames.max(initial=0) >= t):
        raise ValueError(f"query_frames must be ({n},) integer frame indices in [0, {t}), got {query_frames.dtype} {query_frames.shape}")
    visible = ~gt_occluded
    pred_visible = ~pred_occluded
    if not np.isfinite(gt[visible]).all():
        raise ValueError("gt has non-finite positions where the point is visible")
    if not np.isfinite(pred[pred_visible | visible]).all():
        raise ValueError("pred has non-finite positions where a point is visible or predicted visible")

    frames = np.arange(t)[None, :]
    if query_mode == "first":
        evaluated = frames > query_frames[:, None]
    else:
        evaluated = frames != query_frames[:, None]
    distance2 = np.where(visible | pred_visible, ((np.nan_to_num(pred) - np.nan_to_num(gt)) ** 2).sum(-1), np.inf)

    visible_count = int((visible & evaluated).sum())
    if visible_count == 0:
        raise ValueError("no evaluated entry has a visible ground-truth point: nothing to score (drop such points)")
    metrics = {"occlusion_accuracy": _ratio(((pred_occluded == gt_occluded) & evaluated).sum(), evaluated.sum())}
    within, jaccards = [], []
    for threshold in THRESHOLDS_PX:
        within_d = distance2 < threshold * threshold
        correct = within_d & visible
        fraction = _ratio((correct & evaluated).sum(), visible_count)
        true_positives = (correct & pred_visible & evaluated).sum()
        false_positives = ((pred_visible & (gt_occluded | ~within_d)) & evaluated).sum()
        jaccard = _ratio(true_positives, visible_count + false_positives)
        metrics[f"pts_within_{threshold}"] = fraction
        metrics[f"jaccard_{threshold}"] = jaccard
        within.append(fraction)
        jaccards.append(jaccard)
    metrics["average_pts_within_thresh"] = float(np.mean(within))
    metrics["average_jaccard"] = float(np.mean(jaccards))
    return metrics


def score_point_tracks(
    gt: np.ndarray,
    gt_occluded: np.ndarray,
    pred: np.ndarray,
    pred_occluded: np.ndarray,
    image_size: tuple[int, int],
    resize_to: tuple[int, int] | None = (256, 256),
    query_mode: str = "first",
) -> dict[str, float]:
    """TAP-Vid metrics of one camera's tracks as TAP-Vid scores them: pixel coordinates of an
    image of `image_size` (width, height) are rescaled to `resize_to` (None keeps them), points
    never visible are dropped, each remaining point is queried at its first visible frame."""
    gt = np.asarray(gt, np.float64)
    pred = np.asarray(pred, np.float64)
    if resize_to is not None:
        scale = np.asarray(resize_to, np.float64) / np.asarray(image_size, np.float64)
        gt, pred = gt * scale, pred * scale
    gt_occluded = _flags(gt_occluded, "gt_occluded")
    seen = (~gt_occluded).any(axis=1)
    if gt_occluded.shape[0] != gt.shape[0] or not seen.any():
        raise ValueError("no ground-truth point is ever visible (or gt and gt_occluded disagree in N): nothing to score")
    pred_occluded = _flags(pred_occluded, "pred_occluded")
    if pred_occluded.shape[:1] != gt_occluded.shape[:1] or pred.shape[:1] != gt.shape[:1]:
        raise ValueError(f"pred has {pred.shape[0]} points, gt has {gt.shape[0]}: predict every query point")
    return tapvid_metrics(
        gt[seen], gt_occluded[seen], pred[seen], pred_occluded[seen], first_visible_frames(gt_occluded[seen]), query_mode
    )


def average_over_videos(per_video: Sequence[dict[str, float]]) -> dict[str, float]:
    """Mean of each metric over videos (TAP-Vid's dataset-level numbers)."""
    if not per_video:
        raise ValueError("no videos to average")
    return {key: float(np.mean([video[key] for video in per_video])) for key in per_video[0]}


def first_visible_frames(gt_occluded: np.ndarray) -> np.ndarray:
    """Query frame of each point in ``"first"`` mode: its first visible frame (points never
    visible get frame T - 1 and so no evaluated entries; drop them before scoring)."""
    occluded = _flags(gt_occluded, "gt_occluded")
    first = np.argmax(~occluded, axis=1)
    return np.where((~occluded).any(axis=1), first, occluded.shape[1] - 1).astype(np.int64)


def _flags(array, name: str) -> np.ndarray:
    array = np.asarray(array)
    if array.dtype != np.bool_:
        raise ValueError(f"{name} must be a boolean array (True = occluded), got {array.dtype}")
    return array


def _ratio(numerator, denominator) -> float:
    return float(numerator) / float(denominator)
