"""Env lifecycle: close releases the simulation (reused by the next make), pickling, lazy Taichi, restarting Taichi."""

from __future__ import annotations

import copy
import pickle
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from conftest import run_pythons

import physgaia_env

gym.register_envs(physgaia_env)
TINY = dict(quality="draft", width=16, height=18, cameras=["train_0"])
PUSH = np.array([1.0, 0.0, 0.0])


def run(env, steps: int, action=PUSH) -> dict:
    for _ in range(steps):
        *_, info = env.step(action)
    return info


def test_a_closed_env_refuses_every_call():
    env = gym.make("PhysGaia/JellyParty-v0", render_mode="rgb_array", **TINY)
    env.reset(seed=0)
    env.close()
    env.close()  # idempotent
    for call in (lambda: env.step(PUSH), lambda: env.reset(seed=0), env.render, env.unwrapped.get_state):
        with pytest.raises(RuntimeError, match="closed.*gym.make"):
            call()


def test_close_hands_the_simulation_to_the_next_env_of_the_same_configuration():
    config = {**TINY, "width": 20}  # an image size no other test uses: this test alone fills its pool slot
    first = gym.make("PhysGaia/JellyParty-v0", **config)
    first.reset(seed=3, options={"params": {"jelly": {"youngs_modulus_pa": 3e5}}})
    run(first, 2)
    world = first.unwrapped.world
    first.close()
    reused = gym.make("PhysGaia/JellyParty-v0", **config)
    fresh = gym.make("PhysGaia/JellyParty-v0", **config)  # the pool is empty again: built anew
    assert reused.unwrapped.world is world and fresh.unwrapped.world is not world
    # the reused parts start exactly where new ones do, and run exactly like them
    for key, value in fresh.unwrapped.get_state().items():
        np.testing.assert_array_equal(reused.unwrapped.get_state()[key], value)
    obs_reused, _ = reused.reset(seed=5)
    obs_fresh, _ = fresh.reset(seed=5)
    np.testing.assert_array_equal(obs_reused["rgb"]["train_0"], obs_fresh["rgb"]["train_0"])
    np.testing.assert_array_equal(run(reused, 2)["positions"], run(fresh, 2)["positions"])
    for env in (reused, fresh):
        env.close()


def test_other_configurations_do_not_share():
    a = gym.make("PhysGaia/JellyParty-v0", **TINY)
    a.reset(seed=0)
    world, renderer = a.unwrapped.world, a.unwrapped.renderer
    a.close()
    for kwargs in ({"config_overrides": {"n_jellies": 2}}, {"params": {"jelly": {"poissons_ratio": 0.3}}}):
        b = gym.make("PhysGaia/JellyParty-v0", **{**TINY, **kwargs})
        assert b.unwrapped.world is not world and b.unwrapped.renderer is not renderer
        b.close()


def test_another_image_size_takes_the_world_and_builds_only_a_renderer():
    a = gym.make("PhysGaia/JellyParty-v0", **{**TINY, "width": 22})  # a size no other test uses
    a.reset(seed=2)
    expected = run(a, 2)["positions"]
    world, renderer = a.unwrapped.world, a.unwrapped.renderer
    a.close()
    b = gym.make("PhysGaia/JellyParty-v0", **{**TINY, "width": 26})
    obs, _ = b.reset(seed=2)
    assert b.unwrapped.world is world and b.unwrapped.renderer is not renderer
    assert obs["rgb"]["train_0"].shape == (18, 26, 3)
    np.testing.assert_array_equal(run(b, 2)["positions"], expected)
    b.close()


