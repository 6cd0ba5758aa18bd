"""Trajectory metrics, forecasting protocols and baselines on growing point sets, on hand-computed cases."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from physgaia_env.tasks.baselines.kinematic import constant_acceleration, constant_velocity, static
from physgaia_env.tasks.forecasting import ForecastTask, forecast_oracle
from physgaia_env.tasks.metrics import oracle_score, outlier_curve, score_trajectories, trajectory_distance
from physgaia_env.tasks.protocols import FORECAST_PROTOCOLS, ForecastProtocol
from physgaia_env.tasks.rollout import Trajectory

import test_growing_data as growing_data

NAN = np.nan


def tracer_case():
    """Rows 0 and 1 exist at frame 0; row 2 is born at frame 1 at its birth position (0.2, 0, 0) where it was held;
    row 1 leaves the domain after frame 1 (NaN there, as an import stores it)."""
    gt = np.array([
        [[0, 0, 0], [1, 0, 0], [0.2, 0, 0]],
        [[0, 0, 0], [1, 0, 0], [0.2, 0, 0]],
        [[0, 0, 0], [NAN, NAN, NAN], [0.2, 0, 0]],
    ])
    alive = np.array([[1, 1, 0], [1, 1, 1], [1, 0, 1]], bool)
    pred = np.array([
        [[0.2, 0, 0], [1, 0, 0]],
        [[0.2, 0, 0], [1, 0.25, 0]],
        [[0.2, 0, 0], [9, 9, 9]],  # point 1's tracer is gone: this frame of it is never scored
    ])
    return pred, gt, alive


def test_only_points_alive_at_the_first_scored_frame_are_scored_and_only_while_alive():
    pred, gt, alive = tracer_case()
    # point 0 matches row 0 (row 2, at distance 0, is not born at frame 0): d = 0.2, 0.2, 0.2
    # point 1 matches row 1: d = 0, 0.25, then row 1 is gone: TD = (0.6 + 0.25) / 5 scored entries
    assert trajectory_distance(pred, gt, gt_alive=alive) == pytest.approx(0.85 / 5)
    score = score_trajectories(pred, gt, gt_alive=alive, relative_thresholds=(0.1, 0.3))
    assert score.extent_m == pytest.approx(1.0)  # bounding box of rows 0 and 1, the points alive at frame 0
    assert score.td_m == pytest.approx(0.17) and score.n_gt == 2 and score.n_pred == 2
    np.testing.assert_allclose(score.outlier_curve[0.1], [50, 100, 100])  # point 1 becomes one at frame 1, stays one
    np.testing.assert_allclose(score.outlier_curve[0.3], [0, 0, 0])  # point 1 at (9, 9, 9) after its row died: not scored
    assert score.auop[0.1] == pytest.approx(250 / 3) and score.auop[0.3] == 0.0
    np.testing.assert_allclose(outlier_curve(pred, gt, 0.1, gt_alive=alive), [50, 100, 100])
    with pytest.raises(ValueError, match="match must index ground-truth points alive at the first scored frame"):
        trajectory_distance(pred, gt, match=np.array([2, 1]), gt_alive=alive)


def test_an_all_alive_mask_scores_exactly_as_no_mask():
    rng = np.random.default_rng(4)
    gt = np.cumsum(rng.normal(0, 0.01, (8, 40, 3)), axis=0) + rng.random((1, 40, 3))
    pred = gt[:, ::3] + rng.normal(0, 0.02, (8, 14, 3))
    assert score_trajectories(pred, gt, gt_alive=np.ones((8, 40), bool)).to_dict() == score_trajectories(pred, gt).to_dict()


def test_a_malformed_mask_or_a_nan_where_alive_is_a_clear_error():
    pred, gt, alive = tracer_case()
    with pytest.raises(ValueError, match=r"gt_alive must be a boolean array of shape \(3, 3\).*int64"):
        score_trajectories(pred, gt, gt_alive=alive.astype(np.int64))
    with pytest.raises(ValueError, match="no point is alive at the first scored frame"):
        score_trajectories(pred, gt, gt_alive=np.zeros_like(alive))
    says_row_1_stays = alive.copy()
    says_row_1_stays[2, 1] = True
    with pytest.raises(ValueError, match=r"gt has 1 non-finite positions \(NaN or inf\) of points marked alive; the first is in frame 2"):
        score_trajectories(pred, gt, gt_alive=says_row_1_stays)
    with pytest.raises(ValueError, match="gt contains 3 non-finite values"):
        score_trajectories(pred, gt)  # without a mask NaN is never silently scored


def test_the_oracle_scores_only_points_that_exist_on_both_sides():
    _, gt, alive = tracer_case()
    same = oracle_score(gt, gt, alive_a=alive, alive_b=alive)
    assert same.td_m == 0.0 and same.auop_mean == 0.0 and same.n_pred == 2  # rows 0 and 1 of gt_a, row 1 dropped once gone
    shifted = gt + np.array([0.0, 0.1, 0.0])
    other = oracle_score(shifted, gt, alive_a=alive, alive_b=alive)
    assert other.td_m == pytest.approx(0.1)


# ------------------------------------------------------------------------------ forecasting
PROTOCOL = ForecastProtocol("tiny-context", 1, start_frame=0, context_frames=3, horizon_frames=4, gives_particles=True,
                            description="3 context frames, 4 scored")


def tracer_trajectory() -> Trajectory:
    """Row 0 moves 1 cm a frame along x; row 1 along y until it leaves after frame 4 (then holds its last position);
    row 2 is held at (0, 2, 0) until its birth at frame 2, where it appears at x = 0.1 and moves 1 cm a frame;
    row 3 is born at frame 4, after the first scored frame, so it is never scored."""
    t = np.arange(7.0)
    x = np.zeros((7, 4, 3))
    x[:, 0, 0] = 0.01 * t
    x[:, 1, 1] = 1.0 + 0.01 * np.minimum(t, 4)
    x[:, 2] = [0.0, 2.0, 0.0]
    x[2:, 2, 0] = 0.1 + 0.01 * (t[2:] - 2)
    x[:, 3] = [5.0, 5.0, 5.0]
    x[4:, 3, 0] += 0.3 * (t[4:] - 3)
    alive = np.ones((7, 4), bool)
    alive[5:, 1] = False
    alive[:2, 2] = False
    alive[:4, 3] = False
    return Trajectory(scene="Tracers", seed=0, quality="draft", fps_hz=24.0, parameters={}, positions_m=x.astype(np.float32),
                      velocities_m_s=None, body_id=np.zeros(4, np.int32), material_id=np.zeros(4, np.int32), body_names=("smoke",),
                      material_names=("smoke",), frame_indices=np.arange(7), alive=alive)


def test_forecast_protocols_say_which_points_are_scored():
    for protocol in FORECAST_PROTOCOLS.values():
        assert "alive at the first scored frame" in protocol.scored_points


def test_kinematic_baselines_predict_the_points_alive_at_the_last_context_frame():
    task = ForecastTask(tracer_trajectory(), PROTOCOL)
    context = task.context()
    np.testing.assert_array_equal(context.alive, tracer_trajectory().alive[:3])
    pred = constant_velocity().predict(context)
    assert pred.shape == (4, 3, 3)  # rows 0, 1 and 2 (row 3 does not exist yet)
    # row 2 was born in the last context frame: no velocity of its own yet, so it is extrapolated statically
    np.testing.assert_allclose(pred[:, 2], np.repeat([[0.1, 2.0, 0.0]], 4, axis=0), atol=1e-6)
    np.testing.assert_allclose(pred[:, 0, 0], 0.01 * np.arange(3, 7), atol=1e-6)
    result = task.score(pred, model="constant-velocity")
    # scored: row 0 on 4 frames (exact), row 1 on frames 3 and 4 (exact), row 2 on 4 frames (off by 1..4 cm)
    assert result.score.td_m == pytest.approx(0.10 / 10, abs=1e-7) and result.score.n_gt == 3
    assert static().predict(context).shape == (4, 3, 3)
    accel = constant_acceleration().predict(context)  # row 2 static, rows 0 and 1 exact (linear motion)
    np.testing.assert_allclose(accel, pred, atol=1e-6)


def test_a_recorded_growing_episode_is_a_forecasting_ground_truth(tmp_path):
    path = growing_data.write(tmp_path / "growing.h5")
    protocol = ForecastProtocol("tiny", 1, start_frame=0, context_frames=2, horizon_frames=4, gives_particles=True, description="")
    task = ForecastTask.from_episode(path, protocol)
    np.testing.assert_array_equal(task.ground_truth_alive(), [growing_data.alive_at(t) for t in range(2, 6)])
    exact = task.score(task.ground_truth(), model="truth")  # every point, including the unborn and the departed
    assert exact.score.td_m == 0.0 and exact.score.n_gt == int(growing_data.alive_at(2).sum())
    assert "particles/alive" in task.truth.metadata["sha256"]


def test_the_forecast_oracle_scores_a_rerun_only_where_its_points_and_their_matches_exist():
    class Rerun:  # another sampling of the tracers: 10 cm higher; its row 1 leaves a frame earlier and is left anywhere
        def run(self, frames, *, seed, params):
            truth = tracer_trajectory()
            alive = truth.alive.copy()
            alive[4:, 1] = False
            x = truth.positions_m + np.float32([0.0, 0.1, 0.0])
            x[~alive] = 9.0
            return dataclasses.replace(truth, positions_m=x, seed=seed, alive=alive)

    result = forecast_oracle(ForecastTask(tracer_trajectory(), PROTOCOL), simulator=Rerun())
    assert result.model == "oracle" and result.score.n_pred == 3  # the rerun's points alive at the first scored frame
    assert result.score.td_m == pytest.approx(0.1, rel=1e-5)
