"""The buoyant-smoke solver against analytic expectations: a warm closed box at rest, a Taylor-Green
vortex's energy, divergence after projection, a rising plume, uniform wind through an empty
domain (and tracers that follow it exactly), a static obstacle and a moving source, tracer
births, determinism across thread counts, bit-exact restarts, the extremes and NaN.

Three solvers, built once each (16^3 cells over a 1 m cube): a closed box, an open plume scene
(floor wall, five open sides, a static box, a static hot source and a body carrying a second
source) and an open empty domain with a passive tracer emitter."""

from __future__ import annotations

import hashlib
import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from physgaia_env.geometry import Box, Sphere, Transformed, grid_sdf
from physgaia_env.solvers.common import DivergenceError, SubstepLimitError
from physgaia_env.solvers.smoke import LocalSdf, SmokeModel, SmokeParams, SmokeSolver, local_sdf

N = 16
DX = 1.0 / N
FRAME = 1.0 / 24.0
G = np.array([0.0, -9.81, 0.0])
FAR_SDF = np.full((N + 1,) * 3, 1e6, np.float32)
#: The obstacle, aligned with grid lines: x 10..14, y 0..6, z 6..10 cells.
OBSTACLE = Transformed(Box((2 * DX, 3 * DX, 2 * DX)), translation=(12 * DX, 3 * DX, 8 * DX))
SOURCE_CENTRE = np.array([0.3, 0.12, 0.5])
BODY_REST = np.array([0.5, 0.75, 0.5])
QUIET = SmokeParams(buoyancy_m_s2_k=0.0, smoke_weight_m_s2=0.0, cooling_per_s=0.0, dissipation_per_s=0.0,
                    vorticity_confinement=0.0)


def _tracer_rows(rng, centres_local, radius, frames, per_frame):
    """Birth rows for each source: `per_frame` points in a ball around its local centre, born every frame."""
    local, source, time = [], [], []
    for s, centre in enumerate(centres_local):
        for f in range(frames):
            direction = rng.normal(size=(per_frame, 3))
            direction /= np.linalg.norm(direction, axis=1, keepdims=True)
            local.append(centre + direction * radius * rng.uniform(0, 1, (per_frame, 1)) ** (1 / 3))
            source += [s] * per_frame
            time += [f * FRAME] * per_frame
    return (np.concatenate(local).astype(np.float32), np.array(source, np.int32), np.array(time, np.float32))


def model(kind: str) -> SmokeModel:
    empty = dict(source_sdf=[], source_body=np.zeros(0, int), source_temperature_k=np.zeros(0),
                 source_density_rate_per_s=np.zeros(0), source_velocity_m_s=np.zeros((0, 3)),
                 source_window_s=np.zeros((0, 2)), body_sdf=[], tracer_birth_local_m=np.zeros((0, 3), np.float32),
                 tracer_source=np.zeros(0, np.int32), tracer_birth_time_s=np.zeros(0, np.float32))
    common = dict(origin_m=np.zeros(3), dx_m=DX, shape=(N, N, N), gravity_m_s2=G)
    rng = np.random.default_rng(3)
    if kind == "closed":
        return SmokeModel(static_sdf_nodes=FAR_SDF, open_faces=(False,) * 6, **common, **empty)
    open_faces = (True, True, False, True, True, True)
    if kind == "wind":
        source = local_sdf(Transformed(Sphere(0.1), translation=(0.3, 0.3, 0.5)), DX, 2 * DX)
        local, rows, times = _tracer_rows(rng, [np.array([0.3, 0.3, 0.5])], 0.1, 3, 16)
        return SmokeModel(static_sdf_nodes=FAR_SDF, open_faces=open_faces, **common, **{
            **empty, "source_sdf": [source], "source_body": np.array([-1]), "source_temperature_k": np.array([293.15]),
            "source_density_rate_per_s": np.zeros(1), "source_velocity_m_s": np.array([WIND]),
            "source_window_s": np.array([[0.0, 1e9]]), "tracer_birth_local_m": local, "tracer_source": rows,
            "tracer_birth_time_s": times})
    static, _ = grid_sdf(OBSTACLE, np.zeros(3), DX, (N + 1,) * 3)
    sources = [local_sdf(Transformed(Sphere(0.1), translation=tuple(SOURCE_CENTRE)), DX, 2 * DX),
               local_sdf(Sphere(0.18), DX, 2 * DX)]  # the second in the body's frame
    local, rows, times = _tracer_rows(rng, [SOURCE_CENTRE, np.zeros(3)], 0.1, 4, 16)
    local[rows == 1] *= 1.6  # around the body (radius 0.12), inside its source (0.18)
    return SmokeModel(static_sdf_nodes=static, open_faces=open_faces, **common, source_sdf=sources,
                      source_body=np.array([-1, 0]), source_temperature_k=np.array([3000.0, 1000.0]),
                      source_density_rate_per_s=np.array([4.0, 4.0]), source_velocity_m_s=np.zeros((2, 3)),
                      source_window_s=np.array([[0.0, 1e9], [0.0, 1e9]]), body_sdf=[local_sdf(Sphere(0.12), DX, 2 * DX)],
                      tracer_birth_local_m=local, tracer_source=rows, tracer_birth_time_s=times)


