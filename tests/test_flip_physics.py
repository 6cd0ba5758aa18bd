"""The FLIP/APIC liquid against analytic expectations: a tank at rest, volume over a sloshing run,
the volume correction's rate in time, the implicit viscosity's decay rate, Archimedes, neutral
buoyancy, momentum exchanged with a moving body, jets' growing rows, determinism and the extremes."""

from __future__ import annotations

import dataclasses
import hashlib
import textwrap

import numpy as np
import pytest
from conftest import run_pythons

from physgaia_env.geometry import Box, HalfSpace, Transformed
from physgaia_env.materials import LiquidMaterial, RigidMaterial
from physgaia_env.quality import PRESETS
from physgaia_env.render.camera import CameraRig
from physgaia_env.render.primitives import PointLight
from physgaia_env.scene import BodyForce, Collider, Jet, Liquid, RigidBody, Scene
from physgaia_env.solvers.flip import FlipModel, FlipSolver
from physgaia_env.world import SimulationDivergedError, World

G = 9.81
#: One grid for every test (16 cells along the tank's longest side): kernels compile once.
PRESET = dataclasses.replace(PRESETS["draft"], grid_cells=16, pressure_tolerance=1e-4)
LEVEL_M = 0.3
BOX_HALF = (0.12, 0.08, 0.12)


def liquid_scene(*, level_m=LEVEL_M, nu=0.0, density=1000.0, body_density=None, body_y=None, gravity=(0.0, -G, 0.0),
                 jet=None, full=False, blob=False, push=False, duration_s=12.0, body_half=BOX_HALF) -> Scene:
    """A closed 0.8 x 0.6 x 0.8 m tank, water `level_m` deep (or `full`, or a free-floating `blob`
    0.5 m wide in its middle), optionally a box in it at height `body_y`."""
    half, height = 0.4, 0.6
    lo, hi = (-half, 0.0, -half), (half, height if not full else 2 * half, half)
    water = Transformed(Box((half + 0.1, (hi[1] if full else level_m) / 2, half + 0.1)),
                        translation=(0.0, (hi[1] if full else level_m) / 2, 0.0))
    if blob:
        water = Transformed(Box((0.3, 0.25, 0.3)), translation=(0.0, 0.3, 0.0))
    bodies = [Liquid("water", "water", shape=None if jet else water, jets=(jet,) if jet else ())]
    materials = {"water": LiquidMaterial(density, nu)}
    if body_density is not None:
        materials["wood"] = RigidMaterial(body_density, 0.5)
        bodies.append(RigidBody("box", Transformed(Box(body_half), translation=(0.0, body_y, 0.0)), "wood"))
    target = (0.0, 0.3, 0.0)
    return Scene(
        name="tank", materials=materials, bodies=tuple(bodies),
        colliders=(Collider("ground", HalfSpace((0.0, 1.0, 0.0), 0.0)),),
        actuators=(BodyForce("slosh", "water", 10.0),) if push else (),
        camera_rig=CameraRig(target=target, radius_m=2.0, height_m=1.0, fov_y_deg=40.0, coverage="360"),
        lights=(PointLight((1.0, 2.0, 1.0)),), domain_lo_m=lo, domain_hi_m=hi, duration_s=duration_s,
        gravity_m_s2=gravity,
    )


def equilibrium_y(body_density: float) -> float:
    """The box's centre height where its weight equals the weight of the water it displaces."""
    draft = 2 * BOX_HALF[1] * body_density / 1000.0
    return LEVEL_M - draft + BOX_HALF[1]


def run(world: World, frames: int, action=None):
    stats = []
    for _ in range(frames):
        stats.append(world.advance(np.zeros(world.scene.action_size) if action is None else action)["flip"])
    return stats


@pytest.fixture(scope="module")
def tank():
    world = World(liquid_scene(push=True), PRESET)
    world.reset(world.scene, 0)
    return world


def test_a_tank_at_rest_stays_at_rest_with_hydrostatic_pressure(tank):
    """After the jittered sampling settles (0.5 s), over the next 0.5 s no particle moves faster
    than 10 % of the gravity wave speed sqrt(g dx) (7 cm/s at dx = 5 cm) and the mean speed is
    below 5 mm/s; the pressure at the bottom is rho g h within a cell's depth."""
    tank.reset(tank.scene, 1)
    run(tank, 12)
    stats = run(tank, 12)
    flip = tank.family("flip").solver
    speeds = np.linalg.norm(flip.velocities()[flip.alive_rows()], axis=1)
    assert max(s.max_speed_m_s for s in stats) < 0.1 * np.sqrt(G * flip.dx)
    assert speeds.mean() < 0.005
    dt = stats[-1].dt_s
    p = flip.pressure.p.to_numpy() * 1000.0 * flip.dx / dt  # P = dt p / (rho dx)
    bottom = p[4:-4, 0, 4:-4].mean()
    depth = LEVEL_M - 0.5 * flip.dx  # the bottom cells' centres
    assert abs(bottom - 1000.0 * G * depth) < 1000.0 * G * flip.dx


