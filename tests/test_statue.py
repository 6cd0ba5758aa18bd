"""The procedural winged statue (Lucy scene): signs, distance quality, culling, placement and mesh."""

from __future__ import annotations

import numpy as np
import pytest

from physgaia_env.geometry import Statue, grid_sdf, rotation_from_euler_deg
from physgaia_env.geometry.statue import BLEND_M, MIN_MESH_CELLS

P = np.array

# A point on the middle facet of the left wing (+x), between its hinges and above its feathers.
LEFT_WING_FACET = (0.1569, 0.5375, -0.1266)


@pytest.fixture(scope="module")
def statue():
    return Statue()


@pytest.fixture(scope="module")
def mesh(statue):
    return statue.mesh()


def _two_part_blend(statue, points):
    """The statue's sdf from every part's distance (no culling): the smooth minimum of the two nearest."""
    nearest = np.sort(statue.part_sdfs(points), axis=0)[:2]
    h = np.maximum(BLEND_M - (nearest[1] - nearest[0]), 0.0) / BLEND_M
    return nearest[0] - BLEND_M * h * h / 4.0


def _edges(faces):
    return np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])


# --------------------------------------------------------------------------- signs


@pytest.mark.parametrize(
    "point",
    [
        (0.0, 0.06, 0.0),  # plinth
        (0.0, 0.30, 0.0),  # robe
        (0.0, 0.61, 0.005),  # head
        (-0.099, 0.70, 0.052),  # torch handle, above the hand
        (-0.095, 0.77, 0.057),  # flame
        LEFT_WING_FACET,
        (-LEFT_WING_FACET[0], LEFT_WING_FACET[1], LEFT_WING_FACET[2]),  # the right wing mirrors it
    ],
)
def test_inside(statue, point):
    assert statue.sdf(P([point]))[0] < -0.005


@pytest.mark.parametrize(
    "point",
    [
        (0.13, 0.45, -0.04),  # between the left wing and the body
        (-0.13, 0.45, -0.06),  # between the right wing and the body
        (0.0, 0.60, -0.12),  # between the wings, behind the head
        (-0.055, 0.64, 0.03),  # between the raised arm and the head
        (0.0, 0.70, 0.0),  # above the head
        (0.0, 0.30, 0.15),  # in front of the robe, above the plinth
        (0.0, -0.01, 0.0),  # under the plinth
    ],
)
def test_outside(statue, point):
    assert statue.sdf(P([point]))[0] > 0.005


def test_wings_at_least_2cm_thick(statue):
    """Across the wing plate: inside 1 cm either side of its mid-plane, outside at 1.35 cm."""
    centre = P([LEFT_WING_FACET])
    normal = statue.sdf_gradient(centre)[0]
    assert abs(normal[0]) > 0.5  # the plate faces sideways-out, as a wing spread from the back does
    for side in (1.0, -1.0):
        assert statue.sdf(centre + side * 0.010 * normal)[0] < 0.0
        assert statue.sdf(centre + side * 0.0135 * normal)[0] > 0.0


def test_stands_on_the_ground_and_flame_is_the_top(statue, mesh):
    vertices, _ = mesh
    assert abs(statue.sdf(P([[0.0, 0.0, 0.0]]))[0]) < 1e-9  # the plinth's bottom face is the ground
    top = vertices[np.argmax(vertices[:, 1])]
    assert top[1] == pytest.approx(0.8, abs=0.003)
    assert statue.part_names[int(np.argmin(statue.part_sdfs(top[None].astype(np.float64))[:, 0]))] == "flame"
    for part in ("plinth_base", "robe", "head", "torch_handle", "flame", "arm_left_upper", "wing_left_outer"):
        assert part in statue.part_names


# --------------------------------------------------------------------------- distance quality


def test_culled_sdf_equals_every_part_blended(statue):
    """The per-cell culling must not change a single value, near the statue or far from it."""
    rng = np.random.default_rng(0)
    lo, hi = statue.bounds()
    points = np.concatenate(
        [
            rng.uniform(lo - 0.05, hi + 0.05, size=(20000, 3)),
            rng.uniform(lo - 1.5, hi + 1.5, size=(5000, 3)),
            rng.normal(size=(500, 3)) * 5.0,  # beyond the coarsest culling grid
        ]
    )
    np.testing.assert_array_equal(statue.sdf(points), _two_part_blend(statue, points))


def test_lipschitz_on_random_pairs(statue):
    rng = np.random.default_rng(1)
    lo, hi = statue.bounds()
    a = rng.uniform(lo - 0.1, hi + 0.1, size=(20000, 3))
    b = a + rng.normal(size=a.shape) * rng.uniform(1e-4, 0.1, size=(len(a), 1))
    ratio = np.abs(statue.sdf(a) - statue.sdf(b)) / np.linalg.norm(a - b, axis=1)
    assert ratio.max() <= 1.0 + 1e-9


def test_gradient_norm_one_away_from_fillets(statue):
    rng = np.random.default_rng(2)
    lo, hi = statue.bounds()
    points = rng.uniform(lo - 0.05, hi + 0.05, size=(20000, 3))
    nearest = np.sort(statue.part_sdfs(points), axis=0)[:2]
    points = points[nearest[1] - nearest[0] > BLEND_M]
    step = 1e-6
    grad = np.stack([(statue.sdf(points + step * e) - statue.sdf(points - step * e)) / (2 * step) for e in np.eye(3)])
    norm = np.linalg.norm(grad, axis=0)
    assert np.mean(np.abs(norm - 1.0) < 1e-4) > 0.99


