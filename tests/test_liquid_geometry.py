"""Geometry of the liquid scenes: the Torus, Intersection and Difference shapes against brute force,
and the procedural ship, hanok and fountain builders (inside / outside points, meshes on the zero
level set, bounds, wall thickness against the liquid grid, determinism)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from physgaia_env.geometry import (
    Box,
    Cylinder,
    Difference,
    Ellipsoid,
    HalfSpace,
    Intersection,
    Shape,
    Sphere,
    Torus,
    Transformed,
)
from physgaia_env.geometry.rotation import rotation_from_euler_deg

RNG = np.random.default_rng(7)


def _check_mesh(shape, resolution, tol, closed=True):
    """Vertices on the zero level set within ``tol``, inside the bounds, outward winding, watertight."""
    vertices, faces = shape.mesh(resolution)
    assert vertices.dtype == np.float32 and faces.dtype == np.int32
    v = vertices.astype(np.float64)
    assert np.max(np.abs(shape.sdf(v))) < tol
    lo, hi = shape.bounds()
    assert np.all(v >= lo - 1e-6) and np.all(v <= hi + 1e-6)
    tri = v[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(cross, axis=1)
    keep = area > 1e-14
    normal = cross[keep] / area[keep, None]
    gradient = shape.sdf_gradient(tri.mean(axis=1)[keep], step=1e-6)
    assert np.mean(np.sum(normal * gradient, axis=1) > 0.5) > 0.99  # outward (creases may tilt a few)
    if closed:
        edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]).astype(np.int64)
        key = edges[:, 0] * len(v) + edges[:, 1]
        reverse = edges[:, 1] * len(v) + edges[:, 0]
        assert len(np.unique(key)) == len(key)
        assert np.array_equal(np.sort(key), np.sort(reverse))
    return v, faces


# --------------------------------------------------------------------------- primitives


def _torus_surface(major, minor, n=900):
    u, w = np.meshgrid(np.linspace(0, 2 * np.pi, n, endpoint=False), np.linspace(0, 2 * np.pi, n // 3,
                                                                                  endpoint=False))
    rho = major + minor * np.cos(w)
    return np.stack([rho * np.cos(u), minor * np.sin(w), rho * np.sin(u)], -1).reshape(-1, 3)


def test_torus_sdf_matches_brute_force_distance():
    """|sdf| equals the distance to a dense sample of the surface (within its spacing), and the sign
    says inside the tube, including the hole (outside) and points far away."""
    major, minor = 0.035, 0.012
    torus = Torus(major, minor)
    surface = _torus_surface(major, minor)
    spacing = 2 * np.pi * (major + minor) / 900
    points = RNG.uniform(-0.07, 0.07, size=(4000, 3))
    points = np.concatenate([points, [[0.0, 0.0, 0.0], [0.0, 0.5, 0.0], [major, 0.0, 0.0], [2.0, -1.0, 0.3]]])
    brute, _ = cKDTree(surface).query(points)
    d = torus.sdf(points)
    assert np.max(np.abs(np.abs(d) - brute)) < spacing
    rho = np.hypot(points[:, 0], points[:, 2])
    inside = (rho - major) ** 2 + points[:, 1] ** 2 < minor**2
    assert np.array_equal(d < 0, inside)
    assert d[-4] == pytest.approx(major - minor)  # the centre of the hole is outside
    assert d[-2] == pytest.approx(-minor)  # the centre circle is deepest


def test_torus_placed_bounds_mesh_and_validation():
    torus = Torus(0.3, 0.1)
    assert torus.volume == pytest.approx(2 * math.pi**2 * 0.3 * 0.01)
    lo, hi = torus.bounds()
    assert np.allclose(lo, [-0.4, -0.1, -0.4]) and np.allclose(hi, [0.4, 0.1, 0.4])
    placed = Transformed(torus, (1.0, 2.0, 3.0), rotation_from_euler_deg(30.0, 0.0, 50.0))
    v, _ = _check_mesh(placed, 48, 1e-6)
    lo, hi = placed.bounds()
    assert np.allclose(v.min(0), lo, atol=2e-3) and np.allclose(v.max(0), hi, atol=2e-3)  # the tight box
    with pytest.raises(ValueError, match="minor_radius must be < major_radius"):
        Torus(0.1, 0.1)
    with pytest.raises(ValueError, match="Torus.major_radius must be > 0"):
        Torus(-1.0, 0.1)


def test_intersection_is_exact_inside_and_a_bound_outside():
    """Two overlapping boxes intersect in a box: the same sdf inside, never more than it outside."""
    a = Transformed(Box((0.3, 0.2, 0.2)), (0.1, 0.0, 0.0))
    b = Transformed(Box((0.3, 0.2, 0.2)), (-0.1, 0.05, 0.0))
    exact = Transformed(Box((0.2, 0.175, 0.2)), (0.0, 0.025, 0.0))
    cut = Intersection(a, b)
    points = RNG.uniform(-0.6, 0.6, size=(5000, 3))
    d, e = cut.sdf(points), exact.sdf(points)
    assert np.array_equal(d < 0, e < 0)
    assert np.allclose(d[e < 0], e[e < 0])
    assert np.all(d[e >= 0] <= e[e >= 0] + 1e-12)
    assert np.allclose(cut.bounds()[0], [-0.2, -0.15, -0.2]) and np.allclose(cut.bounds()[1], [0.2, 0.2, 0.2])
    _check_mesh(cut, 32, 2e-3)  # box corners are chamfered by marching cubes: within a cube's sag
    with pytest.raises(ValueError, match="do not overlap"):
        Intersection(Sphere(0.1), Transformed(Sphere(0.1), (1.0, 0.0, 0.0)))
    with pytest.raises(ValueError, match=r"Intersection.shapes\[1\] must be a Shape"):
        Intersection(Sphere(0.1), "box")


def test_intersection_hull_mesh_lies_on_the_surface():
    """An ellipsoid cut by a half-space (a ship's hull): a finite box, a closed mesh on the surface."""
    hull = Intersection(Ellipsoid((0.5, 0.2, 0.15)), HalfSpace((0.0, 1.0, 0.0), 0.05))
    assert hull.bounds()[1][1] == pytest.approx(0.05)
    _check_mesh(hull, 48, 1e-4)
    with pytest.raises(ValueError, match="finite, non-empty box"):
        Intersection(HalfSpace((0.0, 1.0, 0.0)), HalfSpace((1.0, 0.0, 0.0))).mesh(8)


def test_difference_ring_is_exact_inside_and_a_bound_outside():
    """A cylinder less a narrower, taller one is a ring whose (r, y) cross-section is a rectangle."""
    ring = Difference(Cylinder(0.3, 0.1), Cylinder(0.2, 0.2))
    points = RNG.uniform(-0.5, 0.5, size=(5000, 3))
    q = np.stack([np.abs(np.hypot(points[:, 0], points[:, 2]) - 0.25) - 0.05, np.abs(points[:, 1]) - 0.1], 1)
    exact = np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(1), 0.0)
    d = ring.sdf(points)
    assert np.array_equal(d < 0, exact < 0)
    assert np.allclose(d[exact < 0], exact[exact < 0])
    assert np.all(d[exact >= 0] <= exact[exact >= 0] + 1e-12)
    assert ring.sdf([[0.0, 0.0, 0.0]])[0] > 0  # the carved middle is empty
    _check_mesh(ring, 48, 2e-3)
    with pytest.raises(ValueError, match="Difference.b must be a Shape"):
        Difference(Sphere(0.1), None)


