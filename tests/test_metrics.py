"""Hand-computable checks of physgaia_env.tasks.metrics."""

import json
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

from physgaia_env.tasks import (
    METRIC_VERSION,
    PARAMETER_KINDS,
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


def lattice_trajectories(n_frames=6, spacing=1.0):
    """Particles on a 3x3x3 lattice translating along +z by 0.1 m per frame, (T, 27, 3)."""
    axis = np.arange(3) * spacing
    start = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    return np.stack([start + [0.0, 0.0, 0.1 * t] for t in range(n_frames)])


def brute_nearest(q, g):
    return np.argmin(((q[:, None, :] - g[None, :, :]) ** 2).sum(-1), axis=1)


# --- trajectories ---------------------------------------------------------------------------


def test_identical_trajectories_score_zero():
    gt = lattice_trajectories()
    score = score_trajectories(gt, gt)
    assert score.td_m == 0.0
    assert score.auop_mean == 0.0
    assert all(a == 0.0 for a in score.auop.values())
    assert score.n_pred == score.n_gt == 27 and score.n_frames == 6


def test_constant_offset_gives_td_equal_offset_and_step_auop():
    gt = lattice_trajectories()
    d = 0.1
    pred = gt + [d, 0.0, 0.0]
    score = score_trajectories(pred, gt, relative_thresholds=(0.05, 0.2), extent_m=1.0)
    assert score.td_m == pytest.approx(d, rel=1e-12)
    assert score.auop == {0.05: 100.0, 0.2: 0.0}
    assert score.auop_mean == 50.0
    assert score.deltas_m == {0.05: 0.05, 0.2: 0.2}
    assert score.extent_m == 1.0 and score.extent_source == "given"
    np.testing.assert_array_equal(score.outlier_curve[0.05], np.full(6, 100.0))


def test_default_extent_is_gt_bbox_diagonal_at_first_frame():
    gt = lattice_trajectories(spacing=1.0)  # first-frame box is 2 x 2 x 2 m
    score = score_trajectories(gt, gt)
    assert score.extent_m == pytest.approx(np.sqrt(12.0))
    assert score.extent_source == "gt_bbox_diagonal"
    assert score.deltas_m[0.01] == pytest.approx(0.01 * np.sqrt(12.0))


def test_matching_uses_first_scored_frame_only():
    gt = np.array([[[0.0, 0, 0], [1.0, 0, 0]]] * 2)
    pred = np.array([[[0.1, 0, 0]], [[0.9, 0, 0]]])  # frame 1 is nearer particle 1
    np.testing.assert_array_equal(match_to_ground_truth(pred[0], gt[0]), [0])
    assert trajectory_distance(pred, gt) == pytest.approx((0.1 + 0.9) / 2)
    assert trajectory_distance(pred, gt, match=np.array([1])) == pytest.approx((0.9 + 0.1) / 2)


def test_outlier_never_recovers():
    gt = np.zeros((8, 2, 3))
    gt[:, 1, 0] = 10.0
    pred = gt.copy()
    pred[3:5, 0, 1] = 1.0  # point 0 jumps 1 m away at frame 3 and is back at frame 5
    expected = [0, 0, 0, 50, 50, 50, 50, 50]
    np.testing.assert_array_equal(outlier_curve(pred, gt, delta_m=0.5), expected)
    score = score_trajectories(pred, gt, relative_thresholds=(0.5,), extent_m=1.0)
    assert score.auop[0.5] == pytest.approx(250.0 / 8)


def test_subsampled_prediction_scores_like_full_one():
    rng = np.random.default_rng(1)
    gt = np.cumsum(rng.normal(0, 0.01, (10, 50, 3)), axis=0) + rng.random((1, 50, 3))
    full = score_trajectories(gt, gt).to_dict()
    sub = score_trajectories(gt[:, ::5], gt).to_dict()
    assert sub.pop("n_pred") == 10 and full.pop("n_pred") == 50
    assert sub == full


def test_float32_inputs_match_float64():
    rng = np.random.default_rng(2)
    gt = rng.random((4, 200, 3))
    pred = gt + rng.normal(0, 0.01, gt.shape)
    a = score_trajectories(pred, gt)
    b = score_trajectories(pred.astype(np.float32), gt.astype(np.float32))
    assert b.td_m == pytest.approx(a.td_m, rel=1e-5)


def test_oracle_score_is_a_plain_gt_vs_gt_score():
    gt_b = lattice_trajectories()
    gt_a = gt_b + [0.0, 0.02, 0.0]
    assert oracle_score(gt_a, gt_b).to_dict() == score_trajectories(gt_a, gt_b).to_dict()
    assert oracle_score(gt_a, gt_b).td_m == pytest.approx(0.02)


def test_result_is_json_serialisable_and_carries_deltas_and_version():
    gt = lattice_trajectories()
    d = json.loads(json.dumps(score_trajectories(gt + 0.01, gt).to_dict()))
    assert d["metric_version"] == METRIC_VERSION
    assert [t["relative"] for t in d["thresholds"]] == [0.01, 0.02, 0.04, 0.08, 0.16]
    assert d["thresholds"][0]["delta_m"] == pytest.approx(0.01 * d["extent_m"])
    assert len(d["thresholds"][0]["outlier_curve"]) == 6


@pytest.mark.parametrize(
    "make",
    [
        lambda r: (r.random((400, 3)), r.random((300, 3))),  # uniform
        lambda r: (np.c_[r.random((400, 2)), np.zeros(400)], r.normal(0.5, 0.3, (300, 3))),  # sheet
        lambda r: (r.random((300, 3)), r.random((100, 3)) + 5.0),  # far away
        lambda r: (  # dense cluster plus sparse outliers
            np.r_[r.normal(0, 1e-3, (300, 3)), r.random((20, 3))],
            r.normal(0, 0.01, (100, 3)),
        ),
    ],
)
def test_matching_is_exact_nearest_neighbour(make):
    g, q = make(np.random.default_rng(3))
    np.testing.assert_array_equal(match_to_ground_truth(q, g), brute_nearest(q, g))


def test_matching_equals_brute_force_on_grid_valued_points_full_of_ties():
    """Coordinates on a coarse grid, repeated ground-truth positions: most queries are ties."""
    rng = np.random.default_rng(5)
    for _ in range(50):
        g = rng.integers(0, 4, (rng.integers(1, 80), 3)) * 0.5
        q = rng.integers(0, 8, (rng.integers(1, 80), 3)) * 0.25
        np.testing.assert_array_equal(match_to_ground_truth(q, g), brute_nearest(q, g))


def test_matching_repeated_ground_truth_positions_go_to_the_first_copy():
    g = np.array([[2.0, 0, 0], [0.0, 0, 0], [5.0, 0, 0], [0.0, 0, 0], [2.0, 0, 0], [0.0, 0, 0]])
    q = np.array([[0.1, 0, 0], [1.9, 0, 0], [1.0, 0, 0], [4.0, 0, 0]])
    np.testing.assert_array_equal(match_to_ground_truth(q, g), [1, 0, 0, 2])
    np.testing.assert_array_equal(match_to_ground_truth(q, np.zeros((5, 3))), [0, 0, 0, 0])


def test_matching_separates_neighbours_one_ulp_apart():
    """A distance gap of one rounding step is not a tie: the truly nearest point wins."""
    x = 0.3
    g = np.array([[-x, 0, 0], [np.nextafter(x, 0.0), 0, 0], [x, 0, 0]])
    np.testing.assert_array_equal(match_to_ground_truth(np.zeros((1, 3)), g), [1])
    np.testing.assert_array_equal(match_to_ground_truth(np.zeros((1, 3)), g[[0, 2]]), [0])


@pytest.mark.parametrize(
    "make",
    [
        # clustered ground truth: 20 clusters of 1 mm in a 1 m cube, predictions jittered by 2 mm
        lambda r, g: g + r.normal(0, 0.002, g.shape),
        lambda r, g: 1000.0 * g,  # the prediction in millimetres
        lambda r, g: g + 5.0,  # shifted by 5 m
        lambda r, g: g.mean(0) + 3.0 * (g - g.mean(0)),  # spread 3x wider
    ],
)
def test_matching_is_exact_on_clustered_and_offset_predictions(make):
    """The cases that made a grid search quadratic (clustered truth, far or spread predictions)."""
    rng = np.random.default_rng(11)
    centres = rng.random((20, 3))
    g = centres[rng.integers(0, 20, 3000)] + rng.normal(0, 0.001, (3000, 3))
    q = make(rng, g[rng.permutation(3000)[:2000]])
    expected = np.concatenate([brute_nearest(block, g) for block in np.array_split(q, 8)])
    np.testing.assert_array_equal(match_to_ground_truth(q, g), expected)


# --- trajectory validation ------------------------------------------------------------------


@pytest.mark.parametrize(
    "pred, message",
    [
        (np.zeros((6, 27)), r"pred must have shape \(frames, points, 3\), got \(6, 27\)"),
        (np.zeros((6, 27, 2)), r"pred must have shape \(frames, points, 3\)"),
        (np.zeros((3, 27, 3)), r"pred has 3 frames but gt has 6: expected 6 frames"),
        (np.zeros((7, 27, 3)), r"pred has 7 frames but gt has 6: expected 6 frames"),
        (np.zeros((6, 0, 3)), r"pred is empty"),
        (np.zeros((6, 27, 3), dtype=np.int64), r"floating-point array, got dtype int64"),
    ],
)
def test_malformed_predictions_raise(pred, message):
    with pytest.raises(ValueError, match=message):
        score_trajectories(pred, lattice_trajectories())


def test_non_finite_prediction_reports_count_and_first_frame():
    gt = lattice_trajectories()
    pred = gt.copy()
    pred[4, 0, 1] = np.inf
    pred[2, 5, 0] = np.nan
    message = r"pred contains 2 non-finite values .*first is in frame 2 of 6"
    with pytest.raises(ValueError, match=message):
        score_trajectories(pred, gt)
    with pytest.raises(ValueError, match=r"pred contains 2 non-finite"):
        trajectory_distance(pred, gt)


def test_non_finite_ground_truth_raises():
    gt = lattice_trajectories()
    bad = gt.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match=r"gt contains 1 non-finite values .*frame 0"):
        score_trajectories(gt, bad)


