"""Fast analytic checks of physgaia_env.geometry: sdfs, placement, meshes, sampling, the cow."""

from __future__ import annotations

import numpy as np
import pytest

from physgaia_env.geometry import (
    BowlShell,
    Box,
    Capsule,
    Cylinder,
    Ellipsoid,
    HalfSpace,
    Sphere,
    Transformed,
    Union,
    grid_sdf,
    make_cow,
    rotation_from_euler_deg,
    rotation_from_quaternion,
    sample_volume,
)

P = np.array  # shorthand for point arrays


# --------------------------------------------------------------------------- primitives


def test_sphere_sdf_exact():
    s = Sphere(0.5)
    d = s.sdf(P([[0, 0, 0], [0.5, 0, 0], [0, 1.5, 0], [0.3, 0.4, 0]]))
    np.testing.assert_allclose(d, [-0.5, 0.0, 1.0, 0.0], atol=1e-12)


def test_box_sdf_exact_faces_edges_corners():
    b = Box((1.0, 2.0, 3.0))
    d = b.sdf(P([[0, 0, 0], [1.5, 0, 0], [2, 3, 0], [2, 3, 4], [0.5, 0, 0]]))
    np.testing.assert_allclose(d, [-1.0, 0.5, np.sqrt(2), np.sqrt(3), -0.5], atol=1e-12)


def test_rounded_box_keeps_size_and_rounds_corners():
    b = Box((1.0, 1.0, 1.0), rounding=0.25)
    corner_dir = np.ones(3) / np.sqrt(3)
    d = b.sdf(np.stack([[1.0, 0, 0], [1.0, 0.9, 0], 0.75 + 0.25 * corner_dir]))
    assert abs(d[0]) < 1e-12  # face centre unchanged
    assert d[1] > 0  # near the edge the rounding removed material
    assert abs(d[2]) < 1e-12  # the rounded corner is a sphere of the rounding radius


def test_cylinder_sdf_exact():
    c = Cylinder(radius=1.0, half_height=0.5)
    d = c.sdf(P([[0, 0, 0], [2, 0, 0], [0, 1, 0], [2, 1.5, 0], [0, 0, 0.9]]))
    np.testing.assert_allclose(d, [-0.5, 1.0, 0.5, np.sqrt(2), -0.1], atol=1e-12)
    rounded = Cylinder(radius=1.0, half_height=0.5, rounding=0.2)
    assert abs(rounded.sdf(P([[0.8 + 0.2 / np.sqrt(2), 0.3 + 0.2 / np.sqrt(2), 0]]))[0]) < 1e-12
    assert abs(rounded.sdf(P([[0, 0.5, 0]]))[0]) < 1e-12


def test_capsule_sdf_exact():
    c = Capsule((0, 0, 0), (0, 1, 0), 0.25)
    d = c.sdf(P([[0, 0.5, 0], [1, 0.5, 0], [0, 2, 0], [0, -1, 0]]))
    np.testing.assert_allclose(d, [-0.25, 0.75, 0.75, 0.75], atol=1e-12)


