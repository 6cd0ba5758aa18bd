"""Tasks on the liquid scenes: inference priors (no simulation) and baselines on growing point sets."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from physgaia_env.scenes import load_scene
from physgaia_env.tasks.baselines import SimulationSearch
from physgaia_env.tasks.baselines.gns import SceneStatistics, fill_before_birth, train_gns
from physgaia_env.tasks.forecasting import ForecastTask
from physgaia_env.tasks.inference import NOT_INFERABLE, SCENE_PRIORS, SPLITS, InferenceTask, ParameterPrior, episode_spec, scene_prior
from physgaia_env.tasks.metrics import PARAMETER_KINDS, parameter_error
from physgaia_env.tasks.rollout import Trajectory

from test_gns import SHORT, TINY, falling_block

LIQUID_SCENES = ("Ship", "Cereal", "Hanok", "Ice")
INFERRED = {"Ship": {("ship", "density_kg_m3")}, "Cereal": {("cereal", "density_kg_m3")},
            "Hanok": {("snow", "kinematic_viscosity_m2_s")}}


# ------------------------------------------------------------------------------------ priors
@pytest.mark.parametrize("scene", sorted(INFERRED))
def test_liquid_priors_hold_the_paper_values_and_the_env_accepts_every_draw(scene):
    base = load_scene(scene)
    paper = base.parameters()
    priors = scene_prior(scene)
    assert {(p.material, p.parameter) for p in priors} == INFERRED[scene]
    for prior in priors:
        spec = base.materials[prior.material].SPECS[prior.parameter]
        assert prior.low < paper[prior.material][prior.parameter] < prior.high, prior.key
        assert spec.low <= prior.ood_low and prior.ood_high <= spec.high, prior.key
    for split in SPLITS:
        for index in range(5):
            base.with_parameters(episode_spec(scene, split, index).params)  # raises ParameterError if refused


def test_the_liquid_density_and_an_inviscid_viscosity_are_never_inferred():
    """Density changes a liquid's motion only through the bodies in it; a viscosity of 0 has no log error."""
    for scene in INFERRED:
        base = load_scene(scene)
        for prior in scene_prior(scene):
            assert base.materials[prior.material].kind != "liquid" or prior.parameter != "density_kg_m3"
            assert base.parameters()[prior.material][prior.parameter] > 0


def test_ice_declares_no_prior_and_says_why():
    assert "Ice" in NOT_INFERABLE and "Ice" not in SCENE_PRIORS
    with pytest.raises(ValueError, match="scene 'Ice' has no parameter-inference task: its only material is inviscid water"):
        episode_spec("Ice", "test", 0)
    assert set(LIQUID_SCENES) <= set(SCENE_PRIORS) | set(NOT_INFERABLE)


def test_priors_over_unknown_parameters_or_with_the_wrong_scale_are_refused():
    with pytest.raises(ValueError, match=r"water.viscosity: unknown parameter 'viscosity'.*add a new one to metrics.PARAMETER_KINDS"):
        ParameterPrior("water", "viscosity", 1.0, 10.0, "log", 0.5, 20.0)
    with pytest.raises(ValueError, match=r"a linear prior needs a absolute error.*scored by log10_relative: use scale 'log'"):
        ParameterPrior("snow", "kinematic_viscosity_m2_s", 1.0, 10.0, "linear", 0.5, 20.0)


def test_kinematic_viscosity_is_scored_by_its_log10_relative_error():
    assert PARAMETER_KINDS["kinematic_viscosity_m2_s"] == "log10_relative"
    errors = parameter_error({"snow": {"kinematic_viscosity_m2_s": 100.0}}, {"snow": {"kinematic_viscosity_m2_s": 10.0}})
    assert errors["overall"] == {"log10_relative": pytest.approx(1.0), "absolute": None}
    with pytest.raises(ValueError, match="true kinematic_viscosity_m2_s of 'water' must be > 0"):
        parameter_error({"water": {"kinematic_viscosity_m2_s": 1e-3}}, {"water": {"kinematic_viscosity_m2_s": 0.0}})


# ------------------------------------------------------------------ growing point sets (no simulation)
NOZZLE = np.array([5.0, 5.0, 5.0])  # where rows not yet born are held


def with_unborn_rows(trajectory: Trajectory, n: int = 16, born_at: int | None = None) -> Trajectory:
    """`trajectory` plus `n` rows held at NOZZLE until frame `born_at` (never born if None), then at rest there."""
    t = len(trajectory)
    held = np.broadcast_to(NOZZLE + np.linspace(0.0, 0.01, n)[:, None], (t, n, 3))
    alive = np.ones((t, trajectory.n_particles + n), bool)
    alive[:, trajectory.n_particles:] = False if born_at is None else (np.arange(t) >= born_at)[:, None]
    return dataclasses.replace(
        trajectory, positions_m=np.concatenate([trajectory.positions_m, held.astype(np.float32)], axis=1),
        body_id=np.zeros(trajectory.n_particles + n, np.int32), material_id=np.zeros(trajectory.n_particles + n, np.int32),
        alive=alive)