WIND = np.array([1.5, 0.0, -0.5])


def pose(position) -> np.ndarray:
    return np.array([[*position, 1.0, 0.0, 0.0, 0.0]])


def run(solver: SmokeSolver, frames: int, *, wind=(0.0, 0.0, 0.0), body_velocity=None):
    """`frames` frames; with `body_velocity` (3,) the body moves from where it is at that speed."""
    solver.set_forcing(np.asarray(wind, float), 1.0)
    stats = []
    for f in range(frames):
        kwargs = {}
        if solver.n_bodies:
            v = np.zeros(3) if body_velocity is None else np.asarray(body_velocity, float)
            start = solver.body_poses[0, :3]
            kwargs = dict(body_poses_start=pose(start), body_poses_end=pose(start + v * FRAME),
                          body_velocities=np.array([[*v, 0.0, 0.0, 0.0]]))
        substeps = solver.substeps_for_frame(FRAME, body_velocities=kwargs.get("body_velocities"))
        stats.append(solver.advance(FRAME, substeps, **kwargs))
    return stats


@pytest.fixture(scope="module")
def closed():
    return SmokeSolver(model("closed"), cfl=1.0, pressure_tolerance=1e-6, max_substeps_per_frame=200)


@pytest.fixture(scope="module")
def plume():
    return SmokeSolver(model("plume"), cfl=1.0, pressure_tolerance=1e-4, max_substeps_per_frame=400)


@pytest.fixture(scope="module")
def windy():
    return SmokeSolver(model("wind"), cfl=1.0, pressure_tolerance=1e-5, max_substeps_per_frame=200)


def _with_fields(solver: SmokeSolver, **fields) -> None:
    state = solver.get_state()
    state.update({k: np.asarray(v, np.float32) for k, v in fields.items()})
    solver.set_state(state)


def kinetic_energy(solver: SmokeSolver) -> float:
    state = solver.get_state()
    return 0.5 * sum(float((state[c].astype(np.float64) ** 2).sum()) for c in "uvw") * DX**3


def divergence(state) -> np.ndarray:
    return (np.diff(state["u"], axis=0) + np.diff(state["v"], axis=1) + np.diff(state["w"], axis=2)) / DX


def test_warm_smoky_air_in_a_closed_box_stays_at_rest(closed):
    """Uniform T 200 K above ambient and uniform smoke: the buoyancy is a uniform field, which
    the projection cancels exactly (a linear pressure), so after 1 s the air is still at rest
    (free acceleration would give k_B dT t = 0.4 m/s)."""
    params = SmokeParams(buoyancy_m_s2_k=2e-3, smoke_weight_m_s2=0.5, cooling_per_s=0.0, vorticity_confinement=2.0)
    closed.reset(params, np.zeros((0, 7)))
    _with_fields(closed, temperature=np.full((N,) * 3, params.ambient_temperature_k + 200.0),
                 density=np.full((N,) * 3, 0.3))
    stats = run(closed, 24)
    free = (2e-3 * 200.0 - 0.5 * 0.3) * 1.0
    assert max(s.max_speed_m_s for s in stats) < 1e-5 * free
    assert np.allclose(closed.temperature(), params.ambient_temperature_k + 200.0, rtol=1e-6)


