"""Solver-agnostic, validated description of a PhysGaia scene.

A `Scene` lists what exists and how it starts: bodies of four kinds, each with a named material
whose `solver` says what simulates it (`Body`: a shape filled with MPM particles; `Cloth`: a
triangle mesh for XPBD, with pinned vertices; `RigidBody`: a shape simulated by MuJoCo;
`Liquid`: an initial volume and `Jet`s of FLIP particles; `Smoke`: hot smoky air on a grid, fed by
`SmokeSource`s, static or carried by a rigid body), static
`Collider`s (ground, bowl, walls, poles) with friction, an optional `Wind`, `Actuator`s (what an
action drives), the camera rig, 1-3 point lights, frame rate and duration. It knows nothing about grids or kernels: `World` reads it and builds
only the solvers its materials need (`Scene.solvers`), the renderer reads the same scene to
draw colliders and colour bodies. Units are SI and appear in field names.

Every value is checked on construction; an invalid one raises `SceneError` (or the
material's `ParameterError`) naming the field and the valid range. A custom scene is a few
lines, see ``examples/custom_scene.py``.

How solvers plug into the same description (``docs/architecture.md``): a material's ``solver``
attribute names its solver family (``"mpm"``, ``"xpbd"``, ``"rigid"``, ``"flip"``, ``"smoke"``); colliders stay shapes with a signed distance, which every grid solver rasterises, the
cloth samples and MuJoCo turns into geoms.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .geometry import Shape
from .materials import Material, ParameterError
from .render.camera import CameraRig
from .render.primitives import PointLight
from .solvers import cloth_mesh


#: Key of the mean wind's parameters in `Scene.parameters` and `Scene.with_parameters`.
WIND_PARAMETERS = "wind"


class SceneError(ValueError):
    """A scene description is inconsistent or has an invalid value."""


def _vec3(owner: str, name: str, value: Any) -> tuple[float, float, float]:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (3,) or not np.isfinite(array).all():
        raise SceneError(f"{owner}.{name} must be 3 finite numbers, got {value!r}")
    return tuple(float(v) for v in array)


def _color(owner: str, value: Any) -> tuple[float, float, float]:
    rgb = _vec3(owner, "color", value)
    if not all(0.0 <= c <= 1.0 for c in rgb):
        raise SceneError(f"{owner}.color components must be in [0, 1], got {value!r}")
    return rgb


def _name(owner: str, value: Any) -> str:
    if not isinstance(value, str) or not value or not value.replace("_", "").isalnum():
        raise SceneError(f"{owner}.name must be a non-empty identifier (letters, digits, _), got {value!r}")
    return value


def _check_shaped_body(body) -> str:
    """Validate (and normalise) the fields a `Body` and a `RigidBody` share; returns the owner label."""
    kind = type(body).__name__
    owner = f"{kind}({body.name!r})"
    object.__setattr__(body, "name", _name(kind, body.name))
    if not isinstance(body.shape, Shape):
        raise SceneError(f"{owner}.shape must be a geometry Shape, got {type(body.shape).__name__}")
    object.__setattr__(body, "color", _color(owner, body.color))
    object.__setattr__(body, "initial_velocity_m_s", _vec3(owner, "initial_velocity_m_s", body.initial_velocity_m_s))
    object.__setattr__(
        body, "initial_angular_velocity_rad_s", _vec3(owner, "initial_angular_velocity_rad_s", body.initial_angular_velocity_rad_s)
    )
    return owner


@dataclass(frozen=True)
class Body:
    """A deformable object: `shape` (in world coordinates) filled with particles of `material`.

    `color_fn` optionally colours particles by rest position (e.g. a Holstein cow's patches);
    `part_fn` labels rest positions with indices into `part_names` (used by `Muscle`).
    """

    name: str
    shape: Shape
    material: str
    color: tuple[float, float, float] = (0.8, 0.8, 0.8)
    initial_velocity_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    initial_angular_velocity_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    color_fn: Callable[[np.ndarray], np.ndarray] | None = None
    part_fn: Callable[[np.ndarray], np.ndarray] | None = None
    part_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        owner = _check_shaped_body(self)
        if (self.part_fn is None) != (not self.part_names):
            raise SceneError(f"{owner}: part_fn and part_names must be given together")


@dataclass(frozen=True)
class SheetMesh:
    """A rectangular cloth: corner `origin_m`, sides `size_u_m` along `axis_u` and `size_v_m`
    along `axis_v` (unit vectors, perpendicular). Meshed by `build` at any edge length, so a
    quality preset chooses the resolution (ground-truth vertex count depends on the preset).

    `sag_m` > 0 makes the rest shape a basin: each point moves by sag sin(pi s) sin(pi t) along
    axis_u x axis_v (s, t in [0, 1] across the sides), so the edges stay where they are and the
    middle hangs `sag_m` lower: slack that a cloth held at its edges needs to give under a load
    (a hard cloth stretched flat between its edges cannot).
    """

    origin_m: tuple[float, float, float]
    size_u_m: float
    size_v_m: float
    axis_u: tuple[float, float, float] = (1.0, 0.0, 0.0)
    axis_v: tuple[float, float, float] = (0.0, 0.0, 1.0)
    sag_m: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "origin_m", _vec3("SheetMesh", "origin_m", self.origin_m))
        u, v = np.asarray(_vec3("SheetMesh", "axis_u", self.axis_u)), np.asarray(_vec3("SheetMesh", "axis_v", self.axis_v))
        if abs(np.linalg.norm(u) - 1) > 1e-6 or abs(np.linalg.norm(v) - 1) > 1e-6 or abs(u @ v) > 1e-6:
            raise SceneError(f"SheetMesh axes must be perpendicular unit vectors, got {self.axis_u}, {self.axis_v}")
        object.__setattr__(self, "axis_u", tuple(u.tolist()))
        object.__setattr__(self, "axis_v", tuple(v.tolist()))
        for name in ("size_u_m", "size_v_m"):
            if not (math.isfinite(getattr(self, name)) and 0.0 < getattr(self, name) <= 100.0):
                raise SceneError(f"SheetMesh.{name} = {getattr(self, name)!r} must be in (0, 100] m")
        if not (math.isfinite(self.sag_m) and 0.0 <= self.sag_m <= 0.5 * min(self.size_u_m, self.size_v_m)):
            raise SceneError(f"SheetMesh.sag_m = {self.sag_m!r} must be in [0, half the shorter side]")

    @property
    def longest_side_m(self) -> float:
        return max(self.size_u_m, self.size_v_m)

    def build(self, edge_m: float) -> tuple[np.ndarray, np.ndarray]:
        n_u = max(2, int(round(self.size_u_m / edge_m)) + 1)
        n_v = max(2, int(round(self.size_v_m / edge_m)) + 1)
        vertices, triangles = cloth_mesh.grid_cloth(n_u, n_v, self.size_u_m, self.size_v_m, self.origin_m, self.axis_u, self.axis_v)
        if self.sag_m > 0.0:
            s, t = np.meshgrid(np.linspace(0.0, 1.0, n_u), np.linspace(0.0, 1.0, n_v), indexing="ij")
            depth = self.sag_m * np.sin(np.pi * s) * np.sin(np.pi * t)
            normal = np.cross(self.axis_u, self.axis_v)
            vertices = (vertices + depth.reshape(-1, 1) * normal).astype(np.float32)
        return vertices, triangles


@dataclass(frozen=True)
class TubeMesh:
    """An open tube (the tube flag) about world axis `axis` (0, 1, 2 = x, y, z) through `centre_m`."""

    centre_m: tuple[float, float, float]
    radius_m: float
    length_m: float
    axis: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "centre_m", _vec3("TubeMesh", "centre_m", self.centre_m))
        if self.axis not in (0, 1, 2):
            raise SceneError(f"TubeMesh.axis must be 0, 1 or 2 (x, y, z), got {self.axis!r}")
        for name in ("radius_m", "length_m"):
            if not (math.isfinite(getattr(self, name)) and 0.0 < getattr(self, name) <= 100.0):
                raise SceneError(f"TubeMesh.{name} = {getattr(self, name)!r} must be in (0, 100] m")

    @property
    def longest_side_m(self) -> float:
        return max(self.length_m, 2.0 * math.pi * self.radius_m)

    def build(self, edge_m: float) -> tuple[np.ndarray, np.ndarray]:
        around = max(6, int(round(2.0 * math.pi * self.radius_m / edge_m)))
        along = max(2, int(round(self.length_m / edge_m)) + 1)
        return cloth_mesh.tube_cloth(around, along, self.radius_m, self.length_m, self.centre_m, self.axis)


@dataclass(frozen=True)
class Cloth:
    """A cloth of a `ClothMaterial`: a mesh spec (`SheetMesh` / `TubeMesh`, meshed at the quality
    preset's edge length; the rest shape is the initial shape) and the vertices held where they
    start: those inside `pin_region` (a Shape, e.g. a thin box along the pole), so pins do not
    depend on the resolution.

    `self_collision` turns on cloth-cloth contact (costly: a host-side pair search, see the XPBD
    solver); `attachments` adds long-range attachments to the pins (caps the slow stretch of a
    big hanging cloth).
    """

    name: str
    mesh: SheetMesh | TubeMesh
    material: str
    color: tuple[float, float, float] = (0.8, 0.8, 0.8)
    pin_region: Shape | None = None
    self_collision: bool = False
    attachments: bool = False
    initial_velocity_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        owner = f"Cloth({self.name!r})"
        object.__setattr__(self, "name", _name("Cloth", self.name))
        if not isinstance(self.mesh, (SheetMesh, TubeMesh)):
            raise SceneError(f"{owner}.mesh must be a SheetMesh or TubeMesh, got {type(self.mesh).__name__}")
        if self.pin_region is not None and not isinstance(self.pin_region, Shape):
            raise SceneError(f"{owner}.pin_region must be a geometry Shape or None, got {type(self.pin_region).__name__}")
        object.__setattr__(self, "color", _color(owner, self.color))
        object.__setattr__(self, "initial_velocity_m_s", _vec3(owner, "initial_velocity_m_s", self.initial_velocity_m_s))

    def build(self, edge_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(vertices (V, 3) float32, triangles (T, 3) int32, pinned vertex ids) at edge length `edge_m`."""
        vertices, triangles = self.mesh.build(edge_m)
        pins = np.zeros(0, np.int32)
        if self.pin_region is not None:
            pins = np.flatnonzero(self.pin_region.sdf(vertices.astype(np.float64)) <= 0.0).astype(np.int32)
        return vertices, triangles, pins

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        vertices, _ = self.mesh.build(self.mesh.longest_side_m / 4)
        return vertices.min(axis=0).astype(np.float64), vertices.max(axis=0).astype(np.float64)


@dataclass(frozen=True)
class RigidBody:
    """A rigid body simulated by MuJoCo: `shape` placed in the world (its pose at t = 0 is the
    identity: the shape's own coordinates are world coordinates), a `RigidMaterial`, an initial
    velocity and spin (about its centre of mass)."""

    name: str
    shape: Shape
    material: str
    color: tuple[float, float, float] = (0.8, 0.8, 0.8)
    initial_velocity_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    initial_angular_velocity_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        _check_shaped_body(self)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.shape.bounds()


@dataclass(frozen=True)
class Jet:
    """A liquid source: a round nozzle of `radius_m` at `centre_m` shooting liquid along
    `direction` at `speed_m_s` from `start_s` to `stop_s` (volume rate pi r^2 speed). Its particles
    are born on a seeded lattice disc as the liquid leaves the nozzle, with persistent ids."""

    centre_m: tuple[float, float, float]
    direction: tuple[float, float, float]
    radius_m: float
    speed_m_s: float
    start_s: float = 0.0
    stop_s: float = math.inf

    def __post_init__(self) -> None:
        object.__setattr__(self, "centre_m", _vec3("Jet", "centre_m", self.centre_m))
        d = np.asarray(_vec3("Jet", "direction", self.direction))
        if np.linalg.norm(d) < 1e-9:
            raise SceneError("Jet.direction must be non-zero")
        object.__setattr__(self, "direction", tuple(float(c) for c in d / np.linalg.norm(d)))
        if not (math.isfinite(self.radius_m) and 0.0 < self.radius_m <= 10.0):
            raise SceneError(f"Jet.radius_m = {self.radius_m!r} must be in (0, 10] m")
        if not (math.isfinite(self.speed_m_s) and 0.0 < self.speed_m_s <= 100.0):
            raise SceneError(f"Jet.speed_m_s = {self.speed_m_s!r} must be in (0, 100] m/s")
        if not (math.isfinite(self.start_s) and 0.0 <= self.start_s < self.stop_s):
            raise SceneError(f"Jet start_s = {self.start_s!r} must be >= 0 and before stop_s = {self.stop_s!r}")

    @property
    def volume_rate_m3_s(self) -> float:
        return math.pi * self.radius_m**2 * self.speed_m_s


@dataclass(frozen=True)
class Liquid:
    """A liquid of a `LiquidMaterial` (simulated by FLIP): the volume it fills at t = 0 (`shape`,
    in world coordinates, minus whatever the colliders occupy; None: it starts empty) and the
    `jets` that add to it. All liquid of a scene is one material (one density in the pressure
    solve)."""

    name: str
    material: str
    shape: Shape | None = None
    jets: tuple[Jet, ...] = ()
    color: tuple[float, float, float] = (0.35, 0.55, 0.8)
    initial_velocity_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    turbidity_per_m: float = 0.0  # for rendering: extinction by scattering (1/m), 0 = clear water, ~50 = milky

    def __post_init__(self) -> None:
        owner = f"Liquid({self.name!r})"
        if not (math.isfinite(self.turbidity_per_m) and 0.0 <= self.turbidity_per_m <= 1e4):
            raise SceneError(f"{owner}.turbidity_per_m = {self.turbidity_per_m!r} must be in [0, 1e4] 1/m")
        object.__setattr__(self, "name", _name("Liquid", self.name))
        if self.shape is not None and not isinstance(self.shape, Shape):
            raise SceneError(f"{owner}.shape must be a geometry Shape or None, got {type(self.shape).__name__}")
        object.__setattr__(self, "jets", tuple(self.jets))
        if not all(isinstance(j, Jet) for j in self.jets):
            raise SceneError(f"{owner}.jets must be Jet instances")
        if self.shape is None and not self.jets:
            raise SceneError(f"{owner} has neither a shape nor jets: give it an initial volume or a Jet")
        object.__setattr__(self, "color", _color(owner, self.color))
        object.__setattr__(self, "initial_velocity_m_s", _vec3(owner, "initial_velocity_m_s", self.initial_velocity_m_s))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Box around the initial volume and the nozzles."""
        points = [np.asarray(j.centre_m) for j in self.jets]
        boxes = [(p - j.radius_m, p + j.radius_m) for p, j in zip(points, self.jets)]
        if self.shape is not None:
            boxes.append(self.shape.bounds())
        return np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)


@dataclass(frozen=True)
class SmokeSource:
    """Where smoke is made: inside `shape` (world coordinates; for a source `attached_to` a
    `RigidBody`, where it is at t = 0: the body then carries it), from `start_s` to `stop_s`,
    the air is held at `temperature_k`, gains `density_rate_per_s` of smoke concentration per
    second and is blown at `velocity_m_s` (world axes, added to the carrying body's velocity).
    `tracers_per_frame` new tracer points (the ground-truth trajectories) are seeded in the
    shape at the start of every frame, from the episode seed."""

    shape: Shape
    temperature_k: float = 3000.0
    density_rate_per_s: float = 4.0
    velocity_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tracers_per_frame: int = 64
    attached_to: str | None = None
    start_s: float = 0.0
    stop_s: float = math.inf

    def __post_init__(self) -> None:
        if not isinstance(self.shape, Shape):
            raise SceneError(f"SmokeSource.shape must be a geometry Shape, got {type(self.shape).__name__}")
        if not (math.isfinite(self.temperature_k) and 1.0 <= self.temperature_k <= 1e4):
            raise SceneError(f"SmokeSource.temperature_k = {self.temperature_k!r} must be in [1, 1e4] K")
        if not (math.isfinite(self.density_rate_per_s) and 0.0 <= self.density_rate_per_s <= 1e3):
            raise SceneError(f"SmokeSource.density_rate_per_s = {self.density_rate_per_s!r} must be in [0, 1e3] 1/s")
        velocity = _vec3("SmokeSource", "velocity_m_s", self.velocity_m_s)
        if np.linalg.norm(velocity) > 100.0:
            raise SceneError(f"SmokeSource.velocity_m_s {velocity} must be at most 100 m/s")
        object.__setattr__(self, "velocity_m_s", velocity)
        if isinstance(self.tracers_per_frame, bool) or not isinstance(self.tracers_per_frame, int) or not 0 <= self.tracers_per_frame <= 100_000:
            raise SceneError(f"SmokeSource.tracers_per_frame = {self.tracers_per_frame!r} must be an int in [0, 100000]")
        if not (math.isfinite(self.start_s) and 0.0 <= self.start_s < self.stop_s):
            raise SceneError(f"SmokeSource start_s = {self.start_s!r} must be >= 0 and before stop_s = {self.stop_s!r}")
        if self.attached_to is not None:
            object.__setattr__(self, "attached_to", _name("SmokeSource.attached_to", self.attached_to))

    def active(self, time_s: float) -> bool:
        return self.start_s <= time_s < self.stop_s


@dataclass(frozen=True)
class Smoke:
    """Buoyant smoke of a `SmokeMaterial` in the scene's domain (simulated on a MAC grid), made by
    its `sources`. Rendering: `color` is the smoke's single-scattering albedo, `extinction_per_m`
    its extinction per unit concentration (optical depth = extinction x concentration x path).
    The domain's floor is a wall, its other five faces are open to still air (or the scene's
    `Wind`, which blows in through them)."""

    name: str
    material: str
    sources: tuple[SmokeSource, ...]
    color: tuple[float, float, float] = (0.82, 0.82, 0.84)
    extinction_per_m: float = 40.0

    def __post_init__(self) -> None:
        owner = f"Smoke({self.name!r})"
        object.__setattr__(self, "name", _name("Smoke", self.name))
        object.__setattr__(self, "sources", tuple(self.sources))
        if not self.sources or not all(isinstance(s, SmokeSource) for s in self.sources):
            raise SceneError(f"{owner}.sources must be one or more SmokeSource instances")
        object.__setattr__(self, "color", _color(owner, self.color))
        if not (math.isfinite(self.extinction_per_m) and 0.0 < self.extinction_per_m <= 1e4):
            raise SceneError(f"{owner}.extinction_per_m = {self.extinction_per_m!r} must be in (0, 1e4] 1/m")


@dataclass(frozen=True)
class Wind:
    """A horizontal wind (parallel to the ground y = 0) with seeded gusts, and the air it moves.

    The mean velocity `velocity_m_s` (y = 0) fluctuates by `gust_fraction` of its speed in modes
    of period about `gust_period_s` and wavelength about `turbulence_length_m`, drawn from the
    episode seed. Cloth feels it through per-triangle drag (normal `drag_normal`, skin
    `drag_tangent`) and lift (`lift`) in air of density `air_density_kg_m3`.
    """

    velocity_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_fraction: float = 0.3
    gust_period_s: float = 1.0
    turbulence_length_m: float = 1.0
    air_density_kg_m3: float = 1.225
    drag_normal: float = 1.0
    drag_tangent: float = 0.02
    lift: float = 0.5

    #: Names of the wind's inferable parameters (`Scene.parameters` under ``"wind"``).
    PARAMETERS = ("speed_m_s", "direction_deg")

    def __post_init__(self) -> None:
        velocity = _vec3("Wind", "velocity_m_s", self.velocity_m_s)
        if abs(velocity[1]) > 1e-9:
            raise SceneError(f"Wind.velocity_m_s must be parallel to the ground (y = 0), got {velocity}: set y to 0")
        if math.hypot(velocity[0], velocity[2]) > 100.0:
            raise SceneError(f"Wind speed {math.hypot(velocity[0], velocity[2]):.4g} m/s must be at most 100 m/s")
        object.__setattr__(self, "velocity_m_s", velocity)
        for name, high in (("gust_fraction", 2.0), ("air_density_kg_m3", 10.0), ("drag_normal", 10.0),
                           ("drag_tangent", 10.0), ("lift", 10.0)):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= high):
                raise SceneError(f"Wind.{name} = {value!r} must be in [0, {high:g}]")
        for name in ("gust_period_s", "turbulence_length_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 < value <= 1e3):
                raise SceneError(f"Wind.{name} = {value!r} must be in (0, 1000]")

    def parameters(self) -> dict[str, float]:
        """The mean wind as speed (m/s) and direction (degrees from +x towards +z)."""
        x, _, z = self.velocity_m_s
        return {"speed_m_s": math.hypot(x, z), "direction_deg": math.degrees(math.atan2(z, x))}

    def with_overrides(self, overrides: Mapping[str, Any]) -> "Wind":
        """A copy with the mean wind's speed and/or direction replaced; unknown names raise `ParameterError`."""
        unknown = sorted(set(overrides) - set(self.PARAMETERS))
        if unknown:
            raise ParameterError(f"Wind has no parameter(s) {unknown}; valid parameters: {list(self.PARAMETERS)}")
        values = {**self.parameters(), **overrides}
        for name, value in values.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ParameterError(f"Wind.{name} must be a finite number, got {value!r}")
        if not 0.0 <= values["speed_m_s"] <= 100.0:
            raise ParameterError(f"Wind.speed_m_s = {values['speed_m_s']!r} is outside [0, 100] m/s; choose a value inside it")
        angle = math.radians(values["direction_deg"])
        speed = float(values["speed_m_s"])
        return dataclasses.replace(self, velocity_m_s=(speed * math.cos(angle), 0.0, speed * math.sin(angle)))


@dataclass(frozen=True)
class Collider:
    """A static obstacle: particles cannot enter `shape`; Coulomb friction `friction` (0 = slip)."""

    name: str
    shape: Shape
    friction: float = 0.5
    color: tuple[float, float, float] = (0.7, 0.7, 0.7)
    opacity: float = 1.0

    def __post_init__(self) -> None:
        owner = f"Collider({self.name!r})"
        object.__setattr__(self, "name", _name("Collider", self.name))
        if not isinstance(self.shape, Shape):
            raise SceneError(f"{owner}.shape must be a geometry Shape, got {type(self.shape).__name__}")
        if not (math.isfinite(self.friction) and 0.0 <= self.friction <= 10.0):
            raise SceneError(f"{owner}.friction = {self.friction!r} must be in [0, 10]")
        if not 0.0 < self.opacity <= 1.0:
            raise SceneError(f"{owner}.opacity = {self.opacity!r} must be in (0, 1]")
        object.__setattr__(self, "color", _color(owner, self.color))


@dataclass(frozen=True)
class Sinusoid:
    """a(t) = offset + amplitude sin(2 pi frequency_hz t + phase_rad): a canonical activation."""

    amplitude: float
    frequency_hz: float
    phase_rad: float = 0.0
    offset: float = 0.0

    def __call__(self, time_s: float) -> float:
        return self.offset + self.amplitude * math.sin(2.0 * math.pi * self.frequency_hz * time_s + self.phase_rad)


@dataclass(frozen=True)
class BodyForce:
    """Action = an extra acceleration of `body`, 3 components in [-1, 1].

    The applied acceleration is action * max_accel_m_s2 (m/s^2, world axes): on every particle of
    an MPM body, every vertex of a cloth, or a rigid body's centre of mass (a force m a). Zero does
    nothing.
    """

    name: str
    body: str
    max_accel_m_s2: float = 20.0

    action_size = 3

    def __post_init__(self) -> None:
        object.__setattr__(self, "name", _name("BodyForce", self.name))
        if not (math.isfinite(self.max_accel_m_s2) and 0.0 < self.max_accel_m_s2 <= 1e3):
            raise SceneError(f"BodyForce({self.name!r}).max_accel_m_s2 = {self.max_accel_m_s2!r} must be in (0, 1000] m/s^2: "
                             "pass a value in that range (stronger pushes outrun the stable time step within a few frames: "
                             "README, Stability at the extremes)")


@dataclass(frozen=True)
class Muscle:
    """Action = activation of an internal active stress in some parts of `body`, in [-1, 1].

    Activation a adds the Kirchhoff stress a * max_stress_pa * (F d)(F d)^T along the rest fibre
    direction d: positive a pulls material together along d (contraction), negative pushes.
    The applied activation is clip(canonical(t) + action, -1, 1), so the zero action reproduces
    the scene's own motion (the Cow's gait) and an agent adds to it.
    """

    name: str
    body: str
    parts: tuple[str, ...]
    fibre_direction: tuple[float, float, float] = (0.0, 1.0, 0.0)
    max_stress_pa: float = 1e4
    canonical: Sinusoid | None = None

    action_size = 1

    def __post_init__(self) -> None:
        owner = f"Muscle({self.name!r})"
        object.__setattr__(self, "name", _name("Muscle", self.name))
        d = np.asarray(_vec3(owner, "fibre_direction", self.fibre_direction))
        if np.linalg.norm(d) < 1e-9:
            raise SceneError(f"{owner}.fibre_direction must be non-zero")
        object.__setattr__(self, "fibre_direction", tuple(float(v) for v in d / np.linalg.norm(d)))
        if not self.parts:
            raise SceneError(f"{owner}.parts must name at least one part of body {self.body!r}")
        if not (math.isfinite(self.max_stress_pa) and 0.0 < self.max_stress_pa <= 1e9):
            raise SceneError(f"{owner}.max_stress_pa = {self.max_stress_pa!r} must be in (0, 1e9]")

    def canonical_level(self, time_s: float) -> float:
        return 0.0 if self.canonical is None else self.canonical(time_s)


@dataclass(frozen=True)
class WindControl:
    """Action = a change of the mean wind velocity, 2 components (x, z) in [-1, 1].

    This frame's mean wind is the scene's `Wind.velocity_m_s` + action * max_change_m_s along
    x and z (the wind stays parallel to the ground). Zero keeps the scene's wind.
    """

    name: str
    max_change_m_s: float = 5.0

    action_size = 2
    body = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "name", _name("WindControl", self.name))
        if not (math.isfinite(self.max_change_m_s) and 0.0 < self.max_change_m_s <= 50.0):
            raise SceneError(f"WindControl({self.name!r}).max_change_m_s = {self.max_change_m_s!r} must be in (0, 50]")


@dataclass(frozen=True)
class JetControl:
    """Action = a change of the jets' speed of liquid `body`, 1 component in [-1, 1]: this frame's
    speed is each jet's `speed_m_s` times (1 + action * max_change_fraction), so the emission rate
    changes with it. Zero keeps the scene's jets."""

    name: str
    body: str
    max_change_fraction: float = 0.5

    action_size = 1

    def __post_init__(self) -> None:
        object.__setattr__(self, "name", _name("JetControl", self.name))
        if not (math.isfinite(self.max_change_fraction) and 0.0 < self.max_change_fraction <= 1.0):
            raise SceneError(f"JetControl({self.name!r}).max_change_fraction = {self.max_change_fraction!r} must be in (0, 1]")


@dataclass(frozen=True)
class SourceControl:
    """Action = a change of the smoke sources' density rate of smoke `body`, 1 component in
    [-1, 1]: this frame's rate is each source's `density_rate_per_s` times (1 + action *
    max_change_fraction). Tracer seeding is unchanged (the rows are fixed). Zero keeps the scene's."""

    name: str
    body: str
    max_change_fraction: float = 1.0

    action_size = 1

    def __post_init__(self) -> None:
        object.__setattr__(self, "name", _name("SourceControl", self.name))
        if not (math.isfinite(self.max_change_fraction) and 0.0 < self.max_change_fraction <= 1.0):
            raise SceneError(f"SourceControl({self.name!r}).max_change_fraction = {self.max_change_fraction!r} must be in (0, 1]")


Actuator = BodyForce | Muscle | WindControl | JetControl | SourceControl
AnyBody = Body | Cloth | RigidBody | Liquid | Smoke


def frame_count(duration_s: float, fps: float) -> int:
    """Frames in an episode of `duration_s` at `fps` (`Scene.n_frames`; also the env ids'
    ``max_episode_steps``, read from a scene's config without building it)."""
    return int(round(duration_s * fps))


@dataclass(frozen=True)
class Scene:
    """A complete, validated scene. `domain_*` bound the region the grid solvers simulate.

    Outside the domain the MPM boundary is open: particles leave it ballistically.
    """

    name: str
    materials: Mapping[str, Material]
    bodies: tuple[AnyBody, ...]
    colliders: tuple[Collider, ...]
    actuators: tuple[Actuator, ...]
    camera_rig: CameraRig
    lights: tuple[PointLight, ...]
    domain_lo_m: tuple[float, float, float]
    domain_hi_m: tuple[float, float, float]
    duration_s: float = 10.0
    fps: float = 24.0
    gravity_m_s2: tuple[float, float, float] = (0.0, -9.81, 0.0)
    wind: Wind | None = None
    background: tuple[float, float, float] = (0.92, 0.93, 0.95)
    description: str = ""
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        owner = f"Scene({self.name!r})"
        if self.wind is not None and not isinstance(self.wind, Wind):
            raise SceneError(f"{owner}.wind must be a Wind or None, got {type(self.wind).__name__}")
        object.__setattr__(self, "bodies", tuple(self.bodies))
        object.__setattr__(self, "colliders", tuple(self.colliders))
        object.__setattr__(self, "actuators", tuple(self.actuators))
        object.__setattr__(self, "lights", tuple(self.lights))
        object.__setattr__(self, "materials", dict(self.materials))
        for key in ("domain_lo_m", "domain_hi_m", "gravity_m_s2"):
            object.__setattr__(self, key, _vec3(owner, key, getattr(self, key)))
        object.__setattr__(self, "background", _color(owner, self.background))
        if not self.bodies:
            raise SceneError(f"{owner} has no bodies")
        if WIND_PARAMETERS in self.materials:
            raise SceneError(f"{owner}: no material may be named {WIND_PARAMETERS!r} (the mean wind's parameters use that name)")
        for name, material in self.materials.items():
            if not isinstance(material, Material):
                raise SceneError(f"{owner}.materials[{name!r}] must be a Material, got {type(material).__name__}")
        names = [b.name for b in self.bodies] + [c.name for c in self.colliders]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise SceneError(f"{owner}: names must be unique across bodies and colliders, repeated: {duplicates}")
        for body in self.bodies:
            if not isinstance(body, (Body, Cloth, RigidBody, Liquid, Smoke)):
                raise SceneError(f"{owner}: bodies must be Body, Cloth, RigidBody, Liquid or Smoke, got {type(body).__name__}")
            expected = {Body: "mpm", Cloth: "xpbd", RigidBody: "rigid", Liquid: "flip", Smoke: "smoke"}[type(body)]
            if body.material in self.materials and self.materials[body.material].solver != expected:
                raise SceneError(
                    f"{owner}: {type(body).__name__} {body.name!r} needs a material simulated by {expected!r}, "
                    f"but {body.material!r} is a {type(self.materials[body.material]).__name__} ({self.materials[body.material].solver!r})"
                )
            if body.material not in self.materials:
                raise SceneError(
                    f"{owner}: body {body.name!r} uses material {body.material!r}, "
                    f"not one of the scene's materials {sorted(self.materials)}"
                )
        bodies = {b.name: b for b in self.bodies}
        actuator_names = [a.name for a in self.actuators]
        if len(set(actuator_names)) != len(actuator_names):
            raise SceneError(f"{owner}: actuator names must be unique, got {actuator_names}")
        for actuator in self.actuators:
            if isinstance(actuator, WindControl):
                if self.wind is None:
                    raise SceneError(f"{owner}: actuator {actuator.name!r} controls the wind, but the scene has no Wind")
                continue
            if actuator.body not in bodies:
                raise SceneError(f"{owner}: actuator {actuator.name!r} drives unknown body {actuator.body!r}; bodies: {sorted(bodies)}")
            if isinstance(actuator, JetControl) and not (isinstance(bodies[actuator.body], Liquid) and bodies[actuator.body].jets):
                raise SceneError(f"{owner}: jet control {actuator.name!r} needs a Liquid with jets, {actuator.body!r} is not one")
            if isinstance(actuator, SourceControl) and not isinstance(bodies[actuator.body], Smoke):
                raise SceneError(f"{owner}: source control {actuator.name!r} needs a Smoke body, {actuator.body!r} is not one")
            if isinstance(actuator, Muscle):
                if not isinstance(bodies[actuator.body], Body):
                    raise SceneError(f"{owner}: muscle {actuator.name!r} needs an MPM Body, {actuator.body!r} is not one")
                missing = sorted(set(actuator.parts) - set(bodies[actuator.body].part_names))
                if missing:
                    raise SceneError(
                        f"{owner}: muscle {actuator.name!r} names parts {missing} that body {actuator.body!r} "
                        f"does not have; its parts: {list(bodies[actuator.body].part_names)}"
                    )
        if not 1 <= len(self.lights) <= 3:
            raise SceneError(f"{owner} needs 1 to 3 point lights, got {len(self.lights)}")
        if not (math.isfinite(self.fps) and 1.0 <= self.fps <= 1000.0):
            raise SceneError(f"{owner}.fps = {self.fps!r} must be in [1, 1000]")
        if not (math.isfinite(self.duration_s) and 0.0 < self.duration_s <= 3600.0):
            raise SceneError(f"{owner}.duration_s = {self.duration_s!r} must be in (0, 3600]")
        if self.n_frames < 1:
            raise SceneError(
                f"{owner}.duration_s = {self.duration_s!r} is shorter than one frame ({self.frame_dt_s:.4g} s at "
                f"{self.fps:g} fps); an episode needs at least one frame: use duration_s >= {self.frame_dt_s:.4g}"
            )
        lo, hi = np.asarray(self.domain_lo_m), np.asarray(self.domain_hi_m)
        if not (hi > lo).all():
            raise SceneError(f"{owner}: domain_hi_m {self.domain_hi_m} must exceed domain_lo_m {self.domain_lo_m} on every axis")
        for body in self.bodies:
            if isinstance(body, Smoke):
                self._check_smoke(body, bodies, lo, hi)
                continue
            if isinstance(body, Liquid):  # its shape is clipped to the domain (a tank is filled to its walls)
                for jet in body.jets:
                    if (np.asarray(jet.centre_m) < lo).any() or (np.asarray(jet.centre_m) > hi).any():
                        raise SceneError(f"{owner}: a jet of {body.name!r} at {list(jet.centre_m)} lies outside the "
                                         f"simulation domain {list(self.domain_lo_m)} .. {list(self.domain_hi_m)}; move it inside")
                continue
            b_lo, b_hi = body.shape.bounds() if isinstance(body, Body) else body.bounds()
            if (b_lo < lo).any() or (b_hi > hi).any():
                raise SceneError(
                    f"{owner}: body {body.name!r} (bounds {np.round(b_lo, 3).tolist()} .. {np.round(b_hi, 3).tolist()}) "
                    f"starts outside the simulation domain {list(self.domain_lo_m)} .. {list(self.domain_hi_m)}; "
                    "enlarge the domain or move the body"
                )

    def _check_smoke(self, smoke: Smoke, bodies: Mapping[str, AnyBody], lo: np.ndarray, hi: np.ndarray) -> None:
        owner = f"Scene({self.name!r})"
        for source in smoke.sources:
            if source.attached_to is not None:
                carrier = bodies.get(source.attached_to)
                if not isinstance(carrier, RigidBody):
                    raise SceneError(f"{owner}: a source of {smoke.name!r} is attached to {source.attached_to!r}, which is "
                                     f"not a RigidBody of the scene; rigid bodies: "
                                     f"{sorted(n for n, b in bodies.items() if isinstance(b, RigidBody))}")
            s_lo, s_hi = source.shape.bounds()
            if (s_lo < lo).any() or (s_hi > hi).any():
                raise SceneError(f"{owner}: a source of {smoke.name!r} (bounds {np.round(s_lo, 3).tolist()} .. "
                                 f"{np.round(s_hi, 3).tolist()}) reaches outside the simulation domain "
                                 f"{list(self.domain_lo_m)} .. {list(self.domain_hi_m)}; move it inside")

    # ------------------------------------------------------------------ derived
    @property
    def solvers(self) -> frozenset[str]:
        """The solvers this scene needs, derived from the materials its bodies use."""
        return frozenset(self.materials[b.material].solver for b in self.bodies)

    @property
    def frame_dt_s(self) -> float:
        return 1.0 / self.fps

    @property
    def n_frames(self) -> int:
        """Frames in an episode (the env truncates after this many steps)."""
        return frame_count(self.duration_s, self.fps)

    @property
    def action_size(self) -> int:
        return sum(a.action_size for a in self.actuators)

    def parameters(self) -> dict[str, dict[str, float]]:
        """Physical parameters by material name, units in the parameter names; a scene with a
        `Wind` also lists the mean wind under ``"wind"`` (`Wind.parameters`)."""
        out = {name: material.parameters() for name, material in self.materials.items()}
        if self.wind is not None:
            out[WIND_PARAMETERS] = self.wind.parameters()
        return out

    def with_parameters(self, overrides: Mapping[str, Mapping[str, Any]] | None) -> "Scene":
        """A copy with some parameters replaced: ``{"jelly": {"youngs_modulus_pa": 2e5}}`` for a
        material, ``{"wind": {"speed_m_s": 3.0}}`` for the mean wind of a scene with a `Wind`."""
        if not overrides:
            return self
        if not isinstance(overrides, Mapping):
            raise ParameterError(f"params must be a mapping of material name -> {{parameter: value}}, got {type(overrides).__name__}")
        known = set(self.materials) | ({WIND_PARAMETERS} if self.wind is not None else set())
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ParameterError(
                f"scene {self.name!r} has no material(s) {unknown}; its materials: {sorted(self.materials)}"
                + (" (and 'wind' for its mean wind)" if self.wind is not None else "")
            )
        materials = dict(self.materials)
        wind = self.wind
        for name, values in overrides.items():
            if not isinstance(values, Mapping):
                raise ParameterError(f"params[{name!r}] must be a mapping of parameter -> value, got {values!r}")
            if name == WIND_PARAMETERS:
                wind = wind.with_overrides(values)
            else:
                materials[name] = materials[name].with_overrides(values)
        return dataclasses.replace(self, materials=materials, wind=wind)


def describe_actions(actuators: Sequence[Actuator]) -> list[str]:
    """Human-readable meaning of each action component, in order."""
    labels: list[str] = []
    for actuator in actuators:
        if isinstance(actuator, BodyForce):
            labels += [f"{actuator.name}: {axis} acceleration of {actuator.body} / {actuator.max_accel_m_s2:g} m/s^2" for axis in "xyz"]
        elif isinstance(actuator, WindControl):
            labels += [f"{actuator.name}: change of the mean wind along {axis} / {actuator.max_change_m_s:g} m/s" for axis in "xz"]
        elif isinstance(actuator, JetControl):
            labels.append(f"{actuator.name}: relative change of {actuator.body}'s jet speed / {actuator.max_change_fraction:g}")
        elif isinstance(actuator, SourceControl):
            labels.append(f"{actuator.name}: relative change of {actuator.body}'s smoke rate / {actuator.max_change_fraction:g}")
        else:
            labels.append(f"{actuator.name}: extra activation of {actuator.body} parts {list(actuator.parts)}")
    return labels
