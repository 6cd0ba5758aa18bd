"""Numerical stability at the parameter extremes: each case must run with sane physics, or must
be refused with the error that names its cause. Never NaN, never a case that may do either."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import physgaia_env
from physgaia_env import world as world_module
from physgaia_env.quality import PRESETS
from physgaia_env.world import SimulationDivergedError, SimulationLimitError, SlowFrameWarning, World

from conftest import block_scene

gym.register_envs(physgaia_env)
FRAMES = 10  # the lowest jelly lands after ~4 frames: contact is part of every case
G = 9.81


@pytest.fixture(scope="module")
def env():
    env = gym.make(
        "PhysGaia/JellyParty-v0",
        quality="draft",
        width=16,
        height=18,
        cameras=["train_0"],
        config_overrides={"n_jellies": 2, "lowest_drop_height_m": 0.05},
    )
    yield env
    env.close()


def run_to_completion(env, params: dict) -> None:
    """Run FRAMES frames and check the physics stayed sane (else the test fails with the reason).

    Sane: every value finite; no particle more than a grid cell inside the floor (grid contact
    acts within about a cell); and no energy created: the kinetic energy never exceeds the
    potential energy released by the centre of mass's drop.
    """
    _, info = env.reset(seed=0, options={"params": {"jelly": params}})
    y0 = float(info["positions"][:, 1].mean())  # one material: equal particle masses
    dx = env.unwrapped.world.family("mpm").solver.dx
    for _ in range(FRAMES):
        _, _, _, _, info = env.step(np.zeros(3))
        positions, telemetry = info["positions"], info["telemetry"]
        assert np.isfinite(positions).all() and np.isfinite(info["velocities"]).all()
        assert positions[:, 1].min() > -dx, f"particles sank {-positions[:, 1].min():.3f} m into the floor"
        released = telemetry["mass_kg"] * G * (y0 - float(positions[:, 1].mean()))
        assert telemetry["kinetic_energy_j"] <= 1.05 * released + 1e-9, "kinetic energy created"


# E 1 kPa with nu <= 0.3 cannot carry a 20 cm jelly's own weight (strain rho g h / E ~ 1): it
# must be refused as a collapse. Every other stiffness/Poisson pair must run (nu = 0.5 through the
# capped volumetric term), up to E 1e7 Pa where the draft preset needs about 214 substeps a frame (benchmarks/bench_extremes.py).
COLLAPSE = {(1e3, 0.0), (1e3, 0.3)}


@pytest.mark.slow
@pytest.mark.parametrize("youngs_modulus_pa", [1e3, 1e5, 1e7])
@pytest.mark.parametrize("poissons_ratio", [0.0, 0.3, 0.45, 0.49, 0.5])
def test_stiffness_and_poisson_extremes(env, youngs_modulus_pa, poissons_ratio):
    params = {"youngs_modulus_pa": youngs_modulus_pa, "poissons_ratio": poissons_ratio}
    if (youngs_modulus_pa, poissons_ratio) in COLLAPSE:
        with pytest.raises(SimulationDivergedError, match=r"JellyParty', frame \d+.*collapsed.*raise youngs_modulus_pa"):
            run_to_completion(env, params)
    else:
        run_to_completion(env, params)


@pytest.mark.slow
@pytest.mark.parametrize("viscosity", [0.0, 10.0, 1e3])
def test_viscosities_up_to_1e3_pa_s_run(env, viscosity):
    run_to_completion(env, {"shear_viscosity_pa_s": viscosity, "bulk_viscosity_pa_s": viscosity})


def test_a_viscosity_of_1e6_pa_s_is_refused_before_it_runs(env):
    """Explicit viscosity at dt ~ rho dx^2 / (6 eta) would need ~6e5 substeps a frame."""
    env.reset(seed=0, options={"params": {"jelly": {"shear_viscosity_pa_s": 1e6, "bulk_viscosity_pa_s": 1e6}}})
    with pytest.raises(SimulationLimitError, match=r"frame 1 .*substeps per frame.*Fix: explicit viscosity") as error:
        env.step(np.zeros(3))
    assert "already the coarsest preset" in str(error.value)  # no coarser preset to advise at draft


def test_the_paper_parameters_run(env):
    run_to_completion(env, {"youngs_modulus_pa": 8e4, "poissons_ratio": 0.45})


def test_the_substep_limit_names_the_action_when_a_push_causes_it():
    scene = block_scene(youngs_modulus_pa=1e4)
    world = World(scene, PRESETS["default"])
    world.reset(scene, seed=0)
    max_accel = scene.actuators[0].max_accel_m_s2
    with pytest.raises(SimulationLimitError, match="reduce the action") as error:
        world.advance(np.array([1e6 / max_accel, 0.0, 0.0]))  # a 1e6 m/s^2 push
    message = str(error.value)
    assert "youngs_modulus_pa" not in message and "quality='draft'" in message


def test_a_frame_estimated_to_take_long_warns_before_it_runs(monkeypatch):
    scene = block_scene(youngs_modulus_pa=1e4)
    world = World(scene, PRESETS["draft"])
    world.reset(scene, seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", SlowFrameWarning)
        world.advance(np.zeros(3))  # ordinary frames do not warn
        monkeypatch.setattr(world_module, "SLOW_FRAME_WARNING_S", 0.0)
        with pytest.raises(SlowFrameWarning, match=r"frame 2 .* needs \d+ substeps for \d+ particles: about \d+ s"):
            world.advance(np.zeros(3))
    assert world.frame == 1  # warned before simulating


def test_a_push_bound_above_1000_m_s2_is_refused_naming_the_range():
    from physgaia_env.scene import BodyForce, SceneError

    with pytest.raises(SceneError, match=r"max_accel_m_s2 = 10000.0 must be in \(0, 1000\] m/s\^2: pass a value in that range"):
        BodyForce("push", "jelly_0", max_accel_m_s2=1e4)
    assert BodyForce("push", "jelly_0", max_accel_m_s2=1e3).max_accel_m_s2 == 1e3