def _taylor_green(solver: SmokeSolver, cfl: float, seconds: float = 0.5, speed: float = 2.0) -> float:
    """Kinetic energy kept after `seconds` of u = U (sin kx cos ky, -cos kx sin ky, 0), k = pi / L,
    U = `speed`: a steady solution of Euler in the closed box (free-slip walls), so any loss is numerical."""
    solver.reset(QUIET, np.zeros((0, 7)))
    solver.cfl = cfl
    k = np.pi
    xf, cy = np.arange(N + 1) * DX, (np.arange(N) + 0.5) * DX
    cx, yf = (np.arange(N) + 0.5) * DX, np.arange(N + 1) * DX
    u = speed * np.sin(k * xf)[:, None, None] * np.cos(k * cy)[None, :, None] * np.ones((1, 1, N))
    v = -speed * np.cos(k * cx)[:, None, None] * np.sin(k * yf)[None, :, None] * np.ones((1, 1, N))
    _with_fields(solver, u=u, v=v, w=np.zeros((N, N, N + 1)))
    start = kinetic_energy(solver)
    run(solver, round(seconds / FRAME))
    solver.cfl = 1.0
    return kinetic_energy(solver) / start


def test_taylor_green_vortex_keeps_its_energy_within_the_measured_numerical_dissipation(closed):
    """Clamped MacCormack, U = 2 m/s, 16 cells across the vortex, 0.5 s (the air travels 1 m):
    measured 0.909 of the energy kept at cfl 0.5 (4 substeps a frame), 0.834 at cfl 1.0 and 0.715
    at cfl 2.0 (larger steps trigger the clamp more); semi-Lagrangian advection keeps 0.63-0.64 at
    any of them. Bounds: > 0.88 at cfl 0.5 and > 0.80 at cfl 1.0, never a gain."""
    bounds = {0.5: 0.88, 1.0: 0.80}
    for cfl, low in bounds.items():
        ratio = _taylor_green(closed, cfl)
        assert low < ratio <= 1.0 + 1e-6, (cfl, ratio)


def test_divergence_after_the_projection_is_below_the_tolerance(closed):
    """A random velocity field in the closed box: after one frame the solver's relative divergence
    (||div||_2 after / before) is below its tolerance 1e-6, and the divergence recomputed from the
    faces is 1e-5 of the velocity scale per cell."""
    closed.reset(QUIET, np.zeros((0, 7)))
    rng = np.random.default_rng(0)
    u, v, w = rng.normal(size=(N + 1, N, N)), rng.normal(size=(N, N + 1, N)), rng.normal(size=(N, N, N + 1))
    u[[0, -1]] = 0.0
    v[:, [0, -1]] = 0.0
    w[:, :, [0, -1]] = 0.0
    _with_fields(closed, u=0.1 * u, v=0.1 * v, w=0.1 * w)
    stats = run(closed, 1)
    assert stats[-1].max_divergence_after_projection < 1e-6
    state = closed.get_state()
    scale = max(np.abs(state[c]).max() for c in "uvw")
    assert np.abs(divergence(state)).max() * DX < 1e-5 * scale


def test_nan_in_the_state_raises_a_divergence_error_naming_the_fix(closed):
    closed.reset(QUIET, np.zeros((0, 7)))
    density = np.zeros((N,) * 3)
    density[3, 4, 5] = np.nan
    _with_fields(closed, density=density)
    with pytest.raises(DivergenceError, match="1 density.*lower the cfl"):
        closed.substeps_for_frame(FRAME)
    with pytest.raises(DivergenceError, match="non-finite"):
        closed.advance(FRAME, 1)
    closed.reset(QUIET, np.zeros((0, 7)))


