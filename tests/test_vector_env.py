"""Vector envs: sync and async (default fork and spawn), batched observations, bounded in time.

The async cases run in a fresh interpreter (this test process has Taichi running already, and
a hang must fail the test instead of hanging CI: the subprocess has a deadline).
"""

from __future__ import annotations

import json
import subprocess
import sys

import gymnasium as gym
import numpy as np

import physgaia_env

gym.register_envs(physgaia_env)
TINY = dict(quality="draft", width=16, height=18, cameras=["train_0"])


def check_batch(envs) -> None:
    obs, info = envs.reset(seed=[0, 1])
    assert obs["rgb"]["train_0"].shape == (2, 18, 16, 3) and obs["rgb"]["train_0"].dtype == np.uint8
    obs, reward, terminated, truncated, info = envs.step(np.zeros((2, 3), np.float32))
    assert envs.observation_space.contains(obs)
    assert reward.shape == terminated.shape == truncated.shape == (2,)
    positions = info["positions"]
    assert positions.shape[0] == 2 and positions.shape[2] == 3
    assert not np.array_equal(positions[0], positions[1])  # two seeds, two samplings
    assert (info["frame"] == 1).all()


def test_sync_vector_env_batches_observations_and_info():
    envs = gym.make_vec("PhysGaia/JellyParty-v0", num_envs=2, vectorization_mode="sync", **TINY)
    check_batch(envs)
    envs.close()


ASYNC = """
import json, sys, time
import gymnasium as gym, numpy as np, physgaia_env
sys.path.insert(0, {tests!r})
from test_vector_env import TINY, check_batch
gym.register_envs(physgaia_env)
result = {{}}
start = time.perf_counter()
envs = gym.make_vec("PhysGaia/JellyParty-v0", num_envs=2, vectorization_mode="async", **TINY)  # default: fork
check_batch(envs)
envs.close()
result["fork_s"] = time.perf_counter() - start
single = gym.make("PhysGaia/JellyParty-v0", **TINY)
single.reset(seed=0)  # this process now runs Taichi: a forked child must refuse at once
start = time.perf_counter()
try:
    gym.make_vec("PhysGaia/JellyParty-v0", num_envs=2, vectorization_mode="async", **TINY).reset(seed=0)
except RuntimeError as error:
    result["refused"] = str(error)
result["refuse_s"] = time.perf_counter() - start
start = time.perf_counter()
envs = gym.make_vec("PhysGaia/JellyParty-v0", num_envs=2, vectorization_mode="async",
                    vector_kwargs={{"context": "spawn"}}, **TINY)
check_batch(envs)
envs.close()
result["spawn_s"] = time.perf_counter() - start
print(json.dumps(result))
"""


def test_async_vector_env_works_with_the_default_start_method_and_refuses_a_fork_of_taichi():
    from pathlib import Path

    script = ASYNC.format(tests=str(Path(__file__).parent))
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=400)
    assert out.returncode == 0, out.stderr[-4000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert "vector_kwargs={'context': 'spawn'}" in result["refused"]
    assert result["refuse_s"] < 30.0  # fails at once instead of hanging in the first kernel
    assert set(result) == {"fork_s", "refused", "refuse_s", "spawn_s"}
