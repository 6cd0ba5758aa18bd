"""Numerical stability at the parameter extremes: finite values or a clear error, never NaN."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import physgaia_env
from physgaia_env.world import SimulationError

gym.register_envs(physgaia_env)
FRAMES = 10  # the lowest jelly lands after ~4 frames: contact is part of every case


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


def run_case(env, params: dict) -> str:
    """'ok' if every frame is finite, else the SimulationError message (checked by the caller)."""
    obs, info = env.reset(seed=0, options={"params": {"jelly": params}})
    try:
        for _ in range(FRAMES):
            obs, _, _, _, info = env.step(np.zeros(3))
            assert np.isfinite(info["positions"]).all() and np.isfinite(info["velocities"]).all()
            assert np.isfinite(info["telemetry"]["kinetic_energy_j"])
    except SimulationError as error:
        return str(error)
    return "ok"


@pytest.mark.slow
@pytest.mark.parametrize("youngs_modulus_pa", [1e3, 1e5, 1e7])
@pytest.mark.parametrize("poissons_ratio", [0.0, 0.3, 0.45, 0.49, 0.5])
def test_stiffness_and_poisson_extremes(env, youngs_modulus_pa, poissons_ratio):
    outcome = run_case(env, {"youngs_modulus_pa": youngs_modulus_pa, "poissons_ratio": poissons_ratio})
    if outcome != "ok":
        assert "JellyParty" in outcome and "frame" in outcome and ("lower" in outcome or "quality" in outcome), outcome


@pytest.mark.slow
@pytest.mark.parametrize("viscosity", [0.0, 10.0, 1e3, 1e6])
def test_viscosity_extremes(env, viscosity):
    outcome = run_case(env, {"shear_viscosity_pa_s": viscosity, "bulk_viscosity_pa_s": viscosity})
    if outcome != "ok":
        assert "JellyParty" in outcome and "substeps" in outcome and "viscosity" in outcome, outcome
    if viscosity == 1e6:  # explicit viscosity at dt ~ rho dx^2 / (6 eta) is impractical: must be refused
        assert outcome != "ok"


def test_paper_parameters_run_without_error(env):
    assert run_case(env, {"youngs_modulus_pa": 8e4, "poissons_ratio": 0.45}) == "ok"
