"""XPBD cloth solver against analytic expectations (statics, hanging-chain period, free fall,
contact with a box, friction), determinism, and the extreme sweep of stiffness, damping and wind.

Meshes are tiny so that the file runs in well under a minute on two loaded cores; each test builds
one solver (one compilation) and reuses it through `reset` / `set_physics`.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation
from scipy.special import j0

from physgaia_env.geometry import Box, HalfSpace, Transformed
from physgaia_env.solvers.cloth_mesh import (
    ClothMeshError,
    bending_stencils,
    dihedral_angle,
    grid_cloth,
    isometric_bending_coefficients,
    tube_cloth,
)
from physgaia_env.solvers.xpbd import (
    DivergenceError,
    StaticCollider,
    SubstepLimitError,
    WindField,
    XPBDClothSolver,
    make_cloth_model,
)

G = 9.81
FPS = 24
NO_AIR = dict(drag_normal=0.0, drag_tangent=0.0, lift=0.0)


def test_hanging_triangle_static_extension_matches_load_over_stiffness():
    """One triangle hung from its two top corners (half-width a, height b): each slanted edge is a
    bar of axial stiffness k, so at rest its tension T = k (l / L - 1) balances the free corner's
    weight, 2 T b' / l = m g with l = sqrt(a^2 + b'^2) (solved exactly for b'; to first order
    the corner sinks by m g L^3 / (2 k b^2))."""
    a, b, rho, k = 0.1, 0.1, 1.0, 2.0
    vertices = np.array([[-a, 1.0, 0.0], [a, 1.0, 0.0], [0.0, 1.0 - b, 0.0]])
    model = make_cloth_model(vertices, np.array([[0, 2, 1]]), areal_density_kg_m2=rho, stretch_stiffness_n=k,
                             stretch_damping_ratio=0.5, bend_damping_ratio=0.0, pin_ids=[0, 1],
                             attachments=False, **NO_AIR)
    solver = XPBDClothSolver(model, min_substeps=40)
    for _ in range(2 * FPS):  # 2 s: the damped oscillation has died out
        stats = solver.advance(1.0 / FPS)
    m = rho * a * b / 3.0  # the free vertex's lumped mass: a third of the triangle's area a b
    L = math.hypot(a, b)

    def imbalance(depth):
        length = math.hypot(a, depth)
        return 2.0 * k * (length / L - 1.0) * depth / length - m * G

    depth = brentq(imbalance, b, 2.0 * b)
    strain = math.hypot(a, depth) / L - 1.0
    dy = (1.0 - b) - float(solver.positions()[2, 1])
    assert depth - b == pytest.approx(m * G * L**3 / (2.0 * k * b**2), rel=0.03)  # the linear estimate
    assert dy == pytest.approx(depth - b, rel=0.005)
    assert stats.max_strain == pytest.approx(strain, rel=0.005)  # the two loaded edges
    assert stats.kinetic_energy_j < 1e-10


def _strip(rows: int, length: float, width: float, **kw):
    """A vertical strip hanging along -y from y = 2, pinned along its top row."""
    vertices, tris = grid_cloth(rows, 3, length, width, origin=(0.0, 2.0, 0.0), axis_u=(0.0, -1.0, 0.0),
                                axis_v=(1.0, 0.0, 0.0))
    return vertices, tris, make_cloth_model(vertices, tris, pin_ids=[0, 1, 2], **kw)


def test_hanging_strip_swings_with_the_hanging_chain_period():
    """An inextensible strip (stretch 1e10, negligible bending) started in the first mode of a
    hanging chain, u(z) ~ J0(2.405 sqrt(z / L)) with z the height above the free end, swings out
    of its plane with omega_1 = 1.2024 sqrt(g / L): T = 1.67 s at L = 1 m."""
    length = 1.0
    vertices, tris, model = _strip(31, length, 0.1, stretch_stiffness_n=1e10, bend_stiffness_nm=1e-7,
                                   stretch_damping_ratio=0.0, bend_damping_ratio=0.0, **NO_AIR)
    z = vertices[:, 1] - (2.0 - length)  # height above the free end
    start = vertices.copy()
    start[:, 2] = 0.02 * j0(2.4048 * np.sqrt(z / length))
    start[:3, 2] = 0.0  # pinned row
    solver = XPBDClothSolver(model, min_substeps=40)
    solver.reset(positions=start)
    mass = model.vertex_mass_kg.astype(np.float64)
    times, swing = [], []
    for frame in range(int(2.3 * FPS)):
        solver.advance(1.0 / FPS)
        times.append((frame + 1) / FPS)
        swing.append(float((mass * solver.positions()[:, 2]).sum() / mass.sum()))
    swing = np.array(swing)
    # downward zero crossings, linearly interpolated
    idx = np.nonzero((swing[:-1] > 0) & (swing[1:] <= 0))[0]
    crossings = [times[i] + (times[i + 1] - times[i]) * swing[i] / (swing[i] - swing[i + 1]) for i in idx]
    assert len(crossings) >= 2
    period = crossings[1] - crossings[0]
    expected = 2.0 * math.pi / (1.2024 * math.sqrt(G / length))
    assert period == pytest.approx(expected, rel=0.03)


def test_free_fall_keeps_momentum_and_follows_g_t():
    """No pins, colliders or air: internal constraints exchange no net momentum, so the total
    momentum grows by M g t exactly (to float32 rounding), whatever the cloth does inside."""
    vertices, tris = grid_cloth(8, 8, 0.5, 0.5, origin=(0.0, 3.0, 0.0))
    rng = np.random.default_rng(3)
    model = make_cloth_model(vertices, tris, stretch_stiffness_n=1e4, bend_stiffness_nm=1e-3, **NO_AIR)
    solver = XPBDClothSolver(model, min_substeps=20)
    v0 = rng.normal(0.0, 0.3, vertices.shape).astype(np.float32)
    solver.reset(positions=vertices + rng.normal(0.0, 0.005, vertices.shape).astype(np.float32), velocities=v0)
    mass = model.vertex_mass_kg.astype(np.float64)
    p0 = (mass[:, None] * v0.astype(np.float64)).sum(0)
    frames = 12
    for _ in range(frames):
        stats = solver.advance(1.0 / FPS)
    t = frames / FPS
    expected = p0 + mass.sum() * np.array([0.0, -G, 0.0]) * t
    assert np.allclose(stats.momentum_kg_m_s, expected, rtol=0, atol=2e-5 * mass.sum() * G * t)
    com_v = np.asarray(stats.momentum_kg_m_s) / mass.sum()
    assert com_v[1] == pytest.approx(p0[1] / mass.sum() - G * t, rel=1e-4)


def _box_drop_model(**kw):
    box = Transformed(Box((0.15, 0.15, 0.15)), translation=(0.0, 0.5, 0.0))
    vertices, tris = grid_cloth(17, 17, 0.8, 0.8, origin=(-0.4, 1.0, -0.4))
    colliders = (StaticCollider(box, friction=0.5), StaticCollider(HalfSpace((0.0, 1.0, 0.0), 0.0), friction=0.5))
    params = dict(colliders=colliders, thickness_m=0.01, collider_dx_m=0.02, **NO_AIR)
    params.update(kw)
    return box, vertices, make_cloth_model(vertices, tris, **params)


def test_the_block_sparse_collider_grid_gives_the_dense_grids_bits(monkeypatch):
    """The static-collider grid keeps only the blocks near or inside the box; a sheet thrown onto it
    moves bit for bit as with one block holding the whole grid (dense storage)."""
    import physgaia_env.solvers.xpbd as xpbd

    _, vertices, sparse = _box_drop_model()
    blocks = np.prod(sparse.collider_block_index.shape)
    assert sparse.collider_sdf_m.shape[1:] == (xpbd.COLLIDER_BLOCK,) * 3
    assert 1 < sparse.collider_sdf_m.shape[0] < blocks  # the far block and the blocks near or in the box, not all
    monkeypatch.setattr(xpbd, "COLLIDER_BLOCK", max(sparse.collider_grid_shape))
    _, _, dense = _box_drop_model()
    assert dense.collider_sdf_m.shape[0] == 2 and dense.collider_grid_shape == sparse.collider_grid_shape
    runs = []
    for model in (sparse, dense):
        solver = XPBDClothSolver(model)
        solver.reset(velocities=np.tile(np.float32([0.0, -8.0, 0.0]), (len(vertices), 1)))
        for _ in range(12):
            stats = solver.advance(1.0 / FPS)
        assert stats.collider_contacts > 0  # the sheet lies on the box
        runs.append(solver.positions())
    assert np.array_equal(runs[0], runs[1])


@pytest.mark.parametrize("drop_speed", [0.0, 8.0])
def test_cloth_dropped_on_a_box_does_not_tunnel_and_rests_on_it(drop_speed):
    """A sheet dropped on a box (top face at y = 0.65, floating 0.35 m above the ground): at every
    frame no vertex is inside the box, and the centre vertex, which lands on the top face, is
    never below it while over it. Dropped from rest (2.6 m/s at impact) the sheet ends draped,
    resting on the top face (centre at the face + thickness), its corners still swinging a little
    (kinetic energy under 2 % of what the fall released); thrown at
    8 m/s it may slide off, but not through."""
    box, vertices, model = _box_drop_model(stretch_damping_ratio=0.01, bend_damping_ratio=0.1)
    solver = XPBDClothSolver(model)
    solver.reset(velocities=np.tile(np.float32([0.0, -drop_speed, 0.0]), (len(vertices), 1)))
    centre = len(vertices) // 2  # vertex (8, 8)
    for _ in range(int(1.5 * FPS)):
        stats = solver.advance(1.0 / FPS)
        x = solver.positions()
        assert box.sdf(x).min() > 0.0, "a vertex entered the box"
        over_top = abs(x[centre, 0]) < 0.14 and abs(x[centre, 2]) < 0.14
        assert not (over_top and x[centre, 1] < 0.65), "the centre went through the box's top face"
        assert x[:, 1].min() > 0.0  # nor through the ground
    if drop_speed == 0.0:
        assert x[centre, 1] == pytest.approx(0.65 + model.thickness_m, abs=0.004)
        assert stats.collider_contacts > 20
        assert stats.kinetic_energy_j < 0.02 * stats.mass_kg * G * 0.35  # of the energy the 0.35 m fall released


def test_friction_holds_cloth_on_a_gentle_slope_and_lets_it_slide_on_a_steep_one():
    """Coulomb: a cloth lying on a slope of angle theta stays put if mu > tan(theta), slides with
    acceleration g (sin theta - mu cos theta) otherwise."""
    theta = math.radians(20.0)
    normal = (-math.sin(theta), math.cos(theta), 0.0)
    down_slope = np.array([-math.cos(theta), -math.sin(theta), 0.0])
    vertices, tris = grid_cloth(6, 6, 0.2, 0.2, origin=(0.0, 0.0, 0.0), axis_u=(math.cos(theta), math.sin(theta), 0.0))
    thickness = 0.005
    vertices = vertices + np.float32(thickness) * np.float32(normal)

    def slide(mu):
        plane = StaticCollider(HalfSpace(normal, 0.0), friction=mu)
        model = make_cloth_model(vertices, tris, colliders=(plane,), thickness_m=thickness, **NO_AIR)
        solver = XPBDClothSolver(model, min_substeps=20)
        t = 0.5
        for _ in range(int(t * FPS)):
            solver.advance(1.0 / FPS)
        return float(((solver.positions() - vertices).mean(0)) @ down_slope), t

    held, _ = slide(0.5)  # tan 20 deg = 0.36 < 0.5
    assert abs(held) < 1e-4
    mu = 0.1
    moved, t = slide(mu)
    expected = 0.5 * G * (math.sin(theta) - mu * math.cos(theta)) * t**2
    assert moved == pytest.approx(expected, rel=0.05)


def test_self_contact_keeps_a_collapsing_tube_two_layers_thick():
    """A limp tube lying on the ground collapses under its weight. With self-contact its top
    layer comes to rest on the bottom one (one thickness above it, two above the ground); without,
    it falls through to the ground. Exercises dihedral bending (the tube's rest angles) too, and
    the bitwise repeatability of the contact gather."""
    h = 0.008
    radius = 0.1
    vertices, tris = tube_cloth(16, 6, radius, 0.4, centre=(0.0, radius + h, 0.0), axis=0)
    top = vertices[:, 1] > radius + h + 0.5 * radius  # the upper arc

    def collapse(self_collision):
        model = make_cloth_model(vertices, tris, bend_stiffness_nm=1e-6, thickness_m=h, friction=0.3,
                                 colliders=(StaticCollider(HalfSpace((0.0, 1.0, 0.0), 0.0)),),
                                 self_collision=self_collision, stretch_damping_ratio=0.01, bend_damping_ratio=0.1,
                                 **NO_AIR)
        solver = XPBDClothSolver(model)
        for _ in range(FPS):
            stats = solver.advance(1.0 / FPS)
        return solver.positions(), stats

    x, stats = collapse(True)
    assert stats.self_contact_pairs > 0
    assert np.array_equal(collapse(True)[0], x)  # contact gathered in a fixed order: bitwise repeatable
    assert np.percentile(x[top, 1], 90) < 3.0 * h  # it did collapse
    assert x[top, 1].min() > 1.5 * h  # on the bottom layer, not through it
    x_through, _ = collapse(False)
    assert x_through[top, 1].min() < 1.2 * h  # the control: without self-contact it falls through


def test_isometric_bending_measures_the_dihedral_angle():
    """On an irregular flat mesh, C = sum_i K_i x_i of every interior edge vanishes at rest (also
    after a rigid motion) and, when one wing turns about the hinge by a small angle, |C| equals
    that angle, the dihedral constraint's C: so both bending models share the stiffness' units."""
    rng = np.random.default_rng(5)
    vertices, tris = grid_cloth(6, 5, 0.5, 0.4)
    vertices = vertices + rng.uniform(-0.02, 0.02, vertices.shape).astype(np.float32) * np.float32([1, 0, 1])
    stencils, rest = bending_stencils(vertices, tris)
    assert np.abs(rest).max() < 1e-6  # flat
    weights = isometric_bending_coefficients(vertices, stencils)
    x = vertices.astype(np.float64)
    rotation = Rotation.from_euler("xyz", [0.3, -1.1, 0.7]).as_matrix()
    assert np.abs(np.einsum("bi,bij->bj", weights, (x @ rotation.T + 2.0)[stencils])).max() < 1e-5
    for k, s in enumerate(stencils):
        e0, e1 = x[s[2]], x[s[3]]
        axis = (e1 - e0) / np.linalg.norm(e1 - e0)
        for wing, angle in ((0, 0.02), (1, -0.03)):
            bent = x.copy()
            bent[s[wing]] = e0 + Rotation.from_rotvec(angle * axis).apply(x[s[wing]] - e0)
            c = np.einsum("i,ij->j", weights[k].astype(np.float64), bent[s])
            theta = dihedral_angle(bent, s[None])[0]
            assert abs(theta) == pytest.approx(abs(angle), rel=1e-6)
            assert np.linalg.norm(c) == pytest.approx(abs(theta), rel=2e-3)


def test_wind_drag_accelerates_a_free_sheet_as_quadratic_drag_predicts():
    """A free sheet (no gravity) facing a steady wind U: normal drag, no lift at 90 degrees, so
    dv/dt = k (U - v)^2 with k = rho C_d / (2 sigma), i.e. v(t) = U - 1 / (1 / U + k t)."""
    u, sigma, rho, cd = 10.0, 10.0, 1.225, 1.0
    vertices, tris = grid_cloth(6, 6, 0.3, 0.3, origin=(0.0, 1.0, 0.0), axis_u=(0.0, 1.0, 0.0),
                                axis_v=(0.0, 0.0, 1.0))  # in the y-z plane, facing the wind along x
    model = make_cloth_model(vertices, tris, areal_density_kg_m2=sigma, gravity_m_s2=(0.0, 0.0, 0.0),
                             wind=WindField((u, 0.0, 0.0), gust_fraction=0.0), air_density_kg_m3=rho,
                             drag_normal=cd, drag_tangent=0.02, lift=0.5)
    solver = XPBDClothSolver(model, min_substeps=20)
    frames = 8
    for _ in range(frames):
        stats = solver.advance(1.0 / FPS)
    t = frames / FPS
    expected = u - 1.0 / (1.0 / u + rho * cd / (2.0 * sigma) * t)
    velocity = np.asarray(stats.momentum_kg_m_s) / stats.mass_kg
    assert velocity[0] == pytest.approx(expected, rel=0.01)
    assert np.abs(velocity[1:]).max() < 1e-3 * expected


def test_gusts_are_horizontal_seeded_and_average_to_the_mean_wind():
    wind = WindField((4.0, 0.0, 3.0), gust_fraction=0.4, gust_period_s=1.0, seed=11)
    points = np.random.default_rng(0).uniform(-2.0, 2.0, (50, 3))
    samples = np.stack([wind.velocity_at(points, t) for t in np.linspace(0.0, 60.0, 2401)])
    assert np.all(samples[..., 1] == 0.0)
    assert np.abs(samples.mean(axis=0) - np.array([4.0, 0.0, 3.0])).max() < 0.1
    assert samples.std(axis=0)[:, [0, 2]].min() > 0.2  # it does gust
    assert np.linalg.norm(samples, axis=-1).max() <= wind.peak_speed_m_s + 1e-9
    assert np.array_equal(WindField((4.0, 0.0, 3.0), 0.4, 1.0, seed=11).velocity_at(points, 1.3),
                          wind.velocity_at(points, 1.3))
    assert not np.allclose(WindField((4.0, 0.0, 3.0), 0.4, 1.0, seed=12).velocity_at(points, 1.3),
                           wind.velocity_at(points, 1.3))


def _busy_model():
    """A pinned flag in gusty wind over a box, with damping and attachments (self-contact's
    repeatability is checked on the collapsing tube, where contacts happen)."""
    box = Transformed(Box((0.1, 0.1, 0.1)), translation=(0.3, 0.35, 0.0))
    vertices, tris = grid_cloth(12, 12, 0.6, 0.6, origin=(0.0, 1.2, 0.0), axis_u=(1.0, 0.0, 0.0),
                                axis_v=(0.0, -1.0, 0.0))
    return make_cloth_model(vertices, tris, pin_ids=np.arange(12), colliders=(StaticCollider(box),),
                            wind=WindField((6.0, 0.0, 2.0), gust_fraction=0.5, seed=7), attachments=True,
                            thickness_m=0.01, collider_dx_m=0.02)


def test_runs_and_branches_are_bitwise_reproducible():
    model = _busy_model()
    solver = XPBDClothSolver(model)

    def run(frames):
        out = []
        for _ in range(frames):
            solver.advance(1.0 / FPS)
            out.append(solver.positions())
        return out

    first = run(8)
    solver.reset()
    second = run(8)
    assert all(np.array_equal(a, b) for a, b in zip(first, second))
    solver.reset()
    run(4)
    saved = solver.get_state()
    tail = run(4)
    solver.set_state(saved)
    branch = run(4)
    assert all(np.array_equal(a, b) for a, b in zip(tail, branch))
    assert np.array_equal(branch[-1], first[-1])
    # per-colour parallel projection gives the same bits as the serial colour-sorted sweep
    parallel = XPBDClothSolver(model, parallel=True)
    for _ in range(8):
        parallel.advance(1.0 / FPS)
    assert np.array_equal(parallel.positions(), first[-1])


def test_stiffness_damping_and_wind_extremes_run_finite():
    """All of these must run (no NaN, no error): stretch stiffness 1e2..1e13 N, damping ratio 0..1,
    wind 0..50 m/s, the corners, and bending 1e-9..1e2 N m in the gale. Stiff stretch stays
    inextensible at float32."""
    vertices, tris = grid_cloth(10, 10, 0.5, 0.5, origin=(0.0, 1.5, 0.0), axis_v=(0.0, -1.0, 0.0))
    model = make_cloth_model(vertices, tris, pin_ids=np.arange(10), wind=WindField((1.0, 0.0, 0.0)),
                             stretch_damping_ratio=1e-3, bend_damping_ratio=1e-2,
                             colliders=(StaticCollider(HalfSpace((0.0, 1.0, 0.0), 0.0)),), thickness_m=0.02)
    solver = XPBDClothSolver(model, min_substeps=40, max_substeps_per_frame=600)
    cases = [(k, 1e-3, 0.0) for k in (1e2, 1e4, 1e7, 1e10, 1e13)]
    cases += [(1e10, z, 0.0) for z in (0.0, 0.5, 1.0)]
    cases += [(1e10, 1e-3, u) for u in (10.0, 50.0)]
    cases += [(1e2, 1.0, 50.0), (1e13, 0.0, 50.0)]
    cases += [(1e10, 1e-3, 50.0, bend) for bend in (1e-9, 1e2)]  # bending from limp to stiff, damped
    strain = {}
    for k, zeta, wind, *bend in cases:
        solver.set_physics(stretch_stiffness_n=k, stretch_damping_ratio=zeta, bend_damping_ratio=zeta,
                           wind=WindField((wind, 0.0, 0.0), seed=1), bend_stiffness_nm=(bend or [1e-4])[0])
        solver.reset()
        for _ in range(6):
            stats = solver.advance(1.0 / FPS)
        x = solver.positions()
        assert np.isfinite(x).all() and np.isfinite(solver.velocities()).all()
        strain[(k, zeta, wind)] = stats.mean_strain
    assert strain[(1e10, 1e-3, 0.0)] < 2e-3 and strain[(1e13, 1e-3, 0.0)] < 2e-3  # hanging still: inextensible
    assert strain[(1e2, 1.0, 50.0)] > 3 * strain[(1e13, 0.0, 50.0)]  # a soft cloth stretches in a gale


def test_impossible_settings_raise_clear_errors():
    vertices, tris = grid_cloth(4, 4, 0.3, 0.3)
    model = make_cloth_model(vertices, tris, wind=WindField((50.0, 0.0, 0.0)), thickness_m=0.001)
    solver = XPBDClothSolver(model, max_substeps_per_frame=20)
    with pytest.raises(SubstepLimitError, match="raise max_substeps_per_frame") as info:
        solver.advance(1.0 / FPS)
    assert info.value.cause in ("motion", "wind")
    solver = XPBDClothSolver(model, max_substeps_per_frame=20000, max_speed_m_s=1.0)
    solver.reset(velocities=np.full((16, 3), 5.0, np.float32) * np.float32([1, 0, 0]))
    with pytest.raises(DivergenceError, match="diverged"):
        solver.advance(1.0 / FPS)
    with pytest.raises(ValueError, match="finite"):
        solver.reset(positions=np.full((16, 3), np.nan, np.float32))
    with pytest.raises(ValueError, match="parallel to the ground"):
        WindField((1.0, 2.0, 0.0))
    with pytest.raises(ValueError, match="build the model"):
        XPBDClothSolver(make_cloth_model(vertices, tris, **NO_AIR)).set_physics(wind=WindField((5.0, 0.0, 0.0)))
    with pytest.raises(ValueError, match="has no effect"):
        make_cloth_model(vertices, tris, wind=WindField((5.0, 0.0, 0.0)), **NO_AIR)
    with pytest.raises(ClothMeshError, match="consistently wound"):
        make_cloth_model(vertices, np.concatenate([tris[:1], tris[1:2, ::-1], tris[2:]]))


def test_meshes_and_tube_rest_angles():
    vertices, tris = tube_cloth(12, 5, 0.1, 0.5, axis=0)
    stencils, rest = bending_stencils(vertices, tris)
    # around the tube every ring edge bends by 2 pi / n; edges along the tube axis are flat
    assert np.isclose(np.abs(rest).max(), 2.0 * np.pi / 12, atol=1e-5)
    model = make_cloth_model(vertices, tris, **NO_AIR)
    assert model.mass_kg == pytest.approx(0.1 * 2 * math.pi * 0.1 * 0.5 * math.sin(math.pi / 12) / (math.pi / 12),
                                          rel=1e-4)
    v, t = grid_cloth(5, 4, 1.0, 0.6)
    m = make_cloth_model(v, t, areal_density_kg_m2=0.2)
    assert m.mass_kg == pytest.approx(0.2 * 0.6, rel=1e-5)
    assert len(m.edges) == 4 * 4 + 5 * 3 + 4 * 3  # (n_u - 1) n_v + n_u (n_v - 1) + one diagonal per cell


def test_per_group_stiffness_two_strips_stretch_in_the_ratio_of_their_stiffness():
    """Two disjoint hanging strips in one model (vertex groups 0 and 1), the same weight, stretch
    1e2 and 1e3 N: in the compliant range (alpha~ >> sum w: the strain is resolved) each stretches
    as load / stiffness, so their extensions are in the ratio 10; set_physics swaps the two
    without a new solver, and the ratio follows."""
    rows, length, width = 6, 0.5, 0.1
    parts = [grid_cloth(rows, 2, length, width, origin=(x0, 2.0, 0.0), axis_u=(0.0, -1.0, 0.0),
                        axis_v=(1.0, 0.0, 0.0)) for x0 in (0.0, 0.5)]
    n = len(parts[0][0])
    vertices = np.concatenate([parts[0][0], parts[1][0]])
    tris = np.concatenate([parts[0][1], parts[1][1] + n])
    groups = np.repeat([0, 1], n)
    model = make_cloth_model(vertices, tris, vertex_group=groups, areal_density_kg_m2=3.0,
                             stretch_stiffness_n=[1e2, 1e3], bend_stiffness_nm=[1e-6, 1e-5], pin_ids=[0, 1, n, n + 1],
                             stretch_damping_ratio=0.5, bend_damping_ratio=0.0, **NO_AIR)
    assert model.n_groups == 2 and model.stretch_stiffness_n == (1e2, 1e3)
    solver = XPBDClothSolver(model, min_substeps=800)
    bottom = np.array([n - 2, n - 1])

    def extensions():
        solver.reset()
        for _ in range(int(1.5 * FPS)):
            stats = solver.advance(1.0 / FPS)
        assert stats.kinetic_energy_j < 1e-6  # at rest (0.15 kg per strip: under 3 mm/s)
        drop = vertices[:, 1] - solver.positions()[:, 1]
        return drop[bottom].mean(), drop[bottom + n].mean()

    soft, stiff = extensions()
    assert soft / stiff == pytest.approx(10.0, rel=0.03), soft / stiff
    assert soft > 0.002  # resolved: millimetres, far above float32 rounding
    solver.set_physics(stretch_stiffness_n=(1e3, 1e2))
    stiff_now, soft_now = extensions()
    assert soft_now / stiff_now == pytest.approx(10.0, rel=0.03)
    assert soft_now == pytest.approx(soft, rel=0.01)  # the groups see only their own stiffness
    with pytest.raises(ValueError, match="one per vertex group"):
        solver.set_physics(stretch_stiffness_n=(1e3, 1e2, 1e4))
    with pytest.raises(ValueError, match="joins groups"):
        make_cloth_model(vertices, tris, vertex_group=np.arange(len(vertices)) % 2)


def test_frame_api_matches_advance_bitwise():
    """begin_frame / substep / end_frame (the coupling API) are the same bits as advance()."""
    model = _busy_model()
    a, b = XPBDClothSolver(model), XPBDClothSolver(model)
    for _ in range(3):
        n, term = a.substeps_for_frame(1.0 / FPS)
        stats_a = a.advance(1.0 / FPS)
        b.begin_frame(1.0 / FPS, n, term)
        for s in range(n):
            b.substep(s)
        stats_b = b.end_frame()
        assert stats_a == stats_b
    assert np.array_equal(a.positions(), b.positions()) and np.array_equal(a.velocities(), b.velocities())
    b.begin_frame(1.0 / FPS, 4)
    with pytest.raises(RuntimeError, match="out of order"):
        b.substep(1)
    with pytest.raises(RuntimeError, match="last substep"):
        b.end_frame()
