"""XPBD cloth throughput (stretch-constraint projections per second) next to NVIDIA Newton's XPBD.

The case (both sides): a 128 x 128 vertex cloth, 1 m x 1 m, 0.1 kg/m^2, flat and at rest, pinned
along one edge, hanging under gravity for one simulated second at 24 frames/s with N substeps per
frame and one constraint iteration per substep. Stretch: one distance constraint per unique mesh
edge (48,641); bending: dihedral angle on every interior edge (stiffness 1e-3), solved by both but
not counted; no damping, air, collisions or self-contact.

- ours: `physgaia_env.solvers.xpbd.XPBDClothSolver`, stretch stiffness 1e10 N (hard), Taichi CPU
  with `--threads` threads (serial colour-sorted Gauss-Seidel; with `--parallel` also the
  per-colour parallel mode), timed twice: with its default bending (isometric on this flat sheet)
  and with dihedral bending on every edge, the peer's bending model.
- peer: Newton's `SolverXPBD(iterations=1)` on warp's CPU backend, which runs each kernel on one
  thread. Its stretch sums the corrections of all edges without averaging, so it diverges when
  stiff; it runs at its stable stiffness, 0.25 m / dt^2 (m the vertex mass). Newton and warp are
  installed only for this script, into a separate virtual environment (`--peer-venv`, created
  on first use with the pinned versions below); they are never a dependency of the package.

Compilation is excluded on both sides (a warm-up frame on throw-away state first). Rounds of the
two sides alternate (a change of machine load hits both); medians over `--rounds` are reported
with the min-max range, next to the mean and max edge strain |l - L| / L each side reaches after
the simulated second: the speeds are only comparable next to the strains.

    python benchmarks/bench_xpbd_throughput.py [--substeps 20 100] [--rounds 3] [--threads 1]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys
import time

GRID = 128
SIZE_M = 1.0
AREAL_DENSITY = 0.1
FPS = 24
BEND_STIFFNESS = 1e-3
PEER_PACKAGES = ("newton==1.9.0", "warp-lang==1.20.1", "numpy")
PEER_KE_FACTOR = 0.25


def run_ours(substeps: int, frames: int, threads: int, parallel: bool, bending: str) -> dict:
    import numpy as np
    import taichi as ti

    ti.init(arch=ti.cpu, cpu_max_num_threads=threads, offline_cache=True, log_level=ti.WARN)
    from physgaia_env.solvers.cloth_mesh import grid_cloth
    from physgaia_env.solvers.xpbd import XPBDClothSolver, make_cloth_model

    vertices, tris = grid_cloth(GRID, GRID, SIZE_M, SIZE_M, origin=(0.0, 2.0, 0.0))
    model = make_cloth_model(
        vertices, tris, areal_density_kg_m2=AREAL_DENSITY, stretch_stiffness_n=1e10, bend_stiffness_nm=BEND_STIFFNESS,
        stretch_damping_ratio=0.0, bend_damping_ratio=0.0, drag_normal=0.0, drag_tangent=0.0, lift=0.0,
        pin_ids=np.arange(GRID),  # vertices (0, j): the x = 0 edge
        bending=bending,
    )
    solver = XPBDClothSolver(model, min_substeps=substeps, parallel=parallel)
    solver.advance(1.0 / FPS)  # compile (excluded)
    solver.reset()
    ti.sync()
    start = time.perf_counter()
    for _ in range(frames):
        stats = solver.advance(1.0 / FPS)
    ti.sync()
    wall = time.perf_counter() - start
    return {"side": "ours", "mode": f"{'parallel' if parallel else 'serial'}, {bending} bending", "threads": threads,
            "edges": len(model.edges), "bend": len(model.bend_stencils) + len(model.flat_stencils), "wall_s": wall,
            "substeps": stats.substeps, "mean_strain": stats.mean_strain, "max_strain": stats.max_strain}


def run_peer(substeps: int, frames: int) -> dict:
    import numpy as np
    import warp as wp

    wp.config.quiet = True
    wp.config.enable_backward = False
    wp.init()
    import newton

    dt = 1.0 / (FPS * substeps)
    cells = GRID - 1
    vertex_mass = AREAL_DENSITY * SIZE_M * SIZE_M / GRID**2
    builder = newton.ModelBuilder(gravity=(0.0, 0.0, -9.81))
    builder.add_cloth_grid(pos=wp.vec3(0.0, 0.0, 2.0), rot=wp.quat_identity(), vel=wp.vec3(0.0, 0.0, 0.0),
                           dim_x=cells, dim_y=cells, cell_x=SIZE_M / cells, cell_y=SIZE_M / cells, mass=vertex_mass,
                           fix_left=True, edge_ke=BEND_STIFFNESS, edge_kd=0.0, add_springs=False, particle_radius=1e-3)
    tris = np.asarray(builder.tri_indices, dtype=np.int64).reshape(-1, 3)
    edges = np.unique(np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1), axis=0)
    ke = PEER_KE_FACTOR * vertex_mass / dt**2
    for i, j in edges:
        builder.add_spring(int(i), int(j), ke, 0.0, control=0.0)
    model = builder.finalize(device="cpu")
    model.particle_max_radius = 0.0  # no particle self-contact
    model.particle_grid = None
    solver = newton.solvers.SolverXPBD(model, iterations=1)
    control = model.control()

    def frames_of(s0, s1, count):
        for _ in range(count):
            for _ in range(substeps):
                s0.clear_forces()
                solver.step(s0, s1, control, None, dt)
                s0, s1 = s1, s0
        return s0

    frames_of(model.state(), model.state(), 1)  # compile / load kernels (excluded)
    s0, s1 = model.state(), model.state()
    wp.synchronize_device("cpu")
    start = time.perf_counter()
    s0 = frames_of(s0, s1, frames)
    wp.synchronize_device("cpu")
    wall = time.perf_counter() - start
    q = s0.particle_q.numpy().astype(np.float64)
    idx = model.spring_indices.numpy().reshape(-1, 2)
    rest = model.spring_rest_length.numpy().astype(np.float64)
    strain = np.abs(np.linalg.norm(q[idx[:, 0]] - q[idx[:, 1]], axis=1) / rest - 1.0)
    return {"side": "newton", "mode": f"newton {newton.__version__} / warp {wp.__version__}", "threads": 1,
            "edges": int(model.spring_count), "bend": int(model.edge_count), "wall_s": wall, "substeps": substeps,
            "mean_strain": float(strain.mean()), "max_strain": float(strain.max()), "stiffness": ke}


def peer_python(venv: pathlib.Path) -> pathlib.Path:
    """The peer venv's interpreter, creating the venv with the pinned packages if missing."""
    python = venv / "bin" / "python"
    if not python.exists():
        print(f"# installing the peer ({', '.join(PEER_PACKAGES)}) into {venv}", flush=True)
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        subprocess.run([str(python), "-m", "pip", "install", "-q", *PEER_PACKAGES], check=True)
    return python