@pytest.mark.slow
def test_volume_is_kept_over_ten_seconds_of_sloshing(tank):
    """After 0.5 s of settling (the jittered sampling reads 1.5 % low at reset), a push sets the
    tank sloshing for 0.5 s, then it sloshes freely for 9 s; the liquid volume (cells' particle
    density, capped at the rest density) stays within 3 % of the settled value, and within 2 % of
    it at the end: the density correction returns what drift takes."""
    tank.reset(tank.scene, 2)
    start = run(tank, 12)[-1].liquid_volume_m3
    push = run(tank, 12, np.array([1.0, 0.0, 0.0]))
    free = run(tank, 216)
    volumes = np.array([s.liquid_volume_m3 for s in push + free])
    assert max(s.max_speed_m_s for s in push) > 0.3  # it really sloshed
    assert np.abs(volumes / start - 1.0).max() < 0.03
    assert abs(volumes[-1] / start - 1.0) < 0.02


def compressed_block() -> FlipSolver:
    """A free 4.8-cell cube of liquid sampled at 0.8 of the rest spacing (density 1.95 rest:
    the volume correction's cap), at rest without gravity in a 16^3 tank: only the correction moves it."""
    n, dx = 16, 1.0 / 16
    axes = [(5 + (np.arange(12) + 0.5) * 0.4) * dx] * 3
    points = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3).astype(np.float32)
    model = FlipModel(
        origin_m=np.zeros(3), dx_m=dx, shape=(n, n, n), density_kg_m3=1000.0, kinematic_viscosity_m2_s=0.0,
        gravity_m_s2=np.zeros(3), birth_position_m=points, jet_rows=np.zeros((0, 2), np.int64), jet_disc=1,
        jet_centre_m=np.zeros((0, 3)), jet_direction=np.zeros((0, 3)), jet_speed_m_s=np.zeros(0),
        jet_window_s=np.zeros((0, 2)), static_sdf_nodes=np.full((n + 1,) * 3, 1e6, np.float32),
        n_initial=len(points),
    )
    solver = FlipSolver(model, cfl=0.8, pressure_tolerance=1e-4)
    solver.refresh_density()
    return solver


def test_the_volume_correction_is_a_rate_in_time_so_a_rerun_with_more_substeps_converges():
    """The correction pushes an over-dense cell apart by a fraction of its excess per substep.
    Passed a rerun's `time_step_factor` k (k times the substeps), the fraction is divided by k:
    the block's expansion over a frame converges as k grows (0.3 % between 4x and 8x), and the
    cells a particle moves in a substep fall as 1 / k. Without the factor, 4x the substeps push
    1.66x as far (4x the rate per second) and the cells per substep do not fall at all: the
    Cereal reference frame whose rerun could not get under the 2-cell check."""
    solver = compressed_block()
    start = solver.get_state()
    r0 = np.linalg.norm(solver.positions() - solver.positions().mean(0), axis=1).mean()

    def frame(substeps: int, factor: int) -> tuple[float, float]:
        solver.set_state(start)
        stats = solver.advance(1.0 / 24, substeps, time_step_factor=factor)
        x = solver.positions()
        return float(np.linalg.norm(x - x.mean(0), axis=1).mean() - r0), stats.max_cfl

    (rule, rule_cfl), (twice, _), (four, four_cfl), (eight, eight_cfl) = (frame(2 * k, k) for k in (1, 2, 4, 8))
    assert rule > 0.3 / 16  # the correction really expands the block (0.32 cells in the frame)
    assert abs(four / eight - 1.0) < 0.01 and abs(twice / eight - 1.0) < 0.02 and abs(rule / eight - 1.0) < 0.06
    assert four_cfl == pytest.approx(rule_cfl / 4, rel=0.05) and eight_cfl == pytest.approx(rule_cfl / 8, rel=0.05)
    uncorrected, uncorrected_cfl = frame(8, 1)
    assert uncorrected > 1.5 * eight and uncorrected_cfl > 0.9 * rule_cfl