@pytest.fixture(scope="module")
def one_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def test_gns_statistics_training_and_rollout_ignore_rows_not_yet_born(one_thread):
    """Rows never alive change nothing: the same statistics, the same trained weights, the same forecast."""
    plain = [falling_block(seed) for seed in range(2)]
    growing = [with_unborn_rows(t) for t in plain]
    assert SceneStatistics.from_trajectories(growing, TINY) == SceneStatistics.from_trajectories(plain, TINY)
    config = dataclasses.replace(TINY, train_steps=30)
    model_plain, model_growing = train_gns(plain, config=config, seed=0), train_gns(growing, config=config, seed=0)
    assert model_growing.loss_history == model_plain.loss_history
    context = ForecastTask(growing[0], SHORT).context()
    assert context.alive is not None and not context.alive[:, -1].any()
    pred = model_growing.predict(context)
    np.testing.assert_array_equal(pred, model_plain.predict(ForecastTask(plain[0], SHORT).context()))
    assert np.abs(pred - NOZZLE).min() > 1.0  # no predicted point comes from the held rows


def test_gns_rolls_out_rows_born_in_the_context_from_their_own_velocity(one_thread):
    growing = with_unborn_rows(falling_block(0), n=4, born_at=2)
    model = train_gns([with_unborn_rows(falling_block(s), n=4, born_at=6) for s in range(2)], config=dataclasses.replace(TINY, train_steps=20))
    pred = model.predict(ForecastTask(growing, SHORT).context())  # rows born at frame 2 of 4 context frames
    assert np.isfinite(pred).all() and pred.shape == (SHORT.horizon_frames, TINY.max_particles, 3)
    with pytest.raises(ValueError, match="none exists at the last context frame"):
        context = ForecastTask(growing, SHORT).context()
        model.predict(dataclasses.replace(context, alive=np.zeros_like(context.alive)))


def test_fill_before_birth_extrapolates_a_newborns_first_velocity_backwards():
    x = np.zeros((4, 3, 3))
    x[:, 0, 0] = [0.0, 1.0, 2.0, 3.0]  # alive throughout: untouched
    x[:, 1, 0] = [9.0, 9.0, 5.0, 7.0]  # born at frame 2 (held at 9 before): velocity 2 per frame
    x[:, 2, 0] = [9.0, 9.0, 9.0, 4.0]  # born at the last frame: no velocity seen, held at its position
    alive = np.array([[1, 0, 0], [1, 0, 0], [1, 1, 0], [1, 1, 1]], bool)
    filled = fill_before_birth(x, alive)
    np.testing.assert_array_equal(filled[:, 0, 0], [0, 1, 2, 3])
    np.testing.assert_array_equal(filled[:, 1, 0], [1, 3, 5, 7])
    np.testing.assert_array_equal(filled[:, 2, 0], [4, 4, 4, 4])


class ShiftingSimulator:
    """A stand-in forward model: the observed rows alive at frame `shifted_from`, shifted along x by 1 cm per decade of
    viscosity away from `truth`; rows born later held at NOZZLE, like the observation's."""

    preset = SimpleNamespace(name="draft")

    def __init__(self, observed: Trajectory, truth: float, shifted_from: int = 0):
        self.scene_name, self.observed, self.truth, self.shifted_from = observed.scene, observed, truth, shifted_from

    def run(self, frames, *, seed, params):
        shift = 0.01 * abs(np.log10(params["snow"]["kinematic_viscosity_m2_s"] / self.truth))
        positions = self.observed.positions_m.copy()
        positions[:, self.observed.alive[self.shifted_from]] += np.float32([shift, 0.0, 0.0])
        return dataclasses.replace(self.observed, positions_m=positions[:frames], alive=self.observed.alive[:frames],
                                   frame_indices=np.arange(frames))


def test_simulation_search_compares_only_rows_that_exist():
    prior = scene_prior("Hanok")[0]
    truth = prior.from_search_coordinate(0.5)
    rng = np.random.default_rng(3)
    base = Trajectory(scene="Hanok", seed=0, quality="draft", fps_hz=24.0, parameters={"snow": {"kinematic_viscosity_m2_s": truth, "density_kg_m3": 1000.0}},
                      positions_m=(rng.random((48, 6, 3)) * 0.1).astype(np.float32), velocities_m_s=None,
                      body_id=np.zeros(6, np.int32), material_id=np.zeros(6, np.int32), body_names=("snow",),
                      material_names=("snow",), frame_indices=np.arange(48))
    observed = with_unborn_rows(base, n=3, born_at=20)
    task = InferenceTask(observed, "state-observed/1")
    assert task.observation().alive.shape == (48, 9)
    search = SimulationSearch(points=3, sweeps=1, simulator=ShiftingSimulator(observed, truth))
    result = task.evaluate(search)
    assert result.errors["overall"]["log10_relative"] == pytest.approx(0.0, abs=1e-9)
    for candidate, td in search.history:  # TD over the 6 rows alive from frame 0 only: the full shift
        shift = 0.01 * abs(np.log10(candidate["snow"]["kinematic_viscosity_m2_s"] / truth))
        assert td == pytest.approx(shift, rel=1e-4, abs=1e-7)