def test_bad_options_raise():
    gt = lattice_trajectories()
    with pytest.raises(ValueError, match=r"pass extent_m"):
        score_trajectories(gt[:, :1], gt[:, :1])
    with pytest.raises(ValueError, match=r"extent_m must be a finite positive number"):
        score_trajectories(gt, gt, extent_m=0.0)
    with pytest.raises(ValueError, match=r"relative_thresholds is empty"):
        score_trajectories(gt, gt, relative_thresholds=())
    with pytest.raises(ValueError, match=r"delta_m must be a finite positive number"):
        outlier_curve(gt, gt, delta_m=-1.0)
    with pytest.raises(ValueError, match=r"match indices must lie in \[0, 27\)"):
        trajectory_distance(gt, gt, match=np.full(27, 27))
    with pytest.raises(ValueError, match=r"match must have shape \(27,\)"):
        trajectory_distance(gt, gt, match=np.zeros(3, dtype=int))
    with pytest.raises(ValueError, match=r"pred_first must have shape \(points, 3\)"):
        match_to_ground_truth(np.zeros(3), np.zeros((2, 3)))


# --- parameters -----------------------------------------------------------------------------


def test_parameter_error_known_values():
    true = {"jelly": {"youngs_modulus_pa": 1e5, "poissons_ratio": 0.5, "density_kg_m3": 1000.0}}
    pred = {"jelly": {"youngs_modulus_pa": 1e4, "poissons_ratio": 0.4, "density_kg_m3": 100.0}}
    r = parameter_error(pred, true)
    e = r["per_parameter"]["jelly"]
    assert e["youngs_modulus_pa"]["error"] == pytest.approx(1.0)
    assert e["youngs_modulus_pa"]["kind"] == "log10_relative"
    assert e["poissons_ratio"]["error"] == pytest.approx(0.1)
    assert e["poissons_ratio"]["kind"] == "absolute"
    assert r["per_material"]["jelly"]["log10_relative"] == pytest.approx(1.0)
    assert r["per_material"]["jelly"]["absolute"] == pytest.approx(0.1)
    assert r["metric_version"] == METRIC_VERSION