def _taylor_green_energy_ratio(world: World, nu: float, frames: int) -> float:
    """Kinetic energy after `frames` of the 2-D Taylor-Green cell u = (sin kx cos ky, -cos kx sin ky)
    in a full, closed box (free-slip walls: an exact mode), k = pi / L, without gravity."""
    world.reset(world.scene.with_parameters({"water": {"kinematic_viscosity_m2_s": nu}}), 0)
    flip = world.family("flip").solver
    x = flip.positions().astype(np.float64)
    k = np.pi / 0.8
    v = np.zeros_like(x)
    v[:, 0] = 0.1 * np.sin(k * (x[:, 0] + 0.4)) * np.cos(k * x[:, 1])
    v[:, 1] = -0.1 * np.cos(k * (x[:, 0] + 0.4)) * np.sin(k * x[:, 1])
    state = flip.get_state()
    state["v"] = v.astype(np.float32)
    flip.set_state(state)
    e0 = (v**2).sum()
    run(world, frames)
    return float((flip.velocities().astype(np.float64) ** 2).sum() / e0)


@pytest.mark.slow
def test_implicit_viscosity_decays_a_taylor_green_cell_at_the_analytic_rate():
    """With nu = 0.02 m^2/s the cell's energy decays as exp(-4 nu k^2 t); dividing by the inviscid
    run removes the transfers' own dissipation. Within 2 % after 0.5 s (energy ratio ~0.67)."""
    world = World(liquid_scene(full=True, nu=0.02, gravity=(0.0, 0.0, 0.0)), PRESET)
    frames = 12
    viscous = _taylor_green_energy_ratio(world, 0.02, frames)
    inviscid = _taylor_green_energy_ratio(world, 0.0, frames)
    k = np.pi / 0.8
    expected = np.exp(-4 * 0.02 * k**2 * frames / 24.0)
    assert inviscid > 0.9  # APIC keeps most of an inviscid vortex at 16 cells
    assert abs(viscous / inviscid - expected) < 0.02


@pytest.fixture(scope="module")
def floating():
    world = World(liquid_scene(body_density=500.0, body_y=equilibrium_y(500.0) + 0.02), PRESET)
    world.reset(world.scene, 0)
    return world


@pytest.mark.slow
def test_a_floating_box_rests_at_the_archimedes_draft(floating):
    """Density 500 in water: half of the box under water. Released 2 cm high, it bobs; over its
    last 1.5 s its mean height is within a third of a cell of Archimedes' and the liquid's median
    force on it (a frame's last substep; the mean has the bobbing's impacts in it) is its weight
    within 5 %."""
    floating.reset(floating.scene, 0)
    run(floating, 12)
    heights, forces = [], []
    family = floating.family("flip")
    for _ in range(36):
        run(floating, 1)
        heights.append(family.rigid.poses()[0, 1])
        forces.append(family.solver.last_fluid_wrench[0, 1])
    weight = family.rigid_model.mass_kg[0] * G
    assert abs(np.mean(heights) - equilibrium_y(500.0)) < family.solver.dx / 3
    assert abs(np.median(forces) / weight - 1.0) < 0.05


@pytest.fixture(scope="module")
def submerged():
    world = World(liquid_scene(level_m=0.5, body_density=1000.0, body_y=0.25), PRESET)
    world.reset(world.scene, 0)
    return world


@pytest.mark.slow
def test_a_body_of_the_liquids_density_neither_rises_nor_sinks(submerged):
    """Density 1000, submerged 3 cells deep and 3 cells above the floor, released at rest: over
    frames 6-12 (after the sampling's first settling) its vertical acceleration is below 5 % of
    g, a quarter of what a body 25 % denser shows (the buoyancy of a 3-cell box carries its
    discretisation error, a few per cent)."""
    family = submerged.family("flip")

    def acceleration(density):
        submerged.reset(submerged.scene.with_parameters({"wood": {"density_kg_m3": density}}), 0)
        run(submerged, 6)
        v0 = family.rigid.velocities()[0, 1]
        run(submerged, 6)
        return (family.rigid.velocities()[0, 1] - v0) / 0.25

    neutral, heavy = acceleration(1000.0), acceleration(1250.0)
    assert abs(neutral) < 0.05 * G
    assert heavy < 0 and abs(neutral) < 0.25 * abs(heavy)


@pytest.mark.slow
def test_a_body_a_hundred_times_denser_sinks_to_the_floor(submerged):
    """Density 1e5 in water (100x): it must run, sink and rest on the ground collider, finite."""
    submerged.reset(submerged.scene.with_parameters({"wood": {"density_kg_m3": 1e5}}), 0)
    run(submerged, 12)
    family = submerged.family("flip")
    assert family.rigid.poses()[0, 1] < BOX_HALF[1] + 0.02
    assert np.isfinite(family.solver.velocities()).all()


