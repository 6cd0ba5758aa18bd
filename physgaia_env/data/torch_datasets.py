"""PyTorch datasets over episode files: trajectory windows and multi-view frames.

`TrajectoryWindowDataset` serves learned simulators (graph networks, neural MPM): a window of
``input_frames`` frames predicts the next ``output_frames``. Velocities and accelerations are
backward finite differences of the positions, ``v_t = (x_t - x_{t-1}) / dt`` and
``a_t = (v_t - v_{t-1}) / dt``, so every window reads two history frames before its first input
frame, and windows start at frames 2, 2 + stride, ... Rows are subsampled to a fixed particle
count (the same rows for every window of an episode whose rows all exist), so batches stack.
Training noise (``noise_std_m``) perturbs the history and input positions; the derivatives are
computed after the perturbation, so the first target acceleration is the one that brings the
noisy state back onto the true trajectory (the random-walk noise idea of Sanchez-Gonzalez et
al. 2020, in its simplest i.i.d. form).

Growing point sets (schema 1.4, `Episode.alive`): a window takes the rows that exist at every
history and input frame (the points a model is given), and its ``alive`` mask says which of them
still exist at each window frame (a tracer may leave the domain during the targets); statistics
use only differences between frames where the row exists. Files without masks give exactly the
windows and statistics they always did, with an all-true ``alive``.

`compute_normalization` measures velocity and acceleration statistics on the training episodes
only and stores them with `split_hash`, a hash of exactly those episodes' particle data, so a
model's statistics can be traced to (and checked against) the split they came from.

`MultiViewFrameDataset` serves image-based models (4D Gaussian splatting, NeRF): one item per
(episode, camera, frame) with the image, the camera and the time.

Both check every file when they open it (`Episode`'s ``verify``: by default the metadata
checksum and every dataset's shape, which is cheap; ``verify="data"`` also checks each dataset's
SHA-256 the first time a process reads it), so a damaged file fails with its name instead of
yielding wrong or empty samples. Both keep only file paths when pickled and open each HDF5 file lazily in the process that
reads it, so they work with ``DataLoader(num_workers > 0)``; items are deterministic functions
of the index (and of `set_epoch` for the noise), so any number of workers yields the same batches.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from .episode import Episode
from .schema import IMAGE_KINDS, unit_of

HISTORY_FRAMES = 2  # frames before the first input frame needed for its velocity and acceleration
MIN_STD = 1e-8


def _paths(paths: Sequence[str | os.PathLike]) -> tuple[Path, ...]:
    paths = tuple(Path(p) for p in paths)
    if not paths:
        raise ValueError("need at least one episode file")
    return paths


def split_episodes(paths: Sequence[str | os.PathLike], fractions: Sequence[float] = (0.8, 0.1, 0.1), seed: int = 0) -> dict[str, list[Path]]:
    """Deterministic train / val / test split of episode files (sorted, shuffled with `seed`)."""
    if len(fractions) != 3 or min(fractions) < 0 or not math.isclose(sum(fractions), 1.0):
        raise ValueError(f"fractions must be three non-negative numbers summing to 1, got {fractions}")
    ordered = sorted(Path(p) for p in paths)
    order = np.random.default_rng(seed).permutation(len(ordered))
    n_train = int(round(fractions[0] * len(ordered)))
    n_val = int(round(fractions[1] * len(ordered)))
    shuffled = [ordered[i] for i in order]
    return {"train": shuffled[:n_train], "val": shuffled[n_train : n_train + n_val], "test": shuffled[n_train + n_val :]}


def split_hash(paths: Sequence[str | os.PathLike]) -> str:
    """SHA-256 identifying a set of episodes by file name and particle-data checksum (order-free)."""
    entries = []
    for path in _paths(paths):
        with Episode(path) as episode:
            entries.append([path.name, episode.checksum("particles/positions")])
    return hashlib.sha256(json.dumps(sorted(entries)).encode()).hexdigest()


# ---------------------------------------------------------------------------------- normalisation
@dataclass(frozen=True)
class NormalizationStats:
    """Per-axis mean and standard deviation of velocities (m/s) and accelerations (m/s^2)."""

    velocity_mean_m_s: tuple[float, float, float]
    velocity_std_m_s: tuple[float, float, float]
    acceleration_mean_m_s2: tuple[float, float, float]
    acceleration_std_m_s2: tuple[float, float, float]
    split_hash: str
    episodes: tuple[str, ...]  # file names of the training split
    samples: int  # particle-frames the velocity statistics were computed from

    def save(self, path: str | os.PathLike) -> None:
        Path(path).write_text(json.dumps(asdict(self), indent=1), encoding="utf-8")

    @classmethod
    def load(cls, path: str | os.PathLike, train_paths: Sequence[str | os.PathLike] | None = None) -> "NormalizationStats":
        """Read saved statistics; with `train_paths`, check they were computed on exactly that split."""
        values = json.loads(Path(path).read_text(encoding="utf-8"))
        stats = cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})
        if train_paths is not None and split_hash(train_paths) != stats.split_hash:
            raise ValueError(f"{path}: the statistics were computed on another training split ({list(stats.episodes)})")
        return stats

    def tensors(self) -> dict[str, torch.Tensor]:
        as_tensor = lambda values: torch.tensor(values, dtype=torch.float32)  # noqa: E731
        return {
            "velocity_mean": as_tensor(self.velocity_mean_m_s),
            "velocity_std": as_tensor(self.velocity_std_m_s),
            "acceleration_mean": as_tensor(self.acceleration_mean_m_s2),
            "acceleration_std": as_tensor(self.acceleration_std_m_s2),
        }


class _Moments:
    def __init__(self):
        self.n, self.total, self.squares = 0, np.zeros(3), np.zeros(3)

    def add(self, values: np.ndarray) -> None:
        values = values[np.isfinite(values).all(axis=-1)].astype(np.float64)
        self.n += len(values)
        self.total += values.sum(axis=0)
        self.squares += (values**2).sum(axis=0)

    def mean_std(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        if self.n == 0:
            raise ValueError("no finite samples to compute statistics from (episodes need at least 3 frames)")
        mean = self.total / self.n
        std = np.sqrt(np.maximum(self.squares / self.n - mean**2, 0.0))
        return tuple(mean.tolist()), tuple(np.maximum(std, MIN_STD).tolist())


def compute_normalization(train_paths: Sequence[str | os.PathLike]) -> NormalizationStats:
    """Velocity and acceleration statistics over every particle and frame of the training episodes."""
    train_paths = _paths(train_paths)
    velocity, acceleration = _Moments(), _Moments()
    for path in train_paths:
        with Episode(path, verify="data") as episode:  # reads every position anyway: check them once
            dt = 1.0 / episode.fps_hz
            previous_x = previous_v = None
            for frame in range(len(episode)):
                x = episode.positions(frame).astype(np.float64)
                if episode.has_alive:
                    x[~episode.alive(frame)] = np.nan  # rows that do not exist (birth positions) make no samples
                if previous_x is not None:
                    v = (x[: len(previous_x)] - previous_x) / dt
                    velocity.add(v)
                    if previous_v is not None:
                        acceleration.add((v[: len(previous_v)] - previous_v) / dt)
                    previous_v = v
                previous_x = x
    v_mean, v_std = velocity.mean_std()
    a_mean, a_std = acceleration.mean_std()
    return NormalizationStats(v_mean, v_std, a_mean, a_std, split_hash(train_paths), tuple(p.name for p in train_paths), velocity.n)


# ---------------------------------------------------------------------------------- shared machinery
class _EpisodeFiles:
    """Episodes by index, opened (and verified) on first use in each process (Episode reopens after fork/unpickling)."""

    def __init__(self, paths: tuple[Path, ...], verify: str):
        self.paths, self.verify = paths, verify
        self._episodes: dict[int, Episode] = {}

    def __getitem__(self, index: int) -> Episode:
        if index not in self._episodes:
            self._episodes[index] = Episode(self.paths[index], verify=self.verify)
        return self._episodes[index]

    def __getstate__(self) -> dict:
        return {"paths": self.paths, "verify": self.verify, "_episodes": {}}


def _rng(*keys: int) -> np.random.Generator:
    return np.random.default_rng([int(k) for k in keys])


# ---------------------------------------------------------------------------------- trajectory windows
class TrajectoryWindowDataset(Dataset):
    """Windows of particle trajectories: ``input_frames`` frames in, ``output_frames`` frames out.

    Item (P = `particles` or every row; float32 unless noted):

    - ``positions`` (I, P, 3) m, ``velocities`` (I, P, 3), ``accelerations`` (I, P, 3): inputs
    - ``target_positions``, ``target_velocities``, ``target_accelerations`` (O, P, 3)
    - ``material_id`` (P,) int64 into `material_vocabulary` (-1 unknown), ``body_id`` (P,) int64,
      ``material_features`` (P, F): one-hot material, then the material's parameters
      (`feature_names`; dimensionless values as they are, dimensional ones as log10(1 + value))
    - ``particle_index`` (P,) int64 episode rows, ``time_s`` (I + O,), ``dt_s`` (), ``episode``
      and ``start`` (int64): where the window comes from
    - ``point_kind`` (P,) int64: what each row is (`physgaia_env.snapshot.POINT_*`: MPM particle,
      cloth vertex, rigid surface point; all particles in files before schema 1.3)
    - ``rigid_poses`` (I + O, R, 7): each rigid body's centre of mass xyz (m) and unit quaternion
      wxyz at the window frames, ``rigid_body_id`` (R,) int64 (R = 0 without rigid bodies)
    - ``alive`` (I + O, P) bool: whether each row exists at each window frame (growing point
      sets; all true in files without masks). Every row exists at the history and input frames;
      a target entry that is not alive holds a stale position: leave it out of the loss

    Velocities are in m/s and accelerations in m/s^2, or normalised ``(value - mean) / std``
    with `normalization`. `stride` is the step between window starts. With `particles`, rows
    are drawn without replacement from those that exist over the whole window, with
    (`seed`, episode index). `noise_std_m` adds Gaussian noise to the history and input
    positions, drawn from (`seed`, epoch, item index); call `set_epoch` to vary it per epoch.
    `verify` is `Episode`'s: "metadata" (default), "data" or "none".
    """

    def __init__(
        self,
        paths: Sequence[str | os.PathLike],
        *,
        input_frames: int = 5,
        output_frames: int = 1,
        stride: int = 1,
        particles: int | None = None,
        seed: int = 0,
        noise_std_m: float = 0.0,
        normalization: NormalizationStats | None = None,
        material_vocabulary: Sequence[str] | None = None,
        verify: str = "metadata",
    ):
        for name, value, low in (("input_frames", input_frames, 1), ("output_frames", output_frames, 1), ("stride", stride, 1)):
            if not isinstance(value, int) or value < low:
                raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
        if particles is not None and (not isinstance(particles, int) or particles < 1):
            raise ValueError(f"particles must be a positive int or None, got {particles!r}")
        if not (math.isfinite(noise_std_m) and noise_std_m >= 0.0):
            raise ValueError(f"noise_std_m must be >= 0, got {noise_std_m!r}")
        self.files = _EpisodeFiles(_paths(paths), verify)
        self.input_frames, self.output_frames, self.stride = input_frames, output_frames, stride
        self.particles, self.seed, self.noise_std_m = particles, seed, float(noise_std_m)
        self.normalization = normalization
        self.epoch = 0
        self.window = input_frames + output_frames
        windows, materials, parameter_names = [], set(), set()
        for index, path in enumerate(self.files.paths):
            with Episode(path, verify=verify) as episode:
                last_start = len(episode) - self.window
                windows += [(index, start) for start in range(HISTORY_FRAMES, last_start + 1, stride)]
                materials.update(episode.material_names)
                for values in episode.parameters.values():
                    parameter_names.update(values)
        if not windows:
            raise ValueError(
                f"no episode has the {HISTORY_FRAMES + self.window} frames a window needs "
                f"({HISTORY_FRAMES} history + {input_frames} input + {output_frames} output)"
            )
        self.windows = windows
        self.material_vocabulary = tuple(sorted(materials) if material_vocabulary is None else material_vocabulary)
        self.parameter_names = tuple(sorted(parameter_names))
        self.feature_names = tuple(f"material={m}" for m in self.material_vocabulary) + self.parameter_names
        self._features: dict[int, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self.windows)

    def set_epoch(self, epoch: int) -> None:
        """Select the noise of this epoch (before creating the DataLoader iterator)."""
        self.epoch = int(epoch)

    def _material_table(self, index: int, episode: Episode) -> tuple[np.ndarray, np.ndarray]:
        """(features (M + 1, F), vocabulary ids (M + 1,)) of the episode's materials; the last row is 'unknown'."""
        if index not in self._features:
            names = episode.material_names
            table = np.zeros((len(names) + 1, len(self.feature_names)), np.float32)
            ids = np.full(len(names) + 1, -1, np.int64)
            for m, name in enumerate(names):
                if name in self.material_vocabulary:
                    ids[m] = self.material_vocabulary.index(name)
                    table[m, ids[m]] = 1.0
                for key, value in episode.parameters.get(name, {}).items():
                    if key in self.parameter_names:
                        column = len(self.material_vocabulary) + self.parameter_names.index(key)
                        table[m, column] = value if unit_of(key) == "1" else math.log10(1.0 + value)
            self._features[index] = (table, ids)
        return self._features[index]

    def _rows(self, index: int, block: np.ndarray, alive: np.ndarray) -> np.ndarray:
        known = HISTORY_FRAMES + self.input_frames  # the frames a model is given: every row must exist there
        candidates = np.flatnonzero(np.isfinite(block).all(axis=(0, 2)) & alive[:known].all(axis=0))
        if self.particles is None:
            return candidates
        if self.particles > len(candidates):
            raise ValueError(
                f"{self.files.paths[index].name}: {len(candidates)} particles exist over the whole window (alive at every history "
                f"and input frame), fewer than particles={self.particles}"
            )
        return np.sort(_rng(self.seed, index).choice(candidates, self.particles, replace=False))

    def __getitem__(self, item: int) -> dict[str, torch.Tensor]:
        index, start = self.windows[item]
        episode = self.files[index]
        dt = 1.0 / episode.fps_hz
        first = start - HISTORY_FRAMES
        block, alive = episode.trajectories(first, start + self.window)
        rows = self._rows(index, block, alive)
        x = block[:, rows].astype(np.float64)
        n_known = HISTORY_FRAMES + self.input_frames
        if self.noise_std_m > 0.0:
            noise = _rng(self.seed, self.epoch, item).normal(0.0, self.noise_std_m, x[:n_known].shape)
            x[:n_known] += noise
        v = np.diff(x, axis=0) / dt  # v[k] belongs to block frame k + 1
        a = np.diff(v, axis=0) / dt  # a[k] belongs to block frame k + 2, i.e. window frame k
        v = v[1:]  # now also aligned with the window frames start .. start + window - 1
        if self.normalization is not None:
            stats = self.normalization
            v = (v - np.asarray(stats.velocity_mean_m_s)) / np.asarray(stats.velocity_std_m_s)
            a = (a - np.asarray(stats.acceleration_mean_m_s2)) / np.asarray(stats.acceleration_std_m_s2)
        table, vocabulary_ids = self._material_table(index, episode)
        material = episode.material_id[rows]  # -1 (unknown) selects the table's last row
        i = self.input_frames
        f32 = lambda array: torch.from_numpy(np.ascontiguousarray(array, dtype=np.float32))  # noqa: E731
        window_x = x[HISTORY_FRAMES:]
        return {
            "positions": f32(window_x[:i]),
            "velocities": f32(v[:i]),
            "accelerations": f32(a[:i]),
            "target_positions": f32(window_x[i:]),
            "target_velocities": f32(v[i:]),
            "target_accelerations": f32(a[i:]),
            "material_id": torch.from_numpy(vocabulary_ids[material]),
            "material_features": torch.from_numpy(table[material]),
            "body_id": torch.from_numpy(episode.body_id[rows].astype(np.int64)),
            "particle_index": torch.from_numpy(rows.astype(np.int64)),
            "point_kind": torch.from_numpy(episode.point_kind[rows].astype(np.int64)),
            "rigid_poses": f32(episode.rigid_poses_block(start, start + self.window)),
            "rigid_body_id": torch.from_numpy(episode.rigid_body_ids.astype(np.int64)),
            "alive": torch.from_numpy(np.ascontiguousarray(alive[HISTORY_FRAMES:, rows])),
            "time_s": f32(episode.time_s[start : start + self.window]),
            "dt_s": torch.tensor(dt, dtype=torch.float32),
            "episode": torch.tensor(index),
            "start": torch.tensor(start),
        }


