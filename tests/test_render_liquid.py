"""The screen-space liquid surface (render/liquid.py) through SceneRenderer: a block of liquid
particles on a lattice in front of a coloured wall, seen straight on (tiny images, CPU)."""

import dataclasses

import numpy as np
import pytest
from conftest import block_scene

from physgaia_env.geometry import Box, HalfSpace, Transformed
from physgaia_env.render.camera import Camera
from physgaia_env.render.primitives import PointLight
from physgaia_env.render.scene_view import SceneRenderer
from physgaia_env.snapshot import POINT_LIQUID, POINT_PARTICLE, MeshPart, Snapshot
from physgaia_env.materials import LiquidMaterial
from physgaia_env.scene import Collider, Liquid

WIDTH, HEIGHT = 32, 36
SPACING = 0.04
HALF = 0.12  # particle centres span [-HALF, HALF] around CENTRE: 7 per axis
CENTRE = np.array([0.0, 0.3, 0.0])
EYE = (0.0, 0.3, 0.9)
FACE_Z = HALF + SPACING / 2  # the block's front face: the particles' cells end half a spacing out
LIQUID_ID, GROUND_ID, WALL_ID, PANEL_ID = 0, 1, 2, 5
WATER = (0.35, 0.6, 0.85)
MIRROR_LIGHT = PointLight((0.0, 0.3, 2.0), intensity=3.5)  # on the face normal through its centre, behind the eye
OFF_MIRROR_LIGHT = PointLight((1.86 * np.sin(np.radians(60.0)), 0.3, FACE_Z + 1.86 * 0.5), intensity=3.5)


def scene(light=OFF_MIRROR_LIGHT):
    colliders = (
        Collider("ground", HalfSpace((0.0, 1.0, 0.0), 0.0)),
        Collider("wall", Transformed(Box((0.4, 0.4, 0.05)), (0.0123, 0.3, -0.3)), color=(0.8, 0.25, 0.2)),
    )
    return dataclasses.replace(block_scene(), colliders=colliders, lights=(light,))


def liquid_renderer(light=OFF_MIRROR_LIGHT):
    return SceneRenderer(scene(light), WIDTH, HEIGHT, 512, max_dynamic_triangles=2, liquid_particle_spacing_m=SPACING)


@pytest.fixture(scope="module")
def renderer():
    """One renderer for the tests that share the scene (each new renderer compiles its kernels)."""
    return liquid_renderer()


@pytest.fixture(scope="module")
def plain_renderer():
    """The same scene without liquid support: the path every MPM and cloth scene takes."""
    return SceneRenderer(scene(), WIDTH, HEIGHT, 512, max_dynamic_triangles=2)


def panel(color):
    """A square between the block and the wall, as a snapshot mesh: a second background of another colour."""
    vertices = np.array([[-0.3, 0.0, -0.2], [0.3, 0.0, -0.2], [0.3, 0.6, -0.2], [-0.3, 0.6, -0.2]], np.float32)
    return MeshPart(PANEL_ID, vertices, np.array([[0, 1, 2], [0, 2, 3]], np.int32), color)


def lattice():
    axis = np.arange(-HALF, HALF + 1e-9, SPACING)
    return (np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3) + CENTRE).astype(np.float32)


def snapshot(points, kind=POINT_LIQUID, alive=None, radius=0.01, meshes=()):
    n = len(points)
    return Snapshot(
        positions_m=np.asarray(points, np.float32),
        velocities_m_s=np.zeros((n, 3), np.float32),
        body_id=np.full(n, LIQUID_ID, np.int32),
        material_id=np.zeros(n, np.int32),
        colors=np.tile(np.array(WATER, np.float32), (n, 1)),
        radius_m=radius,
        point_kind=np.full(n, kind, np.uint8),
        alive=alive,
        meshes=meshes,
    )


def camera(eye=EYE):
    return Camera.from_look_at("front", eye, CENTRE, 40.0, WIDTH, HEIGHT)


def render(snap, renderer, cameras=None):
    cameras = cameras or {"front": camera()}
    out = renderer.render(snap, cameras, ("rgb", "depth", "mask"))
    return {kind: out[kind]["front"] for kind in out} if len(cameras) == 1 else out


