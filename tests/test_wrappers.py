"""physgaia_env.wrappers: exact spaces, a fixed particle subset, camera selection."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import physgaia_env
from physgaia_env.wrappers import ParticleObservation, SelectCameras

gym.register_envs(physgaia_env)
ZERO = np.zeros(3, np.float32)  # JellyParty: one BodyForce


@pytest.fixture(scope="module")
def env():
    env = gym.make("PhysGaia/JellyParty-v0", quality="draft", width=16, height=16, observations=("rgb", "mask"))
    yield env
    env.close()


def test_particle_observation_space_is_exact(env):
    wrapped = ParticleObservation(env, subsample=100, seed=1)
    n_materials = len(env.unwrapped.material_names)
    vector = spaces.Box(-np.inf, np.inf, (100, 3), np.float32)
    expected = {"positions": vector, "velocities": vector, "material_id": spaces.Box(0, n_materials - 1, (100,), np.int32)}
    assert wrapped.observation_space == spaces.Dict(expected)
    obs, _ = wrapped.reset(seed=0)
    assert wrapped.observation_space.contains(obs)


def test_particle_subset_is_fixed_and_matches_info(env):
    wrapped = ParticleObservation(env, subsample=200, seed=7)
    indices = wrapped.particle_indices.copy()
    assert len(np.unique(indices)) == 200 and np.all(np.diff(indices) > 0)
    obs, info = wrapped.reset(seed=0)
    for _ in range(2):
        np.testing.assert_array_equal(obs["positions"], info["positions"][indices])
        np.testing.assert_array_equal(obs["velocities"], info["velocities"][indices])
        np.testing.assert_array_equal(obs["material_id"], info["material_id"][indices])
        obs, _, _, _, info = wrapped.step(ZERO)
        assert wrapped.observation_space.contains(obs)
    np.testing.assert_array_equal(wrapped.particle_indices, indices)
    np.testing.assert_array_equal(ParticleObservation(env, subsample=200, seed=7).particle_indices, indices)
    assert not np.array_equal(ParticleObservation(env, subsample=200, seed=8).particle_indices, indices)


def test_particle_observation_all_particles_without_velocities(env):
    wrapped = ParticleObservation(env, include_velocities=False)
    obs, info = wrapped.reset(seed=0)
    assert sorted(obs) == ["material_id", "positions"]
    np.testing.assert_array_equal(obs["positions"], info["positions"])
    assert wrapped.observation_space.contains(obs)


@pytest.mark.parametrize("subsample", [0, 10**9, 2.5, True])
def test_particle_observation_rejects_bad_subsample(env, subsample):
    with pytest.raises(ValueError, match="subsample"):
        ParticleObservation(env, subsample=subsample)


def test_particle_observation_needs_a_physgaia_env():
    with pytest.raises(TypeError, match="PhysGaia"):
        ParticleObservation(gym.make("CartPole-v1"))


def test_select_cameras_keeps_only_those(env):
    wrapped = SelectCameras(env, ["test_2", "train_0"])
    for kind in ("rgb", "mask"):
        assert set(wrapped.observation_space[kind].keys()) == {"train_0", "test_2"}
        assert wrapped.observation_space[kind]["train_0"] == env.observation_space[kind]["train_0"]
    obs, _ = wrapped.reset(seed=0)
    assert {kind: set(images) for kind, images in obs.items()} == {"rgb": {"train_0", "test_2"}, "mask": {"train_0", "test_2"}}
    assert wrapped.observation_space.contains(obs)
    obs, *_ = wrapped.step(ZERO)
    assert wrapped.observation_space.contains(obs)


def test_select_cameras_rejects_unknown_and_accepts_one_name(env):
    with pytest.raises(ValueError, match="available"):
        SelectCameras(env, ["train_0", "train_9"])
    assert set(SelectCameras(env, "test_1").observation_space["rgb"].keys()) == {"test_1"}
    with pytest.raises(TypeError):
        SelectCameras(ParticleObservation(env), ["train_0"])


def test_importing_the_wrappers_starts_no_simulator():
    import subprocess
    import sys

    code = (
        "import sys; import physgaia_env.wrappers; from physgaia_env.wrappers import *; "
        "print([m for m in ('taichi', 'mujoco', 'torch') if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["[]"]
