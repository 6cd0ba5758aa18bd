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


def _torus_surface(major, minor, n=1500):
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
    spacing = 2 * np.pi * (major + minor) / 1500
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