def _blob_momentum_ratio(cells: int) -> float:
    """Liquid momentum gained / box momentum lost over 2 frames after a 12 cm box is launched at
    1 m/s inside a free 0.6 m blob without gravity; the same run with the box at rest subtracted."""
    world = World(liquid_scene(blob=True, body_density=500.0, body_y=0.3, gravity=(0.0, 0.0, 0.0),
                               body_half=(0.06, 0.06, 0.06)), dataclasses.replace(PRESET, grid_cells=cells))
    family = world.family("flip")
    gains, losses = [], []
    for speed in (0.0, 1.0):
        world.reset(world.scene, 0)
        family.rigid.reset(np.array([[speed, 0.0, 0.0, 0.0, 0.0, 0.0]]))
        stats = run(world, 2)
        losses.append(family.rigid_model.mass_kg[0] * (speed - family.rigid.velocities()[0, 0]))
        gains.append(stats[-1].momentum_kg_m_s[0])
    assert losses[1] - losses[0] > 0.1 * family.rigid_model.mass_kg[0]  # the liquid really slows it (added mass)
    return (gains[1] - gains[0]) / (losses[1] - losses[0])


@pytest.mark.slow
def test_a_body_pushing_through_a_free_blob_gives_the_liquid_its_momentum_ever_closer_with_resolution():
    """No gravity and no wall touched: the liquid must gain the momentum the box loses. The
    coupled solve exchanges equal and opposite impulses on the grid, but the particles' face masses
    next to the box are not the variational ones (and the ghost-fluid surface is not exactly
    conservative), so the liquid gains too much: measured 29 % at 2.4 cells per box side and 18 %
    at 4.8. The test pins that the error falls with dx: at most 0.7 x as large on the finer grid,
    and below 25 % there."""
    coarse = abs(_blob_momentum_ratio(16) - 1.0)
    fine = abs(_blob_momentum_ratio(32) - 1.0)
    assert fine < 0.25 and fine < 0.7 * coarse


def test_a_jet_adds_rows_in_birth_order_with_persistent_ids():
    """Alive rows grow, each row once born stays alive, the count is the emitted volume over the
    particle volume (within one layer), and positions of older rows move on, newer ones appear
    at the nozzle."""
    jet = Jet(centre_m=(0.0, 0.45, 0.0), direction=(0.0, -1.0, 0.0), radius_m=0.06, speed_m_s=1.0, stop_s=0.5)
    world = World(liquid_scene(jet=jet, duration_s=1.0), PRESET)
    world.reset(world.scene, 0)
    flip = world.family("flip").solver
    previous = flip.alive_rows()
    assert not previous.any()
    counts = []
    for _ in range(12):
        run(world, 1)
        alive = flip.alive_rows()
        assert (alive | ~previous).all()  # nothing born dies
        born = np.flatnonzero(alive)
        assert (born == np.arange(len(born))).all()  # rows are taken in birth order
        counts.append(len(born))
        previous = alive
    h = flip.model.spacing_m
    per_layer = flip.model.jet_disc
    expected = int(0.5 / h) * per_layer
    assert abs(counts[-1] - expected) <= per_layer
    assert counts == sorted(counts) and counts[0] > 0
    assert np.isfinite(flip.positions()).all()


DETERMINISM = textwrap.dedent(
    """
    import hashlib, sys
    import numpy as np, taichi as ti
    ti.init(arch=ti.cpu, cpu_max_num_threads=int(sys.argv[1]), offline_cache=True, default_fp=ti.f32, log_level=ti.WARN)
    sys.path.insert(0, sys.argv[2])
    from test_flip_physics import PRESET, liquid_scene, equilibrium_y
    from physgaia_env.world import World
    world = World(liquid_scene(body_density=500.0, body_y=equilibrium_y(500.0) + 0.05), PRESET)
    world.reset(world.scene, 7)
    for _ in range(6):
        world.advance(np.zeros(0))
    digest = hashlib.sha256()
    for key, value in sorted(world.get_state().items()):
        if isinstance(value, np.ndarray):
            digest.update(np.ascontiguousarray(value).tobytes())
    print(digest.hexdigest())
    """
)


