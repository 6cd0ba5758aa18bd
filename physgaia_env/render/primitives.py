"""Scene description for the renderer: point lights, ground and wall planes, meshes.

These are small frozen, validated value objects.  They carry no Taichi state,
so scenes can build them before Taichi is initialised and share them between
renderers.  World frame: right-handed, y up, metres; the ground is y = 0.

* ``PointLight``: irradiance from a light is ``intensity * color *
  max(n . l, 0) / max(d^2, MIN_LIGHT_DISTANCE_M^2)`` at distance d (inverse
  square, clamped near the light).  A light at distance d from the scene
  needs ``intensity ~ d^2`` for unit irradiance.
* ``GroundPlane``: the infinite plane y = 0 with a subtle checkerboard, drawn
  analytically per pixel; it has a body id like any other object.
* ``WallPlane``: an infinite vertical (or any) plane through ``point`` with
  ``normal``, for 180-degree scenes that have a wall behind the subject.
* ``Mesh``: a static triangle mesh (e.g. a fish bowl).  ``opacity == 1`` is
  opaque (z-buffered, shaded, casts shadows, reported in depth/body_id);
  ``opacity < 1`` is translucent (blended over the opaque image in RGB only).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Sequence

import numpy as np

MIN_LIGHT_DISTANCE_M = 0.1


def _finite_vector(value, name: str, size: int = 3) -> np.ndarray:
    array = np.array(value, dtype=np.float64)
    if array.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {array}")
    array.setflags(write=False)
    return array


def _unit_color(value, name: str) -> np.ndarray:
    color = _finite_vector(value, name)
    if np.any(color < 0.0) or np.any(color > 1.0):
        raise ValueError(f"{name} must lie in [0, 1], got {color}")
    return color


def _body_id(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ValueError(f"{name} must be a non-negative int (-1 is reserved for background), got {value!r}")
    return int(value)


def _positive_float(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return float(value)


def _fraction(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must lie in [0, 1], got {value!r}")
    return float(value)


@dataclass(frozen=True, eq=False)
class PointLight:
    """A point light: world ``position`` (3,), linear ``color`` (3,) in [0, 1], ``intensity`` > 0."""

    position: Sequence[float]
    color: Sequence[float] = (1.0, 1.0, 1.0)
    intensity: float = 1.0

    def __post_init__(self):
        object.__setattr__(self, "position", _finite_vector(self.position, "PointLight.position"))
        object.__setattr__(self, "color", _unit_color(self.color, "PointLight.color"))
        object.__setattr__(self, "intensity", _positive_float(self.intensity, "PointLight.intensity"))


@dataclass(frozen=True, eq=False)
class GroundPlane:
    """The ground y = 0: base ``color``, checker squares of ``checker_size_m`` whose
    brightness alternates by +-``checker_contrast`` (a fraction of the base colour).

    Towards the horizon the ground fades into the background: fully where the
    view ray descends at less than ``horizon_fade`` (sine of the angle below
    horizontal), so the far floor never ends in a hard, dark horizon line.
    The fade depends only on the view direction, whatever the scene's scale.
    0 disables it.
    """

    body_id: int
    color: Sequence[float] = (0.62, 0.62, 0.60)
    checker_size_m: float = 0.25
    checker_contrast: float = 0.08
    horizon_fade: float = 0.2

    def __post_init__(self):
        object.__setattr__(self, "body_id", _body_id(self.body_id, "GroundPlane.body_id"))
        object.__setattr__(self, "color", _unit_color(self.color, "GroundPlane.color"))
        object.__setattr__(self, "checker_size_m", _positive_float(self.checker_size_m, "GroundPlane.checker_size_m"))
        object.__setattr__(self, "checker_contrast", _fraction(self.checker_contrast, "GroundPlane.checker_contrast"))
        object.__setattr__(self, "horizon_fade", _fraction(self.horizon_fade, "GroundPlane.horizon_fade"))


@dataclass(frozen=True, eq=False)
class WallPlane:
    """An infinite plane through ``point`` with ``normal`` (normalised here), checkered like the ground."""

    point: Sequence[float]
    normal: Sequence[float]
    body_id: int
    color: Sequence[float] = (0.72, 0.70, 0.66)
    checker_size_m: float = 0.25
    checker_contrast: float = 0.05

    def __post_init__(self):
        object.__setattr__(self, "point", _finite_vector(self.point, "WallPlane.point"))
        normal = _finite_vector(self.normal, "WallPlane.normal")
        length = float(np.linalg.norm(normal))
        if length < 1e-9:
            raise ValueError("WallPlane.normal must be non-zero")
        normal = normal / length
        normal.setflags(write=False)
        object.__setattr__(self, "normal", normal)
        object.__setattr__(self, "body_id", _body_id(self.body_id, "WallPlane.body_id"))
        object.__setattr__(self, "color", _unit_color(self.color, "WallPlane.color"))
        object.__setattr__(self, "checker_size_m", _positive_float(self.checker_size_m, "WallPlane.checker_size_m"))
        object.__setattr__(self, "checker_contrast", _fraction(self.checker_contrast, "WallPlane.checker_contrast"))

    @property
    def tangents(self) -> tuple[np.ndarray, np.ndarray]:
        """Two unit vectors spanning the plane (for the checker pattern)."""
        helper = np.array([0.0, 1.0, 0.0]) if abs(self.normal[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
        first = np.cross(helper, self.normal)
        first /= np.linalg.norm(first)
        return first, np.cross(self.normal, first)


@dataclass(frozen=True, eq=False)
class Mesh:
    """A static triangle mesh: ``vertices`` (V, 3) world metres, ``faces`` (F, 3) vertex indices,
    one ``color`` (3,) in [0, 1], a ``body_id``, and ``opacity`` in (0, 1] (1 = opaque).

    Shading uses smooth area-weighted vertex normals; both sides are lit.
    Arrays are stored as read-only copies, so a Mesh can be cached by identity.
    """

    vertices: np.ndarray
    faces: np.ndarray
    color: Sequence[float]
    body_id: int
    opacity: float = 1.0

    def __post_init__(self):
        vertices = np.array(self.vertices, dtype=np.float32)
        if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
            raise ValueError(f"Mesh.vertices must have shape (V, 3) with V > 0, got {vertices.shape}")
        if not np.all(np.isfinite(vertices)):
            raise ValueError("Mesh.vertices must be finite")
        faces = np.asarray(self.faces)
        if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
            raise ValueError(f"Mesh.faces must be an int array of shape (F, 3), got {faces.dtype} {faces.shape}")
        if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
            raise ValueError(f"Mesh.faces indices must lie in [0, {len(vertices)})")
        faces = faces.astype(np.int32)
        opacity = _positive_float(self.opacity, "Mesh.opacity")
        if opacity > 1.0:
            raise ValueError(f"Mesh.opacity must lie in (0, 1], got {opacity}")
        vertices.setflags(write=False)
        faces.setflags(write=False)
        object.__setattr__(self, "vertices", vertices)
        object.__setattr__(self, "faces", faces)
        object.__setattr__(self, "color", _unit_color(self.color, "Mesh.color"))
        object.__setattr__(self, "body_id", _body_id(self.body_id, "Mesh.body_id"))
        object.__setattr__(self, "opacity", opacity)

    @property
    def is_translucent(self) -> bool:
        return self.opacity < 1.0

    @cached_property
    def triangle_vertices(self) -> np.ndarray:
        """(F, 3, 3) float32: the three corners of every face."""
        return self.vertices[self.faces]

    @cached_property
    def triangle_normals(self) -> np.ndarray:
        """(F, 3, 3) float32: the smooth vertex normal at every face corner."""
        corners = self.vertices[self.faces].astype(np.float64)
        face_normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        vertex_normals = np.zeros((len(self.vertices), 3))
        for corner in range(3):
            np.add.at(vertex_normals, self.faces[:, corner], face_normals)
        lengths = np.linalg.norm(vertex_normals, axis=1, keepdims=True)
        vertex_normals = np.divide(vertex_normals, lengths, out=np.zeros_like(vertex_normals), where=lengths > 0)
        return vertex_normals[self.faces].astype(np.float32)
