"""Two-way cloth / MuJoCo coupling: a box resting on a held cloth is carried by its weight, the
exchanged impulses are equal and opposite (momentum of the pair conserved), a box thrown onto
the cloth does not tunnel, and runs and continued runs are bitwise identical.

A 16 x 16 cloth (draft-like resolution) and one 0.2 m box keep each test to seconds.
"""

from __future__ import annotations

import numpy as np
import pytest

from physgaia_env.geometry import Box, Transformed
from physgaia_env.materials import RigidMaterial
from physgaia_env.scene import RigidBody
from physgaia_env.solvers.cloth_mesh import grid_cloth
from physgaia_env.solvers.cloth_rigid import ClothRigidCoupling
from physgaia_env.solvers.rigid import RigidSolver, make_rigid_model, quaternion_matrices
from physgaia_env.solvers.xpbd import XPBDClothSolver, make_cloth_model

G = 9.81
FPS = 24
N, SIZE, HEIGHT, HALF = 16, 0.8, 0.5, 0.1
NO_AIR = dict(drag_normal=0.0, drag_tangent=0.0, lift=0.0)


def _pair(*, density=25.0, box_at=(0.0, HEIGHT + HALF + 0.006, 0.0), box_velocity=(0.0, 0.0, 0.0), held=True,
          gravity=(0.0, -G, 0.0), parallel=False, **cloth_kw):
    """The cloth (held along its 4 edges) at y = HEIGHT and a box of side 2 HALF above it."""
    vertices, tris = grid_cloth(N, N, SIZE, SIZE, origin=(-SIZE / 2, HEIGHT, -SIZE / 2))
    ij = np.arange(N * N).reshape(N, N)
    pins = np.unique(np.concatenate([ij[0], ij[-1], ij[:, 0], ij[:, -1]])) if held else ()
    box = RigidBody("box", Transformed(Box((HALF, HALF, HALF)), translation=box_at), "wood",
                    initial_velocity_m_s=box_velocity)
    rigid = make_rigid_model([box], {"wood": RigidMaterial(density_kg_m3=density, friction=0.5)}, (), gravity,
                             timestep_s=0.002)
    params = dict(pin_ids=pins, stretch_stiffness_n=1e2, areal_density_kg_m2=1.0, gravity_m_s2=gravity,
                  stretch_damping_ratio=20.0, bend_damping_ratio=0.1, **NO_AIR)
    params.update(cloth_kw)
    cloth = make_cloth_model(vertices, tris, rigid_colliders=rigid, **params)
    return ClothRigidCoupling(XPBDClothSolver(cloth, parallel=parallel), RigidSolver(rigid))


def _box_sdf(pair, points):
    pose = pair.rigid.poses()[0]
    local = (np.asarray(points, np.float64) - pose[:3]) @ quaternion_matrices(pose[None, 3:])[0]
    return Box((HALF, HALF, HALF)).sdf(local)


