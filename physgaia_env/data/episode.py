"""`Episode`: lazy, read-only access to one episode file (simulated or imported release).

Opening an `Episode` reads only the root attributes; every accessor reads just what it returns
(``episode.rgb("test_1", 7)`` decompresses one chunk), so a training loop can pick single frames
and cameras from large files. The HDF5 handle is opened on first use and reopened after a fork
or unpickling, which is what DataLoader workers need.

A file that is not an episode raises `EpisodeFormatError` with the reason: not HDF5, truncated
or corrupt, a foreign HDF5 file, another major schema version, or an unfinished file.
"""

from __future__ import annotations

import json
import os
from functools import cached_property
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ..render.camera import Camera
from . import schema


class EpisodeFormatError(ValueError):
    """The file is not a readable, complete PhysGaia-Env episode; the message says why."""


def open_episode_file(path: Path) -> h5py.File:
    """Open `path` read-only after checking it is a complete episode of a supported schema."""
    if not path.is_file():
        raise EpisodeFormatError(f"{path}: no such file")
    if not h5py.is_hdf5(path):
        raise EpisodeFormatError(f"{path}: not an HDF5 file, so not a PhysGaia-Env episode (foreign or truncated file)")
    try:
        handle = h5py.File(path, "r")
    except OSError as error:
        raise EpisodeFormatError(f"{path}: HDF5 file is truncated or corrupt and cannot be opened ({error})") from None
    try:
        check_root(handle, path)
    except BaseException:
        handle.close()
        raise
    return handle


def check_root(handle: h5py.File, path: Path) -> None:
    """Raise `EpisodeFormatError` unless the root attributes mark a complete supported episode."""
    attrs = handle.attrs
    if attrs.get("format") != schema.FORMAT_NAME:
        raise EpisodeFormatError(
            f"{path}: HDF5 file but not a PhysGaia-Env episode (root attribute format={attrs.get('format')!r}, "
            f"expected {schema.FORMAT_NAME!r})"
        )
    version = str(attrs.get("schema_version", ""))
    if version.split(".")[0] != schema.SCHEMA_VERSION.split(".")[0]:
        raise EpisodeFormatError(
            f"{path}: schema version {version!r} is not readable by this library (reads {schema.SCHEMA_VERSION.split('.')[0]}.x)"
        )
    if not bool(attrs.get("complete", False)):
        raise EpisodeFormatError(f"{path}: the episode was not completed (interrupted writer); regenerate it")


def _strings(values) -> tuple[str, ...]:
    return tuple(v.decode() if isinstance(v, bytes) else str(v) for v in np.atleast_1d(values)) if len(values) else ()


