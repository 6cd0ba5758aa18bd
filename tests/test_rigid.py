"""MuJoCo rigid bodies against analytic expectations: free fall, resting contact, mass, Coulomb
sliding, poses that move the rest mesh and surface sample with MuJoCo's own geoms, bitwise state
round trips and clear errors."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from physgaia_env.geometry import (
    BowlShell,
    Box,
    Capsule,
    Cylinder,
    Ellipsoid,
    HalfSpace,
    Lathe,
    Sphere,
    Torus,
    Transformed,
    Union,
)
from physgaia_env.geometry.rotation import rotation_from_euler_deg
from physgaia_env.materials import RigidMaterial
from physgaia_env.scene import Collider, RigidBody
from physgaia_env.solvers.rigid import (
    DivergenceError,
    RigidSolver,
    make_rigid_model,
    quaternion_matrices,
    torus_capsule_count,
)

G = 9.81
DT = 0.002
GROUND = Collider("ground", HalfSpace((0.0, 1.0, 0.0), 0.0), friction=0.3)


def _model(bodies, colliders=(GROUND,), density=200.0, friction=0.3, gravity=(0.0, -G, 0.0), **kw):
    materials = {"wood": RigidMaterial(density_kg_m3=density, friction=friction)}
    return make_rigid_model(bodies, materials, colliders, gravity, timestep_s=DT, **kw)


def _box(name="box", half=0.1, at=(0.0, 0.5, 0.0), **kw):
    return RigidBody(name, Transformed(Box((half, half, half)), translation=at), "wood", **kw)


def test_free_fall_follows_g_t():
    """No contact: v = v0 - g t exactly (MuJoCo's semi-implicit Euler is exact for the velocity);
    the height is g t^2 / 2 below the start up to the scheme's first-order error g t dt / 2."""
    solver = RigidSolver(_model([_box(initial_velocity_m_s=(0.5, 0.0, 0.0))], colliders=()))
    steps = 250
    for _ in range(steps):
        solver.step(DT)
    t = steps * DT
    pose, vel = solver.poses()[0], solver.velocities()[0]
    assert vel[1] == pytest.approx(-G * t, rel=1e-12)
    assert pose[1] == pytest.approx(0.5 - 0.5 * G * t * t - 0.5 * G * t * DT, abs=1e-9)
    assert pose[0] == pytest.approx(0.5 * t, rel=1e-12)  # the horizontal motion is untouched
    assert solver.time_s == pytest.approx(t)


def test_box_dropped_on_the_ground_comes_to_rest_on_it():
    solver = RigidSolver(_model([_box(at=(0.0, 0.4, 0.0), initial_angular_velocity_rad_s=(0.0, 1.0, 0.0))]))
    for _ in range(int(1.5 / DT)):
        solver.step(DT)
    pose, stats = solver.poses()[0], solver.stats()
    assert pose[1] == pytest.approx(0.1, abs=2e-3)  # half its size, less MuJoCo's soft-contact sink
    assert stats.max_speed_m_s < 1e-3
    assert np.linalg.norm(solver.velocities()[0, 3:]) < 1e-2
    assert stats.contacts >= 4  # face on the plane: its corners
    up = quaternion_matrices(pose[None, 3:])[0] @ np.array([0.0, 1.0, 0.0])
    assert up[1] > 0.999  # it lies flat


@pytest.mark.parametrize("shape, volume", [
    (Box((0.1, 0.05, 0.2)), 8 * 0.1 * 0.05 * 0.2),
    (Sphere(0.07), 4 / 3 * math.pi * 0.07**3),
    (Ellipsoid((0.1, 0.05, 0.08)), 4 / 3 * math.pi * 0.1 * 0.05 * 0.08),
    (Cylinder(0.05, 0.12), math.pi * 0.05**2 * 0.24),
    (Capsule((0.0, 0.0, 0.0), (0.2, 0.0, 0.0), 0.04), math.pi * 0.04**2 * 0.2 + 4 / 3 * math.pi * 0.04**3),
    # a mesh geom (rounded box, convex): a Minkowski sum of the core box and a ball
    (Box((0.1, 0.1, 0.1), rounding=0.02),
     0.16**3 + 0.02 * 6 * 0.16**2 + math.pi * 0.02**2 * 3 * 0.16 + 4 / 3 * math.pi * 0.02**3),
])
def test_mass_is_density_times_volume(shape, volume):
    placed = Transformed(shape, translation=(0.3, 0.5, -0.2), rotation=rotation_from_euler_deg(10.0, 20.0, 30.0))
    model = _model([RigidBody("thing", placed, "wood")], colliders=())
    assert model.mass_kg[0] == pytest.approx(200.0 * volume, rel=0.01)


def test_union_and_offset_centre_of_mass():
    """A dumbbell of two spheres of different sizes: its COM lies between them, weighted by mass."""
    a, b = Transformed(Sphere(0.05), translation=(0.0, 0.5, 0.0)), Transformed(Sphere(0.1), translation=(0.4, 0.5, 0.0))
    model = _model([RigidBody("dumbbell", Union(a, b), "wood")], colliders=())
    expected = 0.4 * 0.1**3 / (0.05**3 + 0.1**3)
    assert model.com_rest_m[0] == pytest.approx([expected, 0.5, 0.0], abs=1e-9)
    # body-frame rest data is centred on it
    assert model.mesh_vertices_body_m[0].mean(0)[1] == pytest.approx(0.0, abs=1e-6)


CEREAL = Torus(0.035, 0.012)  # a cereal loop of the Cereal scene


def _drop_torus(at, colliders=(GROUND,), seconds=1.0, rotation=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))):
    body = RigidBody("loop", Transformed(CEREAL, translation=at, rotation=rotation), "wood")
    solver = RigidSolver(_model([body], colliders=colliders, density=1000.0))
    for _ in range(int(seconds / DT)):
        solver.step(DT)
    return solver