# ------------------------------------------------------------------------------------ the task CLI
def test_evaluate_parameters_on_ice_is_a_usage_error_that_says_why(tmp_path, capsys):
    from physgaia_env.cli import main
    from physgaia_env.tasks.prediction_files import write_parameters

    path = write_parameters(tmp_path / "p.npz", {"water": {"density_kg_m3": 1000.0}}, model="m")
    assert main(["evaluate", "parameters", str(path), "--scene", "PhysGaia/Ice-v0", "--split", "test", "--index", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert "scene 'Ice' has no parameter-inference task" in err and len(err.splitlines()) == 1


def load_leaderboard():
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("leaderboard", Path(__file__).parents[1] / "benchmarks" / "leaderboard.py")
    leaderboard = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(leaderboard)
    return leaderboard


@pytest.mark.parametrize("scene", LIQUID_SCENES)
def test_the_cli_and_the_leaderboard_list_the_liquid_scenes(scene):
    from physgaia_env.cli import resolve_scene

    assert resolve_scene(f"PhysGaia/{scene}-v0") == scene
    assert scene in load_leaderboard().SCENES


def test_the_leaderboard_table_says_why_a_row_is_missing():
    row = {"td_m": 0.0123, "auop_mean": 4.56}
    board = {"Ice": {"forecasting": {"static": row}, "not_run": {"gns": "over the time budget"}},
             "Cereal": {"not_run": {"oracle": "the simulation diverged (frame 15)", "static": "the simulation diverged (frame 15)",
                                    "simulation-search": "budget"}}}
    lines = load_leaderboard().markdown(board).splitlines()
    assert "| Ice | static | 1.23 | 4.6 | | | | |" in lines
    assert "| Ice | gns | not run: over the time budget | | | | | |" in lines
    assert any(line.startswith("| Ice | parameter inference | | | no task: its only material is inviscid water") for line in lines)
    assert "| Cereal | oracle, static | not run: the simulation diverged (frame 15) | | | | | |" in lines
    assert "| Cereal | simulation-search | | | not run: budget | | | |" in lines


def test_simulation_search_starts_where_an_emitter_has_made_particles():
    """Hanok's jets start with no particle: the search matches at the first frame holding some."""
    prior = scene_prior("Hanok")[0]
    truth = prior.from_search_coordinate(0.5)
    rng = np.random.default_rng(4)
    t = Trajectory(scene="Hanok", seed=0, quality="draft", fps_hz=24.0, parameters={"snow": {"kinematic_viscosity_m2_s": truth, "density_kg_m3": 1000.0}},
                   positions_m=(rng.random((48, 5, 3)) * 0.1).astype(np.float32), velocities_m_s=None,
                   body_id=np.zeros(5, np.int32), material_id=np.zeros(5, np.int32), body_names=("snow",),
                   material_names=("snow",), frame_indices=np.arange(48), alive=np.arange(48)[:, None] >= np.array([3, 3, 4, 9, 9]))
    search = SimulationSearch(points=3, sweeps=1, simulator=ShiftingSimulator(t, truth, shifted_from=3))
    assert InferenceTask(t, "state-observed/1").evaluate(search).errors["overall"]["log10_relative"] == pytest.approx(0.0, abs=1e-9)
    for candidate, td in search.history:  # the two rows alive at frame 3 are scored, over frames 3..47
        shift = 0.01 * abs(np.log10(candidate["snow"]["kinematic_viscosity_m2_s"] / truth))
        assert td == pytest.approx(shift, rel=1e-4, abs=1e-7)


def test_an_episode_whose_emitter_starts_empty_is_a_forecasting_ground_truth(tmp_path):
    """Hanok's jets hold no particle at frame 0; the forecast is scored from frame 2, where some exist."""
    import test_growing_data as growing_data
    from physgaia_env.tasks.protocols import ForecastProtocol

    frames = [growing_data.frame(t, alive=np.zeros(growing_data.N, bool)) if t == 0 else growing_data.frame(t)
              for t in range(growing_data.T)]
    path = growing_data.write(tmp_path / "starts_empty.h5", frames)
    protocol = ForecastProtocol("tiny", 1, start_frame=0, context_frames=2, horizon_frames=4, gives_particles=True, description="")
    task = ForecastTask.from_episode(path, protocol)
    assert not task.truth.alive[0].any()
    assert task.score(task.ground_truth(), model="truth").score.td_m == 0.0
