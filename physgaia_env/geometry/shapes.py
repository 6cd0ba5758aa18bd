"""Signed-distance shapes: analytic primitives, unions and rigid placement.

Every shape is an immutable (frozen) dataclass with three operations:

* ``sdf(points)``: signed distance in metres for an (N,3) array of points
  (negative inside). Exact for every primitive and under ``Transformed``;
  ``Union`` is exact outside its children and a conservative bound inside or
  when smooth (never larger in magnitude than the true distance, same sign);
  ``Intersection`` and ``Difference`` are exact inside and a conservative
  bound outside.
* ``bounds()``: the axis-aligned box ``(lo, hi)`` containing the solid
  (infinite entries for unbounded shapes such as ``HalfSpace``).
* ``mesh(resolution)``: a triangle mesh ``(vertices float32 (V,3), faces
  int32 (F,3))`` with vertices on the surface and counter-clockwise winding
  seen from outside, for rendering static colliders and exporting.

Shapes are defined in their own local frame; ``Transformed`` places one in the
world (right-handed, y up, metres, ground at y = 0).
"""

from __future__ import annotations

import abc
import functools
import math
from dataclasses import dataclass, field

import numpy as np
from skimage.measure import marching_cubes

from physgaia_env.geometry import meshing
from physgaia_env.geometry.rotation import as_rotation_matrix, rotation_between

_IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
_MIN_RESOLUTION = 4
_SDF_MESH_CHUNK = 1 << 18  # grid nodes per sdf call when meshing by marching cubes (bounds the work arrays)
CULL_CELLS = 24  # CulledUnion: culling cubes along the union's longest side
CULL_PAD = 0.5  # CulledUnion: the culling grid reaches this fraction of the longest side beyond the box


# --------------------------------------------------------------------------- validation


def _set(obj, name: str, value) -> None:
    object.__setattr__(obj, name, value)


def _number(owner: str, name: str, value, *, positive: bool = False, non_negative: bool = False) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{owner}.{name} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise ValueError(f"{owner}.{name} must be finite, got {value!r}")
    if positive and number <= 0.0:
        raise ValueError(f"{owner}.{name} must be > 0, got {value!r}")
    if non_negative and number < 0.0:
        raise ValueError(f"{owner}.{name} must be >= 0, got {value!r}")
    return number


def _vec3(owner: str, name: str, value, *, positive: bool = False) -> tuple[float, float, float]:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (3,) or not np.all(np.isfinite(array)):
        raise ValueError(f"{owner}.{name} must be 3 finite numbers, got {value!r}")
    if positive and np.any(array <= 0.0):
        raise ValueError(f"{owner}.{name} must be > 0 in every component, got {value!r}")
    return tuple(float(v) for v in array)