def smoke_centroid_y(solver: SmokeSolver) -> float:
    d = solver.density().astype(np.float64)
    return float((d.sum(axis=(0, 2)) * (np.arange(N) + 0.5) * DX).sum() / d.sum())


def test_a_buoyant_plume_rises_at_the_boussinesq_rate(plume):
    """3000 K source, k_B = 2e-3: the start acceleration is a = k_B dT = 5.4 m/s^2. After the first
    frame the source's air rises at between 0.2 and 1 times a t (the pressure spreads the push over
    the surrounding air); over 0.5 s the smoke's centroid climbs monotonically, its top passes
    0.2 m above the source (measured 0.25: cooling at 1/s and 16 cells slow it), and the fastest air stays below a t (nothing outruns free acceleration)."""
    params = SmokeParams()
    plume.reset(params, pose(BODY_REST + [0.0, 5.0, 0.0]))  # the body and its source out of the domain
    a = params.buoyancy_m_s2_k * (3000.0 - params.ambient_temperature_k)
    first = run(plume, 1)[0]
    v_source = plume.velocity_at(SOURCE_CENTRE[None])[0, 1]
    assert 0.2 * a * FRAME < v_source < a * FRAME
    heights = [smoke_centroid_y(plume)]
    for _ in range(11):
        stats = run(plume, 1)[0]
        heights.append(smoke_centroid_y(plume))
        assert stats.max_speed_m_s < a * plume.time_s
    assert np.all(np.diff(heights) > 0) and heights[-1] > SOURCE_CENTRE[1] + 0.04  # measured + 0.05 (fed from below)
    layers = np.nonzero(plume.density().max(axis=(0, 2)) > 0.01 * plume.density().max())[0]
    assert (layers.max() + 1) * DX > SOURCE_CENTRE[1] + 0.2  # the plume's top: measured + 0.25
    assert first.smoke_mass > 0 and stats.pressure_residual < 1e-4


def test_no_flow_through_a_static_obstacle(plume):
    """Wind at 2 m/s blows the plume onto the box: every face inside or on it stays closed (zero
    velocity) and no tracer enters it."""
    plume.reset(SmokeParams(), pose(BODY_REST + [0.0, 5.0, 0.0]))
    run(plume, 8, wind=(2.0, 0.0, 0.0))
    state = plume.get_state()
    for a, c in enumerate("uvw"):
        closed = plume.open[a].to_numpy() == 0.0
        interior = np.ones_like(closed)
        if c == "v":
            interior[:, 0] = False  # the floor
        assert closed[interior].sum() > 0
        assert np.abs(state[c][closed & interior]).max() == 0.0
    # the faces on the box's surface cells: x faces at i = 10 and 14 for y < 6, 6 <= z < 10
    assert np.all(state["u"][10, :6, 6:10] == 0.0) and np.all(state["u"][14, :6, 6:10] == 0.0)
    alive = plume.tracer_alive()
    assert np.all(OBSTACLE.sdf(plume.tracer_positions()[alive].astype(np.float64)) > -1e-6)
    assert abs(np.abs(state["u"][:10, :6, 6:10]).max()) > 0.1  # the wind does reach the box


def test_a_moving_body_carries_its_source_and_its_faces_move_with_it(plume):
    """The body falls at 1 m/s through the domain: its covered faces carry its velocity, its
    source's tracers are born at its pose of their birth time, and smoke appears around it."""
    plume.reset(SmokeParams(), pose(BODY_REST))
    run(plume, 4, body_velocity=(0.0, -1.0, 0.0))
    state = plume.get_state()
    rows = plume.model.tracer_source == 1
    born = plume.tracer_alive() & rows
    assert born.sum() == 64
    v_faces = state["v"][plume.open[1].to_numpy() == 0.0]
    assert np.any(np.isclose(v_faces, -1.0))  # covered by the body
    centre = BODY_REST + np.array([0.0, -1.0, 0.0]) * plume.time_s
    d = plume.density()
    near = np.linalg.norm((np.indices(d.shape).reshape(3, -1).T + 0.5) * DX - centre, axis=1) < 0.2
    assert d.ravel()[near].sum() > 0.5 * d.sum() * (near.sum() / d.size)
    # the last frame's births: at the body's pose then (t = 3 frames), moved by at most 2 cells since
    last = rows & (plume.model.tracer_birth_time_s > 2.5 * FRAME)
    start = BODY_REST + np.array([0.0, -1.0, 0.0]) * 3 * FRAME
    offsets = plume.tracer_positions()[last] - (start + plume.model.tracer_birth_local_m[last])
    assert np.abs(offsets).max() < 2 * DX