def test_parameter_error_aggregates_per_material_and_overall():
    true = {
        "a": {"youngs_modulus_pa": 1e5},
        "b": {"shear_viscosity_pa_s": 1.0, "bend_stiffness_nm": 1.0},
    }
    pred = {
        "a": {"youngs_modulus_pa": 1e6},
        "b": {"shear_viscosity_pa_s": 1000.0, "bend_stiffness_nm": 1.0},
    }
    r = parameter_error(pred, true)
    assert r["per_material"]["b"] == {"log10_relative": pytest.approx(1.5), "absolute": None}
    assert r["overall"]["log10_relative"] == pytest.approx((1 + 3 + 0) / 3)
    assert r["overall"]["absolute"] is None


E_TRUE = {"a": {"youngs_modulus_pa": 1e5}}
NU_TRUE = {"a": {"poissons_ratio": 0.3}}


@pytest.mark.parametrize(
    "pred, true, message",
    [
        ({"a": {"youngs_modulus_pa": 0.0}}, E_TRUE, r"^predicted youngs_modulus_pa of 'a' must"),
        ({"a": {"youngs_modulus_pa": -3.0}}, E_TRUE, r"must be > 0"),
        (
            {"a": {"bulk_viscosity_pa_s": 0.0}},
            {"a": {"bulk_viscosity_pa_s": 0.0}},
            r"true bulk_viscosity_pa_s of 'a' must be > 0 .*leave zero-valued",
        ),
        ({}, NU_TRUE, r"pred lacks materials \['a'\]"),
        ({"a": {}}, NU_TRUE, r"pred lacks parameters of 'a': \['poissons_ratio'\]"),
        ({"a": {"poissons_ratio": float("nan")}}, NU_TRUE, r"must be finite"),
        ({"a": {"poissons_ratio": "0.3"}}, NU_TRUE, r"must be a real number"),
    ],
)
def test_parameter_error_rejects_bad_input(pred, true, message):
    with pytest.raises(ValueError, match=message):
        parameter_error(pred, true)


