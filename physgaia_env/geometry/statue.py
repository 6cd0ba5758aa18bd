"""A procedural winged statue for the PhysGaia "Lucy" scene (a cloth dropped onto a statue).

The release's Lucy scene drapes a cloth over the Stanford Lucy scan (a winged
angel raising a torch). No scan can be downloaded here, so ``Statue`` builds a
figure in its spirit from analytic parts: a stepped plinth; a long robe
flaring onto it, with a few folds; torso, shoulders, neck and head with a hair
bun; the right arm raised holding a torch (handle, cup and a teardrop flame);
the left arm along the body; two swept-back wings, each a curved plate of
three flat facets whose lower edge is scalloped by feathers, rising to a tip
above the head. All parts are joined by one smooth minimum (fillets of
``BLEND_M``), so the cloth meets rounded joins, not creases.

Distance. Every part is an exact signed distance: round cones (tapered
capsules, Quilez's closed form), rounded boxes and rounded convex polygons
(a flat polygon grown by a radius). The statue's sdf blends, at every point,
the two nearest parts with the quadratic smooth minimum of ``shapes.Union``:
``d1 - k h^2 / 4`` with ``h = max(k - (d2 - d1), 0) / k``. It is therefore
1-Lipschitz, exact away from the fillets (outside the solid), conservative
inside, and has unit gradient almost everywhere away from the fillets.

Speed. A collider grid samples the sdf and its gradient at every node
(``geometry.grid_sdf``), so evaluation culls: a table of nested grids
(``_CullTable``) lists, per cell, the parts that can be among the two nearest
anywhere in the cell, and only those are evaluated (about 4 of the 42 parts
near the statue). The result is the same number as evaluating every part
(``part_sdfs`` does, for checking). ``sdf_gradient`` is analytic: the smooth
minimum's weights applied to the two nearest parts' exact gradients.

Frame. The figure faces +z in its own frame, the plinth centred on the
origin and standing on y = 0; ``yaw_deg`` turns it about the vertical and
``position`` moves it on the ground. ``height`` is the height of the flame's
tip, the highest point; every length scales with it. At the default 0.8 m the
wings are 2.5 cm thick and the torch handle 2.4 cm across, so a 1 cm collider
grid resolves them; a much smaller statue thins them in proportion.
"""

from __future__ import annotations

import functools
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
CHUNK_POINTS = 1 << 17  # points evaluated at once: bounds the work arrays to a few tens of MB
CULL_CELL_M = 0.02  # side of the finest culling cells (design metres)
CULL_LEVELS = 6  # culling grids, each with cells twice as wide as the previous one
CULL_PAD_CELLS = 6  # each culling grid covers the statue's box padded by this many of its cells
CULL_PAD_M = 1e-9  # slack on the culling test so rounding never drops a needed part
MIN_MESH_CELLS = 48  # cells along the height below which the 2.5 cm wings break up (under 1.5 cells thick)
DEFAULT_MESH_CELLS = 64  # about 17k triangles
MARBLE = (0.86, 0.84, 0.80)  # a colour for rendering the statue


# --------------------------------------------------------------------------- exact parts
#
# Each part answers ``evaluate(p, gradient)``: its exact signed distance at the
# (N,3) design-frame points, and with ``gradient`` also the unit gradient (N,3),
# the direction away from the nearest surface point.