def _as_points(points) -> np.ndarray:
    array = np.asarray(points, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(f"points must be an (N, 3) array, got shape {array.shape}")
    return array


def _check_resolution(resolution) -> int:
    if int(resolution) != resolution or resolution < _MIN_RESOLUTION:
        raise ValueError(f"mesh resolution must be an integer >= {_MIN_RESOLUTION}, got {resolution!r}")
    return int(resolution)


def _box_bounds_rotated(lo: np.ndarray, hi: np.ndarray, rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box around ``rotation @ x`` for x in the box [lo, hi] (infinite entries allowed)."""
    with np.errstate(invalid="ignore"):
        a, b = rotation * lo[None, :], rotation * hi[None, :]
    a = np.where(rotation == 0.0, 0.0, a)
    b = np.where(rotation == 0.0, 0.0, b)
    return np.minimum(a, b).sum(axis=1), np.maximum(a, b).sum(axis=1)


def sdf_mesh(shape: "Shape", cells: int, lo=None, hi=None) -> tuple[np.ndarray, np.ndarray]:
    """Closed outward surface of ``shape`` by marching cubes of its sdf over its bounds.

    The grid has ``cells`` cubes along the longest side of the box ``[lo, hi]``
    (default ``shape.bounds()``), padded by two cubes so the surface closes.
    Marching cubes (scikit-image) places vertices by linear interpolation; two
    Newton steps along the sdf gradient then move each onto the zero level
    (for an exact or 1-Lipschitz conservative sdf they only move it closer).
    Sharp creases come out chamfered by about one cube. Deterministic.
    """
    cells = _check_resolution(cells)
    bounds = shape.bounds()
    lo = np.asarray(bounds[0] if lo is None else lo, dtype=np.float64)
    hi = np.asarray(bounds[1] if hi is None else hi, dtype=np.float64)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))) or np.any(hi <= lo):
        raise ValueError(f"{type(shape).__name__}.mesh needs a finite, non-empty box to mesh in, got "
                         f"{lo.tolist()} .. {hi.tolist()}: intersect an unbounded shape with a bounded one")
    dx = float(np.max(hi - lo)) / cells
    lo, hi = lo - 2.0 * dx, hi + 2.0 * dx
    counts = np.ceil((hi - lo) / dx).astype(np.int64) + 1
    axes = [lo[i] + dx * np.arange(counts[i]) for i in range(3)]
    volume = np.empty(int(np.prod(counts)))
    plane = int(counts[1] * counts[2])
    yz = np.stack(np.meshgrid(axes[1], axes[2], indexing="ij"), axis=-1).reshape(-1, 2)
    rows = max(1, _SDF_MESH_CHUNK // plane)
    for first in range(0, int(counts[0]), rows):
        xs = axes[0][first : first + rows]
        block = np.concatenate([np.repeat(xs, plane)[:, None], np.tile(yz, (len(xs), 1))], axis=1)
        volume[first * plane : first * plane + len(block)] = shape.sdf(block)
    volume = volume.reshape(tuple(counts))
    if not (volume.min() < 0.0 < volume.max()):
        raise ValueError(f"{type(shape).__name__}.mesh: the sdf has no zero crossing on the grid "
                         f"(cells={cells}, cube {dx:.3g} m): the shape is empty or thinner than a cube; "
                         "raise the resolution")
    volume[volume == 0.0] = 1e-12 * dx  # a node exactly on the surface would make degenerate triangles
    vertices, faces, _, _ = marching_cubes(volume, level=0.0, spacing=(dx, dx, dx), gradient_direction="descent")
    vertices = vertices + lo
    for _ in range(2):
        vertices = vertices - shape.sdf(vertices)[:, None] * shape.sdf_gradient(vertices, step=1e-3 * dx)
    return meshing.finish(vertices, faces)


# --------------------------------------------------------------------------- base


class Shape(abc.ABC):
    """A solid described by its signed distance function (metres, negative inside)."""

    @abc.abstractmethod
    def sdf(self, points) -> np.ndarray:
        """Signed distance (N,) float64 of each of the (N,3) ``points``."""

    @abc.abstractmethod
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned box ``(lo (3,), hi (3,))`` containing the solid."""

    @abc.abstractmethod
    def mesh(self, resolution: int = 32) -> tuple[np.ndarray, np.ndarray]:
        """Surface triangles ``(vertices float32 (V,3), faces int32 (F,3))``, outward winding.

        ``resolution`` is roughly the number of segments around the shape's
        largest circumference or side.
        """

    def rotated_bounds(self, rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned box containing ``rotation @ x`` for x in the solid.

        Round primitives override this with their exact (tight) box; the
        default is the box around the rotated ``bounds()``.
        """
        lo, hi = self.bounds()
        return _box_bounds_rotated(lo, hi, rotation)

    def sdf_gradient(self, points, step: float = 1e-5) -> np.ndarray:
        """Unit outward normals (N,3): the normalised central-difference sdf gradient.

        ``step`` (metres) is the finite-difference half-width. Where the
        gradient vanishes (e.g. a sphere's centre) the normal is zero.
        """
        points = _as_points(points)
        grad = np.empty_like(points)
        for axis in range(3):
            offset = np.zeros(3)
            offset[axis] = step
            grad[:, axis] = self.sdf(points + offset) - self.sdf(points - offset)
        norm = np.linalg.norm(grad, axis=1, keepdims=True)
        return np.divide(grad, norm, out=np.zeros_like(grad), where=norm > 1e-12 * step)


# --------------------------------------------------------------------------- primitives


@dataclass(frozen=True)
class Sphere(Shape):
    """Ball of ``radius`` metres centred at the origin. Exact sdf."""

    radius: float

    def __post_init__(self):
        _set(self, "radius", _number("Sphere", "radius", self.radius, positive=True))

    def sdf(self, points) -> np.ndarray:
        return np.linalg.norm(_as_points(points), axis=1) - self.radius

    def bounds(self):
        return np.full(3, -self.radius), np.full(3, self.radius)

    def rotated_bounds(self, rotation):
        return self.bounds()

    def mesh(self, resolution: int = 32):
        """UV sphere: ``resolution`` segments around, ``resolution // 2`` from pole to pole."""
        resolution = _check_resolution(resolution)
        profile = meshing.polyline(meshing.arc(0.0, 0.0, self.radius, -np.pi / 2, np.pi / 2, max(2, resolution // 2)))
        return meshing.finish(*meshing.revolve(profile, resolution))


@dataclass(frozen=True)
class Ellipsoid(Shape):
    """Ellipsoid with semi-axes ``radii`` (metres, along local x, y, z) centred at the origin.

    The sdf is exact: the closest surface point is found by Newton iteration
    on the concave function ``S(u)^(-1/2)`` (monotone, quadratically
    convergent; see ``_closest_point``), so distances are correct far from
    the surface too, which keeps smooth-union blends (the cow) well shaped.
    """

    radii: tuple[float, float, float]

    def __post_init__(self):
        _set(self, "radii", _vec3("Ellipsoid", "radii", self.radii, positive=True))

    def _closest_point(self, y: np.ndarray) -> np.ndarray:
        """Closest surface point to each row of ``y`` (points in the first octant, y >= 0).

        The closest point is ``x_i = e_i^2 y_i / (u + d_i)`` with
        ``d_i = e_i^2 - e_min^2`` and ``u >= 0`` the root of
        ``S(u) = sum_i (e_i y_i / (u + d_i))^2 = 1``. ``S^(-1/2)`` is concave
        and increasing in u, so Newton from a lower bound of the root climbs
        monotonically onto it. When ``S(0) <= 1`` with y on the minor-axis
        plane (no root), the closest point leaves that plane: the minor
        coordinates follow from the surface equation instead.
        """
        e = np.asarray(self.radii)
        e_min = e.min()
        d = e * e - e_min * e_min
        minor = d == 0.0
        a = e * y
        y_minor = np.linalg.norm(y[:, minor], axis=1)

        def s_of(u, a):
            denom = u[:, None] + d[None, :]
            q = np.divide(a, denom, out=np.zeros_like(a), where=a > 0.0)
            return denom, q, np.sum(q * q, axis=1)

        u = np.maximum.reduce([e_min * y_minor, np.linalg.norm(a, axis=1) - d.max(), np.zeros(len(y))])
        # S(u0) > 1: the root lies above u0; otherwise u0 is the root or 0 (no root). Iterate unconverged rows only.
        active = np.flatnonzero(s_of(u, a)[2] > 1.0)
        for _ in range(64):
            if len(active) == 0:
                break
            a_act = a[active]
            denom, q, s = s_of(u[active], a_act)
            t = np.sum(np.divide(q * q, denom, out=np.zeros_like(q), where=a_act > 0.0), axis=1)
            step = np.maximum(s * (np.sqrt(s) - 1.0) / t, 0.0)
            u[active] += step
            active = active[step > 1e-15 * (u[active] + e_min * e_min)]
        denom = u[:, None] + d[None, :]
        x = np.divide(e * e * y, denom, out=np.zeros_like(y), where=denom > 0.0)
        off_plane = u == 0.0
        if np.any(off_plane) and np.any(minor):
            rest = np.sum((x[off_plane][:, ~minor] / e[~minor]) ** 2, axis=1)
            height = e_min * np.sqrt(np.maximum(0.0, 1.0 - rest))
            direction = np.zeros((int(off_plane.sum()), int(minor.sum())))
            y_sub, norm_sub = y[off_plane][:, minor], y_minor[off_plane]
            has_dir = norm_sub > 0.0
            direction[has_dir] = y_sub[has_dir] / norm_sub[has_dir, None]
            direction[~has_dir, 0] = 1.0
            block = x[off_plane]
            block[:, minor] = height[:, None] * direction
            x[off_plane] = block
        return x

    def sdf(self, points) -> np.ndarray:
        y = np.abs(_as_points(points))
        e = np.asarray(self.radii)
        distance = np.linalg.norm(self._closest_point(y) - y, axis=1)
        inside = np.sum((y / e) ** 2, axis=1) < 1.0
        return np.where(inside, -distance, distance)

    def bounds(self):
        e = np.asarray(self.radii)
        return -e, e

    def rotated_bounds(self, rotation):
        half = np.sqrt(np.sum((np.asarray(rotation) * np.asarray(self.radii)[None, :]) ** 2, axis=1))
        return -half, half

    def mesh(self, resolution: int = 32):
        """A UV sphere scaled by ``radii`` (vertices exactly on the surface)."""
        vertices, faces = Sphere(1.0).mesh(resolution)
        return (vertices.astype(np.float64) * np.asarray(self.radii)).astype(np.float32), faces


@dataclass(frozen=True)
class Box(Shape):
    """Box ``|x_i| <= half_extents[i]`` (metres) with edges and corners rounded by ``rounding``.

    The rounded box keeps its outer size: rounding only trims edges and
    corners. ``0 <= rounding <= min(half_extents)``. Exact sdf.
    """

    half_extents: tuple[float, float, float]
    rounding: float = 0.0

    def __post_init__(self):
        half = _vec3("Box", "half_extents", self.half_extents, positive=True)
        rounding = _number("Box", "rounding", self.rounding, non_negative=True)
        if rounding > min(half):
            raise ValueError(f"Box.rounding must be <= min(half_extents) = {min(half)}, got {rounding}")
        _set(self, "half_extents", half)
        _set(self, "rounding", rounding)

    def sdf(self, points) -> np.ndarray:
        q = np.abs(_as_points(points)) - (np.asarray(self.half_extents) - self.rounding)
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        inside = np.minimum(q.max(axis=1), 0.0)
        return outside + inside - self.rounding

    def bounds(self):
        half = np.asarray(self.half_extents)
        return -half, half

    def rotated_bounds(self, rotation):
        core = np.asarray(self.half_extents) - self.rounding
        lo, hi = _box_bounds_rotated(-core, core, np.asarray(rotation))
        return lo - self.rounding, hi + self.rounding

    def mesh(self, resolution: int = 32):
        """Gridded faces (``resolution`` cells along the longest side) with rounded bands."""
        resolution = _check_resolution(resolution)
        return meshing.finish(*meshing.rounded_box(self.half_extents, self.rounding, resolution))


@dataclass(frozen=True)
class Cylinder(Shape):
    """Solid cylinder about the local y axis: ``radius``, ``|y| <= half_height`` (metres).

    ``rounding`` rounds the two circular edges (jelly moulds, pancakes);
    ``0 <= rounding <= min(radius, half_height)``. Exact sdf.
    """

    radius: float
    half_height: float
    rounding: float = 0.0

    def __post_init__(self):
        radius = _number("Cylinder", "radius", self.radius, positive=True)
        half_height = _number("Cylinder", "half_height", self.half_height, positive=True)
        rounding = _number("Cylinder", "rounding", self.rounding, non_negative=True)
        if rounding > min(radius, half_height):
            raise ValueError(
                f"Cylinder.rounding must be <= min(radius, half_height) = {min(radius, half_height)}, got {rounding}"
            )
        _set(self, "radius", radius)
        _set(self, "half_height", half_height)
        _set(self, "rounding", rounding)

    def sdf(self, points) -> np.ndarray:
        p = _as_points(points)
        r = self.rounding
        dr = np.hypot(p[:, 0], p[:, 2]) - (self.radius - r)
        dy = np.abs(p[:, 1]) - (self.half_height - r)
        outside = np.hypot(np.maximum(dr, 0.0), np.maximum(dy, 0.0))
        return outside + np.minimum(np.maximum(dr, dy), 0.0) - r

    def bounds(self):
        half = np.array([self.radius, self.half_height, self.radius])
        return -half, half

    def rotated_bounds(self, rotation):
        axis = np.asarray(rotation)[:, 1]
        r = self.rounding
        half = np.abs(axis) * (self.half_height - r) + (self.radius - r) * np.sqrt(np.maximum(0.0, 1 - axis**2)) + r
        return -half, half

    def mesh(self, resolution: int = 32):
        """Surface of revolution: caps with radial rings, rounded edges, gridded side."""
        resolution = _check_resolution(resolution)
        r, big_r, h = self.rounding, self.radius, self.half_height
        cap_cells = max(1, resolution // 8)
        arc_cells = max(2, resolution // 8)
        side_cells = max(1, int(round(resolution * (h - r) / (np.pi * big_r))))
        pieces = [meshing.segment((0.0, -h), (big_r - r, -h), cap_cells)]
        if r > 0.0:
            pieces.append(meshing.arc(big_r - r, -h + r, r, -np.pi / 2, 0.0, arc_cells))
        pieces.append(meshing.segment((big_r, -h + r), (big_r, h - r), side_cells))
        if r > 0.0:
            pieces.append(meshing.arc(big_r - r, h - r, r, 0.0, np.pi / 2, arc_cells))
        pieces.append(meshing.segment((big_r - r, h), (0.0, h), cap_cells))
        profile = meshing.polyline(*pieces)
        return meshing.finish(*meshing.revolve(profile, resolution))


@dataclass(frozen=True)
class Capsule(Shape):
    """All points within ``radius`` metres of the segment from ``a`` to ``b``. Exact sdf."""

    a: tuple[float, float, float]
    b: tuple[float, float, float]
    radius: float

    def __post_init__(self):
        _set(self, "a", _vec3("Capsule", "a", self.a))
        _set(self, "b", _vec3("Capsule", "b", self.b))
        _set(self, "radius", _number("Capsule", "radius", self.radius, positive=True))

    def sdf(self, points) -> np.ndarray:
        p = _as_points(points)
        a, b = np.asarray(self.a), np.asarray(self.b)
        ab = b - a
        length2 = float(ab @ ab)
        t = np.zeros(len(p)) if length2 == 0.0 else np.clip((p - a) @ ab / length2, 0.0, 1.0)
        return np.linalg.norm(p - a - t[:, None] * ab, axis=1) - self.radius

    def bounds(self):
        return self.rotated_bounds(np.eye(3))

    def rotated_bounds(self, rotation):
        ends = np.stack([self.a, self.b]) @ np.asarray(rotation).T
        return ends.min(axis=0) - self.radius, ends.max(axis=0) + self.radius

    def mesh(self, resolution: int = 32):
        """A y-axis capsule of revolution, rotated onto ``a -> b``."""
        resolution = _check_resolution(resolution)
        a, b = np.asarray(self.a), np.asarray(self.b)
        length = float(np.linalg.norm(b - a))
        r, half = self.radius, 0.5 * length
        arc_cells = max(2, resolution // 4)
        pieces = [meshing.arc(0.0, -half, r, -np.pi / 2, 0.0, arc_cells)]
        if length > 0.0:
            side_cells = max(1, int(round(resolution * length / (2 * np.pi * r))))
            pieces.append(meshing.segment((r, -half), (r, half), side_cells))
        pieces.append(meshing.arc(0.0, half, r, 0.0, np.pi / 2, arc_cells))
        profile = meshing.polyline(*pieces)
        vertices, faces = meshing.revolve(profile, resolution)
        rotation = np.eye(3) if length == 0.0 else rotation_between((0.0, 1.0, 0.0), b - a)
        return meshing.finish(vertices @ rotation.T + 0.5 * (a + b), faces)


@dataclass(frozen=True)
class Torus(Shape):
    """Solid ring torus about the local y axis, centred at the origin (a cereal loop, a ring).

    The tube of radius ``minor_radius`` follows the centre circle of radius
    ``major_radius`` in the y = 0 plane; ``0 < minor_radius < major_radius``
    (metres), so the hole is open. Exact sdf: the distance to the centre
    circle less the tube radius. Volume ``2 pi^2 R r^2``.
    """

    major_radius: float
    minor_radius: float

    def __post_init__(self):
        major = _number("Torus", "major_radius", self.major_radius, positive=True)
        minor = _number("Torus", "minor_radius", self.minor_radius, positive=True)
        if minor >= major:
            raise ValueError(f"Torus.minor_radius must be < major_radius = {major} (a ring torus with an open "
                             f"hole), got {minor}: lower minor_radius or raise major_radius")
        _set(self, "major_radius", major)
        _set(self, "minor_radius", minor)

    @property
    def volume(self) -> float:
        """Volume in m^3: ``2 pi^2 R r^2`` (Pappus)."""
        return 2.0 * math.pi**2 * self.major_radius * self.minor_radius**2

    def sdf(self, points) -> np.ndarray:
        p = _as_points(points)
        return np.hypot(np.hypot(p[:, 0], p[:, 2]) - self.major_radius, p[:, 1]) - self.minor_radius

    def bounds(self):
        outer = self.major_radius + self.minor_radius
        return np.array([-outer, -self.minor_radius, -outer]), np.array([outer, self.minor_radius, outer])

    def rotated_bounds(self, rotation):
        axis = np.asarray(rotation)[:, 1]
        half = self.major_radius * np.sqrt(np.maximum(0.0, 1.0 - axis**2)) + self.minor_radius
        return -half, half

    def mesh(self, resolution: int = 32):
        """Parametric torus: ``resolution`` segments around the axis, proportionally fewer (at least 8)
        around the tube; closed and watertight, vertices exactly on the surface."""
        resolution = _check_resolution(resolution)
        tube = max(8, int(round(resolution * self.minor_radius / self.major_radius)))
        around = np.linspace(0.0, 2.0 * np.pi, resolution, endpoint=False)
        # the tube circle in the (r, y) half-plane, counter-clockwise: the solid lies to its left (see revolve)
        profile = np.linspace(0.0, 2.0 * np.pi, tube, endpoint=False)
        rho = self.major_radius + self.minor_radius * np.cos(profile)
        height = self.minor_radius * np.sin(profile)
        vertices = np.stack(
            [rho[:, None] * np.cos(around)[None, :], np.broadcast_to(height[:, None], (tube, resolution)),
             rho[:, None] * np.sin(around)[None, :]], axis=-1).reshape(-1, 3)
        index = np.arange(tube * resolution).reshape(tube, resolution)
        a, b = index, np.roll(index, -1, axis=1)
        c, d = np.roll(a, -1, axis=0), np.roll(b, -1, axis=0)
        faces = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])
        return meshing.finish(vertices, faces)


@dataclass(frozen=True)
class Lathe(Shape):
    """A solid of revolution about the local y axis: a polygon in the (r, y) half-plane, turned.

    ``profile`` is the polygon's boundary away from the axis as (r, y) points (metres), from a
    point on the axis (r = 0) to another, every point between with r > 0, walked with the solid
    on the left (counter-clockwise with r to the right and y up; e.g. a basin goes out along its
    underside, up its outer wall, over the rim, down the inner wall and in along its floor); the
    axis closes it. Arcs are given as runs of points. Exact sdf: the distance in the meridian
    half-plane to the polygon, signed by a crossing count. Mesh: the profile revolved
    (``meshing.revolve``), watertight, vertices on the surface.
    """

    profile: tuple[tuple[float, float], ...]

    def __post_init__(self):
        try:
            points = np.asarray(self.profile, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"Lathe.profile must be (r, y) pairs, got {self.profile!r}") from None
        if points.ndim != 2 or points.shape[1] != 2 or len(points) < 3 or not np.all(np.isfinite(points)):
            raise ValueError(f"Lathe.profile must be 3 or more finite (r, y) pairs, got shape {points.shape}")
        if points[0, 0] != 0.0 or points[-1, 0] != 0.0 or np.any(points[1:-1, 0] <= 0.0):
            raise ValueError("Lathe.profile must start and end on the axis (r = 0) with r > 0 in between")
        closed = np.vstack([points, points[:1]])
        area = 0.5 * np.sum(closed[:-1, 0] * closed[1:, 1] - closed[1:, 0] * closed[:-1, 1])
        if area <= 0.0:
            raise ValueError("Lathe.profile must have the solid on its left (counter-clockwise in (r, y)); "
                             "reverse the points")
        edges = np.stack([closed[:-1], closed[1:]], axis=1)
        if np.any(np.all(edges[:, 0] == edges[:, 1], axis=1)):
            raise ValueError("Lathe.profile has repeated consecutive points; remove them")
        n = len(edges)
        for i in range(n):
            for j in range(i + 2, n):
                if (i == 0 and j == n - 1) or not _segments_cross(edges[i], edges[j]):
                    continue
                raise ValueError(f"Lathe.profile crosses itself (edges {i} and {j}); untangle the points")
        _set(self, "profile", tuple((float(r), float(y)) for r, y in points))

    def _edges(self) -> np.ndarray:
        """(E, 2, 2) edges of the profile (without the closing axis edge, which is no surface)."""
        points = np.asarray(self.profile)
        return np.stack([points[:-1], points[1:]], axis=1)

    def sdf(self, points) -> np.ndarray:
        p = _as_points(points)
        r, y = np.hypot(p[:, 0], p[:, 2]), p[:, 1]
        best = np.full(len(p), np.inf)
        inside = np.zeros(len(p), dtype=bool)
        for (r0, y0), (r1, y1) in self._edges():
            er, ey = r1 - r0, y1 - y0
            wr, wy = r - r0, y - y0
            t = np.clip((wr * er + wy * ey) / (er * er + ey * ey), 0.0, 1.0)
            np.minimum(best, (wr - t * er) ** 2 + (wy - t * ey) ** 2, out=best)
            if y0 != y1:  # a ray towards +r crosses this edge
                crossing = (y0 > y) != (y1 > y)
                inside ^= crossing & (r < r0 + (y - y0) * er / ey)
        distance = np.sqrt(best)
        return np.where(inside, -distance, distance)

    def bounds(self):
        points = np.asarray(self.profile)
        radius = points[:, 0].max()
        return (np.array([-radius, points[:, 1].min(), -radius]), np.array([radius, points[:, 1].max(), radius]))

    def mesh(self, resolution: int = 32):
        """The profile revolved in ``resolution`` segments."""
        resolution = _check_resolution(resolution)
        return meshing.finish(*meshing.revolve(np.asarray(self.profile), resolution))


def _segments_cross(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether the closed 2D segments a and b (each (2, 2)) share a point."""
    def side(p, q, x):
        return np.sign((q[0] - p[0]) * (x[1] - p[1]) - (q[1] - p[1]) * (x[0] - p[0]))

    d1, d2, d3, d4 = side(*a, b[0]), side(*a, b[1]), side(*b, a[0]), side(*b, a[1])
    if d1 * d2 < 0 and d3 * d4 < 0:
        return True
    def on(p, q, x):
        return bool(side(p, q, x) == 0 and min(p[0], q[0]) <= x[0] <= max(p[0], q[0])
                    and min(p[1], q[1]) <= x[1] <= max(p[1], q[1]))
    return on(*a, b[0]) or on(*a, b[1]) or on(*b, a[0]) or on(*b, a[1])


@dataclass(frozen=True)
class HalfSpace(Shape):
    """The solid ``normal . x <= offset`` (the ground is ``HalfSpace((0, 1, 0), 0.0)``).

    ``normal`` is normalised on construction; ``offset`` is in metres along it.
    Exact sdf ``normal . x - offset``. Unbounded: ``bounds()`` has infinite
    entries, and ``mesh()`` returns a large *finite* square instead.
    """

    normal: tuple[float, float, float]
    offset: float = 0.0

    def __post_init__(self):
        n = np.asarray(_vec3("HalfSpace", "normal", self.normal))
        norm = np.linalg.norm(n)
        if norm < 1e-12:
            raise ValueError(f"HalfSpace.normal must be non-zero, got {self.normal!r}")
        _set(self, "normal", tuple(float(v) for v in n / norm))
        _set(self, "offset", _number("HalfSpace", "offset", self.offset))

    def sdf(self, points) -> np.ndarray:
        return _as_points(points) @ np.asarray(self.normal) - self.offset

    def bounds(self):
        return self._bounds_for(np.asarray(self.normal))

    def rotated_bounds(self, rotation):
        return self._bounds_for(np.asarray(rotation) @ np.asarray(self.normal))

    def _bounds_for(self, n: np.ndarray):
        lo, hi = np.full(3, -np.inf), np.full(3, np.inf)
        axes = np.flatnonzero(n != 0.0)
        if len(axes) == 1:  # axis-aligned: one side is bounded by the plane
            k = axes[0]
            if n[k] > 0:
                hi[k] = self.offset / n[k]
            else:
                lo[k] = self.offset / n[k]
        return lo, hi

    def mesh(self, resolution: int = 4, half_size: float = 50.0):
        """A finite square of side ``2 * half_size`` metres on the plane, centred on the point
        ``offset * normal``, split into ``resolution`` x ``resolution`` cells, facing ``normal``."""
        resolution = _check_resolution(resolution)
        half_size = _number("HalfSpace.mesh", "half_size", half_size, positive=True)
        n = np.asarray(self.normal)
        helper = np.eye(3)[int(np.argmin(np.abs(n)))]
        t1 = np.cross(n, helper)
        t1 /= np.linalg.norm(t1)
        t2 = np.cross(n, t1)  # (t1, t2, n) is right-handed, so t1 x t2 = n
        s = np.linspace(-half_size, half_size, resolution + 1)
        grid = self.offset * n + s[:, None, None] * t1 + s[None, :, None] * t2
        idx = np.arange((resolution + 1) ** 2).reshape(resolution + 1, resolution + 1)
        p00, p10, p01, p11 = idx[:-1, :-1], idx[1:, :-1], idx[:-1, 1:], idx[1:, 1:]
        faces = np.concatenate([np.stack(t, -1).reshape(-1, 3) for t in ((p00, p10, p01), (p10, p11, p01))])
        return meshing.finish(grid.reshape(-1, 3), faces)


@dataclass(frozen=True)
class BowlShell(Shape):
    """A spherical fish bowl: a shell of outer ``radius`` and wall ``thickness`` (metres), open at the top.

    Centred at its own origin. The wall's mid-surface (radius
    ``radius - thickness / 2``) is cut at height ``opening_height`` (measured
    from the centre, the rim) and the cut is closed by a rounded rim: a
    half-torus of radius ``thickness / 2``, so glass reaches
    ``opening_height + thickness / 2``. The inside is hollow (positive sdf).
    Exact sdf (the rounded rim makes the closest-point map simple).
    """

    radius: float
    thickness: float
    opening_height: float

    def __post_init__(self):
        radius = _number("BowlShell", "radius", self.radius, positive=True)
        thickness = _number("BowlShell", "thickness", self.thickness, positive=True)
        height = _number("BowlShell", "opening_height", self.opening_height)
        if thickness >= radius:
            raise ValueError(f"BowlShell.thickness must be < radius = {radius}, got {thickness}")
        mid = radius - thickness / 2
        if abs(height) >= mid or math.sqrt(mid * mid - height * height) <= thickness / 2:
            raise ValueError(
                f"BowlShell.opening_height = {height} leaves no opening: the rim circle's radius "
                f"sqrt(mid^2 - opening_height^2) (mid = radius - thickness/2 = {mid}) must exceed thickness/2"
            )
        _set(self, "radius", radius)
        _set(self, "thickness", thickness)
        _set(self, "opening_height", height)

    @property
    def _mid_radius(self) -> float:
        return self.radius - self.thickness / 2

    @property
    def rim_radius(self) -> float:
        """Radius (metres) of the rim's centre circle, at height ``opening_height``."""
        return math.sqrt(self._mid_radius**2 - self.opening_height**2)

    def sdf(self, points) -> np.ndarray:
        p = _as_points(points)
        q_r, q_y = np.hypot(p[:, 0], p[:, 2]), p[:, 1]
        h, w = self.opening_height, self.rim_radius
        near_rim = h * q_r < w * q_y  # above the cone through the rim circle
        to_rim = np.hypot(q_r - w, q_y - h)
        to_mid_sphere = np.abs(np.hypot(q_r, q_y) - self._mid_radius)
        return np.where(near_rim, to_rim, to_mid_sphere) - self.thickness / 2

    def bounds(self):
        half = self.thickness / 2
        radial = self.radius if self.opening_height >= 0.0 else self.rim_radius + half
        return np.array([-radial, -self.radius, -radial]), np.array([radial, self.opening_height + half, radial])

    def mesh(self, resolution: int = 48):
        """Outer sphere up to the rim, a rounded rim, and the inner sphere back down (all outward).

        For a thin wall keep the chord sag ``radius * (1 - cos(pi / resolution))``
        below ``thickness`` so that the two walls' facets do not cross.
        """
        resolution = _check_resolution(resolution)
        half, h, w = self.thickness / 2, self.opening_height, self.rim_radius
        rim_angle = math.atan2(h, w)
        cells = lambda angle: max(2, int(round(resolution * angle / (2 * np.pi))))  # noqa: E731
        wall = rim_angle + np.pi / 2
        profile = meshing.polyline(
            meshing.arc(0.0, 0.0, self.radius, -np.pi / 2, rim_angle, cells(wall)),
            meshing.arc(w, h, half, rim_angle, rim_angle + np.pi, max(4, resolution // 8)),
            meshing.arc(0.0, 0.0, self.radius - self.thickness, rim_angle, -np.pi / 2, cells(wall)),
        )
        return meshing.finish(*meshing.revolve(profile, resolution))


# --------------------------------------------------------------------------- combinations


def _checked_shapes(owner: str, shapes) -> tuple:
    if not shapes:
        raise ValueError(f"{owner}.shapes must contain at least one shape")
    for i, shape in enumerate(shapes):
        if not isinstance(shape, Shape):
            raise ValueError(f"{owner}.shapes[{i}] must be a Shape, got {type(shape).__name__}")
    return tuple(shapes)


@dataclass(frozen=True, init=False)
class Union(Shape):
    """Union of shapes; with ``blend > 0`` (metres) a smooth union that fillets the joins.

    The smooth union blends, at every point, the two nearest children with the
    quadratic smooth minimum ``min(d1, d2) - k h^2 / 4``, ``h = max(k - |d1 -
    d2|, 0) / k``: symmetric in its children, 1-Lipschitz (so still a
    conservative distance bound), and it adds at most ``blend / 4`` of
    material. ``bounds()`` pads the children's boxes by that amount.
    ``mesh()`` concatenates the children's meshes (the fillets are not meshed).
    """

    shapes: tuple[Shape, ...]
    blend: float = field(default=0.0)

    def __init__(self, *shapes: Shape, blend: float = 0.0):
        _set(self, "shapes", _checked_shapes("Union", shapes))
        _set(self, "blend", _number("Union", "blend", blend, non_negative=True))

    def sdf(self, points) -> np.ndarray:
        points = _as_points(points)
        if len(self.shapes) == 1:
            return self.shapes[0].sdf(points)
        distances = np.stack([shape.sdf(points) for shape in self.shapes])
        if self.blend == 0.0:
            return distances.min(axis=0)
        nearest = np.partition(distances, 1, axis=0)
        d1, d2 = nearest[0], nearest[1]
        h = np.maximum(self.blend - (d2 - d1), 0.0) / self.blend
        return d1 - self.blend * h * h / 4.0

    def _pad(self, lo: np.ndarray, hi: np.ndarray):
        pad = self.blend / 4.0 if len(self.shapes) > 1 else 0.0
        return lo - pad, hi + pad

    def bounds(self):
        return self.rotated_bounds(np.eye(3))

    def rotated_bounds(self, rotation):
        boxes = [shape.rotated_bounds(rotation) for shape in self.shapes]
        lo = np.min([box[0] for box in boxes], axis=0)
        hi = np.max([box[1] for box in boxes], axis=0)
        return self._pad(lo, hi)

    def mesh(self, resolution: int = 32):
        meshes = [shape.mesh(resolution) for shape in self.shapes]
        offsets = np.cumsum([0] + [len(v) for v, _ in meshes[:-1]])
        vertices = np.concatenate([v for v, _ in meshes])
        faces = np.concatenate([f.astype(np.int64) + o for (_, f), o in zip(meshes, offsets)])
        return meshing.finish(vertices, faces)


@dataclass(frozen=True, init=False)
class Intersection(Shape):
    """The solid common to all ``shapes`` (e.g. an ellipsoid cut flat by a half-space: a hull).

    ``sdf`` is the maximum of the children's: exact inside (the nearest
    boundary is the nearest child boundary), a conservative bound outside
    (never larger than the true distance, so sphere tracing and collider
    grids stay safe). ``bounds`` is the intersection of the children's boxes
    (at least one child must be bounded along each axis). ``mesh`` is marching
    cubes of the sdf (``sdf_mesh``): ``resolution`` cubes along the box's
    longest side, creases chamfered by about one cube.
    """

    shapes: tuple[Shape, ...]

    def __init__(self, *shapes: Shape):
        _set(self, "shapes", _checked_shapes("Intersection", shapes))
        lo, hi = self.bounds()
        if np.any(lo > hi):
            raise ValueError("Intersection.shapes have boxes that do not overlap: the intersection is empty; "
                             "move the shapes so that they overlap")

    def sdf(self, points) -> np.ndarray:
        points = _as_points(points)
        result = self.shapes[0].sdf(points)
        for shape in self.shapes[1:]:
            result = np.maximum(result, shape.sdf(points))
        return result

    def bounds(self):
        return self.rotated_bounds(np.eye(3))

    def rotated_bounds(self, rotation):
        boxes = [shape.rotated_bounds(rotation) for shape in self.shapes]
        return np.max([box[0] for box in boxes], axis=0), np.min([box[1] for box in boxes], axis=0)

    def mesh(self, resolution: int = 32):
        return sdf_mesh(self, resolution)


@dataclass(frozen=True)
class Difference(Shape):
    """The solid ``a`` with ``b`` carved out of it (a basin: a cylinder less a narrower one above its floor).

    ``sdf = max(a, -b)``: exact inside, a conservative bound outside, as for
    ``Intersection``. ``bounds`` are ``a``'s (which must be bounded).
    ``mesh`` is marching cubes of the sdf (``sdf_mesh``, ``resolution`` cubes
    along the box's longest side): make walls at least two cubes thick.
    """

    a: Shape
    b: Shape

    def __post_init__(self):
        for name in ("a", "b"):
            if not isinstance(getattr(self, name), Shape):
                raise ValueError(f"Difference.{name} must be a Shape, got {type(getattr(self, name)).__name__}")

    def sdf(self, points) -> np.ndarray:
        points = _as_points(points)
        return np.maximum(self.a.sdf(points), -self.b.sdf(points))

    def bounds(self):
        return self.a.bounds()

    def rotated_bounds(self, rotation):
        return self.a.rotated_bounds(rotation)

    def mesh(self, resolution: int = 32):
        return sdf_mesh(self, resolution)


@dataclass(frozen=True, init=False)
class CulledUnion(Union):
    """A ``Union`` (no blend) of many parts whose sdf evaluates, at each point, only the parts that
    can be nearest there.

    The same solid, bounds, mesh and MuJoCo geoms as ``Union(*shapes)``. A culling grid of
    ``CULL_CELLS`` cubes along the union's longest side, reaching ``CULL_PAD`` of that side beyond
    its box, lists per cube the children whose sdf at the cube's centre is within twice the cube's
    half-diagonal of the smallest there: for 1-Lipschitz child sdfs (exact ones and the
    conservative bounds of ``Intersection``, ``Difference``, ``Union``) no other child can be the
    minimum anywhere in the cube, so the result is ``Union``'s minimum, bit for bit. Points
    beyond the grid evaluate every child. ``sdf_gradient`` is the nearest child's. Nest them (a
    house of columns, walls and a roof) so that whole groups are skipped at once. The grid is
    built on the first ``sdf`` call.
    """

    def __init__(self, *shapes: Shape):
        Union.__init__(self, *shapes)  # no blend: culling needs the plain minimum

    @functools.cached_property
    def _culling(self) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
        """(grid origin (3,), cube side, cubes per axis (3,), candidates (children, cubes) bool)."""
        lo, hi = self.bounds()
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError("CulledUnion needs bounded children (a HalfSpace is not): use Union for it")
        side = float(np.max(hi - lo)) / CULL_CELLS
        lo = lo - CULL_PAD * CULL_CELLS * side
        counts = np.ceil((hi + CULL_PAD * CULL_CELLS * side - lo) / side).astype(np.int64)
        axes = [lo[i] + side * (np.arange(counts[i]) + 0.5) for i in range(3)]
        centres = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        distances = np.stack([shape.sdf(centres) for shape in self.shapes])
        reach = 2.0 * (0.5 * math.sqrt(3.0) * side) * (1.0 + 1e-9) + 1e-12
        candidates = distances <= distances.min(axis=0, keepdims=True) + reach
        return lo, side, counts, np.ascontiguousarray(candidates)

    def _nearest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(the minimum of the children's sdfs, the index of the child attaining it) at each point."""
        lo, side, counts, candidates = self._culling
        scaled = (points - lo) * (1.0 / side)
        on_grid = np.all((scaled >= 0.0) & (scaled < counts), axis=1)
        rows = np.flatnonzero(on_grid)
        cell = scaled[rows].astype(np.int64)  # truncation is the floor here: scaled >= 0
        flat = (cell[:, 0] * counts[1] + cell[:, 1]) * counts[2] + cell[:, 2]
        value = np.full(len(points), np.inf)
        nearest = np.zeros(len(points), dtype=np.int64)
        off_grid = np.flatnonzero(~on_grid)
        for k, shape in enumerate(self.shapes):
            mine = rows[candidates[k][flat]]
            if len(off_grid):
                mine = np.concatenate([mine, off_grid])  # beyond the grid every child is a candidate
            if len(mine):
                d = shape.sdf(points[mine])
                closer = d < value[mine]
                value[mine[closer]] = d[closer]
                nearest[mine[closer]] = k
        return value, nearest

    def sdf(self, points) -> np.ndarray:
        return self._nearest(_as_points(points))[0]

    def sdf_gradient(self, points, step: float = 1e-5) -> np.ndarray:
        """The nearest child's ``sdf_gradient`` at each point: the union's gradient wherever one child
        is the nearest (away from the joins, where central differences of the minimum would blend
        the two), for the cost of one sdf and the nearest child's gradient."""
        points = _as_points(points)
        nearest = self._nearest(points)[1]
        normal = np.empty_like(points)
        for k, shape in enumerate(self.shapes):
            rows = np.flatnonzero(nearest == k)
            if len(rows):
                normal[rows] = shape.sdf_gradient(points[rows], step)
        return normal


@dataclass(frozen=True)
class Transformed(Shape):
    """``shape`` rigidly placed in the world: ``world = rotation @ local + translation``.

    ``rotation`` is a proper 3x3 rotation matrix or a ``(w, x, y, z)``
    quaternion (see ``rotation_from_euler_deg``); it is stored as a matrix
    (tuple of rows). ``translation`` is in metres. Distances are preserved, so
    an exact child sdf stays exact.
    """

    shape: Shape
    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation: tuple[tuple[float, float, float], ...] = _IDENTITY

    def __post_init__(self):
        if not isinstance(self.shape, Shape):
            raise ValueError(f"Transformed.shape must be a Shape, got {type(self.shape).__name__}")
        _set(self, "translation", _vec3("Transformed", "translation", self.translation))
        matrix = as_rotation_matrix(self.rotation, "Transformed.rotation")
        _set(self, "rotation", tuple(tuple(float(v) for v in row) for row in matrix))

    @property
    def matrix(self) -> np.ndarray:
        """The rotation as a (3,3) float64 array."""
        return np.asarray(self.rotation)

    def sdf(self, points) -> np.ndarray:
        local = _as_points(points) - np.asarray(self.translation)
        if self.rotation != _IDENTITY:  # a pure translation skips the (N,3) x (3,3) product, often slow in BLAS
            local = local @ self.matrix
        return self.shape.sdf(local)

    def bounds(self):
        return self.rotated_bounds(np.eye(3))

    def rotated_bounds(self, rotation):
        rotation = np.asarray(rotation)
        lo, hi = self.shape.rotated_bounds(rotation @ self.matrix)
        shift = rotation @ np.asarray(self.translation)
        return lo + shift, hi + shift

    def mesh(self, resolution: int = 32):
        vertices, faces = self.shape.mesh(resolution)
        world = vertices.astype(np.float64) @ self.matrix.T + np.asarray(self.translation)
        return meshing.finish(world, faces)