def pixel_box(half_extent, depth):
    """Rows and columns whose centres see the square |x|, |y - 0.3| <= half_extent at camera depth `depth`."""
    cam = camera()
    z = EYE[2] - depth
    top, bottom = CENTRE[1] + half_extent, CENTRE[1] - half_extent
    uv, _ = cam.project(np.array([[-half_extent, top, z], [half_extent, bottom, z]]))
    cols = np.arange(WIDTH) + 0.5
    rows = np.arange(HEIGHT) + 0.5
    inside_cols = (cols >= uv[0, 0]) & (cols <= uv[1, 0])
    inside_rows = (rows >= uv[0, 1]) & (rows <= uv[1, 1])
    return inside_rows[:, None] & inside_cols[None, :]


@pytest.fixture(scope="module")
def empty(renderer):
    """The scene with no liquid at all: what lies behind the block."""
    return render(snapshot(np.zeros((0, 3))), renderer)


@pytest.fixture(scope="module")
def block(renderer):
    return render(snapshot(lattice()), renderer)


def interior():
    """Pixels surely inside the block's silhouette: the particle centres' face, shrunk by a pixel."""
    box = pixel_box(HALF, EYE[2] - FACE_Z)
    shrunk = box.copy()
    shrunk[1:-1, 1:-1] = box[1:-1, 1:-1] & box[:-2, 1:-1] & box[2:, 1:-1] & box[1:-1, :-2] & box[1:-1, 2:]
    return shrunk


def test_mask_labels_the_liquid_where_the_block_projects_and_the_collider_elsewhere(block, empty):
    inside = interior()
    outside = ~pixel_box(HALF + SPACING * 1.5, EYE[2] - HALF - SPACING)  # beyond the splats' reach
    assert inside.sum() > 100 and outside.sum() > 400
    assert np.all(block["mask"][inside] == LIQUID_ID)
    np.testing.assert_array_equal(block["mask"][outside], empty["mask"][outside])
    assert {GROUND_ID, WALL_ID} <= set(np.unique(block["mask"][outside]).tolist())
    assert set(np.unique(block["mask"]).tolist()) == {-1, LIQUID_ID, GROUND_ID, WALL_ID}


def test_mask_tells_two_liquid_bodies_apart(renderer):
    """Two liquids side by side (x < 0 and x > 0 halves of the block): each pixel names its own."""
    points = lattice()
    snap = snapshot(points)
    other = 3
    body = np.where(points[:, 0] > 0.0, other, LIQUID_ID).astype(np.int32)
    out = render(dataclasses.replace(snap, body_id=body), renderer)
    inside = interior()
    columns = np.arange(WIDTH) + 0.5
    left = inside & (columns < WIDTH / 2 - 2)[None, :]
    right = inside & (columns > WIDTH / 2 + 2)[None, :]
    assert np.all(out["mask"][left] == LIQUID_ID) and np.all(out["mask"][right] == other)


def test_depth_over_the_block_is_its_front_face(block):
    """Within half a spacing of the face: the splat radius (one spacing) and the smoothing shift it less."""
    depth = block["depth"][interior()]
    np.testing.assert_allclose(depth, EYE[2] - FACE_Z, atol=0.5 * SPACING)


def test_liquid_is_translucent_and_tinted(renderer, block, empty):
    inside = interior()
    green_panel = render(snapshot(lattice(), meshes=(panel((0.2, 0.8, 0.25)),)), renderer)
    assert np.all(green_panel["mask"][inside] == LIQUID_ID)
    red_through, green_through = block["rgb"][inside].astype(float), green_panel["rgb"][inside].astype(float)
    assert red_through[:, 0].mean() > green_through[:, 0].mean() + 20  # the wall shows through
    assert green_through[:, 1].mean() > red_through[:, 1].mean() + 20
    bare = empty["rgb"][inside].astype(float)
    # the blue water absorbs red most: the red wall seen through it is darker and bluer
    assert red_through[:, 0].mean() < 0.8 * bare[:, 0].mean()
    assert (red_through[:, 2] / red_through[:, 0]).mean() > 1.2 * (bare[:, 2] / bare[:, 0]).mean()