def _voxels(shape, dx, lo=None, hi=None):
    """Centres of the cubes of side ``dx`` (on a lattice with a face at 0) inside ``shape``."""
    box = shape.bounds()
    lo = np.floor((box[0] if lo is None else lo) / dx) * dx
    hi = np.ceil((box[1] if hi is None else hi) / dx) * dx
    axes = [np.arange(lo[i], hi[i] - 1e-12, dx) + dx / 2 for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    return grid[shape.sdf(grid) < 0]


def test_culled_union_equals_the_union_on_and_off_its_grid():
    from physgaia_env.geometry import CulledUnion, Union

    balls = [Transformed(Sphere(0.05 + 0.01 * (i % 3)), tuple(RNG.uniform(-0.5, 0.5, 3))) for i in range(40)]
    culled, plain = CulledUnion(*balls), Union(*balls)
    points = RNG.uniform(-3.0, 3.0, size=(20000, 3))  # many beyond the culling grid (0.5 m past the box)
    assert np.array_equal(culled.sdf(points), plain.sdf(points))
    lo, hi = culled.bounds()
    assert np.array_equal(lo, plain.bounds()[0]) and np.array_equal(hi, plain.bounds()[1])
    normal = culled.sdf_gradient(points)
    assert np.mean(np.sum(normal * Shape.sdf_gradient(plain, points), axis=1) > 0.999) > 0.999
    with pytest.raises(TypeError, match="blend"):
        CulledUnion(*balls, blend=0.1)
    with pytest.raises(ValueError, match="use Union for it"):
        CulledUnion(Sphere(0.1), HalfSpace((0.0, 1.0, 0.0))).sdf(points)


# --------------------------------------------------------------------------- ship


@pytest.fixture(scope="module")
def boat():
    from physgaia_env.geometry.ship import ship

    return ship()


def test_ship_inside_outside_and_parts(boat):
    inside = [[0.0, -0.1, 0.0], [-0.3, -0.05, 0.05], [0.45, -0.01, 0.0],  # hull, aft, near the bow tip
              [-0.14, 0.06, 0.0], [-0.14, 0.13, 0.095], [0.17, 0.4, 0.0]]  # cabin, roof overhang, mast
    outside = [[0.0, 0.05, 0.15], [0.51, -0.01, 0.0], [0.0, -0.205, 0.0], [-0.51, -0.05, 0.0],
               [0.0, -0.05, 0.19], [0.17, 0.64, 0.0], [0.4, -0.19, 0.0]]  # the keel rises towards the bow
    assert np.all(boat.sdf(inside) < 0) and np.all(boat.sdf(outside) > 0)
    assert len(boat.shapes) == 5 and boat.shapes[0] is boat.hull
    lo, hi = boat.bounds()
    assert np.allclose(lo, [-0.5, -0.2, -0.18]) and hi[1] == pytest.approx(0.632)


def test_ship_sdf_is_the_plain_union_minimum(boat):
    from physgaia_env.geometry import Union

    points = RNG.uniform([-0.8, -0.5, -0.5], [0.8, 1.0, 0.5], size=(20000, 3))
    assert np.array_equal(boat.sdf(points), Union(*boat.shapes).sdf(points))


def test_ship_meshes_lie_on_its_surface(boat):
    _check_mesh(boat.hull, 16, 1e-5)  # raised to 64 cubes along the length
    vertices, faces = boat.mesh(24)
    v = vertices.astype(np.float64)
    assert np.max(np.abs(boat.sdf(v))) < 1e-5  # the parts only touch: every vertex is on the union's surface
    lo, hi = boat.bounds()
    assert np.all(v >= lo - 1e-6) and np.all(v <= hi + 1e-6)


def test_ship_volume_waterline_and_stability(boat):
    """The hull's volumes against counted 5 mm cubes; Archimedes' waterline for 300 in 800 kg/m^3;
    the metacentric height GM = KB + I_waterplane / V_submerged - KG is positive (it floats upright)."""
    assert boat.volume_m3 == pytest.approx(0.05104, abs=1e-5)
    assert boat.hull.volume_m3 == pytest.approx(0.04383, abs=1e-5)
    water = boat.waterline_y(300.0 / 800.0)
    assert water == pytest.approx(-0.0927, abs=1e-4)
    assert boat.hull.volume_below(water) == pytest.approx(0.375 * boat.volume_m3, rel=1e-6)
    cubes = _voxels(boat.hull, 0.005)
    assert len(cubes) * 0.005**3 == pytest.approx(boat.hull.volume_m3, rel=5e-3)
    below = cubes[cubes[:, 1] < -0.09]  # a lattice face at y = -0.09
    assert len(below) * 0.005**3 == pytest.approx(boat.hull.volume_below(-0.09), rel=5e-3)
    # centre of mass: the hull's cubes and the superstructure's centres (boxes, cylinder, capsule)
    parts = [(boat.hull.volume_m3, cubes[:, 1].mean())]
    for part in boat.shapes[1:]:
        single = type(boat)(boat.hull, part)
        centre = part.translation[1] if hasattr(part, "translation") else 0.5 * (part.a[1] + part.b[1])
        parts.append((single.volume_m3 - boat.hull.volume_m3, centre))
    centre_y = sum(v * y for v, y in parts) / sum(v for v, _ in parts)
    buoyancy_y = cubes[cubes[:, 1] < water, 1].mean()
    x = np.linspace(-0.5, 0.5, 4001)
    half = boat.hull._half_width(x, np.full_like(x, water))
    metacentre = buoyancy_y + np.sum(2.0 / 3.0 * half**3) * (x[1] - x[0]) / (0.375 * boat.volume_m3)
    assert centre_y == pytest.approx(-0.060, abs=2e-3)
    assert metacentre - centre_y == pytest.approx(0.038, abs=5e-3)
    with pytest.raises(ValueError, match="deck awash or sinks"):
        boat.waterline_y(0.9)


def test_ship_is_thick_where_the_water_is_and_deterministic(boat):
    """The hull is solid and, wherever it lies below the waterline (down to 1 cm above the keel),
    at least 15 cm across: more than two 5 cm liquid cells."""
    from physgaia_env.geometry.ship import ShipHull, ship

    x, y = np.meshgrid(np.linspace(-0.5, 0.5, 501), np.linspace(-0.19, boat.waterline_y(0.375), 100), indexing="ij")
    across = 2 * boat.hull._half_width(x, y)
    assert np.count_nonzero(across) > 10000 and across[across > 0].min() >= 0.15
    assert -boat.hull.sdf([[-0.1, -0.1, 0.0]])[0] == pytest.approx(0.1, abs=1e-3)
    again = ship()
    assert again == boat
    assert np.array_equal(again.mesh(16)[0], boat.mesh(16)[0])
    assert ship(2.0).volume_m3 == pytest.approx(8 * boat.volume_m3, rel=1e-6)
    with pytest.raises(ValueError, match="a ship, not a tub"):
        ShipHull(1.0, beam_m=0.8)
    with pytest.raises(ValueError, match="length_m must be > 0"):
        ship(0.0)


def test_mujoco_weighs_the_ship_as_its_volume():
    from physgaia_env.geometry.ship import ship
    from physgaia_env.materials import RigidMaterial
    from physgaia_env.scene import RigidBody
    from physgaia_env.solvers.rigid import make_rigid_model

    boat = ship()
    model = make_rigid_model([RigidBody("ship", boat, "pine")], {"pine": RigidMaterial(density_kg_m3=300.0)}, [],
                             (0.0, -9.81, 0.0), timestep_s=0.002)
    assert model.mass_kg[0] == pytest.approx(300.0 * boat.volume_m3, rel=0.01)
    assert model.com_rest_m[0, 1] == pytest.approx(-0.060, abs=2e-3)


# --------------------------------------------------------------------------- hanok


@pytest.fixture(scope="module")
def house():
    from physgaia_env.geometry.hanok import hanok

    return hanok()


def test_hanok_inside_outside_points(house):
    roof = house.roof
    eave = roof._height(np.array([0.0]), np.array([0.62]))[0]
    inside = [[0.0, 0.1, 0.0], [0.0, 0.05, 0.66],  # platform, step
              [0.7, 0.5, 0.4], [0.0, 0.5, -0.4], [-0.7, 0.5, 0.1], [0.0, 0.5, 0.4],  # column, walls, door
              [0.0, 0.84, 0.4], [0.0, eave - 0.06, 0.62], [0.0, 1.1, 0.0], [0.0, 1.5, 0.0]]  # beam, eave, attic, ridge
    outside = [[0.0, 0.5, 0.0],  # the room inside the walls is empty
               [0.0, 0.5, 0.6], [0.95, 0.5, 0.0],  # under the eaves, outside the walls
               [0.0, 0.1, 0.8], [0.0, 1.7, 0.0], [0.0, eave + 0.02, 0.62], [1.1, 0.9, 0.0], [0.0, 0.75, 0.72]]
    assert np.all(house.sdf(inside) < 0) and np.all(house.sdf(outside) > 0)
    lo, hi = house.bounds()
    # the eaves span 2 x 1.4 m; the hip ridges' capsules (3.5 cm) reach past the corner tips, the step to 0.74
    assert np.allclose(lo[[0, 2]], [-1.035, -0.735]) and np.allclose(hi[[0, 2]], [1.035, 0.74]) and lo[1] == 0.0
    assert 1.45 < hi[1] < 1.75  # the ridge and its raised ends
    assert set(house.parts) == {"platform", "columns", "walls", "doors", "beams", "roof", "ridges"}


def test_hanok_sdf_is_the_plain_union_minimum(house):
    from physgaia_env.geometry import Union

    def leaves(shape):
        return [leaf for child in shape.shapes for leaf in (leaves(child) if isinstance(child, Union) else [child])]

    points = RNG.uniform([-1.6, -0.3, -1.3], [1.6, 2.2, 1.3], size=(30000, 3))
    assert np.array_equal(house.sdf(points), Union(*leaves(house)).sdf(points))


def _surface_points(vertices, faces, n):
    """About ``n`` points spread over the mesh's triangles by area (a brute-force surface)."""
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    counts = np.ceil(n * area / area.sum()).astype(int)
    u, w = RNG.random((2, counts.sum()))
    flip = u + w > 1
    u[flip], w[flip] = 1 - u[flip], 1 - w[flip]
    t = np.repeat(tri, counts, axis=0)
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + w[:, None] * (t[:, 2] - t[:, 0])


def test_hanok_roof_sdf_is_a_conservative_distance(house):
    """Against the distance to its mesh's surface: never larger (a 1-Lipschitz lower bound), at
    least 0.55 of it within 20 cm of the roof, zero on its (watertight, outward) mesh."""
    roof = house.roof
    vertices, faces = _check_mesh(roof, 64, 1e-6)
    surface = _surface_points(vertices, faces, 100_000)
    lo, hi = roof.bounds()
    points = RNG.uniform(lo - 0.2, hi + 0.2, size=(8000, 3))
    d = roof.sdf(points)
    true, _ = cKDTree(surface).query(points)
    slack = 0.012  # the mesh's chords and the sample's spacing
    assert np.all(np.abs(d) <= true + slack)
    near = (true > 3 * slack) & (true < 0.2) & (d > 0)
    assert near.sum() > 500 and np.all(d[near] >= 0.55 * (true[near] - slack))
    step = RNG.normal(size=points.shape)
    step *= 0.01 / np.linalg.norm(step, axis=1, keepdims=True)
    assert np.max(np.abs(roof.sdf(points + step) - d)) <= 0.01 * (1 + 1e-6)


def test_hanok_roof_drains_and_is_thick_enough(house):
    """The tile-free roof surface has no hollow (no local minimum: poured liquid runs off the eaves),
    and 10 cm below every point of the roof along its normal is still inside the roof (two 5 cm
    liquid cells), up to 10 cm from the eaves' edges and from the convex crests (ridge, hips)."""
    import dataclasses

    roof = house.roof
    bare = dataclasses.replace(roof, tile_amplitude=0.0)
    x, z = np.meshgrid(np.linspace(-1.0, 1.0, 401), np.linspace(-0.7, 0.7, 281), indexing="ij")
    h = bare._height(x, z)
    centre = h[1:-1, 1:-1]
    around = [h[1 + i : h.shape[0] - 1 + i, 1 + j : h.shape[1] - 1 + j] for i in (-1, 0, 1) for j in (-1, 0, 1)
              if (i, j) != (0, 0)]
    assert not np.any(np.all([centre < n for n in around], axis=0))
    crest = np.minimum(np.abs(z), np.abs((0.7 - np.abs(z)) - (1.0 - np.abs(x))) / np.sqrt(2))  # ridge or a hip
    keep = (np.abs(x) < 0.9) & (np.abs(z) < 0.6) & (crest > 0.1)
    top = np.stack([x[keep], roof._height(x[keep], z[keep]), z[keep]], 1)
    normal = roof.sdf_gradient(top + [0.0, 1e-4, 0.0], step=1e-5)
    assert np.all(normal[:, 1] > 0.5)
    assert np.all(roof.sdf(top - 0.1 * normal) < 0)


def test_hanok_walls_columns_and_determinism(house):
    from physgaia_env.geometry.hanok import HANOK_COLORS, hanok

    def leaves(shape):
        children = getattr(shape, "shapes", None)
        return [shape] if children is None else [leaf for child in children for leaf in leaves(child)]

    for name in ("walls", "doors", "beams", "platform"):
        for part in leaves(house.parts[name]):
            assert min(part.shape.half_extents) >= 0.05 - 1e-12  # at least 10 cm thick
    shafts = [p.shape for p in leaves(house.parts["columns"]) if p.shape.half_height > 0.1]
    assert len(shafts) == 10 and all(c.radius >= 0.05 for c in shafts)
    assert set(HANOK_COLORS) == set(house.parts)
    vertices, faces = house.mesh(48)
    v = vertices.astype(np.float64)
    lo, hi = house.bounds()
    assert np.all(v >= lo - 1e-6) and np.all(v <= hi + 1e-6)
    d = house.sdf(v)
    assert np.all(d < 1e-6) and np.mean(np.abs(d) < 1e-6) > 0.6  # on the surface, or hidden inside a part
    assert len(faces) < 100_000
    again = hanok()
    assert again == house and np.array_equal(again.mesh(16)[0], house.mesh(16)[0])
    assert hanok(4.0).bounds()[1][1] == pytest.approx(2 * house.bounds()[1][1])
    with pytest.raises(ValueError, match="width_m must be > 0"):
        hanok(-2.0)


# --------------------------------------------------------------------------- lathe and fountain


def test_lathe_is_exact_and_validates_its_profile():
    from physgaia_env.geometry import Lathe

    # a ring of rectangular section (r in [0.2, 0.3], |y| <= 0.1) joined to the axis by a thin floor
    profile = ((0.0, -0.1), (0.3, -0.1), (0.3, 0.1), (0.2, 0.1), (0.2, -0.05), (0.0, -0.05))
    cup = Lathe(profile)
    points = RNG.uniform(-0.5, 0.5, size=(20000, 3))
    r, y = np.hypot(points[:, 0], points[:, 2]), points[:, 1]
    ring = np.stack([np.abs(r - 0.25) - 0.05, np.abs(y) - 0.1], 1)
    floor = np.stack([r - 0.3, np.abs(y + 0.075) - 0.025], 1)
    box2 = lambda q: np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)  # noqa: E731
    exact = np.minimum(box2(ring), box2(floor))  # exact outside; inside, the union's distance is checked by sign
    d = cup.sdf(points)
    assert np.array_equal(d < 0, exact < 0)
    assert np.allclose(d[exact > 0], exact[exact > 0])
    assert cup.sdf([[0.0, 0.0, 0.0]])[0] == pytest.approx(0.05)  # above the floor, on the axis
    assert cup.sdf([[0.0, -0.08, 0.0]])[0] == pytest.approx(-0.02)  # inside the floor, on the axis
    _check_mesh(cup, 32, 1e-7)  # float32 vertices
    with pytest.raises(ValueError, match="reverse the points"):
        Lathe(profile[::-1])
    with pytest.raises(ValueError, match="crosses itself"):
        Lathe(((0.0, 0.0), (0.4, 0.0), (0.4, 0.3), (0.1, 0.3), (0.3, -0.1), (0.0, 0.4)))
    with pytest.raises(ValueError, match="start and end on the axis"):
        Lathe(((0.1, 0.0), (0.3, 0.0), (0.0, 0.3)))


