"""Forecasting and parameter-inference tasks: protocols, scoring, baselines, oracle, splits.

Scoring rules are checked on hand-made trajectories whose scores are known exactly; the
simulator-backed parts (env equivalence, oracle, simulation search) on BouncingBalls at draft,
the cheapest scene.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from physgaia_env.tasks import (
    FORECAST_PROTOCOLS,
    ForecastTask,
    InferenceTask,
    Simulator,
    Trajectory,
    episode_spec,
    forecast_oracle,
    forecast_protocol,
    inference_protocol,
)
from physgaia_env.tasks.baselines import PriorCentre, SimulationSearch, constant_acceleration, constant_velocity, static
from physgaia_env.tasks.inference import SCENE_PRIORS, SPLITS, ParameterPrior

PROTOCOL = forecast_protocol("state-context/1")
FPS = 24.0


def synthetic(positions: np.ndarray, scene: str = "Synthetic") -> Trajectory:
    t, n = positions.shape[:2]
    return Trajectory(
        scene=scene, seed=0, quality="draft", fps_hz=FPS, parameters={}, positions_m=positions.astype(np.float32),
        velocities_m_s=None, body_id=np.zeros(n, np.int32), material_id=np.zeros(n, np.int32), body_names=("b",),
        material_names=("m",), frame_indices=np.arange(t),
    )


def motion(kind: str, n: int = 50, frames: int = PROTOCOL.frames_needed) -> np.ndarray:
    """(frames, n, 3) float32 trajectories: at rest, uniform velocity or uniform acceleration (free fall)."""
    rng = np.random.default_rng(1)
    x0 = rng.uniform(0.0, 1.0, (n, 3))
    v0 = rng.uniform(-0.5, 0.5, (n, 3))
    t = (np.arange(frames) / FPS)[:, None, None]
    g = np.array([0.0, -9.81, 0.0])
    if kind == "rest":
        return np.broadcast_to(x0, (frames, n, 3)).astype(np.float32)
    if kind == "linear":
        return (x0 + v0 * t).astype(np.float32)
    return (x0 + v0 * t + 0.5 * g * t**2).astype(np.float32)


# ------------------------------------------------------------------------------ protocols
def test_protocols_are_versioned_and_context_never_overlaps_scored_frames():
    for protocol in FORECAST_PROTOCOLS.values():
        assert protocol.id == f"{protocol.name}/{protocol.version}"
        assert protocol.context.stop == protocol.scored.start
        assert set(protocol.context).isdisjoint(protocol.scored)
    assert forecast_protocol("state-context") is FORECAST_PROTOCOLS["state-context/1"]  # bare name: newest
    assert inference_protocol("state-observed").id == "state-observed/1"
    with pytest.raises(ValueError, match="unknown forecasting protocol 'state-context/9'"):
        forecast_protocol("state-context/9")


# ------------------------------------------------------------------------------ forecasting
def test_perfect_forecast_scores_zero_and_context_frames_are_not_scored():
    truth = motion("linear")
    truth[: PROTOCOL.context.stop] += 5.0  # wild context frames: scoring them would show
    task = ForecastTask(synthetic(truth), PROTOCOL)
    result = task.score(truth[PROTOCOL.scored.start : PROTOCOL.scored.stop], model="perfect")
    assert result.score.td_m == 0.0 and result.score.auop_mean == 0.0
    record = result.to_dict()
    assert record["protocol"]["id"] == "state-context/1"
    assert record["protocol"]["scored_frames"] == [12, 60] and record["task"] == "forecasting"


def test_constant_offset_forecast_scores_the_offset():
    truth = motion("linear")
    task = ForecastTask(synthetic(truth), PROTOCOL)
    d = 0.03
    pred = task.ground_truth() + np.array([d, 0.0, 0.0], np.float32)
    score = task.score(pred).score
    assert score.td_m == pytest.approx(d, rel=1e-5)
    for r, auop in score.auop.items():  # every point is an outlier from the first scored frame, or never
        assert auop == (100.0 if d > score.deltas_m[r] else 0.0)


def test_context_holds_only_context_frames_and_copies():
    truth = motion("linear")
    task = ForecastTask(synthetic(truth), PROTOCOL)
    context = task.context()
    np.testing.assert_array_equal(context.positions_m, truth[:12].astype(np.float32))
    assert list(context.context_frames) == list(range(12)) and list(context.scored_frames) == list(range(12, 60))
    context.positions_m[:] = 0.0
    assert task.context().positions_m.any()


@pytest.mark.parametrize("frames, message", [(47, "has 47 frames; protocol state-context/1 scores 48"), (60, "never scored")])
def test_forecast_with_wrong_frame_count_names_the_protocol(frames, message):
    task = ForecastTask(synthetic(motion("linear")), PROTOCOL)
    with pytest.raises(ValueError, match=message):
        task.score(np.zeros((frames, 5, 3)))


def test_too_short_ground_truth_and_image_protocol_without_episode_raise():
    with pytest.raises(ValueError, match="needs episode frames 0..59"):
        ForecastTask(synthetic(motion("linear", frames=30)), PROTOCOL)
    with pytest.raises(ValueError, match="gives images only"):
        ForecastTask(synthetic(motion("linear")), "image-context/1")


@pytest.mark.parametrize("kind, exact", [("rest", static), ("linear", constant_velocity), ("parabola", constant_acceleration)])
def test_kinematic_baselines_are_exact_on_the_motion_they_assume(kind, exact):
    task = ForecastTask(synthetic(motion(kind)), PROTOCOL)
    assert task.evaluate(exact()).score.td_m < 1e-4  # float32 context: rounding grows with h^2
    if kind != "rest":
        assert task.evaluate(static()).score.td_m > 0.05


def test_kinematic_baselines_need_particles():
    context = ForecastTask(synthetic(motion("rest")), PROTOCOL).context()
    object.__setattr__(context, "positions_m", None)
    with pytest.raises(ValueError, match="use a protocol that gives them"):
        static().predict(context)


# ------------------------------------------------------------------------------ simulator-backed
@pytest.fixture(scope="module")
def balls() -> Simulator:
    return Simulator("BouncingBalls", "draft")


def test_simulator_reproduces_the_env_bit_for_bit(balls):
    from physgaia_env.env import PhysGaiaEnv

    env = PhysGaiaEnv("BouncingBalls", quality="draft", width=16, height=16, cameras=["test_1"])
    _, info = env.reset(seed=5)
    positions = [info["positions"]]
    for _ in range(2):
        positions.append(env.step(np.zeros(env.action_space.shape))[-1]["positions"])
    run = balls.run(3, seed=5)
    np.testing.assert_array_equal(run.positions_m, np.stack(positions))
    assert run.body_names == env.body_names


def test_oracle_is_another_sampling_close_to_the_ground_truth(balls):
    task = ForecastTask.simulate("BouncingBalls", seed=0, simulator=balls)
    oracle = forecast_oracle(task, simulator=balls)
    moving = task.evaluate(static())
    assert oracle.model == "oracle" and 0.0 < oracle.score.td_m < moving.score.td_m
    assert oracle.score.td_m < 0.02  # within a couple of particle spacings at draft
    with pytest.raises(ValueError, match="another particle sampling"):
        forecast_oracle(task, seed=0, simulator=balls)


# ------------------------------------------------------------------------------ inference
def test_episode_specs_are_deterministic_and_respect_the_splits():
    for scene, priors in SCENE_PRIORS.items():
        seeds = set()
        for split in SPLITS:
            for index in range(20):
                spec = episode_spec(scene, split, index)
                assert spec == episode_spec(scene, split, index)
                seeds.add(spec.seed)
                for prior in priors:
                    value = spec.params[prior.material][prior.parameter]
                    inside = prior.low <= value <= prior.high
                    assert inside == (split != "ood"), (scene, split, prior.key, value)
                    assert prior.ood_low <= value <= prior.ood_high
        assert len(seeds) == 20 * len(SPLITS)  # no episode shared between splits
    assert episode_spec("BouncingBalls", "train", 0).params != episode_spec("BouncingBalls", "test", 0).params


def test_bad_priors_and_specs_raise():
    with pytest.raises(ValueError, match="ood_low < low < high < ood_high"):
        ParameterPrior("m", "youngs_modulus_pa", 1e5, 1e4, "log", 1e3, 1e6)
    with pytest.raises(ValueError, match="unknown split 'holdout'"):
        episode_spec("JellyParty", "holdout", 0)
    with pytest.raises(ValueError, match="no parameter prior is declared for scene 'Nope'"):
        episode_spec("Nope", "test", 0)


def test_inference_scores_true_parameters_as_zero_and_the_prior_centre_as_its_distance(balls):
    task = InferenceTask.simulate("BouncingBalls", "test", 0, simulator=balls)
    truth = task.true_parameters()
    assert truth == episode_spec("BouncingBalls", "test", 0).params
    exact = task.score(truth, model="truth").errors
    assert exact["overall"] == {"log10_relative": 0.0, "absolute": 0.0}
    centre = task.evaluate(PriorCentre())
    e_true = truth["ball"]["youngs_modulus_pa"]
    e_centre = np.sqrt(2.5e4 * 4e5)
    assert centre.errors["per_parameter"]["ball"]["youngs_modulus_pa"]["error"] == pytest.approx(abs(np.log10(e_centre / e_true)))
    observation = task.observation()
    assert "youngs_modulus_pa" not in observation.fixed_parameters["ball"]
    assert observation.positions_m.shape[0] == 48
    assert task.split == "test"
    with pytest.raises(ValueError, match="materials"):
        task.score({"jelly": {"youngs_modulus_pa": 1e5}})


def test_simulation_search_recovers_parameters_on_its_grid(balls):
    """With the truth on the search grid, TD against another sampling picks it out."""
    priors = SCENE_PRIORS["BouncingBalls"]
    truth = {"ball": {p.parameter: p.from_search_coordinate(0.5) for p in priors}}
    observed = balls.run(48, seed=11, params=truth)
    task = InferenceTask(observed, "state-observed/1")
    search = SimulationSearch(points=3, sweeps=1, simulator=balls)
    result = task.evaluate(search)
    candidates = [json.dumps(c, sort_keys=True) for c, _ in search.history]
    assert len(candidates) == len(set(candidates)) <= 2 * 3 + 2 * (3 - 1)  # a sweep and a re-sweep, none simulated twice
    for name, entry in result.errors["per_parameter"]["ball"].items():
        assert entry["error"] == pytest.approx(0.0, abs=1e-9), name