# ---------------------------------------------------------------------------------- multi-view frames
class MultiViewFrameDataset(Dataset):
    """One item per (episode, camera, frame) for image-based models.

    Item: ``rgb`` (3, H, W) float32 in [0, 1]; ``depth`` (1, H, W) float32 m and ``mask`` (H, W)
    int64 body ids if in `kinds`; ``intrinsics`` (3, 3), ``world_to_camera`` (4, 4) OpenCV axes,
    ``camera_to_world_opengl`` (4, 4) (float32); ``time_s``, ``time`` (frame / (T - 1), in
    [0, 1], the PhysGaia loaders' convention); ``frame``, ``episode`` (int64) and ``camera``
    (the camera name). `cameras` restricts to some cameras, `split` to "train" or "test".
    `verify` is `Episode`'s: "metadata" (default), "data" (hashes each image dataset once per
    process: costly for long episodes) or "none".
    """

    def __init__(self, paths: Sequence[str | os.PathLike], *, cameras: Sequence[str] | None = None, split: str | None = None,
                 kinds: Sequence[str] = ("rgb",), verify: str = "metadata"):
        if split not in (None, "train", "test"):
            raise ValueError(f"split must be None, 'train' or 'test', got {split!r}")
        if not kinds or set(kinds) - set(IMAGE_KINDS):
            raise ValueError(f"kinds must be a non-empty subset of {IMAGE_KINDS}, got {list(kinds)}")
        self.files = _EpisodeFiles(_paths(paths), verify)
        self.kinds = tuple(kinds)
        items = []
        for index, path in enumerate(self.files.paths):
            with Episode(path, verify=verify) as episode:
                missing = [kind for kind in self.kinds if kind not in episode.image_kinds]
                if missing:
                    raise ValueError(f"{path.name} has no {missing} images; recorded: {list(episode.image_kinds)}")
                names = [
                    name
                    for name in episode.image_cameras(self.kinds[0])
                    if (cameras is None or name in cameras)
                    and (split is None or episode.camera_split(name) == split)
                    and all(name in episode.image_cameras(kind) for kind in self.kinds)
                ]
                items += [(index, name, frame) for name in names for frame in range(len(episode))]
        if not items:
            raise ValueError(f"no images of kinds {list(self.kinds)} for cameras={cameras}, split={split}")
        self.items = items

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, item: int) -> dict:
        index, name, frame = self.items[item]
        episode = self.files[index]
        camera = episode.camera(name, frame)
        n_frames = len(episode)
        f32 = lambda array: torch.from_numpy(np.ascontiguousarray(array, dtype=np.float32))  # noqa: E731
        sample = {
            "intrinsics": f32(camera.intrinsics),
            "world_to_camera": f32(camera.world_to_camera),
            "camera_to_world_opengl": f32(camera.camera_to_world_opengl),
            "time_s": torch.tensor(float(episode.time_s[frame]), dtype=torch.float32),
            "time": torch.tensor(frame / (n_frames - 1) if n_frames > 1 else 0.0, dtype=torch.float32),
            "frame": torch.tensor(frame),
            "episode": torch.tensor(index),
            "camera": name,
        }
        if "rgb" in self.kinds:
            sample["rgb"] = torch.from_numpy(episode.rgb(name, frame)).permute(2, 0, 1).float().div_(255.0)
        if "depth" in self.kinds:
            sample["depth"] = f32(episode.depth(name, frame)[None])
        if "mask" in self.kinds:
            sample["mask"] = torch.from_numpy(episode.mask(name, frame).astype(np.int64))
        return sample