def test_tracers_are_born_in_order_and_never_lost(plume):
    """Rows are born once the solver's time reaches their birth time (those due at t = 0 at reset),
    stay alive and finite; a row not yet born holds its birth point; the count grows frame by frame (16 per source per frame for the first 4 frames, then stays)."""
    plume.reset(SmokeParams(), pose(BODY_REST + [0.0, 5.0, 0.0]))
    assert np.array_equal(plume.tracer_alive(), plume.model.tracer_birth_time_s <= 0.0)  # the first batch, at reset
    static = plume.model.source_body[plume.model.tracer_source] < 0
    unborn = ~plume.tracer_alive() & static
    assert np.allclose(plume.tracer_positions()[unborn], plume.model.tracer_birth_local_m[unborn])  # held at their birth point
    counts, seen = [], np.zeros(plume.n_tracers, bool)
    for f in range(6):
        run(plume, 1)
        alive = plume.tracer_alive()
        assert np.all(alive[seen])  # born rows stay alive
        expected = plume.model.tracer_birth_time_s <= f * FRAME + 1e-6
        assert np.array_equal(alive, expected)
        seen = alive
        counts.append(int(alive.sum()))
        assert np.isfinite(plume.tracer_positions()[alive]).all()
    assert counts == [32, 64, 96, 128, 128, 128]


def test_wind_blows_through_an_empty_domain_unchanged_and_tracers_follow_it_exactly(windy):
    """A uniform wind parallel to the floor through the open domain stays uniform (every face is
    the wind to 1e-5), and RK2 tracers move by exactly wind x (t - birth), inside and outside the grid."""
    windy.reset(QUIET, np.zeros((0, 7)))
    _with_fields(windy, u=np.full((N + 1, N, N), WIND[0]), w=np.full((N, N, N + 1), WIND[2]))
    run(windy, 12, wind=WIND)
    state = windy.get_state()
    for a, c in enumerate("uvw"):
        assert np.abs(state[c] - WIND[a]).max() < 1e-5
    model_ = windy.model
    age = windy.time_s - model_.tracer_birth_time_s.astype(np.float64)
    expected = model_.tracer_birth_local_m + age[:, None] * WIND
    positions = windy.tracer_positions()
    assert windy.tracer_alive().all()
    assert np.abs(positions - expected).max() < 1e-5
    assert (positions[:, 0] > 1.0).any()  # some left the grid and still follow the wind
    assert np.abs(windy.tracer_velocities() - WIND).max() < 1e-5


def test_a_state_restored_mid_run_continues_bit_for_bit(plume):
    plume.reset(SmokeParams(), pose(BODY_REST))
    run(plume, 2, body_velocity=(0.0, -0.5, 0.0))
    saved = plume.get_state()
    run(plume, 2, body_velocity=(0.0, -0.5, 0.0))
    first = _digest(plume.get_state())
    plume.set_state(saved)
    run(plume, 2, body_velocity=(0.0, -0.5, 0.0))
    assert _digest(plume.get_state()) == first


def _digest(state) -> str:
    digest = hashlib.sha256()
    for key, value in sorted(state.items()):
        digest.update(np.ascontiguousarray(value).tobytes())
    return digest.hexdigest()


