"""Fast checks of physgaia_env.render: camera convention, PhysGaia rig, headless Taichi renderer."""

import math

import numpy as np
import pytest

from physgaia_env.render import (
    CAMERA_CONVENTION,
    Camera,
    CameraRig,
    GroundPlane,
    Mesh,
    PointLight,
    Renderer,
    WallPlane,
    look_at,
)
from physgaia_env.runtime import ensure_taichi

WIDTH, HEIGHT = 64, 72
GROUND_ID, BALL_ID, PANEL_ID, WALL_ID = 0, 7, 9, 4
BALL_CENTRE = np.array([0.0, 0.5, 0.0])
BALL_RADIUS = 0.3


@pytest.fixture(scope="module")
def taichi_runtime():
    """The process-wide Taichi CPU runtime (initialised once, whoever asks first)."""
    ensure_taichi("cpu")


@pytest.fixture(scope="module")
def renderer(taichi_runtime):
    lights = [PointLight((0.0, 3.0, 0.0), intensity=9.0), PointLight((2.0, 2.0, 3.0), intensity=4.0)]
    return Renderer(WIDTH, HEIGHT, max_particles=2000, lights=lights, ground=GroundPlane(GROUND_ID), max_mesh_triangles=64)


def front_camera(eye=(0.0, 0.5, 3.0), target=BALL_CENTRE):
    return Camera.from_look_at("front", eye, target, 40.0, WIDTH, HEIGHT)


def particle_ball(spacing=0.06, particle_radius=0.03):
    axis = np.arange(-BALL_RADIUS, BALL_RADIUS + 1e-9, spacing)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    points = grid[np.linalg.norm(grid, axis=1) <= BALL_RADIUS + 1e-9] + BALL_CENTRE
    count = len(points)
    return points.astype(np.float32), np.full(count, particle_radius, np.float32), np.full((count, 3), 0.8, np.float32)


def panel(z, half_size, body_id, opacity):
    """Two triangles: a square facing +z at depth z, centred on the ball's axis."""
    x0, x1 = -half_size, half_size
    y0, y1 = BALL_CENTRE[1] - half_size, BALL_CENTRE[1] + half_size
    vertices = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], np.float32)
    return Mesh(vertices, np.array([[0, 1, 2], [0, 2, 3]]), (0.2, 0.9, 0.3), body_id, opacity)


# --------------------------------------------------------------------------- camera