def test_ellipsoid_sdf_is_exact_distance():
    radii = np.array([0.3, 0.1, 0.2])
    e = Ellipsoid(radii)
    rng = np.random.default_rng(3)
    points = rng.uniform(-0.5, 0.5, (200, 3))
    points[:60, 1] = 0.0  # on the minor-axis plane: closest point may leave it
    points[60:80] = [0.25, 0.0, 0.0] * rng.uniform(-1, 1, (20, 1))  # on the major axis, inside and out
    d = e.sdf(points)
    assert np.all((d < 0) == (np.sum((points / radii) ** 2, axis=1) < 1))
    # Exact distance: off the medial plane y = 0, stepping -d along the unit gradient lands on the surface ...
    general, d_general = points[80:], d[80:]
    gradient = e.sdf_gradient(general, step=1e-7)
    assert np.allclose(np.linalg.norm(gradient, axis=1), 1.0)
    assert np.max(np.abs(e.sdf(general - d_general[:, None] * gradient))) < 1e-6
    # ... and no surface point is nearer than |d|, while the sample finds one about |d| away (all points).
    theta, phi = rng.uniform(0, np.pi, 20_000), rng.uniform(0, 2 * np.pi, 20_000)
    surface = radii * np.stack([np.sin(theta) * np.cos(phi), np.cos(theta), np.sin(theta) * np.sin(phi)], 1)
    brute = np.min(np.linalg.norm(points[:, None] - surface[None], axis=2), axis=1)
    assert np.all(np.abs(d) <= brute + 1e-9)
    assert np.max(brute - np.abs(d)) < 5e-3
    np.testing.assert_allclose(e.sdf(P([[0, 0, 0], [1, 0, 0]])), [-0.1, 0.7], atol=1e-12)


def test_halfspace_ground():
    g = HalfSpace((0, 2, 0), 0.1)
    assert g.normal == (0.0, 1.0, 0.0)
    np.testing.assert_allclose(g.sdf(P([[5, 0.3, -2], [0, -0.9, 0]])), [0.2, -1.0])
    lo, hi = g.bounds()
    assert hi[1] == pytest.approx(0.1) and np.isinf(lo).all() and np.isinf(hi[[0, 2]]).all()


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: Sphere(-1.0), "radius"),
        (lambda: Ellipsoid((1, 0, 1)), "radii"),
        (lambda: Box((1, 1, 1), rounding=2.0), "rounding"),
        (lambda: Cylinder(1.0, float("nan")), "half_height"),
        (lambda: Capsule((0, 0), (0, 1, 0), 0.1), "a"),
        (lambda: HalfSpace((0, 0, 0)), "normal"),
        (lambda: BowlShell(1.0, 1.5, 0.0), "thickness"),
        (lambda: BowlShell(1.0, 0.1, 0.96), "opening_height"),
        (lambda: Union(blend=0.1), "shapes"),
        (lambda: Union(Sphere(1.0), blend=-1.0), "blend"),
        (lambda: Transformed(Sphere(1.0), rotation=np.diag([1.0, 1.0, -1.0])), "rotation"),
    ],
)
def test_invalid_parameters_name_the_field(make, field):
    with pytest.raises(ValueError, match=field):
        make()


def test_shapes_are_frozen_and_hashable():
    s = Sphere(1.0)
    with pytest.raises(AttributeError):
        s.radius = 2.0
    assert Sphere(1) == s and hash(Transformed(s, (1, 2, 3))) == hash(Transformed(Sphere(1.0), (1.0, 2.0, 3.0)))


# --------------------------------------------------------------------------- placement and CSG


