"""Particle trajectories for the tasks: read from an episode file, or simulated without rendering.

:class:`Trajectory` is the ground truth every task scores against: positions (and velocities)
of a particle set over consecutive frames, with ids, names and the physical parameters. A
growing point set (a liquid emitter, smoke tracers, a release import whose lists grow) has one
row per point it ever holds and ``alive`` (T, N) saying which exist per frame.
:class:`Simulator` produces one from the package's own solvers, without the renderer, so that
ground truth, oracles and simulation-based baselines cost only the simulation. It reproduces
the env exactly: ``Simulator(scene, quality).run(frames, seed=s)`` equals the ``info["positions"]``
of ``gym.make(..., quality=quality)`` reset with ``seed=s`` and stepped with zero actions.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from typing import Mapping

import numpy as np
from gymnasium.utils import seeding


@dataclass(frozen=True)
class Trajectory:
    """Positions ``(T, N, 3)`` float32 m of frames ``frame_indices`` of one episode (and metadata)."""

    scene: str
    seed: int | None
    quality: str
    fps_hz: float
    parameters: dict[str, dict[str, float]]
    positions_m: np.ndarray
    velocities_m_s: np.ndarray | None
    body_id: np.ndarray
    material_id: np.ndarray
    body_names: tuple[str, ...]
    material_names: tuple[str, ...]
    frame_indices: np.ndarray
    source: str = "simulation"
    metadata: dict = field(default_factory=dict)
    alive: np.ndarray | None = None  # (T, N) bool: rows that exist per frame (growing point sets); None: all

    def __post_init__(self):
        t, n = self.positions_m.shape[:2]
        if self.positions_m.shape != (t, n, 3) or len(self.frame_indices) != t:
            raise ValueError(f"positions must be (T, N, 3) with T frame indices, got {self.positions_m.shape}")
        if self.alive is not None and (self.alive.dtype != np.bool_ or self.alive.shape != (t, n)):
            raise ValueError(f"alive must be a (T, N) = {(t, n)} boolean mask, got {self.alive.dtype} {self.alive.shape}")
        if self.velocities_m_s is not None and self.velocities_m_s.shape != self.positions_m.shape:
            raise ValueError("velocities must have the shape of positions")
        if np.any(np.diff(self.frame_indices) != 1):
            raise ValueError("a trajectory holds consecutive frames")

    def __len__(self) -> int:
        return len(self.frame_indices)

    @property
    def n_particles(self) -> int:
        return self.positions_m.shape[1]

    @property
    def first_frame(self) -> int:
        return int(self.frame_indices[0])

    def frames(self, frames: range) -> "Trajectory":
        """The sub-trajectory of episode frames ``frames`` (a range of consecutive frame indices)."""
        start = frames.start - self.first_frame
        if frames.step != 1 or start < 0 or frames.stop - self.first_frame > len(self):
            raise ValueError(
                f"{self.scene} trajectory holds frames {self.first_frame}..{self.first_frame + len(self) - 1}, "
                f"frames {frames.start}..{frames.stop - 1} were asked for: record or simulate a longer episode"
            )
        rows = slice(start, start + len(frames))
        return replace(
            self,
            positions_m=self.positions_m[rows],
            velocities_m_s=None if self.velocities_m_s is None else self.velocities_m_s[rows],
            frame_indices=self.frame_indices[rows],
            alive=None if self.alive is None else self.alive[rows],
        )

    @classmethod
    def from_episode(cls, episode) -> "Trajectory":
        """The particle trajectory of an episode file (path or `physgaia_env.data.Episode`).

        Every dataset it reads is checked against its SHA-256 first (`Episode.verify_dataset`), and
        ``metadata["sha256"]`` records the digests of the bytes actually read, so a score is never
        computed from, nor attributed to, data that changed after the episode was written."""
        from physgaia_env.data import Episode

        if isinstance(episode, (str, os.PathLike)):
            episode = Episode(episode, verify="data")
        read = ["frames/index", "particles/count", "particles/positions", "particles/body_id", "particles/material_id"]
        read += ["particles/velocities"] if episode.has_velocities else []
        read += ["particles/alive"] if episode.has_alive else []
        digests = {name: episode.verify_dataset(name) for name in read}
        positions, alive = episode.trajectories()  # a growing point set: rows that do not exist yet are not alive
        if not np.isfinite(positions[alive]).all():
            raise ValueError(f"{episode.path}: particle positions contain non-finite values; run `physgaia validate` on it")
        if not alive.any():  # an emitter may start empty (Hanok's jets): the tasks check their own frames
            raise ValueError(f"{episode.path}: no particle exists in any frame, so no trajectory can be scored")
        return cls(
            scene=episode.scene,
            seed=episode.seed,
            quality=episode.quality,
            fps_hz=episode.fps_hz,
            parameters=episode.parameters,
            positions_m=positions,
            velocities_m_s=episode.velocities() if episode.has_velocities else None,
            body_id=episode.body_id,
            material_id=episode.material_id,
            body_names=episode.body_names,
            material_names=episode.material_names,
            frame_indices=episode.frame_indices,
            source=f"episode:{episode.source}",
            metadata={"path": str(episode.path), "positions_sha256": digests["particles/positions"], "sha256": digests,
                      "metadata_verified": episode.metadata_verified},
            alive=None if alive.all() else alive,
        )


def open_episode(episode, protocol):
    """`episode` (a path or an open `physgaia_env.data.Episode`) opened, checked to suit `protocol`.

    A path is opened with ``verify="data"``: each dataset a task reads is checked against its SHA-256."""
    from physgaia_env.data import Episode

    if isinstance(episode, (str, os.PathLike)):
        episode = Episode(episode, verify="data")
    if not protocol.gives_particles and "rgb" not in episode.image_kinds:
        raise ValueError(f"{episode.path}: protocol {protocol.id} needs RGB images, the episode has {episode.image_kinds}")
    return episode


def episode_images(episode, frames: range) -> dict[str, np.ndarray]:
    """RGB of the episode's training cameras over `frames` (empty if it recorded no RGB)."""
    if "rgb" not in episode.image_kinds:
        return {}
    train = [c for c in episode.image_cameras("rgb") if episode.camera_split(c) == "train"]
    for c in train:
        episode.verify_dataset(f"images/rgb/{c}")
    return {c: np.stack([episode.rgb(c, f) for f in frames]) for c in train}