def test_surface_is_much_smoother_than_raw_sphere_splats(block, plain_renderer):
    """Second differences of depth over the flat face: the liquid surface against the same particles
    drawn as plain sphere splats of the liquid's splat radius (one spacing)."""
    raw = render(snapshot(lattice(), kind=POINT_PARTICLE, radius=SPACING), plain_renderer)
    inside = interior()
    core = inside[1:-1, 1:-1] & inside[:-2, 1:-1] & inside[2:, 1:-1] & inside[1:-1, :-2] & inside[1:-1, 2:]

    def roughness(depth):
        laplacian = depth[:-2, 1:-1] + depth[2:, 1:-1] + depth[1:-1, :-2] + depth[1:-1, 2:] - 4.0 * depth[1:-1, 1:-1]
        return np.abs(laplacian[core]).mean()

    assert np.all(raw["mask"][inside] == LIQUID_ID)
    assert roughness(raw["depth"]) > 1e-3  # the sphere caps are there to smooth
    assert roughness(block["depth"]) < 0.2 * roughness(raw["depth"])


def test_specular_highlight_for_a_light_at_the_mirror_direction(block):
    """The face's normal points at the mirror light: a bright spot at the face centre, none for a light
    60 degrees off."""
    mirror = render(snapshot(lattice()), liquid_renderer(MIRROR_LIGHT))
    inside = interior()
    rows, cols = np.nonzero(inside)
    for image, expect_highlight in ((mirror["rgb"], True), (block["rgb"], False)):
        brightness = image.astype(float).sum(axis=2)[inside]
        contrast = brightness.max() - np.median(brightness)
        if expect_highlight:
            peak = np.argmax(brightness)
            assert abs(rows[peak] + 0.5 - HEIGHT / 2) <= 2 and abs(cols[peak] + 0.5 - WIDTH / 2) <= 2
            assert contrast > 200 and brightness.max() > 600
        else:
            assert contrast < 100


def test_rows_not_alive_are_not_drawn(renderer, empty):
    points = lattice()
    unborn = render(snapshot(points, alive=np.zeros(len(points), bool)), renderer)
    for kind in ("rgb", "depth", "mask"):
        np.testing.assert_array_equal(unborn[kind], empty[kind])
    front_half = points[:, 2] > 0.0
    partly = render(snapshot(points, alive=front_half), renderer)
    only_born = render(snapshot(points[front_half]), renderer)
    for kind in ("rgb", "depth", "mask"):
        np.testing.assert_array_equal(partly[kind], only_born[kind])


def test_snapshot_without_liquid_renders_as_before(renderer, plain_renderer):
    """The MPM splat path is untouched: a renderer built for liquid draws particles bit for bit as one without."""
    particles = snapshot(lattice(), kind=POINT_PARTICLE, radius=0.02, meshes=(panel((0.2, 0.8, 0.25)),))
    with_liquid = render(particles, renderer)
    plain = render(particles, plain_renderer)
    for kind in ("rgb", "depth", "mask"):
        np.testing.assert_array_equal(with_liquid[kind], plain[kind])


def test_several_cameras_match_one_at_a_time(renderer):
    cameras = {"front": camera(), "side": camera(eye=(0.7, 0.6, 0.5))}
    both = render(snapshot(lattice()), renderer, cameras)
    for name, cam in cameras.items():
        alone = renderer.render(snapshot(lattice()), {name: cam}, ("rgb", "depth", "mask"))
        for kind in ("rgb", "depth", "mask"):
            np.testing.assert_array_equal(both[kind][name], alone[kind][name])
    assert (both["mask"]["side"] == LIQUID_ID).sum() > 50


def test_no_nan_for_stray_isolated_and_near_particles(renderer):
    stray = np.array([[np.nan, 0.3, 0.0], [0.0, 0.3, 5.0], [0.0, 0.3, 0.84], [0.0, 0.3, 0.0], [1e20, 0.0, 0.0]])
    points = np.concatenate([lattice(), stray]).astype(np.float32)
    out = render(snapshot(points), renderer)
    assert np.isfinite(out["depth"]).all() and (out["depth"] >= 0.0).all()
    for field in (renderer.liquid.depth, renderer.liquid.thickness, renderer.liquid.rgb):
        assert not np.isnan(field.to_numpy()).any()
    single = render(snapshot(stray[3:4]), renderer)
    assert (single["mask"] == LIQUID_ID).any() and np.isfinite(single["depth"]).all()


def test_liquid_needs_the_particle_spacing(plain_renderer):
    with pytest.raises(ValueError, match="liquid_particle_spacing_m"):
        render(snapshot(lattice()), plain_renderer)
    with pytest.raises(ValueError, match="liquid_particle_spacing_m must be finite and > 0"):
        SceneRenderer(scene(), WIDTH, HEIGHT, 512, liquid_particle_spacing_m=0.0)
    with pytest.raises(ValueError, match="more than max_particles"):
        render(snapshot(lattice()), SceneRenderer(scene(), WIDTH, HEIGHT, 10, liquid_particle_spacing_m=SPACING))


