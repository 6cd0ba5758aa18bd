"""Env lifecycle: close releases the simulation (reused by the next make), pickling, lazy Taichi."""

from __future__ import annotations

import copy
import pickle
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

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
    world = a.unwrapped.world
    a.close()
    for kwargs in ({"width": 24}, {"config_overrides": {"n_jellies": 2}}, {"params": {"jelly": {"poissons_ratio": 0.3}}}):
        b = gym.make("PhysGaia/JellyParty-v0", **{**TINY, **kwargs})
        assert b.unwrapped.world is not world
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
