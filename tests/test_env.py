"""The Gymnasium envs: check_env for every id, determinism, counterfactuals, bad input."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from conftest import run_pythons
from gymnasium.utils.env_checker import check_env

import physgaia_env
from physgaia_env.config import ConfigError
from physgaia_env.materials import ParameterError
from physgaia_env.scene import SceneError
from physgaia_env.scenes import SCENES

gym.register_envs(physgaia_env)
SMALL = dict(quality="draft", width=32, height=36)


@pytest.fixture(scope="module")
def jelly_env():
    env = gym.make("PhysGaia/JellyParty-v0", observations=("rgb", "depth", "mask"), **SMALL)
    yield env
    env.close()


def test_only_implemented_scenes_are_registered():
    registered = {env_id for env_id in gym.registry if env_id.startswith("PhysGaia/")}
    assert registered == set(physgaia_env.ENV_IDS) == {f"PhysGaia/{name}-v0" for name in SCENES}


def test_import_is_light():
    package = "import sys, physgaia_env; print('taichi' in sys.modules, 'mujoco' in sys.modules, 'torch' in sys.modules)"
    # a scene description is solver-agnostic: building one starts no simulator either
    scene = "import sys; from physgaia_env.scenes import load_scene; load_scene('Cow'); print('taichi' in sys.modules)"
    imported, described = run_pythons(["-c", package], ["-c", scene])
    for out in (imported, described):
        assert out.returncode == 0, out.stderr[-2000:]
    assert imported.stdout.split() == ["False", "False", "False"]
    assert described.stdout.split() == ["False"]


@pytest.mark.parametrize("env_id", physgaia_env.ENV_IDS)
def test_check_env_passes(env_id):
    env = gym.make(env_id, render_mode="rgb_array", **SMALL)
    check_env(env.unwrapped, skip_render_check=False)
    obs, info = env.reset(seed=3)
    n = info["positions"].shape[0]
    assert info["positions"].dtype == np.float32 and info["positions"].shape == (n, 3)
    assert info["body_id"].shape == info["material_id"].shape == (n,)
    assert set(info["cameras"]) == set(env.unwrapped.scene.camera_rig.camera_names)
    obs, reward, terminated, truncated, info = env.step(np.zeros(env.action_space.shape))
    assert np.isfinite(info["positions"]).all()
    assert info["telemetry"]["substeps"] >= 1
    assert env.render().shape == (36, 32, 3)
    env.close()


def rollout(env, seed: int, steps: int, params=None) -> np.ndarray:
    env.reset(seed=seed, options={"params": params} if params else None)
    for _ in range(steps):
        *_, info = env.step(np.zeros(env.action_space.shape))
    return info["positions"]


def test_same_seed_same_trajectory_bit_for_bit(jelly_env):
    a = rollout(jelly_env, seed=7, steps=4)
    b = rollout(jelly_env, seed=7, steps=4)
    c = rollout(jelly_env, seed=8, steps=4)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_two_envs_agree_bit_for_bit():
    first = gym.make("PhysGaia/JellyParty-v0", **SMALL)
    second = gym.make("PhysGaia/JellyParty-v0", **SMALL)
    assert np.array_equal(rollout(first, 5, 3), rollout(second, 5, 3))
    first.close()  # their simulations go to the pool: later tests of this configuration skip the build
    second.close()


def test_counterfactual_parameter_change_changes_only_what_it_should(jelly_env):
    base = rollout(jelly_env, seed=1, steps=8)
    stiff = rollout(jelly_env, seed=1, steps=8, params={"jelly": {"youngs_modulus_pa": 8e5}})
    *_, info = jelly_env.step(np.zeros(3))
    assert info["parameters"]["jelly"]["youngs_modulus_pa"] == 8e5
    assert not np.array_equal(base, stiff)
    again = rollout(jelly_env, seed=1, steps=8)  # the override lasts one episode
    assert np.array_equal(base, again)


def test_checkpoint_restore_reproduces_the_branch(jelly_env):
    jelly_env.reset(seed=2)
    for _ in range(3):
        jelly_env.step(np.zeros(3))
    state = jelly_env.unwrapped.get_state()
    push = np.array([1.0, 0.0, 0.0])
    for _ in range(3):
        *_, pushed = jelly_env.step(push)
    jelly_env.unwrapped.set_state(state)
    for _ in range(3):
        *_, again = jelly_env.step(push)
    assert np.array_equal(pushed["positions"], again["positions"])


def test_action_moves_the_pushed_body():
    env = gym.make("PhysGaia/JellyParty-v0", config_overrides={"n_jellies": 2, "base_radius_m": 0.3}, **SMALL)
    still = rollout(env, seed=4, steps=3)
    env.reset(seed=4)
    for _ in range(3):
        *_, info = env.step(np.array([1.0, 0.0, 0.0]))  # push jelly 0 away from jelly 1
    first = info["body_id"] == 0
    assert info["positions"][first, 0].mean() > still[first, 0].mean() + 0.01
    # the other only feels the push through the frame's substep count (the CFL rule sees it)
    np.testing.assert_allclose(info["positions"][~first], still[~first], atol=2e-4)


def test_observations_match_their_space(jelly_env):
    obs, info = jelly_env.reset(seed=0)
    space = jelly_env.observation_space
    assert space.contains(obs)
    names = list(jelly_env.unwrapped.scene.camera_rig.camera_names)
    assert names == ["train_0", "test_1", "test_2", "train_3", "train_4", "train_5"]
    mask = obs["mask"]["train_0"]
    assert set(np.unique(mask)) <= set(range(-1, len(info["body_names"])))
    assert (obs["depth"]["train_0"][mask >= 0] > 0).all()


def test_episode_truncates_at_the_scene_duration():
    env = gym.make("PhysGaia/JellyParty-v0", config_overrides={"duration_s": 3 / 24}, **SMALL)
    env.reset(seed=0)
    flags = [env.step(np.zeros(3))[3] for _ in range(3)]
    assert flags == [False, False, True]
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(3))


def test_cow_is_a_180_degree_scene_with_muscle_actions():
    env = gym.make("PhysGaia/Cow-v0", **SMALL)
    assert env.unwrapped.scene.camera_rig.camera_names == ("train_0", "test_1", "test_2", "train_3")
    assert env.action_space.shape == (4,)
    assert all("muscle" in label for label in env.unwrapped.action_labels)


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(params={"jelly": {"youngs_modulus_pa": -1.0}}), ParameterError, "youngs_modulus_pa"),
        (dict(params={"jelly": {"poissons_ratio": 0.6}}), ParameterError, r"\[0, 0.5\]"),
        (dict(params={"jelly": {"density_kg_m3": -5.0}}), ParameterError, "density"),
        (dict(params={"jelly": {"youngs_modulus": 1e5}}), ParameterError, "valid parameters"),
        (dict(params={"honey": {"youngs_modulus_pa": 1e5}}), ParameterError, "materials: \\['jelly'\\]"),
        (dict(config_overrides={"n_jelly": 3}), ValueError, "valid keys"),
        (dict(config_overrides={"n_jellies": "3"}), ValueError, "expects int"),
        (dict(quality="ultra"), ValueError, "draft"),
        (dict(cameras=["train_9"]), ValueError, "rig"),
        (dict(observations=("rgb", "normals")), ValueError, "subset"),
        (dict(observations="rgbd"), ValueError, r"\['rgbd'\] not in the observation kinds"),
        (dict(cameras=5), ValueError, "a name or a list of names"),
        (dict(cameras=["train_0", "train_0"]), ValueError, "more than once"),
        (dict(cameras=[]), ValueError, "at least one"),
        (dict(render_camera=0), ValueError, "render_camera"),
        (dict(width=True), ValueError, "width"),
        (dict(params={"jelly": {"youngs_modulus_pa": True}}), ParameterError, r"got True \(bool\)"),
        (dict(params={"jelly": {"poissons_ratio": "0.3"}}), ParameterError, "pass an int or float"),
        (dict(config_overrides={"duration_s": 1e-3}), SceneError, "shorter than one frame"),
        (dict(config_overrides=[("n_jellies", 2)]), ConfigError, "must be a mapping"),
        (dict(scene=3), TypeError, "scene must be"),
    ],
)
def test_bad_arguments_are_rejected_with_clear_errors(kwargs, error, match):
    args = {**SMALL, **kwargs}
    with pytest.raises(error, match=match):
        gym.make("PhysGaia/JellyParty-v0", **args)


def test_a_single_camera_or_observation_name_is_one_name():
    env = gym.make("PhysGaia/JellyParty-v0", cameras="test_1", observations="depth", **SMALL)
    assert env.unwrapped.camera_names == ("test_1",) and env.unwrapped.observation_kinds == ("depth",)
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"depth"} and set(obs["depth"]) == {"test_1"}
    env.close()


def test_registry_declares_episode_length():
    frames = {"BoxSmoke": 240, "Falling": 96}  # 10 s as the release's smoke_box; 4 s; every other scene 5 s
    for name in SCENES:
        spec = gym.spec(f"PhysGaia/{name}-v0")
        assert spec.max_episode_steps == physgaia_env.scenes.load_scene(name).n_frames == frames.get(name, 120)
        assert spec.nondeterministic is False
    env = gym.make("PhysGaia/Cow-v0", **SMALL)
    assert isinstance(env, gym.wrappers.TimeLimit) and env.spec.max_episode_steps == 120
    env.close()


def test_unknown_scene_id_is_rejected():
    with pytest.raises(gym.error.Error):
        gym.make("PhysGaia/Jelly-v0")
    from physgaia_env.scenes import load_scene

    with pytest.raises(KeyError, match="available"):
        load_scene("Jelly")


def test_bad_actions_and_reset_options_are_rejected(jelly_env):
    jelly_env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        jelly_env.step(np.zeros(4))
    with pytest.raises(ValueError, match="finite"):
        jelly_env.step(np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="unknown reset option"):
        jelly_env.reset(options={"parmas": {}})