SOAK = """
import gymnasium as gym, numpy as np, physgaia_env
gym.register_envs(physgaia_env)

def rss_mb():
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith("VmRSS")) / 1024

def cycle():
    env = gym.make("PhysGaia/JellyParty-v0", quality="draft", width=16, height=18, cameras=["train_0"])
    env.reset(seed=0)
    env.step(np.zeros(3))
    env.close()

cycle()
before = rss_mb()
for _ in range(30):
    cycle()
print(rss_mb() - before)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads VmRSS from /proc")
def test_make_step_close_30_times_keeps_memory_flat():
    """30 cycles grew the process by about 780 MB (26 MB each) when every make built its own
    World and renderer; with the pool they reuse one. Bound: 40 MB over all 30 cycles."""
    out = subprocess.run([sys.executable, "-c", SOAK], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    growth_mb = float(out.stdout.split()[-1])
    assert growth_mb < 40.0, f"RSS grew by {growth_mb:.0f} MB over 30 make/step/close cycles"


def test_pickle_and_deepcopy_continue_bit_for_bit():
    env = gym.make("PhysGaia/JellyParty-v0", **TINY)
    env.reset(seed=4, options={"params": {"jelly": {"youngs_modulus_pa": 2e5}}})
    run(env, 2)
    copies = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
    expected = run(env, 2)["positions"]
    for copied in copies:
        assert copied.unwrapped.world is not env.unwrapped.world
        assert copied.unwrapped.scene.parameters() == env.unwrapped.scene.parameters()
        assert copied.spec == env.spec
        np.testing.assert_array_equal(run(copied, 2)["positions"], expected)
        copied.close()
    env.close()
    with pytest.raises(RuntimeError, match="closed"):
        pickle.dumps(env)


def test_pickled_env_keeps_its_random_generator_and_episode():
    env = gym.make("PhysGaia/BouncingBalls-v0", **TINY)
    env.reset(seed=1)
    run(env, 1)
    copied = pickle.loads(pickle.dumps(env))
    a, b = run(env, 2), run(copied, 2)
    np.testing.assert_array_equal(a["positions"], b["positions"])
    assert a["frame"] == b["frame"] == 3
    # the next reset without a seed draws the same particle seed from the same generator
    np.testing.assert_array_equal(env.reset()[1]["positions"], copied.reset()[1]["positions"])
    never_reset = pickle.loads(pickle.dumps(gym.make("PhysGaia/BouncingBalls-v0", **TINY)))
    assert never_reset.reset(seed=1)[1]["positions"].shape == a["positions"].shape
    for e in (env, copied, never_reset):
        e.close()


# Allocates fields of the sizes given in argv[2] ("8,restart,16": a field of 8, `restart_taichi`, one
# of 16), filling each with a template kernel, on the kernel cache folder argv[1]; "tiinit" first
# initialises Taichi as an application would. Run from a file: Taichi reads a kernel's source.
CACHE_KEYS = """
import os, sys
os.environ["PHYSGAIA_KERNEL_CACHE"] = sys.argv[1]
import taichi as ti
from physgaia_env import runtime

@ti.kernel
def fill(x: ti.template(), value: ti.f32):
    for i in x:
        x[i] = value

kept = []
for step in sys.argv[2].split(","):
    if step == "tiinit":
        ti.init(arch=ti.cpu, offline_cache=True, log_level=ti.WARN)
    elif step == "restart":
        runtime.restart_taichi()
    else:
        runtime.ensure_taichi("cpu")
        kept.append(ti.field(ti.f32, int(step)))
        fill(kept[-1], 1.0)
"""


def cache_keys_script(folder) -> str:
    script = folder / "cache_keys.py"
    script.write_text(CACHE_KEYS)
    return str(script)


def test_after_a_restart_kernels_have_a_fresh_processs_cache_keys(tmp_path):
    """A kernel's cache key counts the fields allocated before it: a field of 16 allocated after one
    of 8 misses the entry that a fresh process's field of 16 made. After `restart_taichi` it hits."""
    def kernels(folder):
        return sorted(p.name for p in folder.rglob("*.tic"))

    script = cache_keys_script(tmp_path)
    restarted, control = tmp_path / "restarted", tmp_path / "control"
    first = run_pythons([script, str(restarted), "8,restart,16"], [script, str(control), "8,16"])
    assert all(p.returncode == 0 for p in first), [p.stderr[-2000:] for p in first]
    after_first = {folder: kernels(folder) for folder in (restarted, control)}
    fresh = run_pythons([script, str(restarted), "16"], [script, str(control), "16"])
    assert all(p.returncode == 0 for p in fresh), [p.stderr[-2000:] for p in fresh]
    assert after_first[restarted] and kernels(restarted) == after_first[restarted]  # a fresh process hits
    assert len(kernels(control)) > len(after_first[control])  # without the restart it had missed


def test_restart_is_refused_while_an_env_holds_a_simulation_and_a_new_env_runs_the_same_after():
    env = gym.make("PhysGaia/JellyParty-v0", **TINY)
    env.reset(seed=5)
    before = run(env, 2)["positions"]
    with pytest.raises(RuntimeError, match=r"1 PhysGaia env\(s\) still hold a simulation; close\(\)"):
        physgaia_env.runtime.restart_taichi()
    env.reset(seed=5)  # untouched by the refusal
    np.testing.assert_array_equal(run(env, 2)["positions"], before)
    env.close()
    assert physgaia_env.runtime.restart_taichi() == "cpu"
    assert not physgaia_env.env_pool._free  # the closed env's World went with the runtime
    again = gym.make("PhysGaia/JellyParty-v0", **TINY)
    again.reset(seed=5)
    np.testing.assert_array_equal(run(again, 2)["positions"], before)
    again.close()


def test_restart_leaves_an_applications_own_taichi_alone(tmp_path):
    (out,) = run_pythons([cache_keys_script(tmp_path), str(tmp_path / "cache"), "tiinit,8,restart"])
    assert out.returncode != 0
    assert "the application initialised Taichi itself" in out.stderr and "call ti.init(...) yourself" in out.stderr