def test_rotation_helpers():
    rz = rotation_from_euler_deg(z_deg=90)
    np.testing.assert_allclose(rz @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    half = np.radians(45)
    np.testing.assert_allclose(rotation_from_quaternion([np.cos(half), 0, 0, np.sin(half)]), rz, atol=1e-12)
    combo = rotation_from_euler_deg(90, 90, 0)  # x first, then y
    np.testing.assert_allclose(combo @ [0, 1, 0], [1, 0, 0], atol=1e-12)


def test_transformed_moves_and_rotates():
    box = Box((0.3, 0.1, 0.05))
    rotation = rotation_from_euler_deg(20, -35, 60)
    translation = np.array([1.0, 2.0, -0.5])
    placed = Transformed(box, translation, rotation)
    local = np.random.default_rng(0).uniform(-0.5, 0.5, (200, 3))
    world = local @ rotation.T + translation
    np.testing.assert_allclose(placed.sdf(world), box.sdf(local), atol=1e-12)
    quat = Transformed(box, translation, [np.cos(0.3), 0, np.sin(0.3), 0])
    about_y = Transformed(box, translation, rotation_from_euler_deg(y_deg=np.degrees(0.6)))
    np.testing.assert_allclose(quat.sdf(world), about_y.sdf(world))
    lo, hi = placed.bounds()
    assert np.all(world[box.sdf(local) < 0] >= lo) and np.all(world[box.sdf(local) < 0] <= hi)


def test_transformed_round_shapes_have_tight_bounds():
    rotation = rotation_from_euler_deg(0, 0, 90)
    lo, hi = Transformed(Ellipsoid((0.3, 0.1, 0.2)), (1, 0, 0), rotation).bounds()
    np.testing.assert_allclose(lo, [0.9, -0.3, -0.2], atol=1e-12)
    np.testing.assert_allclose(hi, [1.1, 0.3, 0.2], atol=1e-12)
    lo, hi = Transformed(Cylinder(0.2, 0.5), rotation=rotation).bounds()
    np.testing.assert_allclose(hi, [0.5, 0.2, 0.2], atol=1e-12)


def test_union_is_min_and_smooth_union_fillets():
    a, b = Sphere(0.5), Transformed(Sphere(0.5), (0.9, 0, 0))
    points = np.random.default_rng(1).uniform(-1, 2, (500, 3))
    np.testing.assert_allclose(Union(a, b).sdf(points), np.minimum(a.sdf(points), b.sdf(points)))
    smooth = Union(a, b, blend=0.2)
    assert np.all(smooth.sdf(points) <= Union(a, b).sdf(points))
    far = P([[-2.0, 0, 0]])
    assert smooth.sdf(far)[0] == pytest.approx(1.5)  # unchanged away from the join
    neck = P([[0.45, 0.25, 0]])
    assert smooth.sdf(neck)[0] < 0 < Union(a, b).sdf(neck)[0]  # the crease fills in
    lo, hi = smooth.bounds()
    np.testing.assert_allclose(lo, [-0.55, -0.55, -0.55])
    np.testing.assert_allclose(hi, [1.45, 0.55, 0.55])


def test_bowl_shell_is_hollow_and_open():
    bowl = BowlShell(radius=0.15, thickness=0.01, opening_height=0.1)
    d = bowl.sdf(P([[0, -0.145, 0], [0.145, 0, 0], [0, 0, 0], [0, 0.14, 0], [0, 0.2, 0], [0, -0.2, 0]]))
    np.testing.assert_allclose(d[:2], [-0.005, -0.005], atol=1e-12)  # mid-wall, bottom and side
    assert d[2] > 0.13  # hollow centre
    assert d[3] > 0 and d[4] > 0  # the opening: nothing above the rim
    assert d[5] == pytest.approx(0.05)
    rim = np.array([[bowl.rim_radius, bowl.opening_height + 0.005, 0.0]])
    assert abs(bowl.sdf(rim)[0]) < 1e-12  # rounded rim top
    lo, hi = bowl.bounds()
    np.testing.assert_allclose(hi, [0.15, 0.105, 0.15]) and np.testing.assert_allclose(lo, [-0.15] * 3)


# --------------------------------------------------------------------------- meshes


def _check_mesh(shape, resolution, closed=True, tol=1e-5):
    vertices, faces = shape.mesh(resolution)
    assert vertices.dtype == np.float32 and faces.dtype == np.int32
    assert vertices.ndim == 2 and vertices.shape[1] == 3 and faces.ndim == 2 and faces.shape[1] == 3
    assert faces.min() >= 0 and faces.max() < len(vertices)
    v = vertices.astype(np.float64)
    assert np.max(np.abs(shape.sdf(v))) < tol  # vertices on the surface
    tri = v[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(cross, axis=1)
    assert np.all(area > 0)
    face_normal = cross / area[:, None]
    gradient = shape.sdf_gradient(tri.mean(axis=1), step=1e-6)
    assert np.min(np.sum(face_normal * gradient, axis=1)) > 0.5  # outward, consistently wound
    if closed:  # watertight and consistently oriented: every directed edge meets its reverse once
        edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]).astype(np.int64)
        key = edges[:, 0] * len(vertices) + edges[:, 1]
        reverse = edges[:, 1] * len(vertices) + edges[:, 0]
        assert len(np.unique(key)) == len(key)
        assert np.array_equal(np.sort(key), np.sort(reverse))