def test_torus_mass_and_inertia_are_the_solid_torus():
    """The capsule ring overlaps itself; the body still weighs rho 2 pi^2 R r^2 with the solid torus's
    inertia m (R^2 + 3/4 r^2) about its axis and m (R^2 / 2 + 5/8 r^2) across, also when tilted."""
    big_r, r = CEREAL.major_radius, CEREAL.minor_radius
    tilt = rotation_from_euler_deg(40.0, 10.0, 0.0)
    solver = RigidSolver(_model([RigidBody("loop", Transformed(CEREAL, (0.1, 0.5, 0.0), tilt), "wood")],
                                colliders=(), density=1000.0))
    mass = 1000.0 * 2 * math.pi**2 * big_r * r**2
    assert solver.model.mass_kg[0] == pytest.approx(mass, rel=0.01)
    assert solver.model.com_rest_m[0] == pytest.approx([0.1, 0.5, 0.0], abs=1e-9)
    axis, across = mass * (big_r**2 + 0.75 * r**2), mass * (0.5 * big_r**2 + 0.625 * r**2)
    expected = np.asarray(tilt) @ np.diag([across, axis, across]) @ np.asarray(tilt).T
    assert np.allclose(solver._inertia_body[0], expected, rtol=0.0, atol=0.01 * across)
    assert torus_capsule_count(big_r, r) == 13
    geoms = solver._mj.body_geomnum[solver._body[0]]
    assert geoms == 14  # 13 capsules for contact and one non-colliding box carrying the mass


def test_torus_dropped_flat_rests_on_its_tube():
    solver = _drop_torus((0.0, 0.1, 0.0))
    pose = solver.poses()[0]
    assert pose[1] == pytest.approx(CEREAL.minor_radius, abs=2e-3)
    assert solver.stats().max_speed_m_s < 1e-3
    up = quaternion_matrices(pose[None, 3:])[0] @ np.array([0.0, 1.0, 0.0])
    assert up[1] > 0.999


def test_torus_falls_over_a_peg_through_its_hole():
    """A peg thinner than the hole (radius 1 cm < R - r = 2.3 cm, 12 cm tall) threads the loop, which
    lands on the ground around it; a convex hull would have stopped it on the peg's top."""
    peg = Collider("peg", Transformed(Cylinder(0.01, 0.06), translation=(0.0, 0.06, 0.0)), friction=0.3)
    solver = _drop_torus((0.003, 0.2, 0.0), colliders=(GROUND, peg))
    pose = solver.poses()[0]
    assert pose[1] == pytest.approx(CEREAL.minor_radius, abs=3e-3)
    assert np.hypot(pose[0], pose[2]) < CEREAL.major_radius - CEREAL.minor_radius - 0.01 + 1e-3  # around the peg


def test_static_torus_collider_holds_a_ball_in_its_hole():
    """A ball wider than the hole settles into a static ring at sqrt((s + r)^2 - R^2) above its plane,
    within the capsule ring's chord error; a filled hull would hold it at the tube's top, s + r."""
    s = 0.05
    ring = Collider("ring", Transformed(Torus(0.04, 0.012), translation=(0.0, 0.1, 0.0)), friction=0.3)
    solver = RigidSolver(_model([RigidBody("ball", Transformed(Sphere(s), (0.0, 0.25, 0.0)), "wood")],
                                colliders=(GROUND, ring)))
    for _ in range(int(1.0 / DT)):
        solver.step(DT)
    height = solver.poses()[0, 1] - 0.1
    assert height == pytest.approx(math.sqrt((s + 0.012) ** 2 - 0.04**2), abs=1.5e-3)


