"""MPM against analytic expectations: conservation, free flight, static equilibrium, CFL."""

from __future__ import annotations

import numpy as np
import pytest

from physgaia_env.geometry import Box, HalfSpace, Sphere, Transformed
from physgaia_env.materials import ElasticMaterial
from physgaia_env.quality import PRESETS
from physgaia_env.render.camera import CameraRig
from physgaia_env.render.primitives import PointLight
from physgaia_env.scene import Body, BodyForce, Collider, Scene
from physgaia_env.scenes import default_config, load_scene
from physgaia_env.solvers import mpm_scene
from physgaia_env.world import World

from conftest import block_scene

DRAFT = PRESETS["draft"]
NO_ACTION = np.zeros(3)


def total_momentum(world: World) -> np.ndarray:
    stats = world.last_stats["mpm"]
    return np.array(stats.momentum_kg_m_s)


def test_free_flight_conserves_mass_and_momentum_without_gravity():
    scene = block_scene(ground=False, gravity=(0.0, 0.0, 0.0), velocity=(0.3, 0.1, -0.2), spin=(0.0, 4.0, 2.0), centre=(0.0, 0.25, 0.0))
    world = World(scene, DRAFT)
    world.reset(scene, seed=1)
    world.advance(NO_ACTION)
    mass0, p0 = world.last_stats["mpm"].mass_kg, total_momentum(world)
    expected_mass = scene.materials["block"].density_kg_m3 * world.family("mpm").layout.spacing_m**3 * world.n_particles
    assert mass0 == pytest.approx(expected_mass, rel=1e-6)
    # the spin adds omega x (x - centroid), which sums to ~0 (jitter moves the centroid slightly)
    np.testing.assert_allclose(p0, mass0 * np.array([0.3, 0.1, -0.2]), rtol=1e-3)
    for _ in range(10):
        world.advance(NO_ACTION)
    assert world.last_stats["mpm"].mass_kg == pytest.approx(mass0, rel=1e-12)
    # APIC transfers conserve linear momentum exactly up to float32 round-off.
    np.testing.assert_allclose(total_momentum(world), p0, rtol=2e-4, atol=1e-6 * mass0)


def test_free_fall_follows_the_parabola_and_leaves_the_open_boundary():
    v0 = np.array([2.5, 1.0, 0.0])
    scene = block_scene(ground=False, velocity=tuple(v0), half_extent_m=0.05, centre=(0.0, 0.25, 0.0))
    world = World(scene, DRAFT)
    world.reset(scene, seed=0)
    x0 = world.snapshot().positions_m.astype(np.float64).mean(axis=0)
    g = np.array(scene.gravity_m_s2)
    frames = 12  # 0.5 s: the block crosses the domain's +x face after ~0.1 s
    dt_max = 0.0
    for _ in range(frames):
        dt_max = max(dt_max, world.advance(NO_ACTION)["mpm"].dt_s)
    t = frames * scene.frame_dt_s
    com = world.snapshot().positions_m.astype(np.float64).mean(axis=0)
    expected = x0 + v0 * t + 0.5 * g * t * t
    # symplectic Euler lags the exact parabola by at most g t dt / 2
    assert np.abs(com - expected).max() <= 9.81 * t * dt_max + 1e-4
    assert world.last_stats["mpm"].particles_outside_grid == world.n_particles


@pytest.mark.parametrize("friction", [0.0, 0.5])
def test_the_ground_holds_particles_outside_the_grid(friction):
    """A block thrown out of the domain lands on the unbounded ground beyond it, not through it.

    Outside the grid the particles are ballistic (no stress), so each one slides on the plane
    y = 0 with Coulomb friction: speed v0 on landing decays at friction * g until it stops.
    """
    v0 = 3.0
    scene = block_scene(ground=True, ground_friction=friction, velocity=(v0, 0.0, 0.0), half_extent_m=0.04,
                        centre=(0.15, 0.06, 0.0))
    world = World(scene, DRAFT)
    world.reset(scene, seed=0)
    for _ in range(24):  # 1 s: out of the +x face at once, landed after ~0.1 s
        world.advance(NO_ACTION)
    snap = world.snapshot()
    assert world.last_stats["mpm"].particles_outside_grid == world.n_particles
    assert snap.positions_m[:, 1].min() >= 0.0  # on the ground, not below it
    assert np.abs(snap.velocities_m_s[:, 1]).max() < 1e-6
    vx = snap.velocities_m_s[:, 0]
    if friction == 0.0:
        assert vx.min() > 0.97 * v0  # frictionless: no slowing beyond the exit through the grid's face
    else:
        assert np.abs(vx).max() < 1e-6  # stopped within v0 / (friction g) = 0.6 s
        travelled = snap.positions_m[:, 0].mean() - 0.15
        assert travelled < v0 * 1.0  # less than frictionless flight would cover


