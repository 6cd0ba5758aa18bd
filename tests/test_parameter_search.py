"""The simulation search's per-material objective, on synthetic observations (stand-in forward models, no solver)."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from physgaia_env.tasks.baselines import SimulationSearch
from physgaia_env.tasks.baselines.parameter_search import (ALL_PARTICLES, EARLIER_SCHEDULES, NO_RESWEEP, ONE_RESWEEP,
                                                           SCHEDULE, objective_bodies, objective_scores)
from physgaia_env.tasks.inference import InferenceTask, scene_prior
from physgaia_env.tasks.metrics import trajectory_distance
from physgaia_env.tasks.rollout import Trajectory

FRAMES = 48  # state-observed/1 observes frames 0..47


def lattice(n: int, origin: float) -> np.ndarray:
    """`n` points 10 cm apart along z from (origin, 0, 0): far enough that a shift of a few cm keeps each match."""
    points = np.zeros((n, 3), np.float32)
    points[:, 0] = origin
    points[:, 2] = 0.1 * np.arange(n)
    return points


def trajectory(scene: str, parameters: dict, bodies: list[tuple[str, str, np.ndarray]], *, alive=None) -> Trajectory:
    """A still trajectory of the given (body, material, points) for FRAMES frames."""
    materials = tuple(sorted({m for _, m, _ in bodies}))
    points = np.concatenate([p for _, _, p in bodies])
    body_id = np.concatenate([np.full(len(p), i, np.int32) for i, (_, _, p) in enumerate(bodies)])
    material_id = np.concatenate([np.full(len(p), materials.index(m), np.int32) for _, m, p in bodies])
    return Trajectory(scene=scene, seed=0, quality="draft", fps_hz=24.0, parameters=parameters,
                      positions_m=np.repeat(points[None], FRAMES, axis=0), velocities_m_s=None, body_id=body_id,
                      material_id=material_id, body_names=tuple(b for b, _, _ in bodies), material_names=materials,
                      frame_indices=np.arange(FRAMES), alive=alive)


def decades(a: float, b: float) -> float:
    return abs(float(np.log10(a / b)))


# --------------------------------------------------------------------------- Pancake: few honey points, many pancake points
PANCAKE = {p.key: p for p in scene_prior("Pancake")}
HONEY, E, NU = (PANCAKE[k] for k in ("honey.shear_viscosity_pa_s", "pancake.youngs_modulus_pa", "pancake.poissons_ratio"))
TRUTH = {"honey": {HONEY.parameter: HONEY.from_search_coordinate(0.25)},
         "pancake": {E.parameter: E.from_search_coordinate(0.75), NU.parameter: NU.from_search_coordinate(0.25)}}
WRONG_HONEY = HONEY.from_search_coordinate(1.0)  # where the pancakes' (sampling) noise is least


class PancakeStandIn:
    """The honey's 4 points move 1 cm per decade of viscosity error. The 80 pancake points move with E and nu's
    errors and, by 1 mm per decade, with the honey's distance from WRONG_HONEY: a weak pull on many points that
    misleads an all-particle TD, as the resting pancakes' sampling noise did on the real scene."""

    preset = SimpleNamespace(name="draft")
    scene_name = "Pancake"

    def __init__(self, observed: Trajectory):
        self.observed = observed
        self.runs: list[Trajectory] = []

    def run(self, frames, *, seed, params):
        honey, pancake = params["honey"][HONEY.parameter], params["pancake"]
        positions = self.observed.positions_m.copy()
        is_honey = self.observed.material_id == self.observed.material_names.index("honey")
        positions[:, is_honey, 0] += 0.01 * decades(honey, TRUTH["honey"][HONEY.parameter])
        positions[:, ~is_honey, 1] += (0.001 * decades(honey, WRONG_HONEY)
                                       + 0.01 * decades(pancake[E.parameter], TRUTH["pancake"][E.parameter])
                                       + 0.05 * abs(pancake[NU.parameter] - TRUTH["pancake"][NU.parameter]))
        run = dataclasses.replace(self.observed, positions_m=positions[:frames], frame_indices=np.arange(frames),
                                  parameters=params)
        self.runs.append(run)
        return run