DETERMINISM = textwrap.dedent(
    """
    import sys
    import taichi as ti
    ti.init(arch=ti.cpu, cpu_max_num_threads=int(sys.argv[1]), offline_cache=True, default_fp=ti.f32, log_level=ti.WARN)
    sys.path.insert(0, sys.argv[2])
    from test_smoke_physics import BODY_REST, SmokeParams, SmokeSolver, _digest, model, pose, run
    solver = SmokeSolver(model("plume"), cfl=1.0, pressure_tolerance=1e-4, max_substeps_per_frame=400)
    solver.reset(SmokeParams(), pose(BODY_REST))
    run(solver, 4, wind=(1.0, 0.0, 0.0), body_velocity=(0.0, -1.0, 0.0))
    print(_digest(solver.get_state()))
    """
)


def test_smoke_runs_are_bitwise_identical_whatever_the_thread_count():
    """Gathers only, exact maxima, row-ordered sums (here and in the pressure solve): the plume with
    a moving source and wind gives the same bits with 1 and 2 threads."""
    import pathlib

    here = str(pathlib.Path(__file__).parent)
    digests = []
    for threads in (1, 2):
        result = subprocess.run([sys.executable, "-c", DETERMINISM, str(threads), here], capture_output=True,
                                text=True, timeout=600)
        assert result.returncode == 0, result.stderr[-2000:]
        digests.append(result.stdout.strip().splitlines()[-1])
    assert digests[0] == digests[1] and len(digests[0]) == 64


@pytest.mark.parametrize("case", ["source-1e4-K", "wind-50", "confinement-0", "confinement-100"])
def test_extreme_smoke_runs_finite_and_bounded(plume, case):
    """These must run: more substeps (the CFL rule follows the speed), finite, bounded speeds."""
    params = SmokeParams(vorticity_confinement={"confinement-0": 0.0, "confinement-100": 100.0}.get(case, 2.0))
    wind = (50.0, 0.0, 0.0) if case == "wind-50" else (0.0, 0.0, 0.0)
    temperatures = plume.model.source_temperature_k.copy()
    if case == "source-1e4-K":
        plume.model.source_temperature_k[0] = 1e4
    try:
        plume.reset(params, pose(BODY_REST + [0.0, 5.0, 0.0]))
        stats = run(plume, 4, wind=wind)
    finally:
        plume.model.source_temperature_k[:] = temperatures
    assert all(math.isfinite(s.max_speed_m_s) and s.max_speed_m_s < 120.0 for s in stats)
    assert np.isfinite(plume.density()).all() and np.isfinite(plume.tracer_positions()).all()
    assert plume.temperature().max() <= (1e4 if case == "source-1e4-K" else 3000.0) + 1e-3
    if case == "wind-50":
        # the air then moves at the wind's speed or a little faster: "motion" or "wind" sets the step
        assert stats[-1].limiting_term in ("wind", "motion") and stats[-1].substeps >= math.ceil(50.0 * FRAME / DX)


def test_a_tight_substep_cap_refuses_a_50_m_s_wind_naming_the_wind(plume):
    plume.reset(SmokeParams(), pose(BODY_REST + [0.0, 5.0, 0.0]))
    plume.set_forcing(np.array([50.0, 0.0, 0.0]), 1.0)
    cap = plume.max_substeps_per_frame
    plume.max_substeps_per_frame = 10
    try:
        with pytest.raises(SubstepLimitError, match="wind") as info:
            plume.substeps_for_frame(FRAME)
    finally:
        plume.max_substeps_per_frame = cap
    assert info.value.cause == "wind"


def test_bad_inputs_get_clear_errors():
    bad = model("closed")
    bad.static_sdf_nodes = np.zeros((3, 3, 3), np.float32)
    with pytest.raises(ValueError, match="static_sdf_nodes"):
        SmokeSolver(bad, cfl=1.0, pressure_tolerance=1e-4, max_substeps_per_frame=10)
    with pytest.raises(ValueError, match="advection"):
        SmokeSolver(model("closed"), cfl=1.0, pressure_tolerance=1e-4, max_substeps_per_frame=10, advection="upwind")
    assert isinstance(local_sdf(Sphere(0.1), DX, DX), LocalSdf)