def test_unknown_parameter_lists_known_names():
    message = (
        r"unknown parameter 'foo'; known parameters: \[.*'poissons_ratio', .*'youngs_modulus_pa'"
    )
    with pytest.raises(ValueError, match=message):
        parameter_error({"a": {"foo": 1.0}}, {"a": {"foo": 1.0}})


def test_parameter_kinds_can_be_extended():
    kinds = {**PARAMETER_KINDS, "yield_stress_pa": "log10_relative"}
    pred, true = {"clay": {"yield_stress_pa": 10.0}}, {"clay": {"yield_stress_pa": 1000.0}}
    r = parameter_error(pred, true, kinds=kinds)
    assert r["per_material"]["clay"]["log10_relative"] == pytest.approx(2.0)


# --- images ---------------------------------------------------------------------------------


def test_psnr_identical_is_inf_and_known_mse_matches_formula():
    img = np.random.default_rng(4).integers(0, 256, (16, 16, 3), dtype=np.uint8)
    assert psnr(img, img) == float("inf")
    zeros = np.zeros((16, 16, 3), dtype=np.uint8)
    assert psnr(zeros + 10, zeros) == pytest.approx(10 * np.log10(255.0**2 / 100.0))
    assert psnr(np.full((8, 8), 0.6), np.full((8, 8), 0.5)) == pytest.approx(20.0)


def test_ssim_identical_is_one_and_constant_images_match_formula():
    img = np.random.default_rng(5).random((32, 24, 3))
    assert ssim(img, img) == pytest.approx(1.0, abs=1e-12)
    c1 = 0.01**2
    expected = (2 * 0.2 * 0.4 + c1) / (0.2**2 + 0.4**2 + c1)  # zero variance: contrast term is 1
    assert ssim(np.full((16, 16), 0.2), np.full((16, 16), 0.4)) == pytest.approx(expected)


def test_ssim_matches_direct_window_sum_on_one_window():
    rng = np.random.default_rng(6)
    x, y = rng.random((11, 11)), rng.random((11, 11))
    g = np.exp(-0.5 * ((np.arange(11) - 5) / 1.5) ** 2)
    w = np.outer(g, g) / np.outer(g, g).sum()
    mx, my = (w * x).sum(), (w * y).sum()
    vx, vy = (w * x * x).sum() - mx**2, (w * y * y).sum() - my**2
    cxy = (w * x * y).sum() - mx * my
    c1, c2 = 0.01**2, 0.03**2
    expected = (2 * mx * my + c1) * (2 * cxy + c2) / ((mx**2 + my**2 + c1) * (vx + vy + c2))
    assert ssim(x, y) == pytest.approx(expected, rel=1e-10)


def test_uint8_and_float_ssim_agree():
    img = np.random.default_rng(7).integers(0, 256, (20, 20, 3), dtype=np.uint8)
    other = np.clip(img.astype(int) + 20, 0, 255).astype(np.uint8)
    assert ssim(img, other) == pytest.approx(ssim(img / 255.0, other / 255.0), rel=1e-12)


GALLERY = Path(__file__).resolve().parents[1] / "docs" / "images"


