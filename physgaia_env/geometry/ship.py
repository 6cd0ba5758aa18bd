"""A procedural small ship for the PhysGaia "Ship" scene (a ship floating and rocking in water).

``ship(length_m)`` builds a little steamboat: a round-bilged hull with a curved clipper stem and a
flat transom stern, a deckhouse (cabin) under an overhanging roof, a funnel on the roof and a mast
forward. It is one rigid body: a ``Ship``, i.e. a union of the hull (a ``ShipHull``, convex,
so MuJoCo's convex mesh geom is exact for it), three unrounded boxes / cylinders and a capsule
(MuJoCo primitives). The parts only touch, so the ship's volume is the sum of theirs.

Frame: x along the keel with the bow at +x, y up, z across (the ship is symmetric in z); the
deck is the plane y = 0, the keel's lowest point y = -depth, the hull spans x in [-length/2,
length/2]. Place it with ``Transformed`` (e.g. its waterline on the water's surface).

Hull (``ShipHull``). The intersection of five solids, its sdf the maximum of their exact
distances (exact inside, a conservative bound outside): in plan, a lens of two vertical
cylinders (a pointed bow, the widest beam 10 % of the length aft of midships); in section, a
cylinder along x of radius 1.5 depth (vertical sides rounding into the bilge); in profile, a
cylinder along z whose arc is the keel, rising from -depth to the deck at the bow tip (a curved
stem) and to 0.65 depth below the deck at the transom; the deck plane; the transom plane.

Flotation (``Ship.volume_m3``, ``Ship.waterline_y``). At the default 1 m length the ship's volume
is 0.05104 m^3 (hull 0.04383 m^3). Uniformly 300 kg/m^3 in water of 800 kg/m^3 it floats with 3/8
of that, 0.01914 m^3, submerged: upright, the waterline is at y = -0.0927 m (draft 10.7 cm,
freeboard 9.3 cm); its centre of mass is at y = -0.060 m and its metacentric height about 3.8 cm,
so it rights itself and rocks (tests check these). MuJoCo weighs the hull's 64-cube mesh, 0.3 %
light. Lengths scale with ``length_m``, volumes with its cube.

Thickness. The thinnest parts are the mast (2.4 cm across at 1 m) and the roof (2 cm), both above
the waterline. The hull is solid and, wherever it lies below the waterline (down to 1 cm above
the keel), at least 15 cm across, more than the two cells of a 2.5-5 cm liquid grid that FLIP
needs not to leak; above the water the stem narrows to the sharp bow.

Speed: ``Ship.sdf`` takes about 0.3 s of CPU per million points (2 shared, busy cores): the hull is
evaluated directly and the superstructure only near it (``CulledUnion``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from physgaia_env.geometry.shapes import (
    Box,
    Capsule,
    CulledUnion,
    Cylinder,
    Shape,
    Transformed,
    _as_points,
    _check_resolution,
    _number,
    _set,
    sdf_mesh,
)

BEAM = 0.36  # widest beam / length
DEPTH = 0.2  # keel to deck / length
LENS_HALF_LENGTH = 0.6  # half-length of the plan-view lens / length (its stern tip is cut off by the transom)
SECTION_RADIUS = 1.5  # bilge cylinder radius / depth
KEEL_LOWEST_X = -0.12  # where the keel is deepest / length
MIN_MESH_CELLS = 64  # marching-cubes cubes along the length: MuJoCo weighs the mesh's hull, 0.3 % light at 64
QUADRATURE_CELLS = (2000, 800)  # midpoint rule along x and y for the hull's volume
SHIP_COLOR = (0.55, 0.22, 0.16)  # a red-brown hull paint, for rendering


@dataclass(frozen=True)
class ShipHull(Shape):
    """The ship's hull (module docstring): convex, deck at y = 0, bow at x = +length/2 (metres).

    ``beam_m`` and ``depth_m`` default to 0.36 and 0.2 of ``length_m``. The sdf is the maximum of
    the five parts' exact distances, evaluated directly (no matrix products).
    """

    length_m: float = 1.0
    beam_m: float | None = None
    depth_m: float | None = None

    def __post_init__(self):
        length = _number("ShipHull", "length_m", self.length_m, positive=True)
        beam = _number("ShipHull", "beam_m", BEAM * length if self.beam_m is None else self.beam_m, positive=True)
        depth = _number("ShipHull", "depth_m", DEPTH * length if self.depth_m is None else self.depth_m,
                        positive=True)
        if not (beam <= 0.6 * length and depth <= 0.4 * length):
            raise ValueError(f"ShipHull: beam_m = {beam} and depth_m = {depth} must be at most 0.6 and 0.4 of "
                             f"length_m = {length} (a ship, not a tub): lower them or lengthen the ship")
        _set(self, "length_m", length)
        _set(self, "beam_m", beam)
        _set(self, "depth_m", depth)

    @property
    def _lens(self) -> tuple[float, float, float]:
        """Plan view: (x centre, radius, z offset) of the two vertical cylinders."""
        half_length, half_beam = LENS_HALF_LENGTH * self.length_m, 0.5 * self.beam_m
        radius = (half_length**2 + half_beam**2) / (2.0 * half_beam)
        return 0.5 * self.length_m - half_length, radius, radius - half_beam

    @property
    def _section(self) -> tuple[float, float]:
        """Cross-section: (y centre, radius) of the bilge cylinder along x (its bottom is the keel)."""
        radius = SECTION_RADIUS * self.depth_m
        return radius - self.depth_m, radius

    @property
    def _profile(self) -> tuple[float, float, float]:
        """Side view: (x centre, y centre, radius) of the keel cylinder along z, reaching the deck at the bow."""
        x_low = KEEL_LOWEST_X * self.length_m
        run = 0.5 * self.length_m - x_low
        radius = (run**2 + self.depth_m**2) / (2.0 * self.depth_m)
        return x_low, radius - self.depth_m, radius

    def sdf(self, points) -> np.ndarray:
        p = _as_points(points)
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        xl, rl, zl = self._lens
        yc, rs = self._section
        xp, yp, rp = self._profile
        d = np.hypot(x - xl, np.abs(z) + zl) - rl  # the farther lens cylinder is the binding one
        np.maximum(d, np.hypot(y - yc, z) - rs, out=d)
        np.maximum(d, np.hypot(x - xp, y - yp) - rp, out=d)
        np.maximum(d, y, out=d)
        np.maximum(d, np.abs(x) - 0.5 * self.length_m, out=d)
        return d

    def bounds(self):
        half_length, half_beam = 0.5 * self.length_m, 0.5 * self.beam_m
        return np.array([-half_length, -self.depth_m, -half_beam]), np.array([half_length, 0.0, half_beam])

    def _half_width(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Half-breadth |z| of the hull at (x, y) (0 outside it): where the five parts meet."""
        xl, radius, offset = self._lens
        lens = np.sqrt(np.maximum(radius**2 - (x - xl) ** 2, 0.0)) - offset
        yc, rs = self._section
        section = np.sqrt(np.maximum(rs**2 - (y - yc) ** 2, 0.0))
        xp, yp, rp = self._profile
        in_profile = (x - xp) ** 2 + (y - yp) ** 2 <= rp**2
        return np.where(in_profile & (y <= 0.0), np.maximum(np.minimum(lens, section), 0.0), 0.0)

    def volume_below(self, height_m: float) -> float:
        """Hull volume (m^3) below the plane y = ``height_m`` (upright): the integral of twice the
        half-breadth over the (x, y) profile, by the midpoint rule (relative error about 1e-5)."""
        top = min(float(height_m), 0.0)
        if top <= -self.depth_m:
            return 0.0
        nx, ny = QUADRATURE_CELLS
        dx, dy = self.length_m / nx, (top + self.depth_m) / ny
        x = -0.5 * self.length_m + dx * (np.arange(nx) + 0.5)
        y = -self.depth_m + dy * (np.arange(ny) + 0.5)
        return float(2.0 * self._half_width(x[:, None], y[None, :]).sum() * dx * dy)

    @property
    def volume_m3(self) -> float:
        """The hull's volume in m^3."""
        return self.volume_below(0.0)

    def mesh(self, resolution: int = MIN_MESH_CELLS):
        """Marching cubes of the sdf with at least ``MIN_MESH_CELLS`` cubes along the length."""
        return sdf_mesh(self, max(_check_resolution(resolution), MIN_MESH_CELLS))


