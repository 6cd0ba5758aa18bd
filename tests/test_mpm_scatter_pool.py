"""The MPM's per-chunk scatter windows share one pool of about one grid (CPU path).

Each particle chunk scatters into the slab of x-planes its stencils reach, not into a grid of its
own (see "Scatter memory" in `physgaia_env.solvers.mpm`). These tests pin what that must keep: the
pool is a fraction of eight grids, windows that outgrow the pool within a frame are fixed by
sorting again (reproducibly, and matching the roomy pool up to the reordered float sums), and a
pool too small for a freshly sorted state is refused rather than overrun.
"""

from __future__ import annotations

import numpy as np
import pytest

from physgaia_env.geometry import Sphere, Transformed
from physgaia_env.materials import ElasticMaterial
from physgaia_env.quality import QualityPreset
from physgaia_env.render.camera import CameraRig
from physgaia_env.render.primitives import PointLight
from physgaia_env.scene import Body, BodyForce, Scene
from physgaia_env.solvers import mpm, mpm_scene
from physgaia_env.solvers.mpm import MPMSolver

FRAME_S = 1.0 / 24.0


def spinning_ball_scene() -> Scene:
    """A free elastic ball (radius 7 cm) in zero gravity spinning about y at 2 turns/s: its x extent
    stays put, but each chunk's slab of particles turns 30 degrees a frame and widens in x."""
    return Scene(
        name="SpinningBall",
        materials={"ball": ElasticMaterial(1e5, 0.3, 1000.0, 0.0)},
        bodies=(Body("ball", Transformed(Sphere(0.07), (0.0, 0.15, 0.0)), "ball",
                     initial_angular_velocity_rad_s=(0.0, 4.0 * np.pi, 0.0)),),
        colliders=(),
        actuators=(BodyForce("push", "ball"),),
        camera_rig=CameraRig(target=(0.0, 0.15, 0.0), radius_m=1.2, height_m=0.5, fov_y_deg=40.0),
        lights=(PointLight((1.0, 2.0, 1.0), intensity=4.0),),
        domain_lo_m=(-0.15, 0.0, -0.15),
        domain_hi_m=(0.15, 0.3, 0.15),
        gravity_m_s2=(0.0, 0.0, 0.0),
        duration_s=1.0,
    )


def solver_for(monkeypatch, pool_planes: int | None = None) -> MPMSolver:
    """The spinning ball on a 24-cell grid (about 11 cells across it); `pool_planes` overrides the pool."""
    if pool_planes is not None:
        monkeypatch.setattr(mpm, "scatter_pool_planes", lambda nx, n_chunks: pool_planes)
    scene = spinning_ball_scene()
    preset = QualityPreset("pool", grid_cells=24, particles_per_cell_axis=2, cfl=0.5, max_substeps_per_frame=100000)
    model = mpm_scene.build_mpm_model(scene, preset, mpm_scene.particle_layout(scene, preset), seed=0)
    solver = MPMSolver(model, cfl=preset.cfl, max_substeps_per_frame=preset.max_substeps_per_frame)
    if solver.n_chunks == 0:
        pytest.skip("the GPU path scatters into one grid with atomics: no windows")
    return solver


def planes_after_sort(solver: MPMSolver) -> int:
    """x-planes the chunks' windows hold in the current (sorted) state."""
    lo, hi = solver.chunk_lo.to_numpy()[:, 0], solver.chunk_hi.to_numpy()[:, 0]
    return int(np.maximum(hi + 3 - lo, 0).sum())


def spin(solver: MPMSolver, frames: int = 4) -> np.ndarray:
    for _ in range(frames):
        solver.advance(FRAME_S)
    return solver.positions()


def test_the_pool_is_about_one_grid_not_one_per_chunk(monkeypatch):
    solver = solver_for(monkeypatch)
    nx, ny, nz = solver.grid_shape
    assert solver.pool_planes == nx - 1 + (3 + mpm.SCATTER_DRIFT_PLANES) * solver.n_chunks
    assert solver.grid_mv.shape[0] == solver.pool_planes * ny * nz
    assert solver.grid_mv.shape[0] < 0.4 * solver.n_chunks * solver.n_nodes  # eight whole grids before
    assert mpm.scatter_pool_planes(128, 8) == 167  # 1.3 grids at 128 cells


def test_windows_that_outgrow_the_pool_are_sorted_again_reproducibly(monkeypatch):
    nx = solver_for(monkeypatch).grid_shape[0]
    roomy = solver_for(monkeypatch, mpm.CPU_P2G_CHUNKS * nx)  # a whole grid per chunk: never outgrown
    # room for a freshly sorted state (one plane of slack a chunk), not for slabs that turn
    tight_planes = planes_after_sort(roomy) + roomy.n_chunks
    expected = spin(roomy)
    assert roomy.resorts == 0

    runs = []
    for _ in range(2):
        tight = solver_for(monkeypatch, tight_planes)
        runs.append(spin(tight))
        assert tight.resorts > 0
    np.testing.assert_array_equal(runs[0], runs[1])
    # a re-sort regroups the chunks, which reorders the float sums: last-bit differences only
    np.testing.assert_allclose(runs[0], expected, rtol=0, atol=1e-5)


def test_a_pool_too_small_for_a_sorted_state_is_refused(monkeypatch):
    needed = planes_after_sort(solver_for(monkeypatch))
    with pytest.raises(RuntimeError, match="scatter_pool_planes must give at least"):
        solver_for(monkeypatch, needed - 1)