def pancake_observation() -> Trajectory:
    parameters = {"honey": {**TRUTH["honey"], "density_kg_m3": 1400.0},
                  "pancake": {**TRUTH["pancake"], "density_kg_m3": 500.0}}
    return trajectory("Pancake", parameters, [("pancake_0", "pancake", lattice(40, 0.0)), ("pancake_1", "pancake", lattice(40, 1.0)),
                                              ("honey", "honey", lattice(4, 2.0))])


def test_the_per_material_objective_finds_the_honey_where_the_all_particle_td_is_misled():
    observed = pancake_observation()
    task = InferenceTask(observed, "state-observed/1")
    stand_in = PancakeStandIn(observed)
    search = SimulationSearch(points=5, sweeps=1, simulator=stand_in)
    result = task.evaluate(search)
    for material, entries in result.errors["per_parameter"].items():
        for name, entry in entries.items():
            assert entry["error"] == pytest.approx(0.0, abs=1e-9), (material, name)
    # the honey sweep (the first 5 runs): the all-particle TD would have chosen the band's top
    all_particle = [trajectory_distance(run.positions_m, observed.positions_m) for run in stand_in.runs[:5]]
    picked = stand_in.runs[int(np.argmin(all_particle))].parameters["honey"][HONEY.parameter]
    assert picked == pytest.approx(WRONG_HONEY)
    for (candidate, score), run in zip(search.history[:5], stand_in.runs[:5]):  # scored on the honey's points only
        assert score == pytest.approx(0.01 * decades(candidate["honey"][HONEY.parameter], TRUTH["honey"][HONEY.parameter]), rel=1e-4, abs=1e-7)


def test_the_parameters_of_one_material_share_its_bodies_and_the_objective_is_said():
    observation = InferenceTask(pancake_observation(), "state-observed/1").observation()
    assert objective_bodies(observation, HONEY) == ("honey",)
    assert objective_bodies(observation, E) == objective_bodies(observation, NU) == ("pancake_0", "pancake_1")
    assert SimulationSearch.objective == "per-material"


# --------------------------------------------------------------------------- aggregation and matching inside a body
def flags(points_small: np.ndarray, points_big: np.ndarray) -> Trajectory:
    bend = scene_prior("Flags")[0].centre
    parameters = {"flag_small": {"bend_stiffness_nm": bend}, "flag_big": {"bend_stiffness_nm": bend}}
    return trajectory("Flags", parameters, [("flag_small", "flag_small", points_small), ("flag_big", "flag_big", points_big)])


def test_bodies_of_a_material_count_equally_whatever_their_point_counts():
    # Pancake's pancakes: a 30-point body 2 cm off and a 3-point body 8 cm off average to 5 cm, not to
    # the point-weighted 2.5 cm
    truth = pancake_observation()
    observed = dataclasses.replace(truth, positions_m=truth.positions_m.copy())
    obs = InferenceTask(observed, "state-observed/1").observation()
    run = dataclasses.replace(truth, positions_m=truth.positions_m.copy())
    b0, b1 = (np.flatnonzero(truth.body_id == i) for i in (0, 1))
    run.positions_m[:, b0[:30], 1] += 0.02
    keep = np.concatenate([b0[:30], b1[:3], np.flatnonzero(truth.body_id == 2)])  # 30 and 3 points
    run = dataclasses.replace(run, positions_m=run.positions_m[:, keep], body_id=run.body_id[keep], material_id=run.material_id[keep])
    run.positions_m[:, 30:33, 1] += 0.08
    bodies = objective_bodies(obs, E)
    assert objective_scores(obs, run, [bodies])[bodies] == pytest.approx(0.05, rel=1e-5)


