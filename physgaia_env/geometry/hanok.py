"""A procedural Korean hanok house for the PhysGaia "Hanok" scene (a viscous liquid poured over its roof).

``hanok(width_m)`` builds a three-bay (kan) house as one static collider: a stone platform (gidan)
with a front step; round wooden columns on base stones along the front and back and at the middle
of the sides; plastered walls and front paper-door panels set between them; a ring of beams on
the columns; and the characteristic roof: a hipped roof whose slopes sag (steep at the ridge,
flattening towards the eaves), whose eaves sweep up towards the four corners (chuneo), covered in
rows of round tiles (giwa), under a ridge (yongmaru) with raised ends and four hip ridges that
follow the slopes to the upturned corner tips. ``width_m`` is the roof's width from eave to eave
(along x); every length scales with it.

Frame: centred on the origin in x and z, standing on the ground y = 0, the ridge along x, the
front (the door panels and the step) facing +z.

The result is a ``Hanok``: a ``CulledUnion`` of named groups (``Hanok.parts``: platform, columns,
walls, doors, beams, roof, ridges), so a scene can give each its colour (``HANOK_COLORS``) as
separate colliders, or use the whole house as one. Every part but the roof is an exact primitive
(boxes, cylinders, capsules); the roof is a ``HanokRoof``.

Roof (``HanokRoof``). A slab of constant vertical thickness under the height field
``y = H(x, z)``: with ``t`` the distance to the nearer eave (the long eaves at |z| = b, the hip
ends at |x| = a; the ridge spans |x| <= a - b, so all four slopes are alike), ``tau = t / b`` in
[0, 1], ``H = eave + rise tau (q + (1 - q) tau) + lift (|x z| / (a b))^2 (1 - tau) + tiles``: the
slope is 23 degrees at the eaves and 49 at the ridge (q = 0.55), so a liquid keeps running off the
eaves; the lift raises the corner tips by 14 cm without making a hollow that would hold liquid
(the tile-free surface has no local minimum); the tiles are rounded channels ``amplitude |cos(pi
s / pitch)|`` running down the slopes (s = x on the long slopes, z on the hip ends), faded out
near the hips (which the hip ridges cover). Under the column lines an attic block fills the roof
down onto the beams. The sdf takes the vertical distances to the top and bottom surfaces times
``1 / sqrt(1 + L^2)``, L a bound on the slope (1.38 at 2 m), and combines them with the exact
distance to the footprint as an extrusion: a conservative, 1-Lipschitz bound (0.6 to 0.9 of the
true distance near the surface, exact zero level set, normals along the surface's), like
``Intersection``'s. Its mesh is parametric (a grid on the height field, welded watertight),
vertices on the zero level set.

Thickness (FLIP leaks through walls thinner than two cells of its 2.5-5 cm grid). At the default
2 m: the roof slab is 13 cm thick vertically and at least 10 cm normal to its surface (tile
flanks included) wherever the attic is not under it (the tests check 10 cm below every point of
the roof but its convex crests, the ridge and hips, which their ornaments cover), the walls 10 cm,
the columns 12 cm across, the beams 12 cm, the platform 20 cm. The minimum thickness where the
poured liquid runs is therefore 10 cm, except the ornaments lying on the roof (the ridges:
capsules 7-8 cm across). A smaller ``width_m`` thins everything in proportion.

Speed: about 0.9 s of CPU per million points (measured on 2 shared, busy cores), 0.6 s for
``grid_sdf`` on 64^3 nodes, by culling (``CulledUnion``) and the nearest part's gradient.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from physgaia_env.geometry import meshing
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
)

DESIGN_WIDTH_M = 2.0  # the lengths below are for a roof this wide (eave to eave)
EAVE_SLOPE_FRACTION = 0.55  # q: the slope at the eaves as a fraction of the mean slope rise / b (drains the corners)
CORNER_POWER = 2  # sharpness of the corner sweep
TILE_FADE_M = 0.06  # the tile channels fade out within this distance of a hip line (design metres)
TILE_CELLS_PER_PITCH = 6  # mesh cells per tile channel
SMALL_PART_RESOLUTION = 8  # least mesh resolution of the columns, boxes and ridges
HANOK_COLORS = {
    "platform": (0.60, 0.59, 0.56),  # granite
    "columns": (0.50, 0.30, 0.16),  # oiled pine
    "beams": (0.45, 0.27, 0.15),
    "walls": (0.90, 0.87, 0.80),  # lime plaster
    "doors": (0.93, 0.88, 0.72),  # hanji paper panels
    "roof": (0.24, 0.25, 0.27),  # fired grey tiles
    "ridges": (0.20, 0.21, 0.22),
}


@dataclass(frozen=True)
class HanokRoof(Shape):
    """The tiled, curved hip roof of the module docstring (metres, the frame of ``hanok``).

    ``half_width`` (a, along x) and ``half_depth`` (b < a, along z): the eaves' rectangle;
    ``eave_height``: the top surface at the middle of the eaves; ``rise``: ridge above eaves (the
    ridge spans |x| <= a - b); ``lift``: extra height of the corner tips; ``thickness``: the
    slab's vertical thickness; ``tile_amplitude`` and ``tile_pitch``: the tile channels;
    ``attic_half_extents`` (x, z) and ``attic_bottom``: the block under the column lines that
    fills the roof down to the beams.
    """

    half_width: float
    half_depth: float
    eave_height: float
    rise: float
    lift: float
    thickness: float
    tile_amplitude: float
    tile_pitch: float
    attic_half_extents: tuple[float, float]
    attic_bottom: float

    def __post_init__(self):
        for name in ("half_width", "half_depth", "rise", "thickness", "tile_pitch"):
            _set(self, name, _number("HanokRoof", name, getattr(self, name), positive=True))
        for name in ("lift", "tile_amplitude"):
            _set(self, name, _number("HanokRoof", name, getattr(self, name), non_negative=True))
        _set(self, "eave_height", _number("HanokRoof", "eave_height", self.eave_height))
        _set(self, "attic_bottom", _number("HanokRoof", "attic_bottom", self.attic_bottom))
        attic = tuple(_number("HanokRoof", "attic_half_extents", v, positive=True) for v in self.attic_half_extents)
        if len(attic) != 2:
            raise ValueError(f"HanokRoof.attic_half_extents must be 2 numbers (x, z), got {self.attic_half_extents!r}")
        _set(self, "attic_half_extents", attic)
        if self.half_depth >= self.half_width:
            raise ValueError(f"HanokRoof.half_depth = {self.half_depth} must be < half_width = {self.half_width} "
                             "(the ridge runs along x): swap them and turn the house")
        if not (attic[0] < self.half_width and attic[1] < self.half_depth):
            raise ValueError(f"HanokRoof.attic_half_extents {attic} must lie inside the eaves "
                             f"({self.half_width}, {self.half_depth})")
        if self.attic_bottom >= self._height(np.array([attic[0]]), np.array([attic[1]]))[0] - self.thickness:
            raise ValueError(f"HanokRoof.attic_bottom = {self.attic_bottom} must lie below the slab's underside at "
                             "the attic's corners: lower it or raise eave_height")

    # ------------------------------------------------------------------ height field

    @property
    def ridge_half_length(self) -> float:
        """The ridge spans |x| <= half_width - half_depth: all four slopes are equally steep."""
        return self.half_width - self.half_depth

    def _height(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """The top surface H(x, z) (module docstring), defined over the whole plane."""
        a, b = self.half_width, self.half_depth
        ax, az = np.abs(x), np.abs(z)
        to_long, to_end = b - az, a - ax  # distances to the long (front / back) eave and to the hip end's
        tau = np.clip(np.minimum(to_long, to_end) / b, 0.0, 1.0)
        q = EAVE_SLOPE_FRACTION
        height = self.eave_height + self.rise * tau * (q + (1.0 - q) * tau)
        corner = np.minimum(ax / a, 1.0) * np.minimum(az / b, 1.0)
        height += self.lift * corner**CORNER_POWER * (1.0 - tau)
        if self.tile_amplitude > 0.0:
            across = np.where(to_long <= to_end, x, z)  # tile rows run down the slope
            fade = np.clip(np.abs(to_long - to_end) / (TILE_FADE_M * a / (0.5 * DESIGN_WIDTH_M)), 0.0, 1.0)
            height += self.tile_amplitude * fade * np.abs(np.cos(np.pi * across / self.tile_pitch))
        return height

    @functools.cached_property
    def _slope_bound(self) -> float:
        """An upper bound L of |grad H|: the largest central-difference slope on a grid of spacing
        ``a / 500`` (2 mm at 2 m) plus that spacing times a bound on H's curvature away from its
        creases (the tiles' ``amplitude (pi / pitch)^2``, the slopes' ``2 rise / b^2``, the corners'
        ``8 lift / b^2``, generous), which the sampled slopes can miss by at most."""
        a, b = self.half_width, self.half_depth
        step = a / 500.0
        x, z = np.meshgrid(np.arange(-a - step, a + 2 * step, step), np.arange(-b - step, b + 2 * step, step),
                           indexing="ij")
        gx, gz = np.gradient(self._height(x, z), step, step)
        curvature = self.tile_amplitude * (np.pi / self.tile_pitch) ** 2 + (2.0 * self.rise + 8.0 * self.lift) / b**2
        return float(np.hypot(gx, gz).max() + step * curvature)

    # ------------------------------------------------------------------ Shape

    def sdf(self, points) -> np.ndarray:
        """Vertical distances to the top and bottom surfaces over ``sqrt(1 + L^2)`` (L bounds the slope,
        so they never exceed the true distances and are 1-Lipschitz), combined with the exact distance
        to the footprint as an extrusion: a conservative bound with the exact zero level set."""
        p = _as_points(points)
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        top = self._height(x, z)
        scale = 1.0 / math.sqrt(1.0 + self._slope_bound**2)
        above = (y - top) * scale
        slab = _extrude(np.maximum(above, (top - self.thickness - y) * scale),
                        _rectangle(x, z, self.half_width, self.half_depth))
        attic = _extrude(np.maximum(above, self.attic_bottom - y), _rectangle(x, z, *self.attic_half_extents))
        return np.minimum(slab, attic)

    def bounds(self):
        top = self.eave_height + self.rise + self.lift + self.tile_amplitude
        bottom = min(self.attic_bottom, self.eave_height - self.thickness)
        return (np.array([-self.half_width, bottom, -self.half_depth]),
                np.array([self.half_width, top, self.half_depth]))

    def mesh(self, resolution: int = 48):
        """Parametric, welded, watertight: a grid on H (at least ``TILE_CELLS_PER_PITCH`` cells per
        tile channel, ``resolution`` cells along x otherwise), the slab's underside around the
        attic, the attic's sides and bottom, and the eaves' fascia."""
        resolution = _check_resolution(resolution)
        a, b = self.half_width, self.half_depth
        ax, az = self.attic_half_extents
        step = min(2.0 * a / resolution, self.tile_pitch / TILE_CELLS_PER_PITCH if self.tile_amplitude else np.inf)
        xs = _grid_line(a, ax, step)
        zs = _grid_line(b, az, step)
        X, Z = np.meshgrid(xs, zs, indexing="ij")
        top = self._height(X, Z)
        inner = (np.abs(X) <= ax) & (np.abs(Z) <= az)
        points, quads = [], []

        def add_grid(heights: np.ndarray, cells=None) -> None:
            """Quads of the (x, z) grid lifted to ``heights`` (optionally only the ``cells`` mask)."""
            index = sum(len(p) for p in points) + np.arange(X.size).reshape(X.shape)
            points.append(np.stack([X, heights, Z], -1).reshape(-1, 3))
            q = np.stack([index[:-1, :-1], index[:-1, 1:], index[1:, 1:], index[1:, :-1]], -1)
            quads.append(q.reshape(-1, 4) if cells is None else q[cells])

        add_grid(top)
        attic_cells = inner[:-1, :-1] & inner[1:, 1:] & inner[:-1, 1:] & inner[1:, :-1]
        add_grid(top - self.thickness, ~attic_cells)  # the slab's underside around the attic
        add_grid(np.full_like(X, self.attic_bottom), attic_cells)  # the attic's bottom
        vertices = np.concatenate(points)
        faces = [_split(q) for q in quads]
        # fascia around the eaves (top to underside) and the attic's sides (underside to its bottom)
        for ring_x, ring_z, low, high in (
            (xs, zs, lambda x, z: self._height(x, z) - self.thickness, self._height),
            (xs[np.abs(xs) <= ax], zs[np.abs(zs) <= az], lambda x, z: np.full_like(x, self.attic_bottom),
             lambda x, z: self._height(x, z) - self.thickness),
        ):
            loop = _rectangle_loop(ring_x, ring_z)
            lo_y, hi_y = low(loop[:, 0], loop[:, 1]), high(loop[:, 0], loop[:, 1])
            base = len(vertices)
            n = len(loop)
            ring = np.concatenate([np.stack([loop[:, 0], lo_y, loop[:, 1]], -1),
                                   np.stack([loop[:, 0], hi_y, loop[:, 1]], -1)])
            vertices = np.concatenate([vertices, ring])
            k = np.arange(n)
            faces.append(_split(np.stack([base + k, base + (k + 1) % n, base + n + (k + 1) % n, base + n + k], -1)))
        vertices, faces = meshing.weld(vertices, np.concatenate(faces))
        # keep only the vertices used (the underside grid's points inside the attic are not)
        used, faces = np.unique(faces, return_inverse=True)
        vertices, faces = vertices[used], faces.reshape(-1, 3)
        faces = _orient_outward(self, vertices, faces)
        return meshing.finish(vertices, faces)


def _rectangle(x: np.ndarray, z: np.ndarray, half_x: float, half_z: float) -> np.ndarray:
    """Exact signed distance to the rectangle |x| <= half_x, |z| <= half_z in the plane."""
    qx, qz = np.abs(x) - half_x, np.abs(z) - half_z
    return np.hypot(np.maximum(qx, 0.0), np.maximum(qz, 0.0)) + np.minimum(np.maximum(qx, qz), 0.0)


def _extrude(vertical: np.ndarray, lateral: np.ndarray) -> np.ndarray:
    """Combine a vertical and a lateral signed distance as for a box (exact for straight prisms)."""
    return np.hypot(np.maximum(vertical, 0.0), np.maximum(lateral, 0.0)) + np.minimum(np.maximum(vertical, lateral),
                                                                                       0.0)


def _grid_line(half: float, inner: float, step: float) -> np.ndarray:
    """Sorted coordinates from -half to half about ``step`` apart, with +-inner among them."""
    def run(lo, hi):
        return np.linspace(lo, hi, max(1, int(math.ceil((hi - lo) / step))) + 1)
    return np.unique(np.concatenate([run(-half, -inner), run(-inner, inner), run(inner, half)]))


def _rectangle_loop(xs: np.ndarray, zs: np.ndarray) -> np.ndarray:
    """(x, z) points around the rectangle's boundary through the grid coordinates, anticlockwise seen from +y."""
    x0, x1, z0, z1 = xs[0], xs[-1], zs[0], zs[-1]
    sides = [
        np.stack([xs, np.full_like(xs, z1)], -1),  # front, -x to +x
        np.stack([np.full_like(zs, x1), zs[::-1]], -1)[1:],  # right side, +z to -z
        np.stack([xs[::-1], np.full_like(xs, z0)], -1)[1:],  # back, +x to -x
        np.stack([np.full_like(zs, x0), zs], -1)[1:-1],  # left side, -z to +z (its end is the first point)
    ]
    return np.concatenate(sides)