@pytest.mark.parametrize(
    "shape",
    [
        Sphere(0.4),
        Ellipsoid((0.3, 0.1, 0.2)),
        Box((0.3, 0.1, 0.2)),
        Box((0.3, 0.1, 0.2), rounding=0.05),
        Box((0.3, 0.1, 0.2), rounding=0.1),
        Cylinder(0.2, 0.05),
        Cylinder(0.2, 0.05, rounding=0.02),
        Capsule((0.1, 0.2, 0.3), (0.5, -0.1, 0.2), 0.07),
        BowlShell(0.15, 0.01, 0.1),
        BowlShell(0.15, 0.02, -0.05),
        Transformed(Box((0.2, 0.1, 0.3), rounding=0.03), (1, 2, 3), rotation_from_euler_deg(10, 20, 30)),
    ],
    ids=repr,
)
def test_mesh_on_surface_outward_watertight(shape):
    _check_mesh(shape, 24)


def test_ground_mesh_is_large_finite_quad_facing_up():
    vertices, faces = HalfSpace((0, 1, 0), 0.0).mesh(4, half_size=10.0)
    assert np.allclose(vertices[:, 1], 0) and vertices[:, 0].max() == pytest.approx(10.0)
    tri = vertices[faces].astype(np.float64)
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(normals[:, 1] > 0)


def test_union_mesh_concatenates_parts():
    union = Union(Sphere(0.1), Transformed(Box((0.1, 0.1, 0.1)), (1, 0, 0)))
    vertices, faces = union.mesh(8)
    assert len(vertices) == len(Sphere(0.1).mesh(8)[0]) + len(Box((0.1, 0.1, 0.1)).mesh(8)[0])
    assert faces.max() == len(vertices) - 1


# --------------------------------------------------------------------------- sampling


@pytest.mark.parametrize(
    "shape, volume",
    [(Sphere(0.1), 4 / 3 * np.pi * 0.1**3), (Box((0.1, 0.05, 0.08)), 8 * 0.1 * 0.05 * 0.08)],
    ids=["sphere", "box"],
)
def test_sample_volume_count_and_inside(shape, volume):
    spacing = 0.01
    points = sample_volume(shape, spacing, np.random.default_rng(0))
    assert points.dtype == np.float32 and points.shape[1] == 3
    assert abs(len(points) / (volume / spacing**3) - 1) < 0.03
    assert np.all(shape.sdf(points) < 1e-6)


def test_sample_volume_deterministic_per_seed():
    shape = Transformed(Cylinder(0.1, 0.05), (0.3, 0.2, 0.1))
    a = sample_volume(shape, 0.01, np.random.default_rng(7))
    b = sample_volume(shape, 0.01, np.random.default_rng(7))
    c = sample_volume(shape, 0.01, np.random.default_rng(8))
    assert np.array_equal(a, b)
    assert len(a) != len(c) or not np.array_equal(a, c)


def test_sample_volume_many_candidates():
    points = sample_volume(Sphere(0.63), 0.01, np.random.default_rng(0))  # about 2 million lattice points
    assert abs(len(points) / (4 / 3 * np.pi * 0.63**3 / 1e-6) - 1) < 0.01


def test_sample_volume_errors():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="spacing"):
        sample_volume(Sphere(0.1), 0.0, rng)
    with pytest.raises(ValueError, match="smaller spacing"):
        sample_volume(Sphere(0.001), 1.0, rng)
    with pytest.raises(ValueError, match="unbounded"):
        sample_volume(HalfSpace((0, 1, 0)), 0.1, rng)