def test_a_body_is_matched_inside_itself_not_to_a_neighbour_of_another_material():
    """The simulated small flag lies where the big one is observed: the all-particle TD sees a perfect match,
    the per-material objective sees each flag 1 m off."""
    observed = flags(lattice(5, 0.0), lattice(5, 1.0))
    simulated = flags(lattice(5, 1.0), lattice(5, 0.0))
    obs = InferenceTask(observed, "state-observed/1").observation()
    small = objective_bodies(obs, scene_prior("Flags")[0])
    assert small == ("flag_small",)
    scores = objective_scores(obs, simulated, [small, ALL_PARTICLES])
    assert scores[ALL_PARTICLES] == pytest.approx(0.0, abs=1e-9)
    assert scores[small] == pytest.approx(1.0, rel=1e-6)


def test_a_parameter_of_no_body_keeps_the_all_particle_objective():
    """Pisa's wind is a scene-level parameter: it is scored on every point."""
    buoyancy, wind = scene_prior("Pisa")
    parameters = {"smoke": {"buoyancy_m_s2_k": buoyancy.centre}, "wind": {"speed_m_s": wind.centre}}
    observed = trajectory("Pisa", parameters, [("smoke", "smoke", lattice(6, 0.0))])
    obs = InferenceTask(observed, "state-observed/1").observation()
    assert objective_bodies(obs, wind) is ALL_PARTICLES
    assert objective_bodies(obs, buoyancy) == ("smoke",)
    run = dataclasses.replace(observed, positions_m=observed.positions_m + np.float32([0.0, 0.03, 0.0]))
    assert objective_scores(obs, run, [ALL_PARTICLES])[ALL_PARTICLES] == pytest.approx(0.03, rel=1e-5)


# --------------------------------------------------------------------------- growing point sets
def test_a_growing_body_is_scored_from_its_first_points_and_an_unborn_one_is_left_out():
    """Falling-like: smoke tracers born at frame 10 beside a body alive throughout; a third body of the same
    material is never born in the observed frames and says nothing."""
    bend = scene_prior("Flags")[0].centre
    parameters = {"flag_small": {"bend_stiffness_nm": bend}, "flag_big": {"bend_stiffness_nm": bend}}
    bodies = [("flag_small", "flag_small", lattice(4, 0.0)), ("flag_big", "flag_big", lattice(4, 1.0)),
              ("extra", "flag_big", lattice(4, 2.0))]
    alive = np.ones((FRAMES, 12), bool)
    alive[:10, 4:8] = False  # flag_big born at frame 10
    alive[:, 8:] = False  # extra: never
    observed = trajectory("Flags", parameters, bodies, alive=alive)
    run = dataclasses.replace(observed, positions_m=observed.positions_m.copy())
    run.positions_m[:10, 4:8] += np.float32([0.0, 0.5, 0.0])  # before birth: never compared
    run.positions_m[10:, 4:8] += np.float32([0.0, 0.04, 0.0])
    run.positions_m[:, 8:] += np.float32([0.0, 0.5, 0.0])
    obs = InferenceTask(observed, "state-observed/1").observation()
    big = objective_bodies(obs, scene_prior("Flags")[1])
    assert big == ("flag_big", "extra")
    assert objective_scores(obs, run, [big])[big] == pytest.approx(0.04, rel=1e-5)
    never = dataclasses.replace(obs, alive=np.where(np.arange(12) >= 4, False, alive))
    with pytest.raises(ValueError, match="holds particles of flag_big, extra in both"):
        objective_scores(never, run, [big])


# --------------------------------------------------------------------------- the sweep schedule
SMALL, BIG = scene_prior("Flags")
COUPLED_TRUTH = (0.25, 0.75)  # search coordinates of flag_small's and flag_big's bend stiffness