def test_gravity_changes_momentum_by_m_g_t():
    scene = block_scene(ground=False, velocity=(0.0, 0.5, 0.0), centre=(0.0, 0.25, 0.0))
    world = World(scene, DRAFT)
    world.reset(scene, seed=0)
    world.advance(NO_ACTION)
    p1 = total_momentum(world)
    world.advance(NO_ACTION)
    p2 = total_momentum(world)
    mass = world.last_stats["mpm"].mass_kg
    np.testing.assert_allclose(p2 - p1, mass * np.array(scene.gravity_m_s2) * scene.frame_dt_s, rtol=1e-3, atol=1e-7)


def settled_height(world: World, scene, seconds: float) -> tuple[float, float]:
    """Run `seconds`; return (mean top-to-bottom height over the last quarter, final KE).

    The height is measured between the particles of the top and bottom rest-lattice layers,
    the same material points whatever the deformation.
    """
    rest_y = world.family("mpm").layout.lattice_m[:, 1]
    top, bottom = rest_y > rest_y.max() - 1e-6, rest_y < rest_y.min() + 1e-6
    frames = int(seconds * scene.fps)
    heights = []
    for frame in range(frames):
        world.advance(NO_ACTION)
        if frame >= frames * 3 // 4:
            y = world.snapshot().positions_m[:, 1].astype(np.float64)
            heights.append(y[top].mean() - y[bottom].mean())
    return float(np.mean(heights)), world.last_stats["mpm"].kinetic_energy_j


@pytest.mark.slow
def test_elastic_block_settles_to_the_analytic_static_compression():
    """A nu = 0 block on a frictionless floor compresses uniaxially under its own weight.

    Stress at rest height Y is rho g (h - Y), so the column shortens by rho g h^2 / (2 E).
    The difference between a soft and a 100x stiffer block isolates the elastic part from the
    grid's contact layer; Kelvin-Voigt viscosity damps the bounce without changing the statics.
    """
    rho, g = 1000.0, 9.81
    heights = {}
    for e in (2e4, 2e6):
        scene = block_scene(youngs_modulus_pa=e, poissons_ratio=0.0, shear_viscosity_pa_s=20.0, centre=(0.0, 0.105, 0.0))
        world = World(scene, DRAFT)
        world.reset(scene, seed=0)
        heights[e], ke = settled_height(world, scene, 2.0)
        potential_scale = world.last_stats["mpm"].mass_kg * g * 0.2
        assert ke < 1e-3 * potential_scale, f"E={e}: block did not come to rest (KE {ke:.3g} J)"
    rest_y = world.family("mpm").layout.lattice_m[:, 1]
    h = rest_y.max() - rest_y.min()
    measured = heights[2e6] - heights[2e4]
    analytic = rho * g * h * h / 2.0 * (1.0 / 2e4 - 1.0 / 2e6)
    assert measured == pytest.approx(analytic, rel=0.12)


def test_substeps_follow_the_cfl_rule():
    soft = block_scene(youngs_modulus_pa=1e4)
    stiff = block_scene(youngs_modulus_pa=1e6)
    counts = {}
    for name, scene in (("soft", soft), ("stiff", stiff)):
        world = World(scene, DRAFT)
        world.reset(scene, seed=0)
        stats = world.advance(NO_ACTION)["mpm"]
        assert stats.max_cfl <= DRAFT.cfl * 1.05
        counts[name] = stats.substeps
    # wave speed ~ sqrt(E): 100x stiffer -> about 10x the substeps
    assert 7 <= counts["stiff"] / counts["soft"] <= 11