def test_box_resting_on_a_held_cloth_sags_it_and_is_carried_by_its_weight():
    """Set on the cloth, the box sinks until the cloth's tension carries it: at rest the support
    force the cloth exerts (mean over the last 8 frames' substeps) equals the box's weight within
    1 % (measured 0.1 %), and a box twice as heavy sags the cloth further. The cloth is heavily
    damped (stretch damping ratio 20) so that the trampoline comes to rest within 2 s."""
    sags = []
    for density in (25.0, 50.0):
        pair = _pair(density=density)
        weight = pair.rigid.model.mass_kg[0] * G
        support = []
        for frame in range(48):
            pair.advance(1.0 / FPS, 60)
            if frame >= 40:
                support.append(pair.frame_mean_contact_wrench[0])
        support = np.mean(support, axis=0)
        assert support[1] == pytest.approx(weight, rel=0.01)
        assert np.abs(support[[0, 2]]).max() < 0.01 * weight  # straight up
        assert np.abs(support[3:]).max() < 1e-3 * weight * HALF  # no torque about the COM
        assert pair.rigid.stats().max_speed_m_s < 5e-3  # at rest
        box_y = pair.rigid.poses()[0, 1]
        centre = pair.cloth.positions()[(N // 2) * N + N // 2]
        assert box_y - HALF - centre[1] == pytest.approx(pair.cloth.model.thickness_m, abs=3e-3)  # on the cloth
        sags.append(HEIGHT - box_y + HALF)
    assert sags[0] > 0.02 and sags[1] > sags[0] + 0.01


def test_exchanged_impulses_are_equal_and_opposite():
    """Zero gravity, a free cloth thrown up into a box, off its centre (so it also spins): each
    substep the cloth's momentum changes by -W dt (W the wrench it reports on the box), and in
    the next substep the box's by +W dt; the pair's momentum, with the impulse in flight, stays
    what it was."""
    pair = _pair(box_at=(0.1, HEIGHT + HALF + 0.02, 0.05), held=False, gravity=(0.0, 0.0, 0.0), density=100.0,
                 stretch_stiffness_n=1e4, stretch_damping_ratio=0.1)
    cloth, rigid = pair.cloth, pair.rigid
    v0 = np.tile(np.float32([0.0, 1.5, 0.0]), (N * N, 1))
    pair.reset(cloth_velocities=v0)
    mass = cloth.model.vertex_mass_kg.astype(np.float64)
    box_mass = rigid.model.mass_kg[0]

    def cloth_momentum():
        return (mass[:, None] * cloth.velocities()).sum(0)

    p0 = cloth_momentum() + box_mass * rigid.velocities()[0, :3]
    n_sub, dt = 40, 1.0 / FPS / 40
    exchanged = 0.0
    wrench = np.zeros((1, 6))
    for _ in range(6):
        cloth.begin_frame(1.0 / FPS, n_sub)
        for s in range(n_sub):
            box_before = box_mass * rigid.velocities()[0, :3]
            rigid.step(dt, wrench)
            assert box_mass * rigid.velocities()[0, :3] - box_before == pytest.approx(wrench[0, :3] * dt, abs=1e-12)
            cloth.set_rigid_state(rigid.poses(), rigid.velocities())
            before = cloth_momentum()
            cloth.substep(s)
            wrench = cloth.rigid_contact_wrench()
            impulse = wrench[0, :3] * dt
            assert np.abs(cloth_momentum() - before + impulse).max() < 1e-4 * np.abs(p0).max() + 1e-3 * np.abs(
                impulse).max()
            exchanged += np.linalg.norm(impulse)
        cloth.end_frame()
    total = cloth_momentum() + box_mass * rigid.velocities()[0, :3] + wrench[0, :3] * dt
    assert exchanged > 0.25 * np.abs(p0).max()  # the box stopped a good part of the cloth (0.49 of it)
    assert total == pytest.approx(p0, abs=1e-3 * np.abs(p0).max())
    assert np.linalg.norm(rigid.velocities()[0, 3:]) > 0.05  # hit off-centre, it spins
    # angular momentum about the origin (0 at the start): the torques balance too, to the
    # position-based contact's O(dt) (measured 1 % of what the box took)
    x, v = cloth.positions().astype(np.float64), cloth.velocities().astype(np.float64)
    spin_box = np.asarray(rigid.stats().angular_momentum_kg_m2_s)
    in_flight = (np.cross(rigid.poses()[0, :3], wrench[0, :3]) + wrench[0, 3:]) * dt
    angular = (mass[:, None] * np.cross(x, v)).sum(0) + spin_box + in_flight
    assert np.linalg.norm(angular) < 0.03 * np.linalg.norm(spin_box)


def test_a_box_on_a_light_hard_cloth_does_not_gain_energy_from_the_substep_rule():
    """A 1.6 kg box set on a 64 g cloth (stretch 1e3 N: hard at these substeps, so the cloth
    stretches by its Gauss-Seidel residual, which shrinks with the substep): it bounces on the
    trampoline, but never above where it started. Before substep counts were kept from falling
    within an episode, the count rose and fell with the bounce and pumped the box 1.2 m up."""
    pair = _pair(density=200.0, areal_density_kg_m2=0.1, stretch_stiffness_n=1e3, stretch_damping_ratio=0.1)
    start = pair.rigid.poses()[0, 1]
    counts = []
    for _ in range(48):
        stats, _ = pair.advance(1.0 / FPS)
        counts.append(stats.substeps)
        assert pair.rigid.poses()[0, 1] < start + 0.01
    assert counts == sorted(counts) and len(set(counts)) <= 3  # rises only, to powers of two
    assert all(c & (c - 1) == 0 for c in set(counts) - {counts[0]})


def test_box_thrown_onto_the_cloth_does_not_tunnel():
    """A box thrown down at 3 m/s (the Basin's speeds) onto the held cloth: at no frame is a
    vertex inside the box, and the box ends resting on the cloth, above it."""
    pair = _pair(box_at=(0.0, HEIGHT + HALF + 0.1, 0.0), box_velocity=(0.0, -3.0, 0.0), density=25.0)
    substeps = []
    for _ in range(24):
        stats, _ = pair.advance(1.0 / FPS)
        substeps.append(stats.substeps)
        assert _box_sdf(pair, pair.cloth.positions()).min() > 0.0, "a cloth vertex is inside the box"
    centre = pair.cloth.positions()[(N // 2) * N + N // 2]
    assert pair.rigid.poses()[0, 1] - HALF > centre[1]
    assert stats.rigid_contacts > 4
    assert max(substeps) >= 3.0 / FPS / (0.5 * pair.cloth.model.thickness_m)  # the rule saw the box's speed


def test_coupled_runs_and_continued_runs_are_bitwise_identical():
    pair = _pair(box_at=(0.05, HEIGHT + HALF + 0.05, 0.0), box_velocity=(0.5, -1.0, 0.0))
    pair.set_applied_wrench([[0.0, 0.0, 0.2, 0.0, 0.01, 0.0]])

    def run(frames):
        out = []
        for _ in range(frames):
            pair.advance(1.0 / FPS)
            out.append(np.concatenate([pair.cloth.positions().ravel(), pair.rigid.poses().ravel()]))
        return out

    first = run(6)
    saved = pair.get_state()
    tail = run(4)
    pair.set_state(saved)
    again = run(4)
    assert all(np.array_equal(a, b) for a, b in zip(tail, again))
    # a fresh pair, its cloth projected colour by colour in parallel: the same bits
    other = _pair(box_at=(0.05, HEIGHT + HALF + 0.05, 0.0), box_velocity=(0.5, -1.0, 0.0), parallel=True)
    other.set_applied_wrench([[0.0, 0.0, 0.2, 0.0, 0.01, 0.0]])
    for _ in range(10):
        other.advance(1.0 / FPS)
    assert np.array_equal(np.concatenate([other.cloth.positions().ravel(), other.rigid.poses().ravel()]), tail[-1])
    assert not np.array_equal(first[0], tail[-1])
    with pytest.raises(ValueError, match="rigid_colliders"):
        ClothRigidCoupling(XPBDClothSolver(make_cloth_model(*grid_cloth(4, 4, 0.3, 0.3), **NO_AIR)), pair.rigid)
    box = RigidBody("box", Box((HALF, HALF, HALF)), "wood")
    tight = make_rigid_model([box], {"wood": RigidMaterial()}, (), (0.0, -G, 0.0), timestep_s=0.002, sdf_margin_m=0.0)
    with pytest.raises(ValueError, match="raise sdf_margin_m"):  # the grid must cover the cloth's thickness
        make_cloth_model(*grid_cloth(4, 4, 0.3, 0.3), rigid_colliders=tight, thickness_m=0.01, **NO_AIR)