def worker(python: str, side: str, substeps: int, frames: int, threads: int = 1, parallel: bool = False,
           bending: str = "auto") -> dict:
    cmd = [python, __file__, "--worker", side, "--substeps", str(substeps), "--frames", str(frames),
           "--threads", str(threads), "--bending", bending] + (["--parallel"] if parallel else [])
    env = dict(os.environ)
    if side == "peer":  # the peer's interpreter must not see this package's environment
        env.pop("PYTHONPATH", None)
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env,
                         cwd=pathlib.Path(__file__).resolve().parents[1])
    result = json.loads(out.stdout.strip().splitlines()[-1])
    result["projections_per_s"] = result["edges"] * result["substeps"] * frames / result["wall_s"]
    result["s_per_frame"] = result["wall_s"] / frames
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--substeps", type=int, nargs="+", default=[20, 100])
    ap.add_argument("--frames", type=int, default=FPS, help="timed frames (24 = one simulated second)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1, help="Taichi threads for ours (warp's CPU backend uses 1)")
    ap.add_argument("--parallel", action="store_true", help="also time ours in per-colour parallel mode")
    ap.add_argument("--bending", choices=["auto", "dihedral"], default="auto", help=argparse.SUPPRESS)
    ap.add_argument("--peer-venv", type=pathlib.Path,
                    default=pathlib.Path.home() / ".cache" / "physgaia-env" / "bench-peer-newton")
    ap.add_argument("--no-peer", action="store_true")
    ap.add_argument("--worker", choices=["ours", "peer"], help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker == "ours":
        print(json.dumps(run_ours(args.substeps[0], args.frames, args.threads, args.parallel, args.bending)))
        return
    if args.worker == "peer":
        print(json.dumps(run_peer(args.substeps[0], args.frames)))
        return

    peer = None if args.no_peer else str(peer_python(args.peer_venv))
    # (side, parallel, bending): ours with its default bending (isometric on the flat sheet), ours with
    # dihedral bending everywhere (the peer's bending model), optionally parallel, then the peer
    configs = [("ours", False, "auto"), ("ours", False, "dihedral")]
    configs += [("ours", True, "auto")] if args.parallel else []
    configs += [("peer", False, "dihedral")] if peer else []
    print(f"# {GRID} x {GRID} cloth, {args.frames} frames at {FPS} fps, 1 iteration/substep, "
          f"cpu_count={os.cpu_count()}")
    print("| side | mode | threads | substeps/frame | M projections/s (median, range) | s/frame "
          "| mean strain | max strain |")
    print("|---|---|---|---|---|---|---|---|")
    summary = []
    for substeps in args.substeps:
        runs = {c: [] for c in configs}
        for _ in range(args.rounds):
            for side, parallel, bending in configs:
                python = peer if side == "peer" else sys.executable
                threads = 1 if side == "peer" else args.threads
                runs[(side, parallel, bending)].append(
                    worker(python, side, substeps, args.frames, threads, parallel, bending))
        medians = {}
        for config, results in runs.items():
            rates = [r["projections_per_s"] for r in results]
            last = results[-1]
            medians[config] = statistics.median(rates)
            print(f"| {last['side']} | {last['mode']} | {last['threads']} | {substeps} | "
                  f"{medians[config] / 1e6:.2f} ({min(rates) / 1e6:.2f}-{max(rates) / 1e6:.2f}) | "
                  f"{statistics.median(r['s_per_frame'] for r in results):.3f} | "
                  f"{last['mean_strain']:.4f} | {last['max_strain']:.4f} |", flush=True)
            summary.append({"substeps": substeps, "config": list(config), "runs": results})
        if peer:
            base = medians[("peer", False, "dihedral")]
            print(f"# {substeps} substeps: ours / peer = {medians[('ours', False, 'auto')] / base:.2f}x "
                  f"(isometric bending), {medians[('ours', False, 'dihedral')] / base:.2f}x (dihedral bending)")
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