def test_an_override_that_adds_viscosity_rebuilds_the_kernels_and_damps():
    """Kelvin-Voigt stress is compiled only into solvers whose materials are viscous; a reset
    that adds viscosity to an inviscid scene gets a solver that has it (and damps the bounce)."""
    scene = block_scene(youngs_modulus_pa=2e4, centre=(0.0, 0.15, 0.0), velocity=(0.0, -1.0, 0.0))
    world = World(scene, DRAFT)
    assert not world.family("mpm").solver.viscous_terms

    def mean_kinetic_energy_after_impact() -> float:  # frames 6-11: the block rings on the floor
        energies = []
        for _ in range(12):
            world.advance(NO_ACTION)
            energies.append(world.last_stats["mpm"].kinetic_energy_j)
        return float(np.mean(energies[6:]))

    world.reset(scene, seed=0)
    inviscid = mean_kinetic_energy_after_impact()
    viscous_scene = scene.with_parameters({"block": {"shear_viscosity_pa_s": 50.0}})
    with pytest.raises(ValueError, match="compiled into the solver's kernels"):
        world.family("mpm").solver.set_materials(mpm_scene.material_table(viscous_scene)[1])
    world.reset(viscous_scene, seed=0)
    assert world.family("mpm").solver.viscous_terms
    assert mean_kinetic_energy_after_impact() < 0.5 * inviscid


