"""`SelectCameras`: keep some cameras of a PhysGaia observation dict.

Passing ``cameras=[...]`` to ``gym.make`` is cheaper (the env renders only those); this
wrapper is for an env that is already built, e.g. to show an agent the training views of an
env whose test views an evaluator reads from ``env.unwrapped``.
"""

from __future__ import annotations

from typing import Sequence

import gymnasium as gym
from gymnasium import spaces


class SelectCameras(gym.ObservationWrapper):
    """Observation ``{kind: {camera: image}}`` restricted to `cameras`, for every kind (rgb, depth, mask)."""

    def __init__(self, env: gym.Env, cameras: str | Sequence[str]):
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, spaces.Dict) or not all(isinstance(s, spaces.Dict) for s in space.values()):
            raise TypeError(f"SelectCameras needs the {{kind: {{camera: image}}}} observation of a PhysGaia env, got {space}")
        available = sorted({camera for per_kind in space.values() for camera in per_kind.keys()})
        self.cameras = tuple(dict.fromkeys([cameras] if isinstance(cameras, str) else cameras))
        unknown = sorted(set(self.cameras) - set(available))
        if unknown or not self.cameras:
            raise ValueError(f"cameras {unknown or '[]'} are not in this observation; available: {available}")
        self.observation_space = spaces.Dict(
            {kind: spaces.Dict({camera: per_kind[camera] for camera in self.cameras}) for kind, per_kind in space.items()}
        )

    def observation(self, observation: dict) -> dict:
        return {kind: {camera: images[camera] for camera in self.cameras} for kind, images in observation.items()}