def rendered_frame_pair(name: str, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """(prediction, ground truth): real rendered frames of a gallery PNG, a 2 x 3 sheet of 240 x 270
    frames (two cameras, three instants). ``next``: the next instant of one camera; ``camera``: the
    other camera at the same instant; ``blur``: a frame against a 2 x 2 box blur of itself (a close
    prediction)."""
    sheet = iio.imread(GALLERY / f"{name}.png")
    assert sheet.shape == (540, 720, 3) and sheet.dtype == np.uint8
    frame = {(r, c): sheet[270 * r : 270 * (r + 1), 240 * c : 240 * (c + 1)] for r in (0, 1) for c in (0, 1, 2)}
    if kind == "next":
        return frame[0, 1], frame[0, 0]
    if kind == "camera":
        return frame[1, 2], frame[0, 2]
    a = frame[0, 0].astype(float)
    blurred = (a + np.roll(a, 1, 0) + np.roll(a, 1, 1) + np.roll(np.roll(a, 1, 0), 1, 1)) / 4
    return np.round(blurred).astype(np.uint8), frame[0, 0]


@pytest.mark.parametrize("kind", ["next", "camera", "blur"])
@pytest.mark.parametrize("name", ["BouncingBalls", "Cow", "JellyParty", "Pancake"])
def test_psnr_and_ssim_match_scikit_image_on_rendered_frames(name, kind):
    pred, gt = rendered_frame_pair(name, kind)

    def reference_ssim(p, g, data_range, **kw):
        return structural_similarity(
            g, p, gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=data_range, **kw
        )

    assert psnr(pred, gt) == pytest.approx(peak_signal_noise_ratio(gt, pred, data_range=255), abs=1e-8)
    assert ssim(pred, gt) == pytest.approx(reference_ssim(pred, gt, 255, channel_axis=-1), abs=1e-8)
    pf, gf = pred / 255.0, gt / 255.0
    assert psnr(pf, gf) == pytest.approx(peak_signal_noise_ratio(gf, pf, data_range=1.0), abs=1e-8)
    assert ssim(pf, gf) == pytest.approx(reference_ssim(pf, gf, 1.0, channel_axis=-1), abs=1e-8)
    assert ssim(pred[..., 1], gt[..., 1]) == pytest.approx(reference_ssim(pred[..., 1], gt[..., 1], 255), abs=1e-8)
    assert 0.0 < ssim(pred, gt) < 1.0 and 10.0 < psnr(pred, gt) < 60.0  # real, imperfect predictions


def test_score_images_averages_frames_then_cameras():
    gt = {"a": np.full((2, 12, 12, 3), 0.5), "b": np.full((1, 12, 12, 3), 0.5)}
    pred = {
        "a": np.stack([np.full((12, 12, 3), 0.6), np.full((12, 12, 3), 0.51)]),
        "b": np.full((1, 12, 12, 3), 0.6),
    }
    s = score_images(pred, gt)
    assert s.per_camera["a"]["psnr_db"] == pytest.approx(30.0)  # frames at 20 and 40 dB
    assert s.per_camera["b"]["psnr_db"] == pytest.approx(20.0)
    assert s.psnr_db == pytest.approx(25.0)
    assert s.n_frames == {"a": 2, "b": 1}
    assert s.to_dict()["metric_version"] == METRIC_VERSION


@pytest.mark.parametrize(
    "pred, gt, message",
    [
        (np.zeros((8, 8, 3)), np.zeros((8, 9, 3)), r"shapes differ: pred \(8, 8, 3\), gt \(8, 9"),
        (np.zeros((8, 8), np.uint8), np.zeros((8, 8)), r"pred image has dtype uint8"),
        (np.zeros((8, 8), np.int32), np.zeros((8, 8), np.int32), r"dtype int32"),
        (np.full((8, 8), 1.5), np.zeros((8, 8)), r"pred float image must lie in \[0, 1\]"),
        (np.full((8, 8), np.nan), np.zeros((8, 8)), r"pred image contains 64 non-finite values"),
        (np.zeros((8, 8, 3, 1)), np.zeros((8, 8, 3, 1)), r"shape \(H, W\) or \(H, W, C\)"),
    ],
)
def test_bad_images_raise(pred, gt, message):
    with pytest.raises(ValueError, match=message):
        psnr(pred, gt)


def test_ssim_rejects_images_smaller_than_window():
    with pytest.raises(ValueError, match=r"at least 11 x 11"):
        ssim(np.zeros((10, 20)), np.zeros((10, 20)))


def test_score_images_rejects_mismatched_cameras():
    frames = np.zeros((1, 12, 12))
    with pytest.raises(ValueError, match=r"pred lacks cameras \['b'\]"):
        score_images({"a": frames}, {"a": frames, "b": frames})


def test_parameter_kinds_must_be_known_kinds():
    with pytest.raises(ValueError, match=r"kinds must be 'log10_relative' or 'absolute'"):
        parameter_error({"a": {"x": 1.0}}, {"a": {"x": 1.0}}, kinds={"x": "log"})