class CoupledFlagsStandIn:
    """flag_small's points move 1 cm per unit of search coordinate from a best value that depends on flag_big's:
    t_small - 3 (c_big - t_big) for the true coordinates `truth` = (t_small, t_big); with the default
    truth and flag_big at the prior's centre (0.5) that is the band's top. flag_big's points move with its
    own error only. A trap for a parameter swept while the other is still far off."""

    preset = SimpleNamespace(name="draft")
    scene_name = "Flags"

    def __init__(self, observed: Trajectory, truth: tuple[float, float] = COUPLED_TRUTH):
        self.observed, self.truth = observed, truth
        self.runs: list[Trajectory] = []

    def run(self, frames, *, seed, params):
        c_small = SMALL.search_coordinate(params["flag_small"][SMALL.parameter])
        c_big = BIG.search_coordinate(params["flag_big"][BIG.parameter])
        positions = self.observed.positions_m.copy()
        small = self.observed.body_id == 0
        positions[:, small, 1] += 0.01 * abs(c_small - (self.truth[0] - 3.0 * (c_big - self.truth[1])))
        positions[:, ~small, 1] += 0.01 * abs(c_big - self.truth[1])
        run = dataclasses.replace(self.observed, positions_m=positions[:frames], frame_indices=np.arange(frames),
                                  parameters=params)
        self.runs.append(run)
        return run


def coupled_flags(truth: tuple[float, float] = COUPLED_TRUTH) -> Trajectory:
    parameters = {"flag_small": {SMALL.parameter: SMALL.from_search_coordinate(truth[0])},
                  "flag_big": {BIG.parameter: BIG.from_search_coordinate(truth[1])}}
    return trajectory("Flags", parameters, [("flag_small", "flag_small", lattice(5, 0.0)), ("flag_big", "flag_big", lattice(5, 1.0))])


def test_the_full_band_re_sweep_leaves_the_value_a_parameter_took_while_the_other_was_off():
    observed = coupled_flags()
    task = InferenceTask(observed, "state-observed/1")
    search = SimulationSearch(points=5, sweeps=2, simulator=CoupledFlagsStandIn(observed))
    errors = task.evaluate(search).errors["per_parameter"]
    assert errors["flag_small"][SMALL.parameter]["error"] == pytest.approx(0.0, abs=1e-9)
    assert errors["flag_big"][BIG.parameter]["error"] == pytest.approx(0.0, abs=1e-9)
    points, sweeps, n = 5, 2, 2
    assert len(search.history) <= n * (points + 2 * sweeps) + n * (2 * points - 1)
    # without it: flag_small, swept first with flag_big at the centre, goes to the band's top; refining
    # with the neighbours only moves it one half-step down
    plain = SimulationSearch(points=5, sweeps=2, schedule=NO_RESWEEP, simulator=CoupledFlagsStandIn(observed))
    predicted = plain.predict(task.observation())["flag_small"][SMALL.parameter]
    assert SMALL.search_coordinate(predicted) == pytest.approx(0.875)


def test_the_re_sweep_after_the_refinements_follows_a_partner_that_moved_in_them():
    """flag_big's true coordinate (0.625) lies between the full band's points (5: spacing 0.25), so only the
    refinement finds it; flag_small's best value moves with it, by three times as much (Pancake's honey and nu)."""
    truth = (0.25, 0.625)
    observed = coupled_flags(truth)
    task = InferenceTask(observed, "state-observed/1")
    search = SimulationSearch(points=5, sweeps=2, simulator=CoupledFlagsStandIn(observed, truth))
    predicted = search.predict(task.observation())
    assert SMALL.search_coordinate(predicted["flag_small"][SMALL.parameter]) == pytest.approx(truth[0])
    assert BIG.search_coordinate(predicted["flag_big"][BIG.parameter]) == pytest.approx(truth[1])
    points, sweeps, n = 5, 2, 2
    assert len(search.history) <= n * (points + 2 * sweeps) + n * (2 * points - 1)
    # without it flag_small keeps the value it took while flag_big was at a grid point
    earlier = SimulationSearch(points=5, sweeps=2, schedule=ONE_RESWEEP,
                               simulator=CoupledFlagsStandIn(observed, truth))
    predicted = earlier.predict(task.observation())
    assert SMALL.search_coordinate(predicted["flag_small"][SMALL.parameter]) == pytest.approx(0.625)
    assert BIG.search_coordinate(predicted["flag_big"][BIG.parameter]) == pytest.approx(truth[1])