def polar_rotation(F: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(F)
    return U @ Vt


def test_the_rotation_step_converges_to_the_polar_rotation_from_any_start():
    """The per-substep rotation tracker, iterated on a fixed F, reaches polar(F) (the rotation the
    fixed-corotated stress needs) from a rest start and from a start rotated half a turn away."""
    import taichi as ti

    from physgaia_env.solvers.mpm import _quat_to_scaled_matrix, _rotation_step

    rng = np.random.default_rng(3)
    n = 256
    axis = rng.standard_normal((n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = rng.uniform(0.0, 3.0, n)
    K = np.zeros((n, 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    K -= np.transpose(K, (0, 2, 1))
    R = np.eye(3) + np.sin(angle)[:, None, None] * K + (1 - np.cos(angle))[:, None, None] * (K @ K)
    A = rng.uniform(-0.2, 0.2, (n, 3, 3))
    F = R @ (np.eye(3) + 0.5 * (A + np.transpose(A, (0, 2, 1))))  # rotation times a +-20 % stretch
    FT = ti.Matrix.field(3, 4, ti.f32, n)
    padded = np.zeros((n, 3, 4), np.float32)
    padded[:, :, :3] = np.transpose(F, (0, 2, 1))
    FT.from_numpy(padded)
    q = ti.Vector.field(4, ti.f32, n)
    out = ti.Matrix.field(3, 3, ti.f32, n)

    @ti.kernel
    def step():
        for p in range(n):
            q[p] = _rotation_step(FT[p], q[p])

    @ti.kernel
    def rotations():
        for p in range(n):
            out[p] = _quat_to_scaled_matrix(q[p]) / q[p].dot(q[p])

    for start in (np.array([1.0, 0.0, 0.0, 0.0]), np.array([0.0, 0.6, 0.0, 0.8])):
        q.from_numpy(np.tile(start, (n, 1)).astype(np.float32))
        for _ in range(30):
            step()
        rotations()
        np.testing.assert_allclose(out.to_numpy(), polar_rotation(F), atol=2e-4)
        # q is kept near unit length without a square root: it must end there
        np.testing.assert_allclose(np.linalg.norm(q.to_numpy(), axis=1), 1.0, atol=1e-4)


@pytest.mark.slow
def test_jelly_party_falls_into_a_pile_and_comes_to_rest():
    """The scene's promise: jellies fall, land on each other and settle as a pile (draft preset)."""
    scene = load_scene("JellyParty")
    world = World(scene, DRAFT)
    world.reset(scene, seed=0)
    for _ in range(int(scene.duration_s * scene.fps)):
        world.advance(NO_ACTION)
    snap = world.snapshot()
    size = default_config("JellyParty").jelly_size_m
    heights = np.array([snap.positions_m[snap.body_id == b, 1].mean() for b in range(len(scene.bodies))])
    assert (heights > 1.2 * size).sum() >= 2, f"jelly centroid heights {np.round(heights, 3)}: no pile"
    assert world.last_stats["mpm"].particles_outside_grid == 0
    assert world.last_stats["mpm"].kinetic_energy_j < 1e-3 * world.last_stats["mpm"].mass_kg * 9.81 * size


# ---------------------------------------------------------------- rotational motion

def spinning_box_scene(omega_rad_s: float = 2.0 * np.pi) -> Scene:
    """A free elastic box (0.21 x 0.105 x 0.15 m, E 1e5 Pa, nu 0.3, no damping) in zero gravity,
    spinning about y, its axis of largest inertia: it must keep turning at constant energy."""
    return Scene(
        name="SpinningBox",
        materials={"box": ElasticMaterial(1e5, 0.3, 1000.0, 0.0)},
        bodies=(Body("box", Transformed(Box((0.105, 0.0525, 0.075)), (0.0, 0.3, 0.0)), "box",
                     initial_angular_velocity_rad_s=(0.0, omega_rad_s, 0.0)),),
        colliders=(),
        actuators=(BodyForce("push", "box"),),
        camera_rig=CameraRig(target=(0.0, 0.3, 0.0), radius_m=1.2, height_m=0.5, fov_y_deg=40.0),
        lights=(PointLight((1.0, 2.0, 1.0), intensity=4.0),),
        domain_lo_m=(-0.3, 0.0, -0.3),
        domain_hi_m=(0.3, 0.6, 0.3),
        gravity_m_s2=(0.0, 0.0, 0.0),
        duration_s=10.0,
    )


def rigid_motion(world: World) -> dict:
    """Kinetic energy, total APIC angular momentum about the centre of mass, and positions
    relative to it, from the checkpoint state (canonical order, float64).

    APIC's angular momentum includes each particle's affine part, (dx^2 / 4) m eps : C^T for
    quadratic B-splines: that, with the particles' own x x m v, is what the transfers conserve.
    """
    state = world.get_state()
    x, v, C = (state[k].astype(np.float64) for k in ("x", "v", "C"))
    m = world.family("mpm").solver.model.particle_mass_kg.astype(np.float64)
    centre = (m[:, None] * x).sum(0) / m.sum()
    rel = x - centre
    axial = np.stack([C[:, 2, 1] - C[:, 1, 2], C[:, 0, 2] - C[:, 2, 0], C[:, 1, 0] - C[:, 0, 1]], axis=1)
    affine = (world.family("mpm").solver.dx**2 / 4.0) * (m[:, None] * axial).sum(0)
    return {
        "ke": 0.5 * float((m * (v * v).sum(1)).sum()),
        "L": (m[:, None] * np.cross(rel, v)).sum(0) + affine,
        "rel": rel,
        "F": state["F"].astype(np.float64),
        "q": state["q"].astype(np.float64),
    }


def turn_about_y(before: np.ndarray, after: np.ndarray) -> float:
    """Angle (rad) of the best-fit rotation about y taking one point set to the other."""
    cross = (before[:, 2] * after[:, 0] - before[:, 0] * after[:, 2]).sum()
    dot = (before[:, 0] * after[:, 0] + before[:, 2] * after[:, 2]).sum()
    return float(np.arctan2(cross, dot))


def quaternion_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def test_a_spinning_body_starts_with_the_rigid_velocity_gradient():
    """APIC's C approximates grad v: for v = omega x r it is [omega]_x from the first substep."""
    world = World(spinning_box_scene(), DRAFT)
    world.reset(world.scene, seed=0)
    C = world.get_state()["C"]
    expected = mpm_scene.skew(np.array([0.0, 2.0 * np.pi, 0.0]))
    np.testing.assert_allclose(C, np.broadcast_to(expected, C.shape), atol=1e-6)


# Measured over 2 s (two turns): kinetic energy lost 0.25 % (draft) and 0.21 % (default), total
# angular momentum kept to 1.6e-4 and 1.6e-5 of its value, the tracked rotation within 1e-7 rad
# of polar(F). The bounds allow a few times that (the aims were 10 % and 5 % of the energy).
@pytest.mark.slow
@pytest.mark.parametrize("quality", ["draft", "default"])
def test_a_spinning_elastic_body_keeps_its_energy_and_angular_momentum(quality):
    scene = spinning_box_scene()
    world = World(scene, PRESETS[quality])
    world.reset(scene, seed=0)
    start = rigid_motion(world)
    previous, turned = start["rel"], 0.0
    frames = round(2 * scene.fps)  # 2 s at 1 turn/s
    for _ in range(frames):
        world.advance(NO_ACTION)
        now = rigid_motion(world)
        turned += turn_about_y(previous, now["rel"])
        previous = now["rel"]
    assert 1.0 - now["ke"] / start["ke"] < 0.01
    np.testing.assert_allclose(now["L"], start["L"], rtol=0, atol=1e-3 * np.linalg.norm(start["L"]))
    # two full turns, not stopped (a little less: the spinning body stretches, raising its inertia)
    assert turned == pytest.approx(2.0 * 2.0 * np.pi, rel=0.01)
    # the stress's rotation tracks polar(F): no lag that would act as a braking torque
    trace = np.einsum("nij,nij->n", quaternion_matrix(now["q"]), polar_rotation(now["F"]))
    assert np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0)).max() < 1e-4


def rolling_ball_scene(radius_m: float, spin_rad_s: float) -> Scene:
    """An elastic ball set spinning about z just above a rough floor (friction 0.5), at rest."""
    return Scene(
        name="RollingBall",
        materials={"ball": ElasticMaterial(2e5, 0.3, 1000.0, 0.0)},
        bodies=(Body("ball", Transformed(Sphere(radius_m), (-0.13, radius_m + 0.003, 0.0)), "ball",
                     initial_angular_velocity_rad_s=(0.0, 0.0, -spin_rad_s)),),
        colliders=(Collider("ground", HalfSpace((0.0, 1.0, 0.0), 0.0), friction=0.5),),
        actuators=(BodyForce("push", "ball"),),
        camera_rig=CameraRig(target=(0.0, 0.1, 0.0), radius_m=1.2, height_m=0.5, fov_y_deg=40.0),
        lights=(PointLight((1.0, 2.0, 1.0), intensity=4.0),),
        domain_lo_m=(-0.25, -0.02, -0.12),
        domain_hi_m=(0.25, 0.25, 0.12),
        duration_s=10.0,
    )


@pytest.mark.slow
def test_a_spinning_ball_dropped_on_a_rough_floor_rolls_away():
    """Friction turns spin into rolling: angular momentum about the contact point is conserved,
    I w0 = (I + m r^2) w, so a solid sphere rolls off at v = (2/7) w0 r and keeps rolling
    (distance = r x angle turned). Before the rotation fix the spin died within a frame."""
    radius, spin = 0.06, 10.0  # 7.7 cells across the radius at the default preset
    scene = rolling_ball_scene(radius, spin)
    world = World(scene, PRESETS["default"])
    world.reset(scene, seed=0)
    m = world.family("mpm").solver.model.particle_mass_kg.astype(np.float64)

    def centre_and_rel():
        x = world.snapshot().positions_m.astype(np.float64)
        c = (m[:, None] * x).sum(0) / m.sum()
        return c, x - c

    for _ in range(4):  # landed, slipping over: rolling after v / (mu g) = 0.035 s
        world.advance(NO_ACTION)
    c0, previous = centre_and_rel()
    turned = 0.0
    frames = 20
    for _ in range(frames):
        world.advance(NO_ACTION)
        c, rel = centre_and_rel()
        cross = (previous[:, 0] * rel[:, 1] - previous[:, 1] * rel[:, 0]).sum()  # turn about z
        turned += float(np.arctan2(cross, (previous[:, 0] * rel[:, 0] + previous[:, 1] * rel[:, 1]).sum()))
        previous = rel
    distance = c[0] - c0[0]
    speed = distance / (frames * scene.frame_dt_s)
    assert speed == pytest.approx(2.0 / 7.0 * spin * radius, rel=0.25)
    assert -turned * radius == pytest.approx(distance, rel=0.15)  # rolling, not sliding