def test_analytic_gradient_matches_central_differences(statue):
    rng = np.random.default_rng(3)
    lo, hi = statue.bounds()
    points = rng.uniform(lo - 0.05, hi + 0.05, size=(5000, 3))
    step = 1e-6
    grad = np.stack([statue.sdf(points + step * e) - statue.sdf(points - step * e) for e in np.eye(3)], axis=1)
    grad /= np.linalg.norm(grad, axis=1, keepdims=True)
    error = np.linalg.norm(statue.sdf_gradient(points) - grad, axis=1)
    assert np.mean(error < 1e-4) > 0.99


def test_grid_sdf_samples_it(statue):
    """The collider path: geometry.grid_sdf rasterises the statue like any shape."""
    origin, dx, counts = P([-0.35, 0.0, -0.3]), 0.05, (15, 17, 10)
    sdf, normal = grid_sdf(statue, origin, dx, counts)
    ijk = np.stack(np.meshgrid(*[np.arange(n) for n in counts], indexing="ij"), axis=-1).reshape(-1, 3)
    np.testing.assert_allclose(sdf.reshape(-1), statue.sdf(origin + dx * ijk), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(normal, axis=-1), 1.0, atol=1e-5)
    assert (sdf < 0).any() and (sdf > 0).any()


# --------------------------------------------------------------------------- placement


def test_height_scales_every_length():
    rng = np.random.default_rng(4)
    points = rng.uniform(-0.4, 0.8, size=(2000, 3))
    small, big = Statue(), Statue(height=1.6)
    np.testing.assert_allclose(big.sdf(2.0 * points), 2.0 * small.sdf(points), atol=1e-12)
    np.testing.assert_allclose(big.bounds()[1], 2.0 * small.bounds()[1], atol=1e-12)


def test_position_and_yaw_move_it_rigidly():
    rng = np.random.default_rng(5)
    points = rng.uniform(-0.4, 0.8, size=(2000, 3))
    rotation = rotation_from_euler_deg(y_deg=30.0)
    moved = Statue(position=(0.3, -0.2), yaw_deg=30.0)
    world = points @ rotation.T + P([0.3, 0.0, -0.2])
    np.testing.assert_allclose(moved.sdf(world), Statue().sdf(points), atol=1e-12)
    np.testing.assert_allclose(moved.sdf_gradient(world), Statue().sdf_gradient(points) @ rotation.T, atol=1e-9)
    vertices, _ = moved.mesh(MIN_MESH_CELLS)
    lo, hi = moved.bounds()
    assert np.all(vertices >= lo) and np.all(vertices <= hi)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"height": 0.0}, "Statue.height must be > 0"),
        ({"height": float("nan")}, "Statue.height must be finite"),
        ({"position": (0.0, 0.0, 0.0)}, "Statue.position must be 2 finite numbers"),
        ({"yaw_deg": "east"}, "Statue.yaw_deg must be a number"),
    ],
)
def test_bad_parameters_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Statue(**kwargs)


# --------------------------------------------------------------------------- mesh


def test_mesh_is_closed_and_consistently_wound(mesh):
    _, faces = mesh
    edges = _edges(faces)
    _, undirected = np.unique(np.sort(edges, axis=1), axis=0, return_counts=True)
    assert np.all(undirected == 2)  # every edge shared by exactly two triangles
    _, directed = np.unique(edges, axis=0, return_counts=True)
    assert np.all(directed == 1)  # ... which traverse it in opposite directions
    assert 5_000 <= len(faces) <= 25_000


def test_mesh_outward_and_volume_matches_monte_carlo(statue, mesh):
    vertices, faces = mesh
    corners = vertices[faces].astype(np.float64)
    volume = np.einsum("ij,ij->i", corners[:, 0], np.cross(corners[:, 1], corners[:, 2])).sum() / 6.0
    lo, hi = statue.bounds()
    samples = np.random.default_rng(6).uniform(lo, hi, size=(200_000, 3))
    monte_carlo = np.mean(statue.sdf(samples) < 0.0) * np.prod(hi - lo)
    assert volume > 0.0
    assert volume == pytest.approx(monte_carlo, rel=0.03)
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    agree = np.einsum("ij,ij->i", normals, statue.sdf_gradient(corners.mean(axis=1))) > 0.0
    assert agree.mean() > 0.99


def test_mesh_vertices_on_the_zero_level_and_inside_bounds(statue, mesh):
    vertices, _ = mesh
    cell = statue.height / 64
    off = np.abs(statue.sdf(vertices.astype(np.float64)))
    assert off.max() < 0.25 * cell  # the worst are in the tight fillet between the lowered arm and the waist
    assert np.percentile(off, 99) < 0.02 * cell
    lo, hi = statue.bounds()
    assert np.all(vertices >= lo) and np.all(vertices <= hi)


def test_mesh_deterministic_and_coarse_resolution_raised(statue, mesh):
    again = statue.mesh()
    np.testing.assert_array_equal(again[0], mesh[0])
    np.testing.assert_array_equal(again[1], mesh[1])
    coarse, raised = statue.mesh(MIN_MESH_CELLS), statue.mesh(8)
    np.testing.assert_array_equal(coarse[1], raised[1])
    _, counts = np.unique(np.sort(_edges(coarse[1]), axis=1), axis=0, return_counts=True)
    assert np.all(counts == 2)
    with pytest.raises(ValueError, match="mesh resolution must be an integer"):
        statue.mesh(2)