@dataclass(frozen=True, init=False)
class Ship(CulledUnion):
    """A union of a ``ShipHull`` and superstructure parts that only touch each other and the hull
    (so volumes add); built by ``ship``. Uniform density is assumed for the flotation numbers. The
    sdf evaluates each superstructure part only near it (``CulledUnion``)."""

    hull: ShipHull = field(default=None, compare=False)

    def __init__(self, hull: ShipHull, *superstructure: Shape):
        if not isinstance(hull, ShipHull):
            raise ValueError(f"Ship.hull must be a ShipHull, got {type(hull).__name__}")
        CulledUnion.__init__(self, hull, *superstructure)
        _set(self, "hull", hull)

    @property
    def volume_m3(self) -> float:
        """Total volume (m^3): the hull's plus the superstructure's (boxes, cylinders, capsules)."""
        return self.hull.volume_m3 + sum(_part_volume(part) for part in self.shapes[1:])

    def waterline_y(self, density_ratio: float) -> float:
        """Height (m, ship frame, upright) of the water surface when the ship, uniformly
        ``density_ratio`` times as dense as the water, floats in equilibrium (Archimedes:
        submerged volume = density_ratio x volume)."""
        from scipy.optimize import brentq  # here, not at the top: importing scipy.optimize takes 0.5 s

        ratio = _number("Ship.waterline_y", "density_ratio", density_ratio, positive=True)
        target = ratio * self.volume_m3
        if target >= self.hull.volume_m3:
            raise ValueError(f"Ship.waterline_y: at density_ratio {ratio} the ship displaces {target:.4g} m^3, more "
                             f"than its hull's {self.hull.volume_m3:.4g} m^3: it floats with its deck awash or sinks; "
                             "use a lighter ship (density_ratio < hull volume / ship volume)")
        return float(brentq(lambda y: self.hull.volume_below(y) - target, -self.hull.depth_m, 0.0, xtol=1e-9))