def test_grid_sdf_sphere_layout_and_radial_normals():
    sphere = Transformed(Sphere(0.3), (0.5, 0.5, 0.5))
    origin, dx, n = np.array([0.1, 0.0, 0.05]), 0.05, (17, 18, 19)
    sdf, normal = grid_sdf(sphere, origin, dx, n)
    assert sdf.shape == n and normal.shape == n + (3,) and sdf.dtype == normal.dtype == np.float32
    i, j, k = np.indices(n)
    nodes = origin + dx * np.stack([i, j, k], -1)
    offset = nodes - 0.5
    radius = np.linalg.norm(offset, axis=-1)
    np.testing.assert_allclose(sdf, radius - 0.3, atol=1e-6)
    away = radius > dx
    np.testing.assert_allclose(normal[away], offset[away] / radius[away][:, None], atol=1e-5)


# --------------------------------------------------------------------------- cow


@pytest.fixture(scope="module")
def cow():
    return make_cow()


@pytest.fixture(scope="module")
def cow_points(cow):
    return sample_volume(cow.shape, 0.03, np.random.default_rng(0))


def test_cow_proportions(cow, cow_points):
    lo, hi = cow.shape.bounds()
    assert 0.9 < hi[0] - lo[0] < 1.1 and abs(lo[1]) < 0.02 and 0.7 < hi[1] < 0.9
    extent = cow_points.max(axis=0) - cow_points.min(axis=0)
    assert 0.85 < extent[0] < 1.1 and 0.6 < extent[1] < 0.9 and extent[2] < 0.4
    assert np.all(cow_points >= lo) and np.all(cow_points <= hi)
    head_x = np.mean(cow_points[cow.label(cow_points) == cow.part_names.index("head"), 0])
    assert head_x > 0.3  # head at +x


def test_cow_sample_count_plausible(cow_points):
    # Body, legs, neck and head add up to roughly 0.055 m^3, i.e. ~2000 particles at 3 cm.
    assert 1500 < len(cow_points) < 2600


def test_cow_four_legs_touch_ground(cow):
    for side in ("front_left", "front_right", "back_left", "back_right"):
        leg = cow.parts[f"leg_{side}"]
        feet = sample_volume(leg, 0.01, np.random.default_rng(0))
        foot = feet[feet[:, 1] < 0.02].mean(axis=0)
        below, above = cow.shape.sdf(P([[foot[0], -0.005, foot[2]], [foot[0], 0.005, foot[2]]]))
        assert below > 0 > above, side
    assert cow.parts["leg_front_left"].sdf(P([[0.0, 0.2, 0.0]]))[0] > 0.1


def test_cow_labels_cover_every_part(cow):
    names = cow.part_names
    assert names[0] == "body" and {"head", "tail", "udder", "horn_left", "ear_right"} <= set(names)
    for index, (name, part) in enumerate(cow.parts.items()):
        lo, hi = part.bounds()
        points = sample_volume(part, float(np.min(hi - lo)) / 5, np.random.default_rng(0))
        labels = cow.label(points)
        assert labels.dtype == np.int32
        assert np.bincount(labels, minlength=len(names)).argmax() == index, name


def test_cow_colors_and_scale(cow, cow_points):
    colors = cow.color(cow_points)
    assert colors.shape == (len(cow_points), 3) and colors.dtype == np.float32
    assert colors.min() >= 0 and colors.max() <= 1
    black = np.all(colors < 0.1, axis=1)
    assert 0.1 < black.mean() < 0.6  # white with black patches
    assert np.array_equal(colors, make_cow().color(cow_points))  # deterministic
    small = make_cow(scale=0.5)
    np.testing.assert_allclose(np.array(small.shape.bounds()), 0.5 * np.array(cow.shape.bounds()), atol=1e-12)
    with pytest.raises(ValueError, match="scale"):
        make_cow(scale=0.0)
