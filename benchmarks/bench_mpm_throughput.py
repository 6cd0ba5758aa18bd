"""MPM throughput (particle-substeps per second) next to Taichi's shipped mpm3d example.

Both run in this process on the same Taichi backend: 65,536 particles on a 64^3 grid over the
unit cube, the particles filling the cube [0.15, 0.55]^3 as in the example, dt = 2e-4 s.
The example (``taichi/examples/simulation/mpm3d.py``, a J-based weakly compressible fluid) is
read from the installed taichi package, switched to its own 64^3 line and to the chosen arch,
and imported from a temporary file; only its ``substep`` kernel is timed. Ours is the elastic
(fixed-corotated) material with ground contact and per-frame sorting as an env would run it.

Each side is timed `--rounds` times over `--substeps` substeps, the rounds of the two sides
interleaved (so a change in machine load hits both), and the median rate of each side is
reported with its spread (min-max over the rounds); the speed-up is the ratio of the medians,
with the range of the per-round ratios.

    python benchmarks/bench_mpm_throughput.py [--arch cpu|cuda] [--substeps 200] [--rounds 5]
"""

from __future__ import annotations

import argparse
import importlib.util
import pathlib
import tempfile
import time

import numpy as np
import taichi as ti

N_GRID = 64
N_PARTICLES = N_GRID**3 // 4
DT = 2e-4
STEPS_PER_FRAME = 25  # the example's substeps per frame; we sort particles once per frame


def load_taichi_example(arch_name: str):
    source = pathlib.Path(ti.__file__).parent.joinpath("examples", "simulation", "mpm3d.py").read_text()
    replacements = {
        "ti.init(arch=ti.gpu)": f"ti.init(arch=ti.{arch_name})",
        "dim, n_grid, steps, dt = 3, 32, 25, 4e-4\n": "",
        "# dim, n_grid, steps, dt = 3, 64, 25, 2e-4": "dim, n_grid, steps, dt = 3, 64, 25, 2e-4",
    }
    for old, new in replacements.items():
        if old not in source:
            raise RuntimeError(f"the installed mpm3d example changed: {old.strip()!r} not found")
        source = source.replace(old, new)
    path = pathlib.Path(tempfile.mkdtemp()) / "taichi_mpm3d_64.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("taichi_mpm3d_64", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def time_calls(fn, count: int) -> float:
    fn()
    ti.sync()
    start = time.perf_counter()
    for _ in range(count):
        fn()
    ti.sync()
    return time.perf_counter() - start


def build_our_solver():
    from physgaia_env.solvers.mpm import KIND_ELASTIC, MPMMaterialTable, MPMModel, MPMSolver

    rng = np.random.default_rng(0)
    positions = (rng.random((N_PARTICLES, 3)) * 0.4 + 0.15).astype(np.float32)
    dx = 1.0 / N_GRID
    e, nu, rho = 8e4, 0.3, 1000.0
    one = lambda value: np.array([value], np.float64)
    materials = MPMMaterialTable(
        kind=np.array([KIND_ELASTIC], np.int32), mu_pa=one(e / (2 * (1 + nu))),
        lambda_pa=one(e * nu / ((1 + nu) * (1 - 2 * nu))), shear_viscosity_pa_s=one(0.0),
        bulk_viscosity_pa_s=one(0.0), density_kg_m3=one(rho), critical_compression=one(0.0),
        critical_stretch=one(0.0),
    )
    nodes = np.stack(np.meshgrid(*[np.arange(N_GRID) * dx] * 3, indexing="ij"), -1)
    ground_sdf = (nodes[..., 1] - 3 * dx).astype(np.float32)  # ground plane 3 cells above the grid floor
    normal = np.zeros(nodes.shape, np.float32)
    normal[..., 1] = 1.0
    model = MPMModel(
        grid_origin_m=np.zeros(3), dx_m=dx, grid_shape=(N_GRID,) * 3, particle_volume_m3=0.4**3 / N_PARTICLES,
        positions_m=positions, velocities_m_s=np.zeros_like(positions),
        material_id=np.zeros(N_PARTICLES, np.int32), body_id=np.zeros(N_PARTICLES, np.int32),
        actuator_id=np.full(N_PARTICLES, -1, np.int32), materials=materials, n_bodies=1,
        actuator_fibre=np.zeros((0, 3)), actuator_max_stress_pa=np.zeros(0),
        collider_sdf_m=ground_sdf, collider_normal=normal,
        collider_friction=np.full(ground_sdf.shape, 0.5, np.float32),
    )
    return MPMSolver(model)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arch", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--substeps", type=int, default=200)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()

    example = load_taichi_example(args.arch)  # calls ti.init itself
    example.init()
    solver = build_our_solver()
    frames = max(1, args.substeps // STEPS_PER_FRAME)
    rates_example, rates_ours = [], []
    for _ in range(max(1, args.rounds)):
        t_example = time_calls(example.substep, args.substeps)
        rates_example.append(example.n_particles * args.substeps / t_example)
        t_ours = time_calls(lambda: solver.run_substeps(DT, STEPS_PER_FRAME), frames)
        rates_ours.append(solver.n * frames * STEPS_PER_FRAME / t_ours)
    assert np.isfinite(solver.positions()).all()

    rates_example, rates_ours = np.array(rates_example), np.array(rates_ours)
    ratios = rates_ours / rates_example
    med_example, med_ours = float(np.median(rates_example)), float(np.median(rates_ours))

    def spread(rates: np.ndarray) -> str:
        return f"(min {rates.min():.3e}, max {rates.max():.3e})"

    print(f"backend: {args.arch}, threads: {ti.lang.impl.current_cfg().cpu_max_num_threads}, "
          f"rounds: {len(ratios)} x {args.substeps} substeps a side, interleaved; medians")
    print(f"taichi mpm3d example (64^3, {example.n_particles} particles): {med_example:.3e} particle-substeps/s "
          f"{spread(rates_example)}")
    print(f"physgaia_env MPM elastic (64^3, {solver.n} particles):      {med_ours:.3e} particle-substeps/s "
          f"{spread(rates_ours)}")
    print(f"speed-up: {med_ours / med_example:.2f}x (per-round ratios {ratios.min():.2f}x - {ratios.max():.2f}x)")


if __name__ == "__main__":
    main()
