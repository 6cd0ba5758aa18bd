"""A frame that fails its time step is rerun from its start with more substeps (`World`).

The rerun logic on a stand-in family (which fails below a given substep count), then the case
that needed it: Cereal's heavy loops at draft, whose frame 11 moved liquid particles 2.16 cells
in one substep and stopped the episode before the rerun existed.
"""

from __future__ import annotations

import numpy as np
import pytest

from physgaia_env.quality import PRESETS
from physgaia_env.scenes import load_scene
from physgaia_env.solvers.common import TimeStepError
from physgaia_env.tasks.rollout import particle_seed
from physgaia_env.world import TIME_STEP_FACTORS, SimulationDivergedError, SlowFrameWarning, World


class SteppedFamily:
    """Fails its time step with fewer than `needs` substeps; every attempt adds 1 to its state."""

    name = "stepped"
    points_name = "points"
    work_per_substep = 1
    limiting_term = "motion"

    def __init__(self, needs: int, retries_time_step: bool = True):
        self.needs, self.retries_time_step = needs, retries_time_step
        self.state, self.attempts, self.factors, self.restores = 0.0, [], [], 0

    def set_forcing(self, forcing) -> None:
        pass

    def substeps_for_frame(self, frame_dt: float) -> int:
        return 3

    def advance(self, frame_dt: float, substeps: int, time_step_factor: int = 1) -> dict:
        self.attempts.append(substeps)
        self.factors.append(time_step_factor)
        self.state += 1.0
        if substeps < self.needs:
            raise TimeStepError("particles moved 2.5 cells in one substep (limit 2)")
        return {"substeps": substeps}

    def get_state(self) -> dict:
        return {"stepped/x": np.array([self.state])}

    def set_state(self, arrays: dict) -> None:
        self.state = float(arrays["stepped/x"][0])
        self.restores += 1

    def likely_cause(self) -> str:
        return "likely cause: too fast"

    def advice(self, cause: str) -> str:
        return "go slower"

    def telemetry(self, stats) -> dict:
        return dict(stats or {})


def world_with(family) -> World:
    """A draft JellyParty world whose families are replaced by `family` (its forcing stays real)."""
    scene = load_scene("JellyParty")
    world = World(scene, PRESETS["draft"])
    world.families = (family,)
    return world


def test_a_failed_frame_is_restored_and_rerun_with_twice_the_substeps():
    family = SteppedFamily(needs=6)
    world = world_with(family)
    world.advance(np.zeros(world.scene.action_size))
    assert family.attempts == [3, 6] and family.factors == [1, 2] and family.restores == 1
    assert family.state == 1.0  # only the successful attempt's work remains
    assert world.time_step_retries == {"stepped": 1} and world.frame == 1
    assert world.telemetry() == {"substeps": 6, "time_step_retries": 1}
    world.advance(np.zeros(world.scene.action_size))
    assert world.time_step_retries == {"stepped": 1} and family.attempts[2:] == [3, 6]


def test_a_frame_failing_at_every_factor_raises_naming_the_reruns():
    family = SteppedFamily(needs=100)
    world = world_with(family)
    with pytest.raises(SimulationDivergedError, match=r"moved 2\.5 cells .* also when rerun from the frame's start "
                                                      r"with 2x and 4x the substeps; likely cause: too fast"):
        world.advance(np.zeros(world.scene.action_size))
    assert family.attempts == [3 * f for f in TIME_STEP_FACTORS] and family.factors == list(TIME_STEP_FACTORS)
    assert world.frame == 0


def test_a_family_without_checkpoints_is_not_rerun():
    family = SteppedFamily(needs=6, retries_time_step=False)
    world = world_with(family)
    with pytest.raises(SimulationDivergedError) as error:
        world.advance(np.zeros(world.scene.action_size))
    assert family.attempts == [3] and family.restores == 0 and "rerun" not in str(error.value)
    assert "time_step_retries" not in world.telemetry()


def test_cereals_heavy_loops_at_draft_rerun_frame_11_and_go_on():
    """Loops at 1947 kg/m^3 (a simulation-search candidate on the OOD episode) with its seed: frame 11
    moved particles 2.16 cells in a substep. Rerun with twice the substeps it stays under 0.6 cells,
    and the rerun is exactly that frame from its start with twice the substeps and half the volume
    correction per substep."""
    scene = load_scene("Cereal").with_parameters({"cereal": {"density_kg_m3": 1947.0508890933613}})
    world = World(scene, PRESETS["draft"])
    world.reset(scene, particle_seed(300000))
    action = np.zeros(scene.action_size)
    for _ in range(10):
        world.advance(action)
        assert world.time_step_retries == {"flip": 0}
    start = world.get_state()
    world.advance(action)
    liquid = world.telemetry()  # one family: its keys at the top
    assert world.time_step_retries == {"flip": 1} and liquid["time_step_retries"] == 1
    assert liquid["substeps"] >= 2 * 5 and liquid["max_cfl"] < 0.6
    after = world.snapshot().positions_m
    assert np.isfinite(after).all()
    # the rerun is the frame from its exact start with twice the substeps, nothing of the failed try left
    world.set_state(start)
    family = world.families[0]
    family.advance(scene.frame_dt_s, 2 * family.substeps_for_frame(scene.frame_dt_s), time_step_factor=2)
    np.testing.assert_array_equal(world.snapshot().positions_m, after)


def test_the_slow_frame_warning_points_at_the_caller_of_advance():
    family = SteppedFamily(needs=1)
    family.work_per_substep = 10**12  # hours at any throughput
    world = world_with(family)
    with pytest.warns(SlowFrameWarning) as record:
        world.advance(np.zeros(world.scene.action_size))
    assert record[0].filename == __file__