def liquid_scene(turbidity_per_m):
    """The test scene with its body a `Liquid` of the water colour and this turbidity (body id 0)."""
    milk = Liquid("milk", "milk", shape=Transformed(Box((HALF,) * 3), tuple(CENTRE)), color=WATER, turbidity_per_m=turbidity_per_m)
    return dataclasses.replace(scene(), materials={"milk": LiquidMaterial()}, bodies=(milk,), actuators=())


def turbid_face_colour(renderer, turbidity_per_m):
    """Display colour of the centre of a fully turbid flat face towards the camera (liquid.py's
    shading by hand): (1 - F0) times the scattered share of the liquid's colour times its diffuse
    light (ambient, and the off-mirror light 60 degrees from the face normal), plus F0 times the
    sky straight ahead (the reflected ray is horizontal); the light's glint is negligible there."""
    from physgaia_env.render.liquid import FRESNEL_F0, MIN_TINT, SCATTER_ALBEDO, TINT_DEPTH_M
    from physgaia_env.render.rasterizer import TONE_KNEE

    tint = np.asarray(WATER)
    to_light = np.asarray(OFF_MIRROR_LIGHT.position) - np.array([0.0, CENTRE[1], FACE_Z])
    irradiance = renderer.renderer.light_power.to_numpy()[0] / to_light.dot(to_light)
    diffuse = renderer.renderer.ambient * 0.75 + irradiance * to_light[2] / np.linalg.norm(to_light)
    sigma = -np.log(np.maximum(tint, MIN_TINT)) / TINT_DEPTH_M
    scattered = (turbidity_per_m + SCATTER_ALBEDO * sigma) / (turbidity_per_m + sigma)
    t = 0.2 / 0.6  # smoothstep(-0.2, 0.4, 0)
    sky = np.asarray(scene().background) * (0.55 + 0.45 * (3 * t**2 - 2 * t**3))
    colour = (1.0 - FRESNEL_F0) * scattered * tint * diffuse + FRESNEL_F0 * sky
    shoulder = TONE_KNEE + (1.0 - TONE_KNEE) * (1.0 - np.exp(-np.maximum(colour - TONE_KNEE, 0.0) / (1.0 - TONE_KNEE)))
    return 255.0 * np.where(colour > TONE_KNEE, shoulder, colour)