def _times(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """``points @ matrix`` for (N,3) x (3,3), by einsum: BLAS is erratic for such skinny products
    (a transposed operand or waking its threads can cost 100x)."""
    return np.einsum("ij,jk->ik", points, matrix)


def _unit_rows(vectors: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Rows of ``vectors`` normalised; ``fallback`` rows where a row is zero (a point on a medial set)."""
    norm = np.linalg.norm(vectors, axis=1, keepdims=True)
    return np.where(norm > 0.0, vectors / np.where(norm > 0.0, norm, 1.0), fallback)


@dataclass(frozen=True)
class _RoundCone:
    """Convex hull of the balls (a, r_a) and (b, r_b): a tapered capsule. Exact sdf.

    In the half-plane (t along the axis from a, rho from the axis) the
    lateral surface is the line with unit normal ``(s, c)``, ``s = (r_a -
    r_b) / |b - a|``: its distance is ``t s + rho c - r_a``. Points behind the
    tangent point on ball a (``t c - rho s < 0``) are nearest to ball a,
    points beyond the one on ball b nearest to ball b.
    """

    a: tuple[float, float, float]
    b: tuple[float, float, float]
    r_a: float
    r_b: float

    def __post_init__(self):
        if math.dist(self.a, self.b) <= abs(self.r_a - self.r_b):
            raise ValueError(f"round cone {self}: one end ball contains the other; make |b - a| > |r_a - r_b|")

    def evaluate(self, p: np.ndarray, gradient: bool):
        a, b = np.asarray(self.a), np.asarray(self.b)
        length = math.dist(self.a, self.b)
        axis = (b - a) / length
        s = (self.r_a - self.r_b) / length
        c = math.sqrt(1.0 - s * s)
        pa = p - a
        squared = np.einsum("ij,ij->i", pa, pa)
        t = np.einsum("ij,j->i", pa, axis)
        rho = np.sqrt(np.maximum(squared - t * t, 0.0))
        near_a = t * c < rho * s
        near_b = (t - length) * c > rho * s
        dist = t * s + rho * c - self.r_a
        dist[near_a] = np.sqrt(squared[near_a]) - self.r_a
        beyond = t[near_b] - length
        dist[near_b] = np.sqrt(beyond * beyond + rho[near_b] ** 2) - self.r_b
        if not gradient:
            return dist
        perpendicular = np.cross(axis, np.eye(3)[int(np.argmin(np.abs(axis)))])
        radial = pa - t[:, None] * axis
        grad = c * _unit_rows(radial, perpendicular / np.linalg.norm(perpendicular)) + s * axis
        grad[near_a] = _unit_rows(pa[near_a], axis)
        grad[near_b] = _unit_rows(p[near_b] - b, axis)
        return dist, grad

    def hull(self):
        """Ball centres and radii whose union contains the part (for bounds)."""
        return np.array([self.a, self.b]), np.array([self.r_a, self.r_b])


def _capsule(a, b, radius: float) -> _RoundCone:
    return _RoundCone(a, b, radius, radius)


@dataclass(frozen=True)
class _RoundedBox:
    """Axis-aligned box centred at ``centre`` with ``half`` extents, edges rounded by ``rounding``. Exact."""

    centre: tuple[float, float, float]
    half: tuple[float, float, float]
    rounding: float

    def evaluate(self, p: np.ndarray, gradient: bool):
        rel = p - np.asarray(self.centre)
        q = np.abs(rel) - (np.asarray(self.half) - self.rounding)
        out = np.maximum(q, 0.0)
        out_norm = np.linalg.norm(out, axis=1)
        dist = out_norm + np.minimum(q.max(axis=1), 0.0) - self.rounding
        if not gradient:
            return dist
        deepest = np.eye(3)[np.argmax(q, axis=1)]
        grad = np.where(rel >= 0.0, 1.0, -1.0) * _unit_rows(out, deepest)
        return dist, grad

    def hull(self):
        core = np.asarray(self.half) - self.rounding
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
        return np.asarray(self.centre) + signs * core, np.full(8, self.rounding)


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
            raise ValueError(f"polygon {self.corners}: corners must be planar and convex, in order")
        axes = np.stack([u, v, normal])
        object.__setattr__(self, "_frame", (origin, axes, axes.T, flat))

    def evaluate(self, p: np.ndarray, gradient: bool):
        origin, axes, to_local, flat = self._frame
        local = _times(p - origin, to_local)
        u, v, height = local[:, 0], local[:, 1], local[:, 2]
        outside = np.zeros(len(p), dtype=bool)
        nearest = np.full(len(p), np.inf)
        offset_u, offset_v = np.zeros(len(p)), np.zeros(len(p))  # from the nearest polygon point, in the plane
        for (u0, v0), (u1, v1) in zip(flat, np.roll(flat, -1, axis=0)):
            eu, ev = u1 - u0, v1 - v0
            ru, rv = u - u0, v - v0
            along = np.minimum(np.maximum((ru * eu + rv * ev) / (eu * eu + ev * ev), 0.0), 1.0)
            du, dv = ru - along * eu, rv - along * ev
            squared = du * du + dv * dv
            if gradient:
                closer = squared < nearest
                offset_u[closer], offset_v[closer] = du[closer], dv[closer]
            nearest = np.minimum(nearest, squared)
            outside |= eu * rv < ev * ru
        dist = np.sqrt(np.where(outside, nearest, 0.0) + height * height) - self.radius
        if not gradient:
            return dist
        away = np.stack([offset_u * outside, offset_v * outside, height], axis=1)
        return dist, _times(_unit_rows(away, np.array([0.0, 0.0, 1.0])), axes)

    def hull(self):
        corners = np.asarray(self.corners, dtype=np.float64)
        return corners, np.full(len(corners), self.radius)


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
    high = (0.15, 0.22, 0.30, 0.34)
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
        "head": _RoundCone((0.0, 0.594, 0.012), (0.0, 0.612, 0.0), 0.027, 0.033),
        "hair_bun": _RoundCone((0.0, 0.618, -0.026), (0.0, 0.608, -0.040), 0.020, 0.015),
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


# --------------------------------------------------------------------------- culling


@dataclass(frozen=True, eq=False)
class _CullTable:
    """Which parts can be among the two nearest to a point: a bit mask per cell of nested grids.

    Level k has cells of side ``CULL_CELL_M * 2**k`` over the statue's box
    (design frame) padded by ``CULL_PAD_CELLS`` of its cells, so the levels
    nest and reach further out as they coarsen. A point uses the finest
    level whose box holds it; beyond the coarsest, every part is evaluated.
    Part i is in the mask of a cell (centre c, half-diagonal rho) unless its
    gap ``d_i(c) - d_(2)(c)`` above the second smallest part distance
    exceeds ``2 rho``: every part is 1-Lipschitz, so then ``d_i(p) >
    d_(2)(p)`` everywhere in the cell and part i cannot change the two
    smallest distances there. Each level is built from the next coarser one:
    a part that the coarser cell rules out everywhere within a finer cell
    has a gap above what the finer cell allows, so its distance is not needed.
    """

    cells: tuple[float, ...]  # per level, finest first: cell side
    starts: tuple[np.ndarray, ...]  # per level: corner of the box
    counts: tuple[np.ndarray, ...]  # per level: cells along x, y, z
    offsets: tuple[int, ...]  # per level: index of its first cell in ``masks``
    masks: np.ndarray  # (cells of every level,) uint64: bit i set if part i may be needed

    @classmethod
    def build(cls, parts, lo: np.ndarray, hi: np.ndarray) -> "_CullTable":
        if len(parts) > 64:
            raise ValueError(f"the culling masks hold 64 parts, the statue has {len(parts)}")
        bits = np.left_shift(np.uint64(1), np.arange(len(parts), dtype=np.uint64))
        levels, coarser = [], None
        for level in reversed(range(CULL_LEVELS)):
            cell = CULL_CELL_M * 2**level
            counts = np.ceil((hi - lo) / cell).astype(np.int64) + 2 * CULL_PAD_CELLS
            start = 0.5 * (lo + hi) - 0.5 * counts * cell
            axes = [start[i] + cell * (np.arange(counts[i]) + 0.5) for i in range(3)]
            centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
            distances = np.full((len(parts), len(centres)), np.inf)
            if coarser is None:
                candidates = np.ones_like(distances, dtype=bool)
            else:  # parts the coarser cell admits anywhere within this cell's half-diagonal
                c_cell, c_start, c_counts, c_gaps = coarser
                index = _cell_index(centres, c_start, c_counts, c_cell)
                candidates = c_gaps[:, index] <= math.sqrt(3.0) * (c_cell + cell) + 2.0 * CULL_PAD_M
            for i, part in enumerate(parts):
                rows = np.flatnonzero(candidates[i])
                distances[i, rows] = part.evaluate(centres[rows], False)
            gaps = distances - np.partition(distances, 1, axis=0)[1]
            needed = gaps <= math.sqrt(3.0) * cell + CULL_PAD_M
            levels.append((cell, start, counts, np.bitwise_or.reduce(np.where(needed, bits[:, None], 0), axis=0)))
            coarser = (cell, start, counts, gaps)
        levels.reverse()
        offsets = np.cumsum([0] + [len(mask) for *_, mask in levels[:-1]])
        cells, starts, counts, masks = zip(*levels)
        return cls(cells, starts, counts, tuple(int(o) for o in offsets), np.concatenate(masks).astype(np.uint64))

    def masks_at(self, points: np.ndarray) -> np.ndarray:
        """(N,) uint64 part mask of each design-frame point (all bits beyond the coarsest grid)."""
        out = np.full(len(points), np.uint64(2**64 - 1), dtype=np.uint64)
        todo = np.arange(len(points))
        for cell, start, counts, offset in zip(self.cells, self.starts, self.counts, self.offsets):
            sub = points[todo]
            inside = np.all((sub >= start) & (sub < start + cell * counts), axis=1)
            rows = todo[inside]
            out[rows] = self.masks[offset + _cell_index(sub[inside], start, counts, cell)]
            todo = todo[~inside]
            if len(todo) == 0:
                break
        return out


def _cell_index(points: np.ndarray, start: np.ndarray, counts: np.ndarray, cell: float) -> np.ndarray:
    """Flat C-order index of the cell holding each point (points outside are clamped onto the grid)."""
    ijk = np.clip(((points - start) / cell).astype(np.int64), 0, counts - 1)
    return (ijk[:, 0] * counts[1] + ijk[:, 1]) * counts[2] + ijk[:, 2]


def _hull_bounds(parts, rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Box around the rotated parts (their ball hulls), padded by the most the smooth minimum adds."""
    lows, highs = [], []
    for part in parts:
        points, radii = part.hull()
        rotated = points @ rotation.T
        lows.append((rotated - radii[:, None]).min(axis=0))
        highs.append((rotated + radii[:, None]).max(axis=0))
    pad = BLEND_M / 4.0
    return np.min(lows, axis=0) - pad, np.max(highs, axis=0) + pad


@functools.lru_cache(maxsize=1)
def _design() -> tuple[tuple[str, ...], tuple, _CullTable]:
    """Part names, parts and their culling table at the design height (built once per process)."""
    parts = _statue_parts()
    values = tuple(parts.values())
    return tuple(parts), values, _CullTable.build(values, *_hull_bounds(values, np.eye(3)))


# --------------------------------------------------------------------------- the shape


@dataclass(frozen=True, eq=False)
class Statue(Shape):
    """A winged statue raising a torch, on a plinth (module docstring): a static collider.

    ``height`` (metres, > 0): top of the flame above the ground; everything
    scales with it (default 0.8 m). ``position`` (x, z) metres: centre of the
    plinth on the ground y = 0. ``yaw_deg``: turn about +y; at 0 the figure
    faces +z.
    """

    height: float = DESIGN_HEIGHT_M
    position: tuple[float, float] = (0.0, 0.0)
    yaw_deg: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "height", _number("Statue", "height", self.height, positive=True))
        xz = np.asarray(self.position, dtype=np.float64)
        if xz.shape != (2,) or not np.all(np.isfinite(xz)):
            raise ValueError(f"Statue.position must be 2 finite numbers (x, z) in metres, got {self.position!r}")
        object.__setattr__(self, "position", (float(xz[0]), float(xz[1])))
        object.__setattr__(self, "yaw_deg", _number("Statue", "yaw_deg", self.yaw_deg))

    # ------------------------------------------------------------------ frames

    @property
    def part_names(self) -> tuple[str, ...]:
        """Names of the parts, in ``part_sdfs`` order."""
        return _design()[0]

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
        return _times(offset, self._rotation) / self.scale

    # ------------------------------------------------------------------ distance

    def part_sdfs(self, points) -> np.ndarray:
        """Signed distance (P, N) in metres of every part (``part_names`` order) at the (N,3) ``points``.

        Evaluates every part at every point (no culling): for labelling points
        by part, and as the reference the culled ``sdf`` must equal.
        """
        design = self._to_design(points)
        return self.scale * np.stack([part.evaluate(design, False) for part in _design()[1]])

    def _blend(self, design: np.ndarray, gradient: bool):
        """Smooth minimum of the two nearest parts (design metres), with its gradient if asked.

        With ``gradient`` the pass also records which parts are the two
        nearest, and only those two are then evaluated with gradients.
        """
        _, parts, table = _design()
        n = len(design)
        d1, d2 = np.full(n, np.inf), np.full(n, np.inf)
        i1, i2 = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
        masks = table.masks_at(design)
        for index, part in enumerate(parts):
            rows = np.flatnonzero(masks & np.uint64(1 << index))
            if len(rows) == 0:
                continue
            d = part.evaluate(design[rows], False)
            old = d1[rows]
            if not gradient:
                d2[rows] = np.minimum(d2[rows], np.maximum(old, d))
                d1[rows] = np.minimum(old, d)
                continue
            first = d < old
            second = ~first & (d < d2[rows])
            new_first, new_second = rows[first], rows[second]
            d2[new_first], i2[new_first] = old[first], i1[new_first]
            d1[new_first], i1[new_first] = d[first], index
            d2[new_second], i2[new_second] = d[second], index
        h = np.maximum(BLEND_M - (d2 - d1), 0.0) / BLEND_M
        value = d1 - BLEND_M * h * h / 4.0
        if not gradient:
            return value
        grad = np.zeros((n, 3))
        for nearest, weight in ((i1, 1.0 - h / 2.0), (i2, h / 2.0)):
            order = np.argsort(nearest, kind="stable")
            bounds = np.searchsorted(nearest[order], np.arange(len(parts) + 1))
            for index, (start, stop) in enumerate(zip(bounds[:-1], bounds[1:])):
                if stop > start:
                    rows = order[start:stop]
                    grad[rows] += weight[rows, None] * parts[index].evaluate(design[rows], True)[1]
        return value, grad

    def sdf(self, points) -> np.ndarray:
        design = self._to_design(points)
        out = np.empty(len(design))
        for first in range(0, len(design), CHUNK_POINTS):
            out[first : first + CHUNK_POINTS] = self._blend(design[first : first + CHUNK_POINTS], False)
        return self.scale * out

    def sdf_gradient(self, points, step: float = 1e-5) -> np.ndarray:
        """Unit outward normals (N,3): the sdf's analytic gradient (``step`` is unused).

        The smooth minimum's gradient ``(1 - h/2) g1 + (h/2) g2`` of the two
        nearest parts' exact gradients: what central differences (the
        ``Shape`` default, six more sdf evaluations) approach as their step
        shrinks, for about two and a half. Zero where it vanishes (a set of
        measure zero, e.g. midway between two parts inside a fillet).
        """
        design = self._to_design(points)
        grad = np.empty_like(design)
        for first in range(0, len(design), CHUNK_POINTS):
            grad[first : first + CHUNK_POINTS] = self._blend(design[first : first + CHUNK_POINTS], True)[1]
        grad = _times(grad, self._rotation.T)
        norm = np.linalg.norm(grad, axis=1, keepdims=True)
        return np.divide(grad, norm, out=np.zeros_like(grad), where=norm > 1e-12)

    # ------------------------------------------------------------------ extent and surface

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Box containing the statue: the parts' ball hulls, turned and placed, padded by the fillets' growth."""
        lo, hi = _hull_bounds(_design()[1], self._rotation)
        shift = np.array([self.position[0], 0.0, self.position[1]])
        return self.scale * lo + shift, self.scale * hi + shift

    def mesh(self, resolution: int = DEFAULT_MESH_CELLS) -> tuple[np.ndarray, np.ndarray]:
        """Closed outward surface by marching cubes of the sdf: ``resolution`` cells along the height.

        Marching cubes (scikit-image) on a grid of cubes ``height /
        resolution`` wide places vertices by linear interpolation; one Newton
        step along the sdf's gradient then moves each onto the zero level.
        Fewer than ``MIN_MESH_CELLS`` (48) cells would not resolve the wings,
        so a smaller ``resolution`` is raised to it. The default 64 gives
        about 17k triangles, 48 about 10k. Deterministic.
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
        vertices = vertices + lo
        # one Newton step along the normal takes the interpolated vertices onto the zero level
        vertices -= self.sdf(vertices)[:, None] * self.sdf_gradient(vertices)
        return meshing.finish(vertices, faces)