def test_an_unknown_schedule_is_refused_with_the_known_ones():
    with pytest.raises(ValueError, match="unknown sweep schedule 'full band'; known: "):
        SimulationSearch(schedule="full band")


def test_a_one_parameter_search_is_the_plain_one_and_simulates_no_candidate_twice():
    (bend,) = scene_prior("SingleFlag")
    observed = trajectory("SingleFlag", {"flag": {bend.parameter: bend.from_search_coordinate(0.3)}},
                          [("flag", "flag", lattice(5, 0.0))])

    class Shift:
        preset = SimpleNamespace(name="draft")
        scene_name = "SingleFlag"

        def run(self, frames, *, seed, params):
            c = bend.search_coordinate(params["flag"][bend.parameter])
            positions = observed.positions_m.copy()
            positions[..., 1] += 0.01 * abs(c - 0.3)
            return dataclasses.replace(observed, positions_m=positions[:frames], frame_indices=np.arange(frames), parameters=params)

    task = InferenceTask(observed, "state-observed/1")
    runs = {}
    for schedule in (SCHEDULE, *EARLIER_SCHEDULES):
        search = SimulationSearch(points=5, sweeps=3, schedule=schedule, simulator=Shift())
        runs[schedule] = (search.predict(task.observation()), [c for c, _ in search.history])
    assert all(run == runs[SCHEDULE] for run in runs.values())
    keys = [bend.search_coordinate(c["flag"][bend.parameter]) for c in runs[SCHEDULE][1]]
    assert len(keys) == len(set(keys)) == 5 + 2 * 2


# --------------------------------------------------------------------------- the leaderboard says which objective made a row
def test_the_leaderboard_names_the_objective_of_a_search_row_made_by_another_one():
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("leaderboard", Path(__file__).parents[1] / "benchmarks" / "leaderboard.py")
    leaderboard = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(leaderboard)
    def errors(*parameters):  # a row's errors; its first result names the parameters it inferred
        per_parameter = {"body": {p: {} for p in parameters}}
        return {"test": {"log10_relative": 0.1, "absolute": 0.02, "results": [{"metrics": {"per_parameter": per_parameter}}]},
                "ood": {"log10_relative": 1.3, "absolute": None}}

    two, one = errors("youngs_modulus_pa", "poissons_ratio"), errors("density_kg_m3")
    current = {"objective": SimulationSearch.objective, "schedule": SCHEDULE}
    board = {"Pancake": {"inference": {"prior-centre": two, "simulation-search": {**current, "objective": "all-particle", **two}}},
             "Flags": {"inference": {"simulation-search": {**current, **two}}},
             "Basin": {"inference": {"simulation-search": {"objective": SimulationSearch.objective, **two}}},
             "Cow": {"inference": {"simulation-search": {**current, "schedule": ONE_RESWEEP, **two}}},
             "Ship": {"inference": {"simulation-search": {**current, "schedule": ONE_RESWEEP, **one}}}}
    lines = leaderboard.markdown(board).splitlines()
    assert "| Pancake | prior-centre | | | 0.100 | 0.020 | 1.300 | - |" in lines
    assert "| Pancake | simulation-search (all-particle objective) | | | 0.100 | 0.020 | 1.300 | - |" in lines
    assert "| Flags | simulation-search | | | 0.100 | 0.020 | 1.300 | - |" in lines
    assert "| Basin | simulation-search (no re-sweep) | | | 0.100 | 0.020 | 1.300 | - |" in lines
    assert "| Cow | simulation-search (no re-sweep after the refinements) | | | 0.100 | 0.020 | 1.300 | - |" in lines
    assert "| Ship | simulation-search | | | 0.100 | 0.020 | 1.300 | - |" in lines  # one parameter: every schedule is the same