class Episode:
    """One episode file. ``len(episode)`` is the number of frames T; frames index 0 .. T-1."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._handle: h5py.File | None = None
        self._pid: int | None = None
        self._file  # fail early on a foreign or broken file

    # ------------------------------------------------------------------ file handle
    @property
    def _file(self) -> h5py.File:
        if self._handle is None or self._pid != os.getpid():
            self._handle = open_episode_file(self.path)
            self._pid = os.getpid()
        return self._handle

    def close(self) -> None:
        if self._handle is not None and self._pid == os.getpid():
            self._handle.close()
        self._handle = None

    def __enter__(self) -> "Episode":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_handle"], state["_pid"] = None, None
        return state

    def __repr__(self) -> str:
        return f"Episode({str(self.path)!r}: {self.scene}, {len(self)} frames, {self.n_particles} particles)"

    # ------------------------------------------------------------------ metadata
    def _attr(self, name: str) -> Any:
        return self._file.attrs[name]

    def __len__(self) -> int:
        return self.n_frames

    # root attributes never change in a complete file, so they are read once
    @cached_property
    def n_frames(self) -> int:
        return int(self._attr("n_frames"))

    @cached_property
    def scene(self) -> str:
        return str(self._attr("scene"))

    @cached_property
    def source(self) -> str:
        return str(self._attr("source"))

    @cached_property
    def seed(self) -> int | None:
        seed = int(self._attr("seed"))
        return None if seed < 0 else seed

    @cached_property
    def quality(self) -> str:
        return str(self._attr("quality"))

    @cached_property
    def fps_hz(self) -> float:
        return float(self._attr("fps_hz"))

    @cached_property
    def schema_version(self) -> str:
        return str(self._attr("schema_version"))

    @cached_property
    def n_particles(self) -> int:
        return int(self._attr("n_particles"))

    @cached_property
    def body_names(self) -> tuple[str, ...]:
        return _strings(self._attr("body_names"))

    @cached_property
    def material_names(self) -> tuple[str, ...]:
        return _strings(self._attr("material_names"))

    @cached_property
    def action_labels(self) -> tuple[str, ...]:
        return _strings(self._attr("action_labels"))

    @cached_property
    def parameters(self) -> dict[str, dict[str, float]]:
        """Physical parameters ``{material: {parameter_with_unit: value}}`` ({} for a release import)."""
        return json.loads(self._attr("parameters_json"))

    @cached_property
    def solver_settings(self) -> dict[str, Any]:
        return json.loads(self._attr("solver_settings_json"))

    @cached_property
    def metadata(self) -> dict[str, Any]:
        return json.loads(self._attr("metadata_json"))

    def checksum(self, dataset: str) -> str:
        """The SHA-256 stored with a dataset, e.g. ``checksum("particles/positions")``."""
        return str(self._file[dataset].attrs["sha256"])

    @property
    def attributes(self) -> dict[str, Any]:
        """All root attributes as read from the file."""
        return dict(self._file.attrs)

    # ------------------------------------------------------------------ time
    @cached_property
    def time_s(self) -> np.ndarray:
        """(T,) simulation time of every frame in seconds."""
        return self._file["frames/time_s"][:]

    @cached_property
    def frame_indices(self) -> np.ndarray:
        """(T,) the env's frame counter of every frame."""
        return self._file["frames/index"][:]

    def _frame(self, frame: int) -> int:
        n = len(self)
        if isinstance(frame, bool) or not isinstance(frame, (int, np.integer)) or not -n <= frame < n:
            raise IndexError(f"frame must be an int in [0, {n}), got {frame!r}")
        return int(frame) % n

    # ------------------------------------------------------------------ cameras and images
    @cached_property
    def camera_names(self) -> tuple[str, ...]:
        """Every camera with a recorded pose, in recording order."""
        return tuple(self._file["cameras"].keys())

    @cached_property
    def image_kinds(self) -> tuple[str, ...]:
        images = self._file.get("images")
        return tuple(kind for kind in schema.IMAGE_KINDS if images is not None and kind in images)

    def image_cameras(self, kind: str = "rgb") -> tuple[str, ...]:
        """Cameras that have `kind` images."""
        if kind not in self.image_kinds:
            return ()
        return tuple(self._file[f"images/{kind}"].keys())

    def camera_split(self, camera: str) -> str:
        return str(self._file[f"cameras/{self._camera(camera)}"].attrs["split"])

    def _camera(self, camera: str) -> str:
        if camera not in self.camera_names:
            raise KeyError(f"camera {camera!r} not in this episode; cameras: {list(self.camera_names)}")
        return camera

    def camera(self, camera: str, frame: int) -> Camera:
        """The `Camera` (OpenCV world-to-camera, K in pixels) of one camera at one frame."""
        group = self._file[f"cameras/{self._camera(camera)}"]
        frame = self._frame(frame)
        return Camera(
            name=camera,
            width=int(group.attrs["width"]),
            height=int(group.attrs["height"]),
            intrinsics=group["intrinsics"][frame],
            world_to_camera=group["world_to_camera"][frame],
        )

    def cameras(self, frame: int) -> dict[str, Camera]:
        """Every camera at `frame`, by name."""
        return {name: self.camera(name, frame) for name in self.camera_names}

    def image(self, kind: str, camera: str, frame: int) -> np.ndarray:
        """One image: rgb (H, W, 3) uint8, depth (H, W) float32 metres, mask (H, W) int32 body ids."""
        if kind not in self.image_kinds:
            raise KeyError(f"no {kind} images in this episode; recorded kinds: {list(self.image_kinds)}")
        cameras = self.image_cameras(kind)
        if camera not in cameras:
            raise KeyError(f"no {kind} images for camera {camera!r}; cameras with {kind}: {list(cameras)}")
        return self._file[f"images/{kind}/{camera}"][self._frame(frame)]

    def rgb(self, camera: str, frame: int) -> np.ndarray:
        return self.image("rgb", camera, frame)

    def depth(self, camera: str, frame: int) -> np.ndarray:
        return self.image("depth", camera, frame)

    def mask(self, camera: str, frame: int) -> np.ndarray:
        return self.image("mask", camera, frame)

    # ------------------------------------------------------------------ particles
    @cached_property
    def particle_counts(self) -> np.ndarray:
        """(T,) rows existing at each frame (constant for MPM scenes, growing for emitted tracers)."""
        return self._file["particles/count"][:]

    def positions(self, frame: int | None = None) -> np.ndarray:
        """Frame `frame`: (count[frame], 3) float32 metres; ``None``: all frames (T, N, 3), NaN where absent."""
        dataset = self._file["particles/positions"]
        if frame is None:
            return dataset[:]
        frame = self._frame(frame)
        return dataset[frame, : int(self.particle_counts[frame])]

    @property
    def has_velocities(self) -> bool:
        return "particles/velocities" in self._file

    def velocities(self, frame: int | None = None) -> np.ndarray:
        """Solver velocities (m/s), shaped like `positions`; absent for release imports."""
        if not self.has_velocities:
            raise KeyError(f"{self.path}: no particle velocities recorded (source {self.source!r})")
        dataset = self._file["particles/velocities"]
        if frame is None:
            return dataset[:]
        frame = self._frame(frame)
        return dataset[frame, : int(self.particle_counts[frame])]

    def positions_block(self, start: int, stop: int) -> np.ndarray:
        """Positions of frames [start, stop), every row: (stop - start, N, 3) float32, NaN where absent."""
        return self._file["particles/positions"][start:stop]

    @cached_property
    def body_id(self) -> np.ndarray:
        return self._file["particles/body_id"][:]

    @cached_property
    def material_id(self) -> np.ndarray:
        return self._file["particles/material_id"][:]

    @cached_property
    def particle_ids(self) -> np.ndarray:
        return self._file["particles/id"][:]

    @property
    def particle_color(self) -> np.ndarray | None:
        """(N, 3) albedo in [0, 1] used by the renderer, None when not recorded."""
        dataset = self._file.get("particles/color")
        return None if dataset is None else dataset[:]

    # ------------------------------------------------------------------ bodies, telemetry, actions
    def body(self, name: str) -> dict[str, Any]:
        """Attributes of a body or collider (kind, material, friction, plane, ...)."""
        if name not in self.body_names:
            raise KeyError(f"no body {name!r}; bodies: {list(self.body_names)}")
        group = self._file.get(f"bodies/{name}")
        return {} if group is None else dict(group.attrs)

    def mesh(self, name: str) -> tuple[np.ndarray, np.ndarray] | None:
        """(vertices (V, 3) m, faces (F, 3)) of a body's rest surface or a collider, None if it has none."""
        self.body(name)
        group = self._file.get(f"bodies/{name}")
        if group is None or "mesh_vertices" not in group:
            return None
        return group["mesh_vertices"][:], group["mesh_faces"][:]

    @cached_property
    def telemetry(self) -> dict[str, np.ndarray]:
        """Per-step solver telemetry: row s is the step that produced frame s + 1."""
        return {key: dataset[:] for key, dataset in self._file["telemetry"].items()}

    @property
    def actions(self) -> np.ndarray | None:
        """(T - 1, A) actions of the steps, None when none were recorded."""
        dataset = self._file.get("actions")
        return None if dataset is None else dataset[:]