BOWL = Collider("bowl", Transformed(BowlShell(0.2, 0.02, 0.1), translation=(0.0, 0.2, 0.0)), friction=0.3)
BASIN_PROFILE = ((0.0, 0.0), (0.3, 0.0), (0.3, 0.15), (0.25, 0.15), (0.25, 0.02), (0.0, 0.02))


def test_ball_falls_into_a_static_bowl():
    """A bowl collides as convex tiles of its wall, not as its filled hull: a ball dropped into it
    rests on the bottom inside (centre 0.2 - 0.18 + 0.05 m up), not on a lid at the rim (0.36 m)."""
    ball = RigidBody("ball", Transformed(Sphere(0.05), (0.01, 0.5, 0.0)), "wood")
    solver = RigidSolver(_model([ball], colliders=(GROUND, BOWL)))
    for _ in range(int(1.5 / DT)):
        solver.step(DT)
    pose = solver.poses()[0]
    assert pose[1] == pytest.approx(0.2 - 0.18 + 0.05, abs=4e-3)  # within the tiles' sag
    assert np.hypot(pose[0], pose[2]) < 5e-3 and solver.stats().max_speed_m_s < 1e-2


def test_cereal_tori_sink_into_a_bowl():
    bodies = [RigidBody(f"loop{i}", Transformed(CEREAL, (0.02 * i - 0.02, 0.45 + 0.05 * i, 0.01 * i),
                                                rotation_from_euler_deg(30.0 * i, 0.0, 20.0)), "wood")
              for i in range(3)]
    solver = RigidSolver(_model(bodies, colliders=(GROUND, BOWL), density=1000.0))
    for _ in range(int(1.5 / DT)):
        solver.step(DT)
    pose = solver.poses()
    assert np.all(pose[:, 1] < 0.2 - 0.05)  # down in the bowl, well below its rim (0.31 m)
    assert np.all(np.hypot(pose[:, 0], pose[:, 2]) < 0.18)


def test_box_falls_into_a_lathe_basin_and_lathe_mass():
    """A basin turned from an L-shaped profile (floor and wall) holds a box on its floor; as a body,
    its mass is density x its Pappus volume 2 pi sum(A r_centroid) within the tiles' chords (2 %)."""
    basin = Collider("basin", Lathe(BASIN_PROFILE), friction=0.3)
    solver = RigidSolver(_model([_box(half=0.05, at=(0.02, 0.4, 0.0))], colliders=(basin,)))
    for _ in range(int(1.0 / DT)):
        solver.step(DT)
    assert solver.poses()[0, 1] == pytest.approx(0.02 + 0.05, abs=2e-3)
    volume = 2 * math.pi * (0.3 * 0.02 * 0.15 + 0.05 * 0.13 * 0.275)  # floor disc and wall ring
    model = _model([RigidBody("cup", Transformed(Lathe(BASIN_PROFILE), (0.0, 0.5, 0.0)), "wood")], colliders=())
    assert model.mass_kg[0] == pytest.approx(200.0 * volume, rel=0.02)


def test_rest_mesh_and_surface_points_move_with_the_pose():
    """A box thrown spinning through zero gravity: the surface sample and the rest mesh, moved by
    the reported pose, lie on the surface of MuJoCo's own box geom (its frame from MuJoCo's
    kinematics), so pose convention, COM and axes agree with the simulation."""
    body = RigidBody("box", Transformed(Box((0.1, 0.05, 0.15)), translation=(0.2, 0.5, 0.1),
                                        rotation=rotation_from_euler_deg(0.0, 30.0, 0.0)), "wood",
                     initial_velocity_m_s=(1.0, 0.5, 0.0), initial_angular_velocity_rad_s=(2.0, 5.0, -1.0))
    model = _model([body], colliders=(), gravity=(0.0, 0.0, 0.0))
    solver = RigidSolver(model)
    for _ in range(200):
        solver.step(DT)
    points = solver.surface_points().astype(np.float64)
    assert points.shape == (len(model.surface_points_body_m), 3)
    mj, data = solver._mj, solver._data
    mujoco.mj_forward(mj, data)
    geom = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_GEOM, "body_box_0")
    local = (points - data.geom_xpos[geom]) @ data.geom_xmat[geom].reshape(3, 3)
    box = Box((0.1, 0.05, 0.15))
    assert np.abs(box.sdf(local)).max() < 1e-5
    frame = data.geom_xmat[geom].reshape(3, 3)
    mesh_local = (solver.mesh_vertices(0).astype(np.float64) - data.geom_xpos[geom]) @ frame
    assert np.abs(box.sdf(mesh_local)).max() < 1e-5
    assert not np.allclose(points, body.shape.mesh(4)[0].mean(0))  # it did move
    # the points are spread over the whole surface (area-weighted sample), and fixed
    assert np.ptp(model.surface_points_body_m, axis=0) == pytest.approx([0.2 * 0.866 + 0.3 * 0.5,
                                                                         0.1, 0.3 * 0.866 + 0.2 * 0.5], rel=0.1)
    assert np.array_equal(_model([body], colliders=(), gravity=(0.0, 0.0, 0.0)).surface_points_body_m,
                          model.surface_points_body_m)


