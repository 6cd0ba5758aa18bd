"""A procedural winged statue for the PhysGaia "Lucy" scene (a cloth dropped onto a statue).

The release's Lucy scene drapes a cloth over the Stanford Lucy scan (a winged
angel raising a torch). No scan can be downloaded here, so ``Statue`` builds a
figure in its spirit from analytic parts: a stepped plinth; a long robe
flaring onto it, with a few folds; torso, shoulders, neck and head with a hair
bun; the right arm raised holding a torch (handle, cup and a teardrop flame);
the left arm along the body; two swept-back wings, each a curved plate of
three facets with primary feathers fanning from its tip. All parts are joined
by one smooth minimum, so the cloth meets fillets, not creases.

Distance. Every part is an exact signed distance: round cones (tapered
capsules, Quilez's closed form), rounded boxes and rounded convex polygons
(a flat polygon grown by a radius). The statue's sdf blends, at every point,
the two nearest parts with the quadratic smooth minimum of ``shapes.Union``:
``d1 - k h^2 / 4`` with ``h = max(k - (d2 - d1), 0) / k``. It is therefore
1-Lipschitz, exact away from the fillets (outside the solid), conservative
inside, and has unit gradient almost everywhere away from the fillets.

Speed. A collider grid samples the sdf about 7 times per node (the value and
a central-difference gradient), so the evaluation culls: part i can be one of
the two nearest parts at p only if the distance to its bounding sphere is
below the second smallest upper bound ``|p - a_j| - rho_j`` (a_j, rho_j a
ball inside part j). Only those parts are evaluated, which gives the same
numbers as evaluating all of them (``part_sdfs`` does, for checking).

Frame. The figure faces +z in its own frame, the plinth centred on the
origin and standing on y = 0; ``yaw_deg`` turns it about the vertical and
``position`` moves it on the ground. ``height`` is the height of the flame's
tip, the highest point; every length scales with it. At the default 0.8 m the
wings are 2.5 cm thick and the torch handle 2.4 cm across, so a 1 cm collider
grid resolves them; a much smaller statue thins them in proportion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from skimage.measure import marching_cubes

from physgaia_env.geometry import meshing
from physgaia_env.geometry.rotation import rotation_from_euler_deg
from physgaia_env.geometry.shapes import Shape, _as_points, _check_resolution, _number

DESIGN_HEIGHT_M = 0.8  # the parts below are drawn for a statue this tall (tip of the flame)
BLEND_M = 0.02  # fillet radius of the smooth minimum, at the design height
WING_RADIUS_M = 0.0125  # half the wing plates' thickness, at the design height
CHUNK_POINTS = 1 << 15  # points culled at once: bounds the (points x parts) work arrays to a few MB
CULL_PAD_M = 1e-9  # slack on the culling test so rounding never drops a needed part
MIN_MESH_CELLS = 80  # cells along the height below which the 2.5 cm wings may break into holes
DEFAULT_MESH_CELLS = 96
MARBLE = (0.86, 0.84, 0.80)  # a colour for rendering the statue


# --------------------------------------------------------------------------- exact parts


@dataclass(frozen=True)
class _RoundCone:
    """Convex hull of the balls (a, r_a) and (b, r_b): a tapered capsule. Exact sdf."""

    a: tuple[float, float, float]
    b: tuple[float, float, float]
    r_a: float
    r_b: float

    def __post_init__(self):
        length = math.dist(self.a, self.b)
        if length <= abs(self.r_a - self.r_b):
            raise ValueError(f"round cone {self}: one end ball contains the other; make |b - a| > |r_a - r_b|")

    def sdf(self, p: np.ndarray) -> np.ndarray:
        a, b = np.asarray(self.a), np.asarray(self.b)
        ba = b - a
        l2 = float(ba @ ba)
        rr = self.r_a - self.r_b
        a2 = l2 - rr * rr
        pa = p - a
        y = pa @ ba
        z = y - l2
        x2 = np.maximum(l2 * (l2 * np.einsum("ij,ij->i", pa, pa) - y * y), 0.0)
        y2, z2 = y * y * l2, z * z * l2
        k = math.copysign(rr * rr, rr) * x2
        to_b = np.sqrt(x2 + z2) / l2 - self.r_b
        to_a = np.sqrt(x2 + y2) / l2 - self.r_a
        to_side = (np.sqrt(x2 * a2 / l2) + y * rr) / l2 - self.r_a
        return np.where(np.sign(z) * a2 * z2 > k, to_b, np.where(np.sign(y) * a2 * y2 < k, to_a, to_side))

    def hull(self):
        """Ball centres and radii whose union contains the part (for bounds)."""
        return np.array([self.a, self.b]), np.array([self.r_a, self.r_b])

    def inner_ball(self):
        return (self.a, self.r_a) if self.r_a >= self.r_b else (self.b, self.r_b)


def _capsule(a, b, radius: float) -> _RoundCone:
    return _RoundCone(a, b, radius, radius)


@dataclass(frozen=True)
class _RoundedBox:
    """Axis-aligned box centred at ``centre`` with ``half`` extents, edges rounded by ``rounding``. Exact."""

    centre: tuple[float, float, float]
    half: tuple[float, float, float]
    rounding: float

    def sdf(self, p: np.ndarray) -> np.ndarray:
        q = np.abs(p - np.asarray(self.centre)) - (np.asarray(self.half) - self.rounding)
        return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0) - self.rounding

    def hull(self):
        core = np.asarray(self.half) - self.rounding
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
        return np.asarray(self.centre) + signs * core, np.full(8, self.rounding)

    def inner_ball(self):
        return self.centre, min(self.half)


@dataclass(frozen=True)
class _RoundedPolygon:
    """A flat convex polygon (3-D ``corners`` in one plane, in order) grown by ``radius``. Exact sdf.

    The solid is every point within ``radius`` of the polygon, so its sdf is
    ``distance(p, polygon) - radius``: ``sqrt(out^2 + n^2) - radius`` with
    ``n`` the height above the plane and ``out`` the in-plane distance to the
    polygon (0 over it).
    """

    corners: tuple[tuple[float, float, float], ...]
    radius: float
    _frame: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        corners = np.asarray(self.corners, dtype=np.float64)
        origin = corners.mean(axis=0)
        normal = np.cross(corners[1] - corners[0], corners[2] - corners[0])
        normal /= np.linalg.norm(normal)
        u = (corners[1] - corners[0]) / np.linalg.norm(corners[1] - corners[0])
        v = np.cross(normal, u)
        flat = (corners - origin) @ np.stack([u, v]).T
        off_plane = np.abs((corners - origin) @ normal).max()
        edges = np.roll(flat, -1, axis=0) - flat
        turns = edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1] - edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0]
        if off_plane > 1e-9 or np.any(turns <= 0.0):
            raise ValueError(f"polygon {self.corners}: corners must be planar, convex and counter-clockwise")
        object.__setattr__(self, "_frame", (origin, np.stack([u, v, normal]), flat))

    def sdf(self, p: np.ndarray) -> np.ndarray:
        origin, axes, flat = self._frame
        local = (p - origin) @ axes.T
        q, height = local[:, :2], local[:, 2]
        outside = np.zeros(len(p), dtype=bool)
        nearest = np.full(len(p), np.inf)
        for start, stop in zip(flat, np.roll(flat, -1, axis=0)):
            edge = stop - start
            rel = q - start
            t = np.clip(rel @ edge / (edge @ edge), 0.0, 1.0)
            nearest = np.minimum(nearest, np.hypot(rel[:, 0] - t * edge[0], rel[:, 1] - t * edge[1]))
            outside |= edge[0] * rel[:, 1] - edge[1] * rel[:, 0] < 0.0
        in_plane = np.where(outside, nearest, 0.0)
        return np.hypot(in_plane, height) - self.radius

    def hull(self):
        corners = np.asarray(self.corners, dtype=np.float64)
        return corners, np.full(len(corners), self.radius)

    def inner_ball(self):
        return tuple(self._frame[0]), self.radius


# --------------------------------------------------------------------------- the figure


def _wing(side: float) -> dict[str, object]:
    """One wing, ``side`` = -1 (the figure's right, -x) or +1 (its left, +x), rooted on the back.

    The plate is three flat facets sharing hinge lines along one tilted
    direction ``rise`` (so each facet is planar); the hinges curve outwards
    and back, and the top edge climbs to a tip above the head. Feathers hang
    from the lower edge and one extends the tip.
    """
    rise = np.array([0.25 * side, 1.0, -0.12])
    rise /= np.linalg.norm(rise)
    hinge_xz = ((0.025, -0.045), (0.095, -0.085), (0.160, -0.140), (0.205, -0.210))
    low = (0.0, -0.03, 0.0, 0.07)  # along `rise` from the hinge's foot (y = 0.42), per hinge
    high = (0.15, 0.22, 0.30, 0.36)
    feet = [np.array([side * x, 0.42, z]) for x, z in hinge_xz]
    bottom = [foot + lo * rise for foot, lo in zip(feet, low)]
    top = [foot + hi * rise for foot, hi in zip(feet, high)]
    r = WING_RADIUS_M
    parts: dict[str, object] = {}
    for index, name in enumerate(("inner", "middle", "outer")):
        corners = (bottom[index], bottom[index + 1], top[index + 1], top[index])
        parts[name] = _RoundedPolygon(tuple(tuple(float(v) for v in c) for c in corners), r)
    # feathers lie in the plate (each facet contains `rise`) and scallop its lower edge
    for index, t in enumerate((0.6, 1.1, 1.6, 2.1, 2.6)):
        j = min(int(t), 2)
        edge = bottom[j] + (t - j) * (bottom[j + 1] - bottom[j])
        length = 0.035 + 0.012 * t
        parts[f"feather_{index}"] = _RoundCone(tuple(edge + 0.04 * rise), tuple(edge - length * rise), r, 0.8 * r)
    tip_stop = top[3] + np.array([0.035 * side, 0.025, -0.015])
    parts["tip"] = _RoundCone(tuple(top[3]), tuple(tip_stop), r, 0.75 * r)
    return parts


def _statue_parts() -> dict[str, object]:
    """The parts at the design height (metres), facing +z, plinth centred on the origin."""
    parts: dict[str, object] = {
        "plinth_base": _RoundedBox((0.0, 0.025, 0.0), (0.175, 0.025, 0.155), 0.006),
        "plinth_die": _RoundedBox((0.0, 0.080, 0.0), (0.150, 0.040, 0.130), 0.006),
        "plinth_cap": _RoundedBox((0.0, 0.125, 0.0), (0.165, 0.012, 0.145), 0.006),
        # robe: a flared skirt from the plinth to the hips, a fold down the front and one at each side
        "robe": _RoundCone((0.0, 0.225, 0.005), (0.0, 0.400, 0.0), 0.095, 0.062),
        "hem": _RoundCone((0.0, 0.150, 0.005), (0.0, 0.235, 0.005), 0.112, 0.095),
        "fold_front": _RoundCone((0.015, 0.150, 0.105), (0.010, 0.380, 0.055), 0.016, 0.008),
        "fold_left": _RoundCone((0.100, 0.150, 0.030), (0.058, 0.380, 0.010), 0.016, 0.008),
        "fold_right": _RoundCone((-0.100, 0.150, 0.030), (-0.058, 0.380, 0.010), 0.016, 0.008),
        # body
        "waist": _RoundCone((0.0, 0.400, 0.0), (0.0, 0.470, 0.004), 0.055, 0.062),
        "bust_left": _capsule((0.024, 0.475, 0.030), (0.024, 0.475, 0.031), 0.030),
        "bust_right": _capsule((-0.024, 0.475, 0.030), (-0.024, 0.475, 0.031), 0.030),
        "shoulders": _capsule((-0.062, 0.510, -0.005), (0.062, 0.510, -0.005), 0.036),
        "neck": _RoundCone((0.0, 0.530, -0.004), (0.0, 0.575, 0.004), 0.024, 0.019),
        "head": _RoundCone((0.0, 0.592, 0.014), (0.0, 0.615, 0.0), 0.026, 0.034),
        "hair_bun": _RoundCone((0.0, 0.620, -0.030), (0.0, 0.612, -0.048), 0.022, 0.017),
        # right arm (-x) raised, holding the torch
        "arm_right_upper": _RoundCone((-0.072, 0.515, 0.0), (-0.115, 0.590, 0.030), 0.024, 0.019),
        "arm_right_fore": _RoundCone((-0.115, 0.590, 0.030), (-0.102, 0.668, 0.050), 0.019, 0.015),
        "hand_right": _RoundCone((-0.102, 0.668, 0.050), (-0.100, 0.682, 0.052), 0.019, 0.018),
        "torch_handle": _RoundCone((-0.101, 0.640, 0.049), (-0.097, 0.730, 0.055), 0.011, 0.012),
        "torch_cup": _RoundCone((-0.097, 0.725, 0.055), (-0.096, 0.748, 0.056), 0.014, 0.025),
        "flame": _RoundCone((-0.096, 0.752, 0.056), (-0.092, 0.800 - 0.006, 0.058), 0.024, 0.006),
        # left arm (+x) along the body, hand resting on the robe
        "arm_left_upper": _RoundCone((0.074, 0.505, 0.0), (0.092, 0.420, 0.005), 0.023, 0.019),
        "arm_left_fore": _RoundCone((0.092, 0.420, 0.005), (0.082, 0.345, 0.035), 0.019, 0.015),
        "hand_left": _RoundCone((0.082, 0.345, 0.035), (0.078, 0.325, 0.045), 0.016, 0.013),
    }
    for side, name in ((-1.0, "right"), (1.0, "left")):
        for part, shape in _wing(side).items():
            parts[f"wing_{name}_{part}"] = shape
    return parts


# --------------------------------------------------------------------------- the shape


@dataclass(frozen=True, eq=False)
class Statue(Shape):
    """A winged statue raising a torch, on a plinth (module docstring): a static collider.

    ``height`` (metres, > 0): top of the flame above the ground; everything
    scales with it (default 0.8 m). ``position`` (x, z) metres: centre of the
    plinth on the ground y = 0. ``yaw_deg``: turn about +y; at 0 the figure
    faces +z. ``part_names`` lists the parts in ``part_sdfs`` order.
    """

    height: float = DESIGN_HEIGHT_M
    position: tuple[float, float] = (0.0, 0.0)
    yaw_deg: float = 0.0
    _parts: tuple = field(init=False, repr=False)
    _names: tuple = field(init=False, repr=False)
    _cull: tuple = field(init=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "height", _number("Statue", "height", self.height, positive=True))
        xz = np.asarray(self.position, dtype=np.float64)
        if xz.shape != (2,) or not np.all(np.isfinite(xz)):
            raise ValueError(f"Statue.position must be 2 finite numbers (x, z) in metres, got {self.position!r}")
        object.__setattr__(self, "position", (float(xz[0]), float(xz[1])))
        object.__setattr__(self, "yaw_deg", _number("Statue", "yaw_deg", self.yaw_deg))
        parts = _statue_parts()
        object.__setattr__(self, "_names", tuple(parts))
        object.__setattr__(self, "_parts", tuple(parts.values()))
        anchors, inner = zip(*(part.inner_ball() for part in self._parts))
        centres, outer = [], []
        for part in self._parts:
            points, radii = part.hull()
            lo, hi = (points - radii[:, None]).min(axis=0), (points + radii[:, None]).max(axis=0)
            centre = 0.5 * (lo + hi)
            centres.append(centre)
            outer.append(float(np.max(np.linalg.norm(points - centre, axis=1) + radii)))
        object.__setattr__(
            self, "_cull", (np.asarray(anchors), np.asarray(inner), np.asarray(centres), np.asarray(outer))
        )

    # ------------------------------------------------------------------ frames

    @property
    def part_names(self) -> tuple[str, ...]:
        return self._names

    @property
    def scale(self) -> float:
        """World metres per design metre (``height / 0.8``)."""
        return self.height / DESIGN_HEIGHT_M

    @property
    def _rotation(self) -> np.ndarray:
        return rotation_from_euler_deg(y_deg=self.yaw_deg)

    def _to_design(self, points) -> np.ndarray:
        """World points (N,3) to the design frame (facing +z, plinth at the origin, 0.8 m tall)."""
        offset = _as_points(points) - np.array([self.position[0], 0.0, self.position[1]])
        return offset @ self._rotation / self.scale

    # ------------------------------------------------------------------ distance

    def part_sdfs(self, points) -> np.ndarray:
        """Signed distance (P, N) in metres of every part (``part_names`` order) to the (N,3) ``points``."""
        design = self._to_design(points)
        return self.scale * np.stack([part.sdf(design) for part in self._parts])

    def _needed(self, design: np.ndarray, pad: float) -> np.ndarray:
        """(N, P) mask of the parts that can be among the two nearest of any point within ``pad`` of each point."""
        anchors, inner, centres, outer = self._cull
        squared = np.einsum("ij,ij->i", design, design)[:, None]
        to_anchor = np.sqrt(np.maximum(squared - 2.0 * design @ anchors.T + np.sum(anchors**2, axis=1), 0.0))
        to_centre = np.sqrt(np.maximum(squared - 2.0 * design @ centres.T + np.sum(centres**2, axis=1), 0.0))
        second_upper = np.partition(to_anchor - inner, 1, axis=1)[:, 1]
        slack = 2.0 * pad + CULL_PAD_M + 1e-7 * np.sqrt(squared[:, 0] + 1.0)
        return to_centre - outer <= (second_upper + slack)[:, None]

    def _two_nearest(self, needed: np.ndarray, design: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Smallest and second smallest part distance (design metres) over the ``needed`` parts."""
        d1 = np.full(len(design), np.inf)
        d2 = np.full(len(design), np.inf)
        for index, part in enumerate(self._parts):
            rows = np.flatnonzero(needed[:, index])
            if len(rows) == 0:
                continue
            d = part.sdf(design[rows])
            d2[rows] = np.minimum(d2[rows], np.maximum(d1[rows], d))
            d1[rows] = np.minimum(d1[rows], d)
        return d1, d2

    @staticmethod
    def _smooth_min(d1: np.ndarray, d2: np.ndarray) -> np.ndarray:
        h = np.maximum(BLEND_M - (d2 - d1), 0.0) / BLEND_M
        return d1 - BLEND_M * h * h / 4.0

    def _design_sdf(self, design: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """Blended sdf (design metres) at ``design + offset`` for every offset row: (len(offsets), N)."""
        out = np.empty((len(offsets), len(design)))
        pad = float(np.max(np.linalg.norm(offsets, axis=1)))
        for first in range(0, len(design), CHUNK_POINTS):
            chunk = design[first : first + CHUNK_POINTS]
            needed = self._needed(chunk, pad)
            for row, offset in enumerate(offsets):
                out[row, first : first + len(chunk)] = self._smooth_min(*self._two_nearest(needed, chunk + offset))
        return out

    def sdf(self, points) -> np.ndarray:
        return self.scale * self._design_sdf(self._to_design(points), np.zeros((1, 3)))[0]

    def sdf_gradient(self, points, step: float = 1e-5) -> np.ndarray:
        """Unit outward normals (N,3), as ``Shape.sdf_gradient``; the parts are culled once for all six samples."""
        step = _number("Statue.sdf_gradient", "step", step, positive=True)
        design_step = step / self.scale
        offsets = np.concatenate([np.eye(3), -np.eye(3)]) * design_step
        values = self._design_sdf(self._to_design(points), offsets)
        grad_design = (values[:3] - values[3:]).T
        grad = grad_design @ self._rotation.T
        norm = np.linalg.norm(grad, axis=1, keepdims=True)
        return np.divide(grad, norm, out=np.zeros_like(grad), where=norm > 1e-12 * design_step)

    # ------------------------------------------------------------------ extent and surface

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Box containing the statue: the parts' ball hulls in world, padded by the fillets' growth."""
        rotation = self._rotation
        lows, highs = [], []
        for part in self._parts:
            points, radii = part.hull()
            world = points @ rotation.T
            lows.append((world - radii[:, None]).min(axis=0))
            highs.append((world + radii[:, None]).max(axis=0))
        pad = BLEND_M / 4.0
        shift = np.array([self.position[0], 0.0, self.position[1]])
        lo = np.min(lows, axis=0) - pad
        hi = np.max(highs, axis=0) + pad
        return self.scale * lo + shift, self.scale * hi + shift

    def mesh(self, resolution: int = DEFAULT_MESH_CELLS) -> tuple[np.ndarray, np.ndarray]:
        """Closed outward surface by marching cubes of the sdf: ``resolution`` cells along the height.

        Fewer than ``MIN_MESH_CELLS`` (80) would not resolve the wings, so a
        smaller ``resolution`` is raised to it. About 21k triangles at the default 96.
        """
        cells = max(_check_resolution(resolution), MIN_MESH_CELLS)
        dx = self.height / cells
        lo, hi = self.bounds()
        lo, hi = lo - 2.0 * dx, hi + 2.0 * dx
        counts = np.ceil((hi - lo) / dx).astype(np.int64) + 1
        axes = [lo[i] + dx * np.arange(counts[i]) for i in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        volume = self.sdf(grid).reshape(tuple(counts))
        volume[volume == 0.0] = 1e-12 * dx  # a node exactly on the surface would make degenerate triangles
        vertices, faces, _, _ = marching_cubes(volume, level=0.0, spacing=(dx, dx, dx), gradient_direction="descent")
        return meshing.finish(vertices + lo, faces)