@pytest.fixture(scope="module")
def tiers():
    from physgaia_env.geometry.fountain import fountain

    return fountain()


def test_fountain_inside_outside_and_info(tiers):
    shape, info = tiers
    inside = [[0.0, 0.05, 0.0], [0.84, 0.2, 0.0], [0.0, 0.4, 0.0], [0.0, 0.75, 0.0], [0.2, 0.76, 0.0],
              [0.0, 1.1, 0.0], [0.43, 1.0, 0.0]]  # floor, wall, shaft, bowl's bottom, its shell, finial, rim
    outside = [[0.5, 0.2, 0.0], [0.0, 0.2, 0.7], [0.95, 0.2, 0.0], [0.3, 0.95, 0.0], [0.0, 1.4, 0.0],
               [0.6, 0.8, 0.0]]  # basin water, beyond the wall, upper bowl's water, above, under the bowl's rim
    assert np.all(shape.sdf(inside) < 0) and np.all(shape.sdf(outside) > 0)
    nozzle = np.asarray(info["nozzle_m"])
    assert shape.sdf(nozzle[None])[0] == pytest.approx(0.01)  # just above the finial, on the axis
    assert info["nozzle_direction"] == (0.0, 1.0, 0.0) and info["nozzle_radius_m"] == pytest.approx(0.02)
    floor, radius = info["basin_floor_m"], info["basin_inner_radius_m"]
    assert shape.sdf([[radius - 1e-3, floor + 0.05, 0.0], [radius + 1e-3, floor + 0.05, 0.0]]).tolist() == \
        pytest.approx([1e-3, -1e-3])  # the basin's inner wall
    assert shape.sdf([[0.5, floor + 1e-3, 0.0]])[0] == pytest.approx(1e-3)
    rim = info["upper_bowl_rim_m"]
    top = np.array([[info["upper_bowl_inner_radius_m"] + 0.05, rim + 1e-3, 0.0]])
    assert shape.sdf(top)[0] == pytest.approx(1e-3, abs=1e-9)  # on the bowl's rim: the overflow level
    assert info["upper_bowl_inner_radius_m"] + 0.1 < radius  # it overflows into the basin
    assert info["upper_bowl_floor_m"] < rim < info["nozzle_m"][1]


