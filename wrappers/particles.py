"""`ParticleObservation`: the simulator's ground-truth particle state as the observation.

Learned simulators (graph networks, neural MPM) train on particle states, not pixels: this
wrapper replaces the image dict of a PhysGaia env by a fixed subset of its particles, taken
from ``info`` (which the env fills every step). The subset is drawn once, at construction,
from `seed`, and kept sorted in the env's canonical particle order, so the same rows follow
the same material points through every step and every episode.

The env underneath still renders its cameras on each step; make it with one small camera
(``cameras=["train_0"], width=8, height=8``) to keep that cost negligible.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ..env import PhysGaiaEnv


class ParticleObservation(gym.Wrapper):
    """Observation ``{"positions" (M, 3), "velocities" (M, 3), "material_id" (M,)}``.

    ``positions`` (m) and ``velocities`` (m/s) are float32 and unbounded (the MPM domain is
    open: particles may leave it); ``material_id`` is int32 in ``[0, len(material_names) - 1]``,
    indexing ``info["material_names"]``. `subsample` = M particles drawn without replacement
    with `seed` (None: all N). ``particle_indices`` (M,) maps row i to ``info["positions"]``
    row ``particle_indices[i]``. ``include_velocities=False`` drops the velocities.
    """

    def __init__(self, env: gym.Env, subsample: int | None = None, seed: int = 0, include_velocities: bool = True):
        super().__init__(env)
        if not isinstance(env.unwrapped, PhysGaiaEnv):
            raise TypeError(f"ParticleObservation wraps a PhysGaia env, got {type(env.unwrapped).__name__}")
        n = env.unwrapped.world.n_particles
        self.particle_indices = _subsample_indices(n, subsample, seed)
        self.include_velocities = include_velocities
        m = len(self.particle_indices)
        vector = spaces.Box(-np.inf, np.inf, (m, 3), np.float32)
        fields = {"positions": vector, "material_id": spaces.Box(0, len(env.unwrapped.material_names) - 1, (m,), np.int32)}
        if include_velocities:
            fields["velocities"] = vector
        self.observation_space = spaces.Dict(fields)

    def reset(self, **kwargs):
        _, info = self.env.reset(**kwargs)
        return self._particles(info), info

    def step(self, action):
        _, reward, terminated, truncated, info = self.env.step(action)
        return self._particles(info), reward, terminated, truncated, info

    def _particles(self, info: dict) -> dict:
        rows = self.particle_indices
        obs = {"positions": info["positions"][rows], "material_id": info["material_id"][rows].astype(np.int32, copy=False)}
        if self.include_velocities:
            obs["velocities"] = info["velocities"][rows]
        return obs


def _subsample_indices(n: int, subsample: int | None, seed: int) -> np.ndarray:
    """Sorted particle indices: all `n`, or `subsample` of them drawn with `seed`."""
    if subsample is None:
        return np.arange(n)
    if isinstance(subsample, bool) or not isinstance(subsample, (int, np.integer)) or not 1 <= subsample <= n:
        raise ValueError(f"subsample must be None or an int in [1, {n}] (the env's particle count), got {subsample!r}")
    return np.sort(np.random.default_rng(seed).choice(n, size=int(subsample), replace=False))