def _split(quads: np.ndarray) -> np.ndarray:
    """Two triangles per quad (a, b, c, d)."""
    quads = np.asarray(quads).reshape(-1, 4)
    return np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])


def _orient_outward(shape: Shape, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Flip the triangles whose normal points into the solid (against the sdf gradient)."""
    tri = vertices[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    gradient = shape.sdf_gradient(tri.mean(axis=1), step=1e-5)
    flip = np.sum(normal * gradient, axis=1) < 0.0
    faces = faces.copy()
    faces[flip] = faces[flip][:, ::-1]
    return faces


@dataclass(frozen=True, init=False)
class Hanok(CulledUnion):
    """The house: a ``CulledUnion`` of its named groups (``parts``, in ``names`` order); built by ``hanok``."""

    names: tuple[str, ...] = field(default=())
    width_m: float = DESIGN_WIDTH_M

    def __init__(self, parts: dict[str, Shape], width_m: float):
        CulledUnion.__init__(self, *parts.values())
        _set(self, "names", tuple(parts))
        _set(self, "width_m", float(width_m))

    @property
    def parts(self) -> dict[str, Shape]:
        """Name -> shape of each group (colours in ``HANOK_COLORS``)."""
        return dict(zip(self.names, self.shapes))

    @property
    def roof(self) -> HanokRoof:
        return self.parts["roof"]

    def mesh(self, resolution: int = 48):
        """The parts' meshes together: the roof at ``resolution``, the small parts (columns, boxes,
        ridges) at a quarter of it (at least 8), which keeps the default under 100k triangles."""
        resolution = _check_resolution(resolution)
        small = max(SMALL_PART_RESOLUTION, resolution // 4)
        meshes = [shape.mesh(resolution if name == "roof" else small) for name, shape in self.parts.items()]
        offsets = np.cumsum([0] + [len(v) for v, _ in meshes[:-1]])
        return meshing.finish(np.concatenate([v for v, _ in meshes]),
                              np.concatenate([f.astype(np.int64) + o for (_, f), o in zip(meshes, offsets)]))


def hanok(width_m: float = DESIGN_WIDTH_M) -> Hanok:
    """The three-bay hanok of the module docstring, its roof ``width_m`` wide from eave to eave.

    Deterministic. At the default 2 m: the roof's eaves span 2.0 x 1.4 m (x, z), its ridge is
    1.47 m high and its corner tips 1.06 m; the platform is 1.76 x 1.16 m and 0.2 m high, so
    liquid running off the eaves (0.12 m beyond the platform along x and z) falls past it to the
    ground, except in front of the middle bay, onto the front step.
    """
    width = _number("hanok", "width_m", width_m, positive=True)
    k = width / DESIGN_WIDTH_M

    def at(shape, x, y, z):
        return Transformed(shape, (k * x, k * y, k * z))

    def box(hx, hy, hz):
        return Box((k * hx, k * hy, k * hz))

    bay_x = (-0.7, -0.7 / 3, 0.7 / 3, 0.7)
    column_at = [(x, z) for x in bay_x for z in (-0.4, 0.4)] + [(-0.7, 0.0), (0.7, 0.0)]
    roof = HanokRoof(half_width=k * 1.0, half_depth=k * 0.7, eave_height=k * 0.92, rise=k * 0.55, lift=k * 0.14,
                     thickness=k * 0.13, tile_amplitude=k * 0.012, tile_pitch=k * 0.1,
                     attic_half_extents=(k * 0.78, k * 0.48), attic_bottom=k * 0.84)
    ridge_y = 0.92 + 0.55
    ridges = [at(box(0.32, 0.07, 0.05), 0.0, ridge_y + 0.01, 0.0)]
    for sx in (-1.0, 1.0):
        ridges.append(Capsule((k * sx * 0.31, k * (ridge_y + 0.06), 0.0), (k * sx * 0.4, k * (ridge_y + 0.15), 0.0),
                              k * 0.04))  # the ridge's raised ends
        for sz in (-1.0, 1.0):  # the hip ridges, four straight pieces along each curved hip
            s = np.linspace(0.0, 1.0, 5)
            x = sx * (roof.ridge_half_length + s * (roof.half_width - roof.ridge_half_length))
            z = sz * s * roof.half_depth
            y = roof._height(x, z) + k * 0.015
            ridges += [Capsule((x[i], y[i], z[i]), (x[i + 1], y[i + 1], z[i + 1]), k * 0.035) for i in range(4)]
    parts = {
        "platform": CulledUnion(at(box(0.88, 0.1, 0.58), 0.0, 0.1, 0.0), at(box(0.25, 0.05, 0.08), 0.0, 0.05, 0.66)),
        "columns": CulledUnion(*[at(Cylinder(k * 0.09, k * 0.02), x, 0.22, z) for x, z in column_at],
                               *[at(Cylinder(k * 0.06, k * 0.28), x, 0.52, z) for x, z in column_at]),
        "walls": CulledUnion(at(box(0.7, 0.3, 0.05), 0.0, 0.5, -0.4), at(box(0.05, 0.3, 0.4), -0.7, 0.5, 0.0),
                             at(box(0.05, 0.3, 0.4), 0.7, 0.5, 0.0), at(box(0.7, 0.05, 0.05), 0.0, 0.25, 0.4)),
        "doors": CulledUnion(*[at(box(0.7 / 3, 0.24, 0.05), x, 0.54, 0.4) for x in (-1.4 / 3, 0.0, 1.4 / 3)]),
        "beams": CulledUnion(at(box(0.76, 0.06, 0.06), 0.0, 0.84, -0.4), at(box(0.76, 0.06, 0.06), 0.0, 0.84, 0.4),
                             at(box(0.06, 0.06, 0.46), -0.7, 0.84, 0.0), at(box(0.06, 0.06, 0.46), 0.7, 0.84, 0.0)),
        "roof": roof,
        "ridges": CulledUnion(*ridges),
    }
    return Hanok(parts, width)