def test_fountain_meshes_walls_and_determinism(tiers):
    from physgaia_env.geometry.fountain import fountain

    shape, info = tiers
    for part in shape.shapes:
        _check_mesh(part, 48, 1e-6)  # each part watertight, outward, on its surface
    vertices, _ = shape.mesh(48)
    d = shape.sdf(vertices.astype(np.float64))
    assert np.all(d < 1e-6) and np.mean(np.abs(d) < 1e-6) > 0.9  # on the surface, or where parts join
    lo, hi = shape.bounds()
    assert np.all(vertices >= lo - 1e-6) and np.all(vertices <= hi + 1e-6)
    # wall thicknesses: the basin's wall and floor, the upper bowl's shell, the finial, the shaft
    assert -shape.sdf([[0.84, 0.25, 0.0]])[0] == pytest.approx(0.06)  # 12 cm wall
    assert -shape.sdf([[0.4, 0.05, 0.0]])[0] == pytest.approx(0.05)  # 10 cm floor
    assert shape.shapes[2].shape.thickness == pytest.approx(0.1)
    assert -shape.sdf([[0.0, 1.0, 0.0]])[0] == pytest.approx(0.05)  # 10 cm finial
    assert -shape.sdf([[0.0, 0.45, 0.0]])[0] == pytest.approx(0.1)  # 20 cm shaft
    again, info_again = fountain()
    assert again == shape and info_again == info
    assert np.array_equal(again.mesh(16)[0], shape.mesh(16)[0])
    big, big_info = fountain(1.8)
    assert big_info["nozzle_m"][1] == pytest.approx(2 * info["nozzle_m"][1])
    assert big.sdf([[0.0, 2.0, 0.0]])[0] == pytest.approx(2 * shape.sdf([[0.0, 1.0, 0.0]])[0])
    with pytest.raises(ValueError, match="basin_radius_m must be > 0"):
        fountain(0.0)


def test_builders_sdf_speed():
    """Each builder's sdf takes under a second of CPU per million points within its box padded by
    30 cm (about 0.8 s for the hanok, measured with 2 shared cores); the bound here, 3 s per
    million on a quarter million, leaves room for slower machines but fails without the culling
    (the hanok took 9 s). Also: the culled unions' gradient is the nearest part's, which agrees
    with central differences of the whole away from the joins."""
    import time

    from physgaia_env.geometry.fountain import fountain
    from physgaia_env.geometry.hanok import hanok
    from physgaia_env.geometry.ship import ship

    for shape in (ship(), hanok(), fountain()[0]):
        lo, hi = shape.bounds()
        points = RNG.uniform(lo - 0.3, hi + 0.3, size=(250_000, 3))
        shape.sdf(points[:10])  # builds the culling grids
        start = time.process_time()
        shape.sdf(points)
        assert time.process_time() - start < 0.75, type(shape).__name__
        some = points[:20000]
        nearest, central = shape.sdf_gradient(some), Shape.sdf_gradient(shape, some)
        assert np.mean(np.sum(nearest * central, axis=1) > 0.99) > 0.999