def test_look_at_opencv_axes():
    camera = front_camera(eye=(0.0, 0.0, 5.0), target=(0.0, 0.0, 0.0))
    uv, depth = camera.project(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    np.testing.assert_allclose(uv[0], [WIDTH / 2, HEIGHT / 2])
    assert depth[0] == pytest.approx(5.0)
    assert uv[1, 0] > WIDTH / 2 and uv[1, 1] == pytest.approx(HEIGHT / 2)  # world +x is image right
    assert uv[2, 1] < HEIGHT / 2 and uv[2, 0] == pytest.approx(WIDTH / 2)  # world up is image up (v down)
    np.testing.assert_allclose(camera.position, [0.0, 0.0, 5.0], atol=1e-12)
    assert camera.fov_y_rad == pytest.approx(math.radians(40.0))


def test_camera_to_world_opengl_round_trip():
    camera = front_camera(eye=(1.0, 2.0, 3.0), target=(0.2, 0.1, -0.5))
    c2w = camera.camera_to_world_opengl
    np.testing.assert_allclose(np.linalg.inv(c2w @ np.diag([1.0, -1.0, -1.0, 1.0])), camera.world_to_camera, atol=1e-12)
    np.testing.assert_allclose(c2w[:3, 3], [1.0, 2.0, 3.0], atol=1e-12)
    forward = -c2w[:3, 2]  # OpenGL cameras look down -z
    expected = np.array([0.2, 0.1, -0.5]) - np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(forward, expected / np.linalg.norm(expected), atol=1e-12)
    assert c2w[1, 1] > 0  # OpenGL camera y is up


def test_camera_as_dict_and_validation():
    info = front_camera().as_dict()
    assert info["convention"] == CAMERA_CONVENTION == "opencv_world_to_camera"
    assert {"intrinsics", "world_to_camera", "camera_to_world_opengl", "fov_y_rad", "width", "height"} <= set(info)
    good = front_camera()
    with pytest.raises(ValueError, match="intrinsics"):
        Camera("c", WIDTH, HEIGHT, np.eye(2), good.world_to_camera)
    with pytest.raises(ValueError, match="width"):
        Camera("c", 0, HEIGHT, good.intrinsics, good.world_to_camera)
    with pytest.raises(ValueError, match="world_to_camera"):
        Camera("c", WIDTH, HEIGHT, good.intrinsics, np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match="parallel"):
        look_at((0.0, 5.0, 0.0), (0.0, 0.0, 0.0))


# --------------------------------------------------------------------------- rig


def rig(coverage="360", **overrides):
    arguments = dict(target=(0.0, 0.4, 0.0), radius_m=2.0, height_m=1.0, fov_y_deg=40.0, coverage=coverage)
    arguments.update(overrides)
    return CameraRig(**arguments)


def horizontal_azimuth_deg(camera, target):
    offset = camera.position - np.asarray(target)
    return math.degrees(math.atan2(offset[0], offset[2]))


@pytest.mark.parametrize(
    "coverage, names",
    [
        ("360", ("train_0", "test_1", "test_2", "train_3", "train_4", "train_5")),
        ("180", ("train_0", "test_1", "test_2", "train_3")),
    ],
)
def test_rig_ids_and_order(coverage, names):
    cameras = rig(coverage).cameras_at(0, 10, WIDTH, HEIGHT)
    assert tuple(cameras) == names == rig(coverage).camera_names
    assert all(camera.name == name for name, camera in cameras.items())


@pytest.mark.parametrize("coverage", ["360", "180"])
def test_rig_test_cameras_static_training_cameras_move_and_look_at_target(coverage):
    camera_rig = rig(coverage)
    start, end = camera_rig.cameras_at(0, 10, WIDTH, HEIGHT), camera_rig.cameras_at(9, 10, WIDTH, HEIGHT)
    for name in camera_rig.camera_names:
        for camera in (start[name], end[name]):
            uv, depth = camera.project(camera_rig.target[None])
            np.testing.assert_allclose(uv[0], [WIDTH / 2, HEIGHT / 2], atol=1e-9)
            assert depth[0] > 0
        moved = np.linalg.norm(start[name].position - end[name].position)
        if name.startswith("test"):
            np.testing.assert_array_equal(start[name].world_to_camera, end[name].world_to_camera)
        else:
            assert moved > 0.1
    test_positions = [start[name].position for name in ("test_1", "test_2")]
    baseline = math.degrees(
        math.acos(np.dot(*(p[[0, 2]] / np.linalg.norm(p[[0, 2]]) for p in test_positions)))
    )
    assert baseline >= 80.0


def test_rig_360_training_cameras_start_evenly_spaced():
    cameras = rig("360").cameras_at(0, 5, WIDTH, HEIGHT)
    azimuths = [horizontal_azimuth_deg(cameras[f"train_{i}"], (0.0, 0.4, 0.0)) % 360 for i in (0, 3, 4, 5)]
    np.testing.assert_allclose(np.diff(azimuths) % 360, [90.0, 90.0, 90.0], atol=1e-9)


def test_rig_180_stays_in_front_half():
    camera_rig = rig("180", facing_azimuth_deg=30.0)
    for frame in range(10):
        for camera in camera_rig.cameras_at(frame, 10, WIDTH, HEIGHT).values():
            relative = (horizontal_azimuth_deg(camera, camera_rig.target) - 30.0 + 180.0) % 360.0 - 180.0
            assert abs(relative) < 90.0


def test_rig_test_cameras_never_meet_training_cameras():
    camera_rig = rig("360")
    for frame in range(0, 50, 7):
        cameras = camera_rig.cameras_at(frame, 50, WIDTH, HEIGHT)
        for test in ("test_1", "test_2"):
            for train in ("train_0", "train_3", "train_4", "train_5"):
                assert np.linalg.norm(cameras[test].position - cameras[train].position) > 0.3


@pytest.mark.parametrize(
    "overrides, field",
    [
        ({"radius_m": 0.0}, "radius_m"),
        ({"fov_y_deg": 180.0}, "fov_y_deg"),
        ({"coverage": "90"}, "coverage"),
        ({"azimuth_sweep_deg": 85.0}, "azimuth_sweep_deg"),
        ({"height_m": 0.1, "height_amplitude_m": 0.2}, "height_m"),
        ({"target": (0.0, 1.0)}, "target"),
    ],
)
def test_rig_validation_names_the_field(overrides, field):
    with pytest.raises(ValueError, match=field):
        rig(**overrides)


def test_rig_frame_out_of_range():
    with pytest.raises(ValueError, match="frame"):
        rig().cameras_at(10, 10, WIDTH, HEIGHT)


# --------------------------------------------------------------------------- renderer


def render_ball(renderer, camera=None, meshes=()):
    positions, radii, colors = particle_ball()
    return renderer.render(camera or front_camera(), positions, radii, colors, BALL_ID, meshes=meshes)


def test_particle_ball_body_depth_background_and_ground(renderer):
    out = render_ball(renderer)
    assert out["rgb"].shape == (HEIGHT, WIDTH, 3) and out["rgb"].dtype == np.uint8
    assert out["depth"].dtype == np.float32 and out["body_id"].dtype == np.int32
    centre = (HEIGHT // 2, WIDTH // 2)
    assert out["body_id"][centre] == BALL_ID
    front_particle_surface = 3.0 - BALL_RADIUS - 0.03
    assert out["depth"][centre] == pytest.approx(front_particle_surface, abs=0.02)
    assert out["body_id"][0, 0] == -1 and np.isinf(out["depth"][0, 0])  # sky above the horizon
    assert out["body_id"][-1, WIDTH // 2] == GROUND_ID  # ground below
    bottom_ray = front_camera().rotation.T @ np.linalg.inv(front_camera().intrinsics) @ [WIDTH / 2, HEIGHT - 0.5, 1.0]
    assert out["depth"][-1, WIDTH // 2] == pytest.approx(0.5 / -bottom_ray[1], rel=1e-4)


def test_single_large_particle_depth_is_exact(renderer):
    out = renderer.render(front_camera(), BALL_CENTRE[None], BALL_RADIUS, (0.5, 0.5, 0.9), 3)
    centre = (HEIGHT // 2, WIDTH // 2)
    assert out["body_id"][centre] == 3
    assert out["depth"][centre] == pytest.approx(3.0 - BALL_RADIUS, abs=1e-3)


def test_ground_shadow_under_ball(renderer):
    camera = front_camera(eye=(0.0, 2.0, 2.5), target=(0.0, 0.0, 0.0))
    ground_point = np.array([[0.0, 0.0, 0.15]])  # right under the ball; the overhead light is at (0, 3, 0)
    (u, v), = camera.project(ground_point)[0].astype(int)
    with_ball = render_ball(renderer, camera)
    empty = renderer.render(camera, np.zeros((0, 3), np.float32), 0.01, np.zeros((0, 3), np.float32), 0)
    assert with_ball["body_id"][v, u] == empty["body_id"][v, u] == GROUND_ID
    shadowed, lit = with_ball["rgb"][v, u].astype(float).mean(), empty["rgb"][v, u].astype(float).mean()
    assert shadowed < 0.75 * lit


def test_render_views_equals_one_render_per_camera(renderer):
    """Several views of one state share the upload and the shadow map, not the result: bit-identical."""
    positions, radii, colors = particle_ball()
    meshes = [panel(1.0, 0.2, PANEL_ID, 0.4)]
    cameras = [front_camera(), front_camera(eye=(0.0, 2.0, 2.5), target=(0.0, 0.0, 0.0)), front_camera(eye=(2.0, 1.0, 2.0))]
    together = renderer.render_views(cameras, positions, radii, colors, BALL_ID, meshes=meshes)
    for camera, image in zip(cameras, together):
        alone = renderer.render(camera, positions, radii, colors, BALL_ID, meshes=meshes)
        for key in ("rgb", "depth", "body_id"):
            np.testing.assert_array_equal(image[key], alone[key])
    assert not np.array_equal(together[0]["rgb"], together[1]["rgb"])


def test_opaque_mesh_occludes_with_its_body_id(renderer):
    out = render_ball(renderer, meshes=[panel(1.0, 0.2, PANEL_ID, 1.0)])
    centre = (HEIGHT // 2, WIDTH // 2)
    assert out["body_id"][centre] == PANEL_ID
    assert out["depth"][centre] == pytest.approx(2.0, abs=1e-4)


def test_translucent_mesh_changes_rgb_only(renderer):
    plain = render_ball(renderer)
    glass = render_ball(renderer, meshes=[panel(1.0, 0.2, PANEL_ID, 0.4)])
    np.testing.assert_array_equal(glass["body_id"], plain["body_id"])
    np.testing.assert_array_equal(glass["depth"], plain["depth"])
    centre = (HEIGHT // 2, WIDTH // 2)
    assert np.abs(glass["rgb"][centre].astype(int) - plain["rgb"][centre].astype(int)).max() > 10
    np.testing.assert_array_equal(glass["rgb"][0], plain["rgb"][0])  # outside the panel


def test_render_is_deterministic(renderer):
    meshes = [panel(1.0, 0.2, PANEL_ID, 0.4)]
    first, second = render_ball(renderer, meshes=meshes), render_ball(renderer, meshes=meshes)
    for key in ("rgb", "depth", "body_id"):
        np.testing.assert_array_equal(first[key], second[key])


def test_stray_particles_are_skipped_safely(renderer):
    positions = np.array(
        [[0.0, 0.5, 5.0], [0.0, 0.5, 3.0], [1e30, 0.0, 0.0], [np.nan, 0.0, 0.0], [np.inf, 1.0, 1.0], [30.0, 0.5, -5.0]],
        np.float32,
    )
    out = renderer.render(front_camera(), positions, 0.05, (1.0, 0.0, 0.0), 5)
    assert not np.any(out["body_id"] == 5)  # all behind, at, or far beside the camera
    assert out["body_id"][0, 0] == -1


def test_wall_plane_is_drawn_with_its_body_id(taichi_runtime):
    wall = WallPlane(point=(0.0, 0.0, -1.0), normal=(0.0, 0.0, 1.0), body_id=WALL_ID)
    wall_renderer = Renderer(
        WIDTH, HEIGHT, 1, [PointLight((0.0, 2.0, 2.0), intensity=6.0)], ground=GroundPlane(GROUND_ID), wall=wall
    )
    out = wall_renderer.render(front_camera(), np.zeros((0, 3), np.float32), 0.0, np.zeros((0, 3), np.float32), 0)
    assert out["body_id"][0, 0] == WALL_ID
    assert out["depth"][HEIGHT // 2, WIDTH // 2] == pytest.approx(4.0, rel=1e-4)
    assert out["body_id"][-1, WIDTH // 2] == GROUND_ID


def valid_particles():
    positions, radii, colors = particle_ball()
    return dict(positions=positions, radii=radii, colors=colors, body_ids=BALL_ID)


@pytest.mark.parametrize(
    "change, message",
    [
        ({"positions": np.zeros((4, 2), np.float32)}, "positions"),
        ({"radii": -0.01}, "radii"),
        ({"colors": np.zeros((3, 3), np.float32)}, "colors"),
        ({"colors": (2.0, 0.0, 0.0)}, "colors"),
        ({"body_ids": 1.5}, "body_ids"),
        ({"body_ids": -2}, "body_ids"),
        ({"positions": np.zeros((2001, 3), np.float32), "radii": 0.01, "colors": (0.5, 0.5, 0.5)}, "max_particles"),
    ],
)
def test_render_rejects_bad_particles(renderer, change, message):
    arguments = valid_particles()
    arguments.update(change)
    with pytest.raises(ValueError, match=message):
        renderer.render(front_camera(), **arguments)


def test_render_rejects_wrong_camera_size_and_too_many_triangles(renderer):
    with pytest.raises(ValueError, match="renders 64x72"):
        renderer.render(Camera.from_look_at("big", (0, 1, 3), (0, 0, 0), 40, 128, 72), **valid_particles())
    strip = Mesh(np.zeros((3, 3)), np.zeros((65, 3), np.int32), (1.0, 1.0, 1.0), 1)
    with pytest.raises(ValueError, match="max_mesh_triangles"):
        renderer.render(front_camera(), **valid_particles(), meshes=[strip])


@pytest.mark.parametrize("light_count", [0, 4])
def test_renderer_needs_one_to_three_lights(taichi_runtime, light_count):
    with pytest.raises(ValueError, match="lights"):
        Renderer(WIDTH, HEIGHT, 10, [PointLight((0.0, 2.0, 0.0))] * light_count)


@pytest.mark.parametrize(
    "build, message",
    [
        (lambda: PointLight((0.0, 1.0)), "PointLight.position"),
        (lambda: PointLight((0.0, 1.0, 0.0), intensity=-1.0), "PointLight.intensity"),
        (lambda: Mesh(np.zeros((3, 3)), np.array([[0, 1, 3]]), (1, 1, 1), 1), "Mesh.faces"),
        (lambda: Mesh(np.zeros((3, 3)), np.array([[0, 1, 2]]), (1, 1, 1), 1, opacity=0.0), "Mesh.opacity"),
        (lambda: GroundPlane(-1), "GroundPlane.body_id"),
        (lambda: WallPlane((0, 0, 0), (0, 0, 0), 1), "WallPlane.normal"),
    ],
)
def test_scene_primitives_validate(build, message):
    with pytest.raises(ValueError, match=message):
        build()