@pytest.mark.parametrize("turbidity_per_m, hidden", [(300.0, True), (0.0, False)])
def test_turbid_liquid_hides_what_lies_behind_it_and_clear_liquid_does_not(turbidity_per_m, hidden):
    """A 0.28 m block: at 300 1/m nothing of the red wall or a green panel behind it comes through
    (the two images agree, and show the liquid's lit colour); clear, they differ."""
    renderer = SceneRenderer(liquid_scene(turbidity_per_m), WIDTH, HEIGHT, 512, max_dynamic_triangles=2,
                             liquid_particle_spacing_m=SPACING)
    red = render(snapshot(lattice()), renderer)
    green = render(snapshot(lattice(), meshes=(panel((0.2, 0.8, 0.25)),)), renderer)
    inside = interior()
    assert np.all(red["mask"][inside] == LIQUID_ID) and np.all(green["mask"][inside] == LIQUID_ID)
    difference = np.abs(red["rgb"][inside].astype(float) - green["rgb"][inside].astype(float)).max(axis=1)
    if hidden:
        assert difference.max() <= 2
        centre = red["rgb"][HEIGHT // 2 - 1 : HEIGHT // 2 + 1, WIDTH // 2 - 1 : WIDTH // 2 + 1].reshape(-1, 3).mean(axis=0)
        np.testing.assert_allclose(centre, turbid_face_colour(renderer, turbidity_per_m), atol=6)
    else:
        assert np.median(difference) > 20


def flip_like_cloud(spacing, cells, keep=1.0, seed=0):
    """A FLIP-seeded block about CENTRE, `cells` cells a side on the grid of cells of side 2 spacings
    through the origin: 2^3 particles a cell, jittered by up to a quarter spacing; `keep` < 1 drops
    that share at random."""
    rng = np.random.default_rng(seed)
    corner = np.floor((CENTRE - cells * spacing) / (2 * spacing)) * 2 * spacing
    axis = (np.arange(2 * cells) + 0.5) * spacing
    points = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    points += rng.uniform(-0.25, 0.25, points.shape) * spacing
    return (points[rng.random(len(points)) < keep] + corner).astype(np.float32)


@pytest.mark.parametrize("keep", [1.0, 0.5])
def test_skipping_buried_particles_in_the_depth_splat_changes_no_pixel(keep, monkeypatch):
    """Particles two full cells deep are left out of the depth splat (render/liquid.py): a dense and a
    half-emptied cloud render bit for bit as with every particle splatted (no see-through holes),
    and the dense one does bury most of its particles."""
    from physgaia_env.render import liquid

    spacing = 0.01
    points = flip_like_cloud(spacing, cells=12, keep=keep)
    buried = liquid.buried_particles(points, 2.0 * spacing)
    if keep == 1.0:
        assert buried.mean() > 0.2
    renderer = SceneRenderer(scene(), WIDTH, HEIGHT, len(points), liquid_particle_spacing_m=spacing)
    cameras = {"front": camera(), "side": camera(eye=(0.7, 0.6, 0.5))}
    culled = render(snapshot(points), renderer, cameras)
    monkeypatch.setattr(liquid, "buried_particles", lambda positions, cell_m: np.zeros(len(positions), bool))
    full = render(snapshot(points), renderer, cameras)
    for kind in ("rgb", "depth", "mask"):
        for name in cameras:
            np.testing.assert_array_equal(culled[kind][name], full[kind][name])
    assert (full["mask"]["front"] == LIQUID_ID).sum() > 100


def test_buried_particles_are_those_two_full_cells_deep():
    from physgaia_env.render.liquid import buried_particles

    spacing = 0.01
    points = flip_like_cloud(spacing, cells=7)  # cells 0..6 a side: 2..4 have two full cells all round
    cell = np.floor(points / (2 * spacing)).astype(int)
    core = (np.abs(cell - cell.min(axis=0) - 3) <= 1).all(axis=1)
    np.testing.assert_array_equal(buried_particles(points, 2 * spacing), core)
    np.testing.assert_array_equal(buried_particles(points[::2], 2 * spacing), core[::2])  # 4 a cell: full
    assert not buried_particles(points[::4], 2 * spacing).any()  # 2 a cell: not full
    assert not buried_particles(np.concatenate([points, [[1e20, 0, 0], [np.nan, 0, 0]]]), 2 * spacing).any()


@pytest.mark.parametrize("shape", [(9, 7, 8), (3, 12, 1), (1, 1, 1)])
def test_erosion_equals_scipys_minimum_filter(shape):
    from scipy import ndimage

    from physgaia_env.render.liquid import eroded

    full = np.random.default_rng(sum(shape)).random(shape) < 0.85
    for radius in (1, 2):
        expected = ndimage.minimum_filter(full, size=2 * radius + 1, mode="constant", cval=False)
        np.testing.assert_array_equal(eroded(full, radius), expected)
    np.testing.assert_array_equal(eroded(np.ones((7, 7, 7), bool), 2)[2:5, 2:5, 2:5], True)


def test_gpu_band_layout_gives_the_same_image(block):
    """A GPU splats the depth with one row per thread (the CPU with bands of rows): same keys, same image."""
    gpu_like = liquid_renderer()
    gpu_like.liquid.band_rows, gpu_like.liquid.band_block_dim = 1, 64
    out = render(snapshot(lattice()), gpu_like)
    for kind in ("rgb", "depth", "mask"):
        np.testing.assert_array_equal(out[kind], block[kind])


def test_odd_image_size():
    """A 7 x 5 image (the coarse thickness grid 2 x 2, filters reaching past the borders) renders the block."""
    small = SceneRenderer(scene(), 7, 5, 512, liquid_particle_spacing_m=SPACING)
    cam = Camera.from_look_at("front", EYE, CENTRE, 40.0, 7, 5)
    out = small.render(snapshot(lattice()), {"front": cam}, ("rgb", "depth", "mask"))
    assert out["rgb"]["front"].shape == (5, 7, 3) and np.isfinite(out["depth"]["front"]).all()
    assert out["mask"]["front"][2, 3] == LIQUID_ID
    np.testing.assert_allclose(out["depth"]["front"][2, 3], EYE[2] - FACE_Z, atol=0.5 * SPACING)