def _part_volume(shape: Shape) -> float:
    if isinstance(shape, Transformed):
        return _part_volume(shape.shape)
    if isinstance(shape, Box) and shape.rounding == 0.0:
        return 8.0 * math.prod(shape.half_extents)
    if isinstance(shape, Cylinder) and shape.rounding == 0.0:
        return 2.0 * math.pi * shape.radius**2 * shape.half_height
    if isinstance(shape, Capsule):
        return math.pi * shape.radius**2 * (math.dist(shape.a, shape.b) + 4.0 / 3.0 * shape.radius)
    raise ValueError(f"Ship superstructure parts must be unrounded boxes, cylinders or capsules, got {shape!r}")


def ship(length_m: float = 1.0, *, beam_m: float | None = None, depth_m: float | None = None,
         mast: bool = True) -> Ship:
    """The small steamboat of the module docstring, ``length_m`` long (default beam 0.36 and depth
    0.2 of the length), with or without its ``mast``. Deterministic; deck at y = 0, bow at +x."""
    hull = ShipHull(length_m, beam_m, depth_m)
    s = hull.length_m
    cabin = (0.13 * s, 0.06 * s, 0.085 * s)
    cabin_x = -0.14 * s
    roof = (0.155 * s, 0.01 * s, 0.1 * s)
    roof_y = 2.0 * cabin[1] + roof[1]
    funnel = (0.035 * s, 0.05 * s)
    parts = [
        Transformed(Box(cabin), (cabin_x, cabin[1], 0.0)),
        Transformed(Box(roof), (cabin_x, roof_y, 0.0)),
        Transformed(Cylinder(*funnel), (cabin_x - 0.05 * s, roof_y + roof[1] + funnel[1], 0.0)),
    ]
    if mast:
        radius = 0.012 * s
        parts.append(Capsule((0.17 * s, radius, 0.0), (0.17 * s, 0.62 * s, 0.0), radius))
    return Ship(hull, *parts)