def episode_cameras(episode, frames: range) -> dict[str, list]:
    """Every camera of the episode at `frames`: {name: [Camera per frame]}."""
    for c in episode.camera_names:
        episode.verify_dataset(f"cameras/{c}/intrinsics")
        episode.verify_dataset(f"cameras/{c}/world_to_camera")
    return {c: [episode.camera(c, f) for f in frames] for c in episode.camera_names}


def particle_seed(seed: int | None) -> int:
    """The particle-sampling seed `PhysGaiaEnv.reset(seed=seed)` draws (same generator, same draw)."""
    rng, _ = seeding.np_random(seed)
    return int(rng.integers(0, 2**31 - 1))


class Simulator:
    """The scene's solvers without a renderer, as a reusable forward model.

    Build once per (scene, quality): kernels compile once, and every :meth:`run` resets the same
    world with new parameters and a new particle sampling.
    """

    def __init__(self, scene: str, quality: str | Mapping = "draft", *, config_overrides: Mapping | None = None,
                 arch: str | None = None):
        from physgaia_env.quality import resolve_quality
        from physgaia_env.runtime import ensure_taichi
        from physgaia_env.scenes import load_scene

        self.base_scene = load_scene(scene, config_overrides)
        self.preset, self.quality_info = resolve_quality(quality, self.base_scene)  # as info["quality"]: a budget picks from the study
        ensure_taichi(arch)
        from physgaia_env.world import World

        self.world = World(self.base_scene, self.preset)

    @property
    def scene_name(self) -> str:
        return self.base_scene.name

    def run(self, frames: int, *, seed: int | None, params: Mapping | None = None) -> Trajectory:
        """Frames ``0 .. frames - 1`` (frame 0 is the reset state) under zero actions.

        ``params`` overrides material parameters as in ``env.reset(options={"params": ...})``.
        Raises `physgaia_env.world.SimulationError` if the run diverges.
        """
        if not isinstance(frames, (int, np.integer)) or frames < 1:
            raise ValueError(f"frames must be a positive int, got {frames!r}")
        scene = self.base_scene.with_parameters(params)
        world = self.world
        world.reset(scene, particle_seed(seed))
        action = np.zeros(scene.action_size)
        snap = world.snapshot()
        positions = np.empty((frames, world.n_particles, 3), np.float32)
        velocities = np.empty_like(positions)
        alive = np.ones((frames, world.n_particles), bool)  # growing point sets fill it in (Snapshot.alive)
        positions[0], velocities[0], alive[0] = snap.positions_m, snap.velocities_m_s, snap.alive_rows
        for t in range(1, frames):
            world.advance(action)
            snap = world.snapshot()
            positions[t], velocities[t], alive[t] = snap.positions_m, snap.velocities_m_s, snap.alive_rows
        return Trajectory(
            scene=scene.name,
            seed=seed,
            quality=self.preset.name,
            fps_hz=scene.fps,
            parameters=scene.parameters(),
            positions_m=positions,
            velocities_m_s=velocities,
            body_id=snap.body_id.copy(),
            material_id=snap.material_id.copy(),
            body_names=tuple(b.name for b in scene.bodies) + tuple(c.name for c in scene.colliders),
            material_names=tuple(sorted(scene.materials)),
            frame_indices=np.arange(frames),
            alive=None if alive.all() else alive,
        )
