"""Gymnasium wrappers for PhysGaia envs (imported as ``physgaia_env.wrappers``).

- `ParticleObservation`: observe a fixed subset of the ground-truth particles (positions,
  velocities, material ids) instead of images, for learned-simulator research.
- `SelectCameras`: keep only some cameras of the ``{kind: {camera: image}}`` observation.
- `RecordEpisode`: write every episode to a versioned HDF5 file (``docs/dataset.md``).

All leave ``info`` (the full ground truth) untouched::

    env = ParticleObservation(gym.make("PhysGaia/JellyParty-v0", quality="draft"), subsample=512)
    obs, info = env.reset(seed=0)   # obs["positions"] (512, 3) float32
"""

from .cameras import SelectCameras
from .particles import ParticleObservation
from .recording import RecordEpisode

__all__ = ["ParticleObservation", "RecordEpisode", "SelectCameras"]