def test_state_round_trip_continues_bitwise():
    """Two boxes tumbling onto the ground and each other, with an applied wrench."""
    bodies = [_box("a", at=(0.0, 0.3, 0.0), initial_angular_velocity_rad_s=(3.0, 0.0, 1.0)),
              _box("b", half=0.05, at=(0.05, 0.6, 0.02), initial_velocity_m_s=(0.0, -1.0, 0.0))]
    solver = RigidSolver(_model(bodies))
    wrench = np.array([[0.5, 0.0, 0.0, 0.0, 0.01, 0.0], [0.0, 0.0, -0.2, 0.0, 0.0, 0.0]])

    def run(n):
        out = []
        for _ in range(n):
            solver.step(DT, wrench)
            out.append(np.concatenate([solver.poses().ravel(), solver.velocities().ravel()]))
        return out

    run(150)
    saved = solver.get_state()
    tail = run(150)
    assert solver.stats().contacts > 0
    solver.set_state(saved)
    again = run(150)
    assert all(np.array_equal(a, b) for a, b in zip(tail, again))
    solver.reset()
    first = run(300)
    assert np.array_equal(first[-1], tail[-1])


def test_sliding_box_decelerates_with_mu_g():
    """Coulomb: a box sliding on the ground slows at mu g (mu 0.3 for both, 2.943 m/s^2)."""
    mu = 0.3
    solver = RigidSolver(_model([_box(at=(0.0, 0.0995, 0.0), initial_velocity_m_s=(2.0, 0.0, 0.0))], friction=mu))
    for _ in range(25):  # settle the contact
        solver.step(DT)
    v0, t0 = solver.velocities()[0, 0], solver.time_s
    for _ in range(150):
        solver.step(DT)
    decel = (v0 - solver.velocities()[0, 0]) / (solver.time_s - t0)
    assert decel == pytest.approx(mu * G, rel=0.03)  # 0.982 mu g: MuJoCo's soft friction cone
    for _ in range(400):  # it stops (2 / 2.943 = 0.68 s) and stays
        solver.step(DT)
    assert abs(solver.velocities()[0, 0]) < 1e-3


def test_substep_rule_and_errors(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warnings to MUJOCO_LOG.TXT in the working directory
    model = _model([_box()])
    solver = RigidSolver(model)
    assert solver.substeps_for_frame(1 / 24) == (math.ceil(1 / 24 / DT), "timestep")
    solver.reset(np.array([[50.0, 0.0, 0.0, 0.0, 0.0, 0.0]]))
    n, term = solver.substeps_for_frame(1 / 24)
    assert term == "motion" and n == math.ceil(1 / 24 * 50.0 / (0.5 * 0.1))
    assert solver.stable_substeps(1 / 24) == n
    with pytest.raises(DivergenceError, match="'box'.*substep"):
        solver.reset()
        solver.step(DT, np.array([[0.0, 1e30, 0.0, 0.0, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="timestep_s"):
        _model([_box()], contact_time_constant_s=0.002)
    with pytest.raises(ValueError, match="unbounded"):
        _model([RigidBody("floor", HalfSpace((0.0, 1.0, 0.0)), "wood")])
    with pytest.raises(ValueError, match="RigidMaterial named 'steel'"):
        make_rigid_model([RigidBody("x", Sphere(0.1), "steel")], {}, (), (0, -G, 0), timestep_s=DT)
    with pytest.raises(ValueError, match="shape"):
        solver.step(DT, np.zeros((2, 6)))
    with pytest.raises(ValueError, match="different set of rigid bodies"):
        solver.set_state({"mujoco": np.zeros(3)})