@pytest.mark.slow
def test_liquid_runs_are_bitwise_identical_whatever_the_thread_count():
    """Gathers in canonical order, integer counts, deterministic reductions: a floating body in a
    liquid gives the same bits with 1 and 2 threads."""
    import pathlib

    here = str(pathlib.Path(__file__).parent)
    digests = []
    for result in run_pythons(*(["-c", DETERMINISM, str(threads), here] for threads in (1, 2))):
        assert result.returncode == 0, result.stderr[-2000:]
        digests.append(result.stdout.strip().splitlines()[-1])
    assert digests[0] == digests[1]
    assert len(digests[0]) == len(hashlib.sha256().hexdigest())


@pytest.mark.slow
@pytest.mark.parametrize("params", [
    {"water": {"density_kg_m3": 1.0}},
    {"water": {"density_kg_m3": 2e4}},
    {"water": {"kinematic_viscosity_m2_s": 1e4}},
], ids=["density-1", "density-2e4", "viscosity-1e4"])
def test_extreme_liquids_run_and_stay_finite(floating, params):
    """These must run: the pressure solve is scale-free in density (the body is inside it) and the
    viscosity is implicit, so neither limits the step."""
    scene = floating.scene.with_parameters(params)
    floating.reset(scene, 0)
    stats = run(floating, 3)
    flip = floating.family("flip").solver
    assert np.isfinite(flip.positions()).all() and np.isfinite(flip.velocities()).all()
    assert np.isfinite(floating.family("flip").rigid.poses()).all()
    assert all(s.pressure_residual <= PRESET.pressure_tolerance for s in stats)


def test_a_50_m_s_jet_runs_in_more_substeps_and_a_tight_cap_refuses():
    """A 50 m/s jet must run: the CFL rule takes the substeps it needs (dx / 50 m/s each); with a
    cap below that it must refuse, naming the jet and the fix."""
    from physgaia_env.world import SimulationLimitError

    jet = Jet(centre_m=(0.0, 0.3, 0.0), direction=(1.0, 0.0, 0.0), radius_m=0.05, speed_m_s=50.0, stop_s=0.05)
    world = World(liquid_scene(jet=jet, duration_s=0.2), PRESET)
    world.reset(world.scene, 0)
    stats = run(world, 2)
    flip = world.family("flip").solver
    assert stats[0].substeps >= 50.0 * (1 / 24) / flip.dx
    assert np.isfinite(flip.positions()).all()
    world.reset(world.scene, 0)
    flip.max_substeps_per_frame = 5
    with pytest.raises(SimulationLimitError, match="jets' speed"):
        run(world, 1)


def test_divergence_error_names_the_liquid(tank):
    """Non-finite state never leaves the world: a NaN velocity is refused with the cause."""
    tank.reset(tank.scene, 0)
    flip = tank.family("flip").solver
    state = flip.get_state()
    state["v"][0] = np.nan
    flip.set_state(state)
    with pytest.raises(SimulationDivergedError, match="liquid"):
        run(tank, 1)


@pytest.mark.slow
def test_a_spinning_free_blob_keeps_its_angular_and_linear_momentum():
    """No gravity, a blob of water touching no wall, spinning rigidly at 2 rad/s about y (APIC's
    affine part starts at the rigid velocity gradient): over 0.25 s the particles' angular
    momentum about the centre stays within 5 % (3.1 % is lost at 16 cells: the transfers at the
    free surface, where splash particles carry no affine part, and the pressure's surface cells)
    and the linear momentum stays near zero."""
    world = World(liquid_scene(blob=True, gravity=(0.0, 0.0, 0.0)), PRESET)
    world.reset(world.scene, 0)
    flip = world.family("flip").solver
    omega = np.array([0.0, 2.0, 0.0])
    state = flip.get_state()
    centre = state["x"][state["alive"] > 0].astype(np.float64).mean(axis=0)
    r = state["x"].astype(np.float64) - centre
    state["v"] = np.cross(omega, r).astype(np.float32)
    cross = np.array([[0.0, -omega[2], omega[1]], [omega[2], 0.0, -omega[0]], [-omega[1], omega[0], 0.0]])
    state["C"] = np.broadcast_to(cross, state["C"].shape).astype(np.float32).copy()
    flip.set_state(state)

    def momenta():
        x, v = flip.positions().astype(np.float64), flip.velocities().astype(np.float64)
        return np.cross(x - centre, v).sum(axis=0), v.sum(axis=0)

    start, _ = momenta()
    run(world, 6)
    end, linear = momenta()
    assert abs(end[1] / start[1] - 1.0) < 0.05
    assert np.linalg.norm(linear) < 0.01 * abs(start[1]) / 0.3  # |P| << |L| / (blob radius)
